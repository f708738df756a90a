"""`fadiv eval`: render held-out views of a scene and report PSNR / SSIM (/ LPIPS) against the photos."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import click

from fadiv_cli.cli.common import depth_range_options, model_options, stderr_console, variant_facts, views_option
from fadiv_cli.cli.eval_options import load_lpips, lpips_options, parse_list


def resolve_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device):
    """Through the shared model loader; a built-in renderer (no weights) refuses --checkpoint."""
    from fadiv_cli.cli.common import load_model
    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.models.registry import get_renderer_spec

    if checkpoint and model_name is not None and not get_renderer_spec(model_name).learned:
        raise BadOptionError(f"--model {model_name} takes no --checkpoint: drop one of them")
    return load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)


def check_save_dir(save: str | None) -> Path | None:
    """The --save folder (created if its parent exists), checked before any work."""
    from fadiv_cli.errors import OutputError

    if save is None:
        return None
    p = Path(save)
    if p.exists() and not p.is_dir():
        raise OutputError(f"--save {p} is a file, not a folder: give a folder for the comparison images")
    if not p.exists():
        if p.parent.exists() and not p.parent.is_dir():
            raise OutputError(f"--save folder {p} cannot be made: {p.parent} is a file, not a folder: "
                              "choose another folder")
        if not p.parent.exists():
            raise OutputError(f"--save folder's parent {p.parent} does not exist: create it first")
        if not os.access(p.parent, os.W_OK):
            raise OutputError(f"--save folder {p} cannot be made: {p.parent} is not writable: choose another folder")
        return p  # made at the first comparison image, so that a failure before leaves nothing
    if not os.access(p, os.W_OK):
        raise OutputError(f"--save folder {p} is not writable: choose another folder")
    return p


def check_crop(crop: int, targets) -> None:
    """Refuse a --crop that leaves nothing, or too little for SSIM's 11x11 window, of the target images."""
    from fadiv_cli.errors import BadOptionError

    w = min(t.camera.width for t in targets)
    h = min(t.camera.height for t in targets)
    left = min(w, h) - 2 * crop
    if left <= 0:
        raise BadOptionError(f"--crop {crop} leaves nothing of the {w}x{h} target images: give a crop below "
                             f"{(min(w, h) + 1) // 2}")
    if left < 11:
        fix = f"give --crop {max(0, (min(w, h) - 11) // 2)} or less" if min(w, h) >= 11 else \
            "use larger images"
        raise BadOptionError(f"the {w}x{h} target images{' after --crop ' + str(crop) if crop else ''} are smaller "
                             f"than SSIM's 11x11 window: {fix}")


def fmt_psnr(v) -> str:
    return "inf" if v is not None and math.isinf(v) else f"{v:.2f}"


@click.command("eval")
@click.argument("scene", metavar="SCENE")
@views_option("--inputs", "--views", dest="inputs_spec",
              help="Input views by name or 0-based index (required unless --triplets).")
@click.option("--targets", "targets_spec", default=None, metavar="T1[,T2...]",
              help="Held-out views to render and compare, by name or 0-based index (required unless --triplets).")
@click.option("--triplets", "triplets_file", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="RealEstate10k protocol: SCENE is the split folder, FILE the triplet list (`fadiv triplets`); "
                   "prints the metrics per task.")
@click.option("--crop", type=click.IntRange(min=0), default=0, show_default=True, metavar="PX",
              help="Exclude this many pixels at every border from the metrics.")
@click.option("--save", "save_dir", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="Write <target>.png per target: prediction | ground truth | error (4x |difference|).")
@depth_range_options
@click.option("--batch-size", type=click.IntRange(min=1), default=1, show_default=True,
              help="Target views per forward pass.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON on stdout (and nothing else there).")
@click.option("--no-undistort", is_flag=True,
              help="Use COLMAP images with lens distortion as they are (default: undistort when it moves the "
                   "corners by more than 1 px).")
@lpips_options
@model_options
def eval_cmd(scene, inputs_spec, targets_spec, triplets_file, crop, save_dir, near, far, batch_size, as_json, no_undistort, lpips_weights,
             lpips_lin, model_name, checkpoint, allow_untrained, precision, mixed_scale, device):
    """Render the --targets views of SCENE from the --inputs views and compare them with the photos.

    Prints PSNR (dB, images on [0, 1]) and SSIM (scikit-image's Gaussian SSIM) per target and their
    mean; LPIPS too when local VGG16 and LPIPS weight files are given. `--model nearest` evaluates the
    closest input view, unwarped.
    """
    from fadiv_cli.depth_range import DepthRange
    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.evaluation.targets import ComparisonSaver, evaluate_views, find_views
    from fadiv_cli.scenes import load_scene

    # 1. options, before anything is read
    DepthRange.from_options(near, far)
    if triplets_file is not None:
        if inputs_spec or targets_spec or near is not None or save_dir:
            raise BadOptionError("--triplets names the views and the scale itself: drop --inputs, --targets, "
                                 "--near/--far and --save")
        _eval_triplets(scene, triplets_file, crop, as_json, lpips_weights, lpips_lin, model_name, checkpoint,
                       allow_untrained, precision, mixed_scale, device)
        return
    if inputs_spec is None or targets_spec is None:
        raise click.UsageError("give --inputs and --targets (or --triplets FILE)")
    in_specs, tg_specs = parse_list(inputs_spec), parse_list(targets_spec)
    if len(in_specs) < 2:
        raise BadOptionError(f"--inputs needs at least 2 views, got {len(in_specs)}: e.g. --inputs A,B")
    if not tg_specs:
        raise BadOptionError("--targets needs at least 1 view: e.g. --targets C")
    need, _ = variant_facts(model_name, checkpoint)
    if need and len(in_specs) != need:
        raise BadOptionError(f"model {model_name} takes {need} input views, but --inputs names {len(in_specs)}")
    save = check_save_dir(save_dir)
    # 2. scene and views
    sc = load_scene(Path(scene), undistort=not no_undistort)
    for warn in sc.warnings:  # before the work: what the scene could not honour exactly (e.g. lens distortion)
        click.echo(f"Warning: {warn}", err=True)
    inputs = find_views(sc, in_specs, "input")
    targets = find_views(sc, tg_specs, "target")
    both = [t.name for t in targets if any(t is v for v in inputs)]
    if both:
        raise BadOptionError(f"view {both[0]!r} is both an input and a target: a target must be held out")
    check_crop(crop, targets)
    lpips = load_lpips(lpips_weights, lpips_lin)
    # 3. model, then the work
    console = stderr_console()
    model = resolve_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
    saver = ComparisonSaver(save) if save is not None else None
    with console.status(f"evaluating {len(targets)} target(s) with {model.name}"):
        result = evaluate_views(inputs, targets, model, near=near, far=far, scene_range=sc.depth_range, units=sc.units,
                                crop=crop, lpips=lpips, batch_size=batch_size, device=device,
                                on_prediction=saver)
    saved = saver.saved if saver is not None else []
    if as_json:
        out = {"scene": str(scene), **result.to_dict(), "saved": saved}
        click.echo(json.dumps(out, indent=2))
        return
    print_table(result, str(scene))
    for p in saved:
        console.print(f"wrote {p}")


def _eval_triplets(split, triplets_file, crop, as_json, lpips_weights, lpips_lin, model_name, checkpoint,
                   allow_untrained, precision, mixed_scale, device) -> None:
    """`fadiv eval SPLIT --triplets FILE`: every triplet, then the mean metrics per task."""
    from fadiv_cli.evaluation.triplets import evaluate_triplets, read_triplets

    triplets = read_triplets(Path(triplets_file))
    if not Path(split).is_dir():
        from fadiv_cli.errors import SceneError

        raise SceneError(f"RealEstate10k split {split} is not a folder: give the folder of the camera .txt files")
    lpips = load_lpips(lpips_weights, lpips_lin)
    model = resolve_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
    console = stderr_console()
    depths: list[str] = []  # how each triplet's planes were placed (the same for all: the dataset's units)

    def on_triplet(i, t, res):
        status.update(f"triplet {i + 1}/{len(triplets)}")
        if res.depth and res.depth not in depths:
            depths.append(res.depth)

    with console.status(f"evaluating {len(triplets)} triplet(s) with {model.name}") as status:
        tasks = evaluate_triplets(Path(split), triplets, model, crop=crop, lpips=lpips, device=device,
                                  on_triplet=on_triplet)
    name = model.name
    if as_json:
        click.echo(json.dumps({"split": str(split), "triplets": str(triplets_file), "model": name, "crop": crop,
                               "planes": int(model.num_planes) or None, "depth": depths, "tasks": tasks}, indent=2))
        return
    click.echo(f"split {split}; triplets {triplets_file}; model {name}; crop {crop} px")
    for d in depths:
        click.echo(f"planes: {d}")
    for task, m in tasks.items():
        lp = f", LPIPS {m['lpips']:.4f}" if m["lpips"] is not None else ""
        click.echo(f"{task}: {m['count']} triplets, PSNR {fmt_psnr(m['psnr'])} dB, SSIM {m['ssim']:.4f}{lp}")


def print_table(result, scene: str) -> None:
    """The results table, on stdout (it is the command's result)."""
    copies = any(r.source for r in result.targets)  # a renderer that copies an input: name it
    from rich.console import Console
    from rich.table import Table

    has_lpips = result.mean_lpips is not None
    out = Console(width=max(100, Console().width))
    out.print(f"scene   {scene}", markup=False, highlight=False)
    out.print(f"model   {result.model}", markup=False, highlight=False)
    out.print(f"inputs  {', '.join(result.inputs)}", markup=False, highlight=False)
    t = Table()
    t.add_column("target")
    t.add_column("PSNR (dB)", justify="right")
    t.add_column("SSIM", justify="right")
    if has_lpips:
        t.add_column("LPIPS", justify="right")
    if copies:
        t.add_column("nearest input")
    for r in result.targets:
        row = [r.target, fmt_psnr(r.psnr), f"{r.ssim:.4f}"]
        if has_lpips:
            row.append(f"{r.lpips:.4f}")
        if copies:
            row.append(r.source or "")
        t.add_row(*row)
    mean = ["mean", fmt_psnr(result.mean_psnr), f"{result.mean_ssim:.4f}"]
    if has_lpips:
        mean.append(f"{result.mean_lpips:.4f}")
    if copies:
        mean.append("")
    t.add_row(*mean, style="bold")
    out.print(t)
    notes = [f"crop {result.crop} px", f"{result.seconds:.2f} s"]
    if result.depth:
        notes.append(result.depth)
    out.print("; ".join(notes), markup=False, highlight=False)

