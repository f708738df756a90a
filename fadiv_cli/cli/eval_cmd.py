"""`fadiv eval`: render held-out views of a scene and report PSNR / SSIM (/ LPIPS) against the photos."""

from __future__ import annotations

import json
import math

import click

from fadiv_cli.cli.common import (
    depth_range_options,
    load_model,
    model_options,
    stderr_console,
    variant_facts,
    views_option,
)
from fadiv_cli.cli.eval_options import load_lpips, lpips_options


def _size(ctx, param, value):
    """--size WxH as (W, H)."""
    from fadiv_cli.evaluation.definition import parse_size

    if value is None:
        return None
    size = parse_size(value)
    if size is None:
        raise click.BadParameter(f"expected WIDTHxHEIGHT, both at least 16 (e.g. 512x288), got {value!r}")
    return size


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
@click.option("--size", callback=_size, default=None, metavar="WxH",
              help="Resize the frames and their intrinsics to W x H before the sweep (the paper scores Table 3 at "
                   "512x288, Tables 1, 2 and 5 at 1024x576). Default: the frames' own size.")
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
def eval_cmd(scene, inputs_spec, targets_spec, triplets_file, crop, size, save_dir, depth_range, batch_size, as_json, no_undistort, lpips_weights,
             lpips_lin, model_name, checkpoint, allow_untrained, precision, mixed_scale, device):
    """Render the --targets views of SCENE from the --inputs views and compare them with the photos.

    Prints PSNR (dB, images on [0, 1]) and SSIM (scikit-image's Gaussian SSIM) per target and their
    mean; LPIPS too when local VGG16 and LPIPS weight files are given. `--model nearest` evaluates the
    closest input view, unwarped.
    """
    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.cli.common import stop_on_signals
    from fadiv_cli.evaluation.job import prepare_eval_job, run_eval_job

    stop_on_signals()  # a backgrounded eval stops on SIGINT too; SIGTERM: exit 143
    # 1. options, before anything is read
    if triplets_file is not None:
        if inputs_spec or targets_spec or depth_range is not None or save_dir:
            raise BadOptionError("--triplets names the views and the scale itself: drop --inputs, --targets, "
                                 "--near/--far and --save")
        _eval_triplets(scene, triplets_file, crop, as_json, lpips_weights, lpips_lin, model_name, checkpoint,
                       allow_untrained, precision, mixed_scale, device, size)
        return
    if inputs_spec is None or targets_spec is None:
        raise click.UsageError("give --inputs and --targets (or --triplets FILE)")
    need, _ = variant_facts(model_name, checkpoint)
    # 2. scene and views
    job = prepare_eval_job(scene, inputs_spec, targets_spec, crop=crop, save_dir=save_dir, view_count=need,
                           model_name=model_name, depth_range=depth_range, undistort=not no_undistort, size=size,
                           on_warning=lambda w: click.echo(f"Warning: {w}", err=True))
    lpips = load_lpips(lpips_weights, lpips_lin)
    # 3. model, then the work
    console = stderr_console()
    model = load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
    with console.status(f"evaluating {len(job.targets)} target(s) with {model.name}"):
        run = run_eval_job(job, model, lpips=lpips, batch_size=batch_size, device=device)
    if as_json:
        click.echo(json.dumps(run.to_dict(), indent=2))
        return
    print_table(run.result, str(scene), run.size)
    for p in run.saved:
        console.print(f"wrote {p}")


def _eval_triplets(split, triplets_file, crop, as_json, lpips_weights, lpips_lin, model_name, checkpoint,
                   allow_untrained, precision, mixed_scale, device, size=None) -> None:
    """`fadiv eval SPLIT --triplets FILE`: every triplet (resized to `size` if given), then the mean
    metrics per task."""
    from fadiv_cli.evaluation.job import prepare_triplet_job, run_triplet_job

    job = prepare_triplet_job(split, triplets_file, crop=crop, size=size)
    lpips = load_lpips(lpips_weights, lpips_lin)
    model = load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
    console = stderr_console()
    n = len(job.triplets)
    with console.status(f"evaluating {n} triplet(s) with {model.name}") as status:
        run = run_triplet_job(job, model, lpips=lpips, device=device,
                              on_triplet=lambda i, t, res: status.update(f"triplet {i + 1}/{n}"))
    if as_json:
        click.echo(json.dumps(run.to_dict(), indent=2))
        return
    click.echo(f"split {split}; triplets {triplets_file}; model {run.model}; crop {crop} px"
               + (f"; frames resized to {size[0]}x{size[1]}" if size else ""))
    for d in run.depth:
        click.echo(f"planes: {d}")
    for task, m in run.tasks.items():
        lp = f", LPIPS {m.lpips:.4f}" if m.lpips is not None else ""
        click.echo(f"{task}: {m.count} triplets, PSNR {fmt_psnr(m.psnr)} dB, SSIM {m.ssim:.4f}{lp}")


def print_table(result, scene: str, size: str | None = None) -> None:
    """The results table, on stdout (it is the command's result); `size`: "WxH" the views were resized to."""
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
    notes = [f"crop {result.crop} px"] + ([f"frames resized to {size}"] if size else []) + [f"{result.seconds:.2f} s"]
    if result.depth:
        notes.append(result.depth)
    out.print("; ".join(notes), markup=False, highlight=False)

