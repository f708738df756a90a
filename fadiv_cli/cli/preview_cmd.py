"""`fadiv preview`: the cameras, the trajectory and a strip of small frames in one figure, in a second or two."""

from __future__ import annotations

import json
from pathlib import Path

import click

from fadiv_cli.cli.common import depth_range_options, parse_views_count, stderr_console, views_option


@click.command("preview")
@click.argument("scene", metavar="SCENE")
@click.option("-t", "--trajectory", default="interpolate", show_default=True, metavar="FILE|NAME",
              help="Trajectory file or built-in name, as for `fadiv render`.")
@click.option("-o", "--output", required=True, metavar="PREVIEW.png",
              help="Figure file (.png, .jpg, .svg or .pdf).")
@views_option()
@click.option("--frames", "frames_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of a RealEstate10k sequence's frames (default: beside the .txt, named like it).")
@click.option("-n", "--num-frames", type=click.IntRange(min=0), default=None,
              help="Override the trajectory's number of frames.")
@click.option("--dataparser-transforms", "dataparser", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="nerfstudio run's dataparser_transforms.json for a camera path in the viewer's frame.")
@click.option("--no-undistort", is_flag=True, help="Use COLMAP images with lens distortion as they are.")
@click.option("--background", default=None, metavar="white|black|R,G,B",
              help="Colour behind transparent (RGBA) input images.")
@depth_range_options
@click.option("--strip", "strip_frames", type=click.IntRange(0, 12), default=6, show_default=True,
              help="Low-resolution frames rendered (classic renderer) below the plots; 0 for none.")
@click.option("--strip-size", type=click.IntRange(32, 512), default=192, show_default=True,
              help="Longer side of the strip's frames in pixels.")
@click.option("--overwrite", is_flag=True, help="Replace an existing figure.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout.")
def preview_cmd(scene, trajectory, output, views, frames_dir, num_frames, dataparser, no_undistort, background,
                depth_range, strip_frames, strip_size, overwrite, as_json):
    """Draw where SCENE's input cameras and the trajectory are (top-down and side), with a strip of frames.

    A check of a camera path before a long render: the input cameras with their frusta and names,
    the trajectory numbered by frame, the depth range the render would sweep, and a few frames
    rendered small with the classic renderer.
    """
    from fadiv_cli.errors import OutputError
    from fadiv_cli.writers import check_output_file
    from fadiv_cli.preview import FIGURE_FORMATS, build_preview, preview_title, require_matplotlib, write_preview

    out = Path(output)
    if out.suffix.lower() not in FIGURE_FORMATS:
        raise OutputError(f"preview {out} has unsupported extension {out.suffix or '(none)'!r}: use .png "
                          "(or .jpg, .svg, .pdf)")
    check_output_file(out, overwrite=overwrite)
    require_matplotlib()  # before any work
    from fadiv_cli.cli.render import parse_background
    from fadiv_cli.render_job import prepare_inputs

    inp = prepare_inputs(scene=scene, trajectory=trajectory, views=views, frames_dir=frames_dir,
                         num_frames=num_frames, view_count=parse_views_count(views), depth_range=depth_range,
                         dataparser=dataparser, undistort=not no_undistort, background=parse_background(background))
    console = stderr_console()
    for note in inp.notes:
        console.print(f"Note: {note}", markup=False, highlight=False)
    for warn in inp.warnings:
        console.print(f"[yellow]Warning:[/yellow] {warn}", highlight=False)
    traj, chosen = inp.trajectory, inp.views
    near, far = depth_range if depth_range is not None else (None, None)
    pv = build_preview(chosen, inp.targets, near=near, far=far, scene_range=inp.scene.depth_range,
                       units=inp.scene.units, frames=strip_frames, long_side=strip_size)
    write_preview(out, pv, title=preview_title(scene, trajectory, traj, chosen))
    summary = preview_summary(pv, scene, trajectory, traj, out)
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    else:
        console.print(f"preview: {out} ({summary['frames']} frames, views {', '.join(summary['views'])}, "
                      f"depth range [{pv.near:.4g}, {pv.far:.4g}] ({pv.depth_source}); {pv.seconds:.1f} s)")


def preview_summary(pv, scene, trajectory, traj, out) -> dict:
    return {
        "scene": str(scene),
        "trajectory": str(trajectory),
        "kind": traj.kind,
        "frames": len(traj.cameras),
        "fps": traj.fps,
        "views": list(pv.input_names),
        "depth": {"near": pv.near, "far": pv.far, "source": pv.depth_source},
        "strip": [i for i, _ in pv.strip],
        "output": str(out),
        "seconds": round(pv.seconds, 3),
    }
