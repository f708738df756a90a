"""`fadiv synth`: write procedural posed scenes with exact ground truth as scene.json folders."""

from __future__ import annotations

import click


@click.command("synth")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--scenes", "num_scenes", type=click.IntRange(1), default=1, show_default=True,
              help="Number of scenes to write (OUT/scene_0000, ...).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the first scene (scene i uses seed + i).")
@click.option("--width", type=click.IntRange(16, 8192), default=640, show_default=True, help="Image width in pixels.")
@click.option("--height", type=click.IntRange(16, 8192), default=480, show_default=True, help="Image height in pixels.")
@click.option("--views", type=click.IntRange(2, 1000), default=5, show_default=True,
              help="Views per scene along the camera path; the first and last are the suggested inputs.")
@click.option("--motion", type=click.Choice(["re10k", "stereo", "orbit"]), default=None,
              help="Camera motion (default: drawn per scene).")
@click.option("--sweep", type=(float, float), default=(6.0, 45.0), show_default=True,
              help="Range of the near-to-far disparity between the two input views, in pixels.")
@click.option("--overwrite", is_flag=True, help="Replace scene folders that exist.")
def synth(out, num_scenes, seed, width, height, views, motion, sweep, overwrite):
    """Write NUM synthetic scenes (textured planar layers, exact occlusions) to OUT.

    Each scene folder holds scene.json (K, R, t per view, the depth range, the inputs) and one PNG
    per view, and renders with `fadiv render OUT/scene_0000`; the views between the inputs are
    ground truth for interpolation.
    """
    import json
    from pathlib import Path

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from fadiv_cli.errors import BadOptionError, OutputError

    if not (0 < sweep[0] <= sweep[1]):
        raise BadOptionError(f"--sweep must be two increasing positive numbers, got {sweep[0]} {sweep[1]}")
    out = Path(out)
    folders = [out / f"scene_{i:04d}" for i in range(num_scenes)]
    existing = [f for f in folders if f.exists()]
    if existing and not overwrite:
        raise OutputError(f"{existing[0]} exists ({len(existing)} of the scene folders do): pass --overwrite "
                          "or choose another OUT")
    from fadiv_cli.atomic import atomic_write_text
    from fadiv_cli.writers import atomic_write_image, check_parent_folder, make_folder

    if out.exists() and not out.is_dir():
        raise OutputError(f"output folder {out} is a file, not a folder: choose another OUT")
    check_parent_folder(out if out.exists() else out.parent, "output folder")
    make_folder(out)

    import numpy as np

    from fadiv_cli.synthetic import SynthConfig, scene_json, synth_scene

    config = SynthConfig(width=width, height=height, sweep_px=tuple(sweep))
    console = Console(stderr=True)
    with Progress(TextColumn("synth"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console) as prog:
        task = prog.add_task("scenes", total=num_scenes)
        for i, folder in enumerate(folders):
            scene = synth_scene(seed + i, config, num_views=views, motion=motion)
            make_folder(folder)
            names = [f"view_{k:02d}.png" for k in range(views)]
            for k, name in enumerate(names):
                img = (scene.image(k).permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)
                atomic_write_image(folder / name, img)
            atomic_write_text(folder / "scene.json", json.dumps(scene_json(scene, names), indent=1))
            prog.advance(task)
    console.print(f"wrote {num_scenes} scene(s) of {views} views at {width}x{height} to {out}")

