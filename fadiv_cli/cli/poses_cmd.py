"""`fadiv poses`: photos without poses -> a posed scene (structure from motion with pycolmap)."""

from __future__ import annotations

import json

import click


@click.command("poses")
@click.argument("photos", nargs=-1, required=True, metavar="PHOTOS...")
@click.option("-o", "--output", required=True, type=click.Path(file_okay=False), metavar="SCENE",
              help="Scene folder to write: the photos in SCENE/images/, the COLMAP model in SCENE/sparse/0/.")
@click.option("--camera-model", default="SIMPLE_RADIAL", show_default=True,
              type=click.Choice(["SIMPLE_RADIAL", "SIMPLE_PINHOLE", "PINHOLE", "RADIAL", "OPENCV"]),
              help="COLMAP camera model shared by all photos.")
@click.option("--focal", type=click.FloatRange(min=0, min_open=True), default=None, metavar="PX",
              help="Focal length prior in pixels (default: from the photos' EXIF, else 1.2 x the longer side).")
@click.option("--overwrite", is_flag=True, help="Replace an existing scene folder.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON on stdout (and nothing else there).")
def poses_cmd(photos, output, camera_model, focal, overwrite, as_json):
    """Estimate the poses of PHOTOS (files or a folder; 2 or more of one camera) and write SCENE,
    a COLMAP model with the photos that every fadiv command reads (needs the `sfm` extra:
    pip install 'fadiv-cli[sfm]')."""
    from pathlib import Path

    from fadiv_cli.cli.common import stderr_console
    from fadiv_cli.sfm import collect_photos, estimate_poses

    console = stderr_console()
    files = collect_photos(list(photos))
    r = estimate_poses(files, Path(output), camera_model=camera_model, focal=focal, overwrite=overwrite,
                       on_step=lambda s: console.print(f"{s} ...", markup=False, highlight=False))
    for note in r.notes:
        console.print(f"Note: {note}", markup=False, highlight=False)
    prior = {"--focal": "--focal", "EXIF": "from the EXIF", "guess": "guessed: 1.2 x the longer side"}[r.focal_source]
    near_far = f"{r.depth_range[0]:.4g} to {r.depth_range[1]:.4g}" if r.depth_range else "none (too few points)"
    lines = [f"photos registered: {len(r.registered)} of {len(r.photos)} ({r.method})",
             f"camera: {r.camera_model} {r.width}x{r.height}, focal {r.focal:.1f} px (prior {r.focal_prior:.1f} px, "
             f"{prior})",
             f"points: {r.points}, mean reprojection error {r.reprojection_error:.2f} px",
             f"depth range: {near_far} (units arbitrary: structure from motion knows no scale)",
             f"seconds: {r.seconds:.1f}",
             f"scene: {r.scene} (render it: fadiv render {r.scene} -o OUT.mp4)"]
    for line in lines:
        console.print(line, markup=False, highlight=False)
    if as_json:
        click.echo(json.dumps(r.to_dict(), indent=2))
