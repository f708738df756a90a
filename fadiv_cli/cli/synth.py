"""`fadiv synth`: write procedural posed scenes with exact ground truth, as scene.json folders or as
RealEstate10k sequences (camera `.txt` files with their frame folders, in a train/test layout)."""

from __future__ import annotations

import click

from fadiv_cli.cli.common import FiniteFloatRange


@click.command("synth")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--scenes", "num_scenes", type=click.IntRange(1), default=1, show_default=True,
              help="Number of scenes to write (OUT/scene_0000, ...).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the first scene (scene i uses seed + i).")
@click.option("--width", type=click.IntRange(16, 8192), default=640, show_default=True, help="Image width in pixels.")
@click.option("--height", type=click.IntRange(16, 8192), default=480, show_default=True, help="Image height in pixels.")
@click.option("--format", "fmt", type=click.Choice(["scene-json", "re10k"]), default="scene-json", show_default=True,
              help="scene-json: OUT/scene_NNNN/scene.json + view PNGs. re10k: RealEstate10k sequences, "
                   "OUT/train/<seq>.txt with frames in OUT/train/<seq>/<timestamp>.png (and OUT/test/ with "
                   "--test-scenes), read by `fadiv train --re10k`, `fadiv triplets` and `fadiv eval --triplets`.")
@click.option("--views", type=click.IntRange(2, 1000), default=None,
              help="Views per scene along the camera path; the first and last are the suggested inputs "
                   "(re10k: frames per sequence). [default: 5; re10k: 30]")
@click.option("--test-scenes", type=click.IntRange(0), default=0, show_default=True,
              help="re10k: the last N of the --scenes sequences go to OUT/test/ (held-out test split).")
@click.option("--frames-per-step", type=FiniteFloatRange(min=0, min_open=True), default=None,
              help="re10k: frames this far apart have the --sweep disparity (the paper's interpolation sources "
                   "are 8-26 frames apart). [default: 10]")
@click.option("--motion", type=click.Choice(["re10k", "stereo", "orbit"]), default=None,
              help="Camera motion (default: drawn per scene).")
@click.option("--sweep", type=(float, float), default=(6.0, 45.0), show_default=True,
              help="Range of the near-to-far disparity between the two input views (re10k: between frames "
                   "--frames-per-step apart), in pixels.")
@click.option("--overwrite", is_flag=True, help="Replace scene folders that exist.")
def synth(out, num_scenes, seed, width, height, fmt, views, test_scenes, frames_per_step, motion, sweep, overwrite):
    """Write NUM synthetic scenes (textured planar layers, exact occlusions) to OUT.

    Each scene folder holds scene.json (K, R, t per view, the depth range, the inputs) and one PNG
    per view, and renders with `fadiv render OUT/scene_0000`; the views between the inputs are
    ground truth for interpolation. With --format re10k, each scene is a RealEstate10k sequence
    (OUT/train/synth_NNNN.txt, frames in OUT/train/synth_NNNN/; the last --test-scenes in OUT/test/),
    in the dataset's units as RealEstate10k is read (near content 1-3 units away, far up to 75).
    """
    from pathlib import Path

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from fadiv_cli.errors import OutputError

    views, frames_per_step = _check_options(fmt, num_scenes, views, test_scenes, frames_per_step, sweep)
    out = Path(out)
    if fmt == "re10k":
        folders = [out / ("test" if i >= num_scenes - test_scenes else "train") / f"synth_{i:04d}"
                   for i in range(num_scenes)]
    else:
        folders = [out / f"scene_{i:04d}" for i in range(num_scenes)]
    existing = [f for f in folders if f.exists() or f.with_suffix(".txt").exists()]
    if existing and not overwrite:
        raise OutputError(f"{existing[0]} exists ({len(existing)} of the scene folders do): pass --overwrite "
                          "or choose another OUT")
    from fadiv_cli.writers import check_parent_folder, make_folder

    if out.exists() and not out.is_dir():
        raise OutputError(f"output folder {out} is a file, not a folder: choose another OUT")
    check_parent_folder(out if out.exists() else out.parent, "output folder")
    make_folder(out)

    from fadiv_cli.synthetic import SynthConfig, synth_scene, synth_sequence

    config = SynthConfig(width=width, height=height, sweep_px=tuple(sweep))
    console = Console(stderr=True)
    with Progress(TextColumn("synth"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console) as prog:
        task = prog.add_task("scenes", total=num_scenes)
        for i, folder in enumerate(folders):
            if fmt == "re10k":
                scene = synth_sequence(seed + i, config, num_frames=views, frames_per_step=frames_per_step,
                                       motion=motion)
                names = [str(1_000_000 + round(k * 1e6 / 30)) for k in range(views)]  # microseconds at 30 fps
            else:
                scene = synth_scene(seed + i, config, num_views=views, motion=motion)
                names = [f"view_{k:02d}" for k in range(views)]
            _write_scene(folder, scene, names, fmt, f"fadiv-synth:seed={seed + i},motion={scene.motion},"
                                                    f"frames-per-step={frames_per_step:g}")
            prog.advance(task)
    if fmt == "re10k":
        console.print(f"wrote {num_scenes - test_scenes} training and {test_scenes} test sequence(s) of {views} "
                      f"frames at {width}x{height} to {out}/train and {out}/test")
    else:
        console.print(f"wrote {num_scenes} scene(s) of {views} views at {width}x{height} to {out}")


def _check_options(fmt, num_scenes, views, test_scenes, frames_per_step, sweep) -> tuple[int, float]:
    """(views, frames_per_step) with their defaults for the format; BadOptionError for bad combinations."""
    from fadiv_cli.errors import BadOptionError

    if not (0 < sweep[0] <= sweep[1]):
        raise BadOptionError(f"--sweep must be two increasing positive numbers, got {sweep[0]} {sweep[1]}")
    for name, value in (("--test-scenes", test_scenes), ("--frames-per-step", frames_per_step)):
        if fmt != "re10k" and value:
            raise BadOptionError(f"{name} is for --format re10k: drop it or add --format re10k")
    if test_scenes > num_scenes:
        raise BadOptionError(f"--test-scenes {test_scenes} is more than --scenes {num_scenes}")
    views = views if views is not None else (30 if fmt == "re10k" else 5)
    frames_per_step = frames_per_step or 10.0
    if fmt == "re10k":
        from fadiv_cli.data import min_frames

        need = max(min_frames(m) for m in ("interpolation", "extrapolation"))
        if views < need:
            raise BadOptionError(f"--views {views}: a RealEstate10k sequence needs at least {need} frames for one "
                                 "training or evaluation triplet with the paper's gaps; give --views "
                                 f"{need} or more (27 or more hold every interpolation gap of 4-13 frames)")
    return views, frames_per_step


def _write_scene(folder, scene, names: list[str], fmt: str, url: str) -> None:
    """One scene's PNGs (named `names`) into `folder`, then its scene.json or RealEstate10k camera file."""
    import json

    import numpy as np

    from fadiv_cli.atomic import atomic_write_text
    from fadiv_cli.synthetic import realestate_lines, scene_json
    from fadiv_cli.writers import atomic_write_image, make_folder
    make_folder(folder.parent)
    make_folder(folder)
    for k, name in enumerate(names):
        img = (scene.image(k).permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)
        atomic_write_image(folder / f"{name}.png", img)
    if fmt == "re10k":  # the camera file last: a sequence interrupted before it is not one
        atomic_write_text(folder.with_suffix(".txt"), "\n".join(realestate_lines(scene, names, url)) + "\n")
    else:
        pngs = [f"{n}.png" for n in names]
        atomic_write_text(folder / "scene.json", json.dumps(scene_json(scene, pngs), indent=1))
