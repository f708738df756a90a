"""`fadiv bench quality` (held-out views of the benchmark definition), `fadiv bench speed` and
`fadiv bench stability` (frame-to-frame change of a rendered trajectory)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from fadiv_cli.cli.common import (
    current_model_name,
    depth_range_options,
    load_model,
    model_options,
    precision_device_options,
    stderr_console,
    variant_facts,
    views_option,
)
from fadiv_cli.cli.eval_options import load_lpips, lpips_options, parse_ints, parse_list

DEFAULT_DEFINITION = "benchmarks/quality.yaml"  # = evaluation.definition.DEFAULT_DEFINITION (--help stays fast)



@click.group("bench")
def bench_group():
    """Benchmarks: quality on held-out real views, speed of each stage, temporal stability."""


# ---------------------------------------------------------------------------------------------
# quality


def model_names(spec: str | None) -> list[str]:
    """The names of a comma list, former names replaced by the current ones (with the one-line note)."""
    return list(dict.fromkeys(current_model_name(n) for n in parse_list(spec)))


def write_outputs(md: str, out_path: str | None, readme_path: str | None, block: str, console) -> None:
    from fadiv_cli.evaluation.report import write_markdown_outputs

    for verb, path in write_markdown_outputs(md, out_path, readme_path, block):
        console.print(f"{verb} {path}")


@bench_group.command("quality")
@click.option("--definition", "definition_path", type=click.Path(dir_okay=False), default=None,
              help=f"Benchmark definition (YAML). Default: {DEFAULT_DEFINITION} in the current folder or the "
                   "source tree (none with --triplets).")
@click.option("--triplets", "triplets_file", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="Also run the RealEstate10k protocol: this triplet list (`fadiv triplets`) on the --split "
                   "folder, metrics per task (alone when no --definition is given).")
@click.option("--split", "split_dir", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="The RealEstate10k split folder of --triplets (camera .txt files with their frames).")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="Folder holding the scenes (default: the definition's `data:`, relative to it).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), default=None,
              help="Write the Markdown table here (e.g. docs/quality.md); otherwise it is printed.")
@click.option("--readme", "readme_path", type=click.Path(dir_okay=False, exists=True), default=None,
              help="Also put the table into this Markdown file, between <!-- quality:begin --> and <!-- quality:end -->.")
@click.option("--models", "models_spec", default=None, metavar="M1,M2",
              help="Only these (nearest, classic, variant names). Default: nearest, classic and every "
                   "variant with weights.")
@click.option("--checkpoint", "checkpoints", multiple=True, type=click.Path(dir_okay=False),
              help="Also benchmark this checkpoint (repeatable).")
@click.option("--loose/--no-loose", default=True, show_default=True,
              help="Also render every task with the depth range loosened to [near x0.7, far x2] "
                   "(a column per model the range matters to).")
@precision_device_options
@click.option("--batch-size", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Print all results as JSON on stdout (and nothing else there).")
@lpips_options
def quality_cmd(definition_path, triplets_file, split_dir, data_dir, out_path, readme_path, models_spec, checkpoints,
                loose, precision, device, batch_size, as_json, lpips_weights, lpips_lin):
    """Run the quality benchmark for each model and write the README's Markdown table.

    The definition's scenes (held-out real views) and its RealEstate10k triplet sets (`triplets:`
    entries, or --triplets/--split) each give a table: PSNR / SSIM per model and task.
    """
    from fadiv_cli.evaluation.definition import LOOSE, TIGHT, quality_definition
    from fadiv_cli.evaluation.report import check_markdown_outputs, command_line, markdown_table, runs_to_dict
    from fadiv_cli.evaluation.runner import benchmark_models, run_benchmark

    definition = quality_definition(definition_path, data_dir, triplets_file, split_dir)
    check_markdown_outputs(out_path, readme_path, "quality")
    lpips = load_lpips(lpips_weights, lpips_lin)
    console = stderr_console()
    names = model_names(models_spec) if models_spec else None
    models, skipped = benchmark_models(names, [Path(c) for c in checkpoints], precision, device)
    for label, why in skipped.items():
        console.print(f"[yellow]skipping {label}[/yellow]: {why}")

    def on_task(label, task, n, total):
        console.print(f"{label} {n}/{total} {task.scene}: {','.join(task.inputs)} -> {','.join(task.targets)}",
                      markup=False, highlight=False, soft_wrap=True)

    def on_triplets(label, key, n):
        console.print(f"{label} triplet set {key}: {n} triplets", markup=False, highlight=False, soft_wrap=True)

    runs = run_benchmark(definition, models, settings=(TIGHT, LOOSE) if loose else (TIGHT,), lpips=lpips,
                         batch_size=batch_size, device=device, on_task=on_task, on_triplets=on_triplets)
    command = command_line("quality", [("--definition", definition_path), ("--triplets", triplets_file),
                                       ("--split", split_dir), ("--data", data_dir), ("--out", out_path),
                                       ("--models", models_spec)] + [("--checkpoint", c) for c in checkpoints]
                           + [("--no-loose", not loose)])
    label = str(definition_path) if definition_path is not None else (
        DEFAULT_DEFINITION if definition.source is not None else None)
    md = markdown_table(definition, runs, skipped, command, source_label=label)
    write_outputs(md, out_path, readme_path, "quality", console)
    if as_json:
        click.echo(json.dumps(runs_to_dict(definition, runs, skipped), indent=2))
    elif out_path is None:
        click.echo(md)


# ---------------------------------------------------------------------------------------------
# speed


def parse_resolution(spec: str) -> tuple[int, int]:
    from fadiv_cli.errors import BadOptionError

    try:
        w, h = (int(x) for x in spec.lower().split("x"))
    except ValueError:
        raise BadOptionError(f"--resolution must look like WxH, e.g. 512x288; got {spec!r}") from None
    if w < 16 or h < 16:
        raise BadOptionError(f"--resolution {spec}: need at least 16x16")
    return w, h


def speed_tables(res: dict):
    """rich Tables for the speed figures."""
    from rich.table import Table

    tables = []
    n = res["matmul_size"]
    t = Table(title="matmul peak")
    t.add_column("dtype")
    t.add_column("size", justify="right")
    t.add_column("GFLOP/s", justify="right")
    for k, v in res["peak_gflops"].items():
        t.add_row(k, f"{n}x{n}", f"{v:.0f}")
    tables.append(t)
    t = Table(title="plane sweep volume, 2 views")
    for c in ("resolution", "planes", "ms/frame"):
        t.add_column(c, justify="right")
    for r in res["psv"]:
        t.add_row(f"{r['width']}x{r['height']}", str(r["planes"]), f"{r['ms_per_frame']:.1f}")
    tables.append(t)
    t = Table(title="model forward (ms per frame; GFLOP/s at the best batch)")
    for c in ("model", "resolution", "precision", "ms b=1", "best b", "ms best", "GFLOP/frame", "GFLOP/s", "% peak"):
        t.add_column(c, justify="right")
    for r in res["forward"]:
        t.add_row(r["model"], f"{r['width']}x{r['height']}", r["precision"], _f(r["ms_batch1"], 1),
                  str(r["best_batch"]), _f(r["ms_best"], 1), _f(r["gflop_per_frame"], 1), _f(r["gflops"], 0),
                  "" if r["peak_fraction"] is None else f"{100 * r['peak_fraction']:.0f} %")
    tables.append(t)
    if res["mixed_scale"]:
        t = Table(title="mixed scale (batch 1)")
        for c in ("model", "resolution", "ms full", "ms mixed", "speed-up"):
            t.add_column(c, justify="right")
        for r in res["mixed_scale"]:
            t.add_row(r["model"], f"{r['width']}x{r['height']}", _f(r["ms_full"], 1), _f(r["ms_mixed"], 1),
                      f"{r['speedup']:.2f}x")
        tables.append(t)
    t = Table(title="H.264 encoding and end-to-end render to MP4")
    for c in ("stage", "resolution", "frames", "ms/frame", "frames/s"):
        t.add_column(c, justify="right")
    for r in res["video"]:
        t.add_row("encode", f"{r['width']}x{r['height']}", str(r["frames"]), _f(r["ms_per_frame"], 1),
                  _f(1e3 / r["ms_per_frame"], 1))
    for r in res["end_to_end"]:
        t.add_row(f"render {r['model']}", f"{r['width']}x{r['height']}", str(r["frames"]),
                  _f(1e3 / r["frames_per_second"], 1), _f(r["frames_per_second"], 2))
    tables.append(t)
    return tables


def _f(v, digits: int) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


@bench_group.command("speed")
@click.option("--resolution", "resolutions", multiple=True, default=("512x288",), show_default=True,
              metavar="WxH", help="Frame size (repeatable).")
@click.option("--variants", "variants_spec", default="classic,fadiv-19,fadiv-13-nosm", show_default=True,
              metavar="M1,M2|all", help="Models whose forward is timed (weights not needed: speed does not depend "
                                        "on them). 'all' = every registered variant.")
@click.option("--planes", "planes_spec", default="19,32", show_default=True, help="Plane counts for the PSV timing.")
@click.option("--batches", "batches_spec", default="1,2,4", show_default=True,
              help="Batch sizes tried for each forward; the fastest per frame is reported as the best.")
@click.option("--repeats", type=click.IntRange(min=1), default=3, show_default=True,
              help="Timed runs per figure (median reported), after one warm-up run.")
@click.option("--frames", type=click.IntRange(min=2), default=8, show_default=True,
              help="Frames for the video-encoding and end-to-end figures.")
@click.option("--e2e", "e2e_spec", default="classic,fadiv-19", show_default=True, metavar="M1,M2",
              help="Models for the end-to-end render (PSV + model + H.264), '' for none.")
@click.option("--matmul-size", type=click.IntRange(min=64), default=2048, show_default=True,
              help="Size of the square matmul whose GFLOP/s is the peak the forwards are compared with.")
@precision_device_options
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON on stdout (and nothing else there).")
def speed_cmd(resolutions, variants_spec, planes_spec, batches_spec, repeats, frames, e2e_spec, matmul_size, precision,
              device, as_json):
    """Time every stage: PSV construction, each model's forward (batch 1 and best batch, GFLOP/s
    against a matmul peak measured in the same run), mixed scale, video encoding, end-to-end render."""
    from rich.console import Console

    from fadiv_cli.models.registry import get_renderer_spec, list_variants
    from fadiv_cli.speed import run_speed

    res = [parse_resolution(r) for r in resolutions]
    planes = parse_ints(planes_spec, "--planes")
    batches = sorted(set(parse_ints(batches_spec, "--batches")) | {1})
    if variants_spec.strip() == "all":
        variants = ["classic"] + [v.name for v in list_variants() if not v.test_only]
    else:
        variants = model_names(variants_spec)
    e2e = model_names(e2e_spec)
    for name in set(variants) | set(e2e):
        get_renderer_spec(name)  # unknown names fail here, before any timing
    console = stderr_console()
    console.print("[dim]timings are medians; on a shared machine they are noisy[/dim]")
    out = run_speed(res, variants, planes, batches, repeats, frames, e2e, precision, device,
                    log=lambda m: console.print(f"[dim]measuring {m}[/dim]", highlight=False), matmul_size=matmul_size)
    if as_json:
        click.echo(json.dumps(out, indent=2))
        return
    stdout = Console(width=max(110, Console().width))
    stdout.print(f"{out['cpu']}, {out['threads']} threads, torch {out['torch']}, median of {out['repeats']} runs"
                 f"; classic: {out['classic_kernels']}",
                 markup=False, highlight=False)
    for t in speed_tables(out):
        stdout.print(t)


# ---------------------------------------------------------------------------------------------
# stability


@bench_group.command("stability")
@click.argument("scene", metavar="SCENE")
@click.option("-t", "--trajectory", required=True, metavar="TRAJ",
              help="Built-in trajectory name or trajectory file, as for `fadiv render`.")
@views_option()
@click.option("-n", "--num-frames", "num_frames", type=click.IntRange(min=3), default=None,
              help="Number of frames (default: the trajectory's).")
@depth_range_options
@click.option("--batch-size", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--out", "out_path", type=click.Path(dir_okay=False), default=None,
              help="Write the figures as a Markdown table here.")
@click.option("--readme", "readme_path", type=click.Path(dir_okay=False, exists=True), default=None,
              help="Also put the table into this Markdown file, between <!-- stability:begin --> and "
                   "<!-- stability:end -->.")
@click.option("--json", "as_json", is_flag=True, help="Print all figures (per frame too) as JSON on stdout.")
@model_options
def stability_cmd(scene, trajectory, views, num_frames, depth_range, batch_size, out_path, readme_path, as_json,
                  model_name, checkpoint, allow_untrained, precision, mixed_scale, device):
    """Render SCENE along the trajectory and measure how steady the video is: per segment
    (interpolation between the input cameras, extrapolation beyond them) the mean change between
    consecutive frames (grey levels), the image motion the camera step alone predicts (px), their
    ratio, the change over that of the frame itself moved as one image (a sharper render changes
    more per pixel of motion for the same steadiness), and the second difference over time (flicker)."""
    from fadiv_cli.evaluation.report import check_markdown_outputs, command_line, stability_markdown
    from fadiv_cli.evaluation.stability import prepare_stability_job, run_stability_job

    check_markdown_outputs(out_path, readme_path, "stability")
    need_views, _ = variant_facts(model_name, checkpoint)
    job = prepare_stability_job(scene, trajectory, views, num_frames=num_frames, view_count=need_views,
                                depth_range=depth_range)
    model = load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
    console = stderr_console()
    with console.status(f"rendering {len(job.cameras)} frames with {model.name}"):
        res = run_stability_job(job, model, batch_size=batch_size, device=device)
    command = command_line("stability", [("", scene), ("-t", trajectory), ("--views", views), ("-n", num_frames),
                                         ("--near", depth_range and depth_range.near),
                                         ("--far", depth_range and depth_range.far), ("-m", model_name),
                                         ("--checkpoint", checkpoint), ("--out", out_path)])
    write_outputs(stability_markdown(res, command), out_path, readme_path, "stability", console)
    if as_json:
        click.echo(json.dumps({"scene": str(scene), "trajectory": str(trajectory), **res.to_dict()}, indent=2))
        return
    if out_path is None:
        print_stability(res, str(scene), str(trajectory))


def print_stability(res, scene: str, trajectory: str) -> None:
    """Segments and the per-kind summary, on stdout."""
    from rich.console import Console
    from rich.table import Table

    out = Console(width=max(130, Console().width))
    out.print(f"scene {scene}, trajectory {trajectory}, model {res.model}, {len(res.frames)} frames; {res.depth}; "
              f"motion at depth {res.middle_depth:.4g}", markup=False, highlight=False)
    t = Table(title="per segment (change: mean |frame - previous| in grey levels; motion: px the camera step moves "
                    "the scene's middle plane; rigid change: the change of the frame itself moved as one image with that "
                    "plane; relative: change / rigid change)")
    for c in ("frames", "kind", "change", "motion px", "change / px", "rigid change", "relative", "2nd diff",
              "max 2nd diff"):
        t.add_column(c, justify="right")
    for s in res.segments:
        t.add_row(f"{s.first}-{s.last}", s.kind, _f(s.change, 2), _f(s.motion_px, 2), _f(s.change_per_px, 2),
                  _f(s.rigid_change, 2), _f(s.relative, 3), _f(s.second_diff, 2), _f(s.max_second_diff, 2))
    for kind, m in res.kind_summary().items():
        t.add_row(f"all {m['frames']}", kind, _f(m["change"], 2), _f(m["motion_px"], 2), _f(m["change_per_px"], 2),
                  _f(m["rigid_change"], 2), _f(m["relative"], 3), _f(m["second_diff"], 2), "", style="bold")
    out.print(t)

