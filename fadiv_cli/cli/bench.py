"""`fadiv bench quality` (held-out views of the benchmark definition) and `fadiv bench speed`."""

from __future__ import annotations

import json
import math
import os
import shlex
import statistics
import tempfile
import time
from pathlib import Path

import click

from fadiv_cli.cli.common import stderr_console
from fadiv_cli.cli.eval_cmd import load_lpips, lpips_options

DEFAULT_DEFINITION = "benchmarks/quality.yaml"


def default_definition() -> Path:
    """benchmarks/quality.yaml in the current folder, else in the source tree this package runs from."""
    here = Path(DEFAULT_DEFINITION)
    if here.is_file():
        return here
    repo = Path(__file__).resolve().parents[2] / DEFAULT_DEFINITION
    return repo if repo.is_file() else here


@click.group("bench")
def bench_group():
    """Benchmarks: quality on held-out real views, and speed of each stage."""


# ---------------------------------------------------------------------------------------------
# quality


def candidate_models(names: list[str] | None, checkpoints: list[str], precision: str, device: str):
    """[(label, model)] to benchmark and {label: why skipped}.

    Default: `nearest`, `classic`, then every registered variant that has weights (bundled or
    resolvable by get_model without --allow-untrained); variants without are listed as skipped.
    """
    from fadiv_cli.errors import FadivError
    from fadiv_cli.evaluate import NEAREST

    chosen, skipped = [], {}
    if names is None:
        from fadiv_cli.models.registry import list_variants

        names = [NEAREST, "classic"] + [v.name for v in list_variants()]
        explicit = False
    else:
        explicit = True
    for name in names:
        if name == NEAREST:
            chosen.append((NEAREST, NEAREST))
            continue
        from fadiv_cli.models import get_model

        try:
            chosen.append((name, get_model(name, precision=precision, device=device)))
        except FadivError as e:
            if explicit:
                raise
            skipped[name] = str(e).split(": pass")[0].split("; ")[0]
    for ck in checkpoints:
        from fadiv_cli.models import get_model

        model = get_model(None, checkpoint=Path(ck), precision=precision, device=device)
        chosen.append((f"{getattr(model, 'name', 'checkpoint')} ({Path(ck).name})", model))
    return chosen, skipped


def atomic_write_text(path: Path, text: str) -> None:
    from fadiv_cli.errors import OutputError

    path = Path(path)
    if not path.parent.exists():
        raise OutputError(f"output folder {path.parent} does not exist: create it first (or change --out)")
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as e:
        raise OutputError(f"could not write {path}: {e}") from None


@bench_group.command("quality")
@click.option("--definition", "definition_path", type=click.Path(dir_okay=False), default=None,
              help=f"Benchmark definition (YAML). Default: {DEFAULT_DEFINITION} (here, else in the source tree).")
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
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "fp16"]), default="auto", show_default=True)
@click.option("--device", default="cpu", show_default=True)
@click.option("--batch-size", type=click.IntRange(min=1), default=1, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Print all results as JSON on stdout (and nothing else there).")
@lpips_options
def quality_cmd(definition_path, data_dir, out_path, readme_path, models_spec, checkpoints, precision, device,
                batch_size, as_json, lpips_weights, lpips_lin):
    """Run the quality benchmark for each model and write the README's Markdown table."""
    from fadiv_cli.evaluate import load_definition, markdown_table, parse_list, run_benchmark, runs_to_dict

    definition = load_definition(Path(definition_path) if definition_path else default_definition(),
                                 Path(data_dir) if data_dir else None)
    if out_path is not None:
        p = Path(out_path)
        if not p.parent.exists():
            from fadiv_cli.errors import OutputError

            raise OutputError(f"output folder {p.parent} does not exist: create it first (or change --out)")
    if readme_path is not None:
        readme_text = Path(readme_path).read_text()
        if README_BEGIN not in readme_text or README_END not in readme_text:
            from fadiv_cli.errors import OutputError

            raise OutputError(f"{readme_path} has no {README_BEGIN} ... {README_END} block: add one where the table goes")
    lpips = load_lpips(lpips_weights, lpips_lin)
    console = stderr_console()
    names = parse_list(models_spec) if models_spec else None
    models, skipped = candidate_models(names, list(checkpoints), precision, device)
    for label, why in skipped.items():
        console.print(f"[yellow]skipping {label}[/yellow]: {why}")

    def on_task(label, task, n, total):
        console.print(f"{label} {n}/{total} {task.scene}: {','.join(task.inputs)} -> {','.join(task.targets)}",
                      markup=False, highlight=False, soft_wrap=True)

    runs = run_benchmark(definition, models, lpips=lpips, batch_size=batch_size, device=device, on_task=on_task)
    command = "fadiv bench quality" + "".join(
        f" {a}" for a in _quality_args(definition_path, data_dir, out_path, models_spec, checkpoints)
    )
    label = DEFAULT_DEFINITION if definition_path is None else str(definition_path)
    md = markdown_table(definition, runs, skipped, command, source_label=label)
    if out_path is not None:
        atomic_write_text(Path(out_path), md)
        console.print(f"wrote {out_path}")
    if readme_path is not None:
        text = Path(readme_path).read_text()
        head, rest = text.split(README_BEGIN, 1)
        _, tail = rest.split(README_END, 1)
        atomic_write_text(Path(readme_path), f"{head}{README_BEGIN}\n{md.rstrip()}\n{README_END}{tail}")
        console.print(f"updated {readme_path}")
    if as_json:
        click.echo(json.dumps(runs_to_dict(definition, runs, skipped), indent=2))
    elif out_path is None:
        click.echo(md)


README_BEGIN = "<!-- quality:begin -->"
README_END = "<!-- quality:end -->"


def _quality_args(definition_path, data_dir, out_path, models_spec, checkpoints) -> list[str]:
    args = []
    if definition_path:
        args += ["--definition", shlex.quote(str(definition_path))]
    if data_dir:
        args += ["--data", shlex.quote(str(data_dir))]
    if out_path:
        args += ["--out", shlex.quote(str(out_path))]
    if models_spec:
        args += ["--models", shlex.quote(models_spec)]
    for c in checkpoints:
        args += ["--checkpoint", shlex.quote(str(c))]
    return args


# ---------------------------------------------------------------------------------------------
# speed: measurements (return plain data; the command prints)


def parse_resolution(spec: str) -> tuple[int, int]:
    from fadiv_cli.errors import BadOptionError

    try:
        w, h = (int(x) for x in spec.lower().split("x"))
    except ValueError:
        raise BadOptionError(f"--resolution must look like WxH, e.g. 512x288; got {spec!r}") from None
    if w < 16 or h < 16:
        raise BadOptionError(f"--resolution {spec}: need at least 16x16")
    return w, h


def timed(fn, repeats: int, warmup: int = 1) -> float:
    """Median seconds of `repeats` calls after `warmup` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def matmul_peak(dtype_name: str, repeats: int, n: int = 2048) -> float:
    """GFLOP/s of an n x n matmul in that dtype (median of repeats)."""
    import torch

    dtype = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}[dtype_name]
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    with torch.inference_mode():
        s = timed(lambda: torch.mm(a, b), repeats)
    return 2 * n**3 / s / 1e9


def rig(width: int, height: int, views: int = 2):
    """Two (or three) cameras 0.1 apart along x, f = width, looking at a scene at depth 1..100."""
    import torch

    from fadiv_cli.geometry import Camera

    K = [[float(width), 0, (width - 1) / 2], [0, float(width), (height - 1) / 2], [0, 0, 1]]
    eye = torch.eye(3, dtype=torch.float64)
    cams = [Camera.from_lists(K, eye, [-0.1 * i, 0, 0], width, height) for i in range(views)]
    return cams


def rig_images(width: int, height: int, views: int):
    """Real-looking inputs: scikit-image's astronaut, resized and shifted per view, (V, 3, H, W)."""
    import cv2
    import numpy as np
    import torch
    from skimage.data import astronaut

    base = cv2.resize(astronaut(), (width + 8 * views, height), interpolation=cv2.INTER_AREA)
    imgs = [base[:, 8 * i : 8 * i + width] for i in range(views)]
    return torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float().div(255).contiguous()


def measure_psv(width, height, planes: int, views: int, repeats: int) -> float:
    """ms per target pose of plane_sweep for `views` inputs and `planes` planes."""
    from fadiv_cli.psv import plane_depths, plane_sweep

    cams = rig(width, height, views + 1)
    images = rig_images(width, height, views)
    depths = plane_depths(1.0, 100.0, planes)
    return 1e3 * timed(lambda: plane_sweep(images, cams[:views], [cams[-1]], depths), repeats)


def model_precision(model, requested: str) -> str:
    """The precision a model runs in, as it reports it (fp32 when it says nothing)."""
    plan = getattr(model, "plan", None)
    p = getattr(plan, "precision", None) or getattr(model, "precision", None)
    if isinstance(p, str) and p in ("fp32", "bf16", "fp16"):
        return p
    dt = getattr(model, "dtype", None)
    return {"torch.bfloat16": "bf16", "torch.float16": "fp16"}.get(str(dt), "fp32" if requested == "auto" else requested)


def count_flops(name: str, width: int, height: int, mixed_scale: bool = False) -> float | None:
    """FLOPs of one forward (batch 1) of a freshly built fp32 copy of the variant, by torch's
    FlopCounterMode (convolutions and matrix products, 2 per multiply-add); None for `classic`."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    if name == "classic":
        return None
    from fadiv_cli.models.registry import get_variant

    model = get_variant(name).build().eval()
    if mixed_scale:
        model.mixed_scale = True
    vol, val = forward_inputs(model, width, height, 1)
    with torch.inference_mode(), FlopCounterMode(display=False) as fc:
        model(vol, val)
    return float(fc.get_total_flops())


def forward_inputs(model, width: int, height: int, batch: int):
    import torch

    V = int(getattr(model, "num_views", 0) or 2)
    D = int(model.num_planes)
    g = torch.Generator().manual_seed(0)
    vol = torch.rand(batch, V, D, 3, height, width, generator=g)  # (B, V, D, 3, H, W)
    val = torch.ones(batch, V, D, 1, height, width)  # (B, V, D, 1, H, W)
    return vol, val


def measure_forward(model, width, height, batch: int, repeats: int) -> float:
    """ms per frame of model.forward at this batch size (median of repeats)."""
    import torch

    vol, val = forward_inputs(model, width, height, batch)

    def run():
        with torch.inference_mode():
            model(vol, val)

    return 1e3 * timed(run, repeats) / batch


def measure_video(width, height, frames: int, repeats: int) -> float:
    """ms per frame of H.264 encoding (imageio-ffmpeg, the render's settings) of `frames` frames."""
    import torch

    from fadiv_cli.writers import VideoWriter

    imgs = rig_images(width, height, 2)
    shifts = [torch.roll(imgs[i % 2], shifts=i, dims=2) for i in range(frames)]

    def run():
        with tempfile.TemporaryDirectory() as d:
            w = VideoWriter(Path(d) / "bench.mp4", fps=30).open()
            for i, f in enumerate(shifts):
                w.write(i, f)
            w.close()

    return 1e3 * timed(run, repeats, warmup=0) / frames


def measure_end_to_end(model, width, height, frames: int) -> dict:
    """One render of `frames` target poses between two views into an MP4: frames/s, all stages."""
    import torch

    from fadiv_cli.render import render_views
    from fadiv_cli.scenes.base import View
    from fadiv_cli.writers import VideoWriter

    views_needed = int(getattr(model, "num_views", 0) or 2)
    cams = rig(width, height, views_needed)
    imgs = rig_images(width, height, views_needed)
    views = [View(name=f"v{i}", image_path=Path(f"v{i}.png"), camera=c, _image=imgs[i]) for i, c in enumerate(cams)]
    c0 = cams[0]
    targets = [c0.with_pose(c0.R, torch.tensor([-0.1 * (views_needed - 1) * k / max(frames - 1, 1), 0.0, 0.0],
                                              dtype=torch.float64)) for k in range(frames)]
    with tempfile.TemporaryDirectory() as d:
        w = VideoWriter(Path(d) / "e2e.mp4", fps=30).open()
        t0 = time.perf_counter()
        render_views(views, targets, model, scene_range=(1.0, 100.0), on_frame=lambda i, rgb, m: w.write(i, rgb))
        w.close()
        s = time.perf_counter() - t0
    return {"frames": frames, "seconds": s, "frames_per_second": frames / s}


def run_speed(resolutions, variants, planes, batches, repeats, frames, e2e, precision, device, log,
              matmul_size: int = 2048) -> dict:
    """Every speed figure as plain data. `log(msg)` reports progress. Batch 1 is always timed."""
    import torch

    from fadiv_cli.models import get_model

    out = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": _cpu_name(),
        "repeats": repeats,
        "matmul_size": matmul_size,
        "peak_gflops": {},
        "psv": [],
        "forward": [],
        "mixed_scale": [],
        "video": [],
        "end_to_end": [],
    }
    batches = sorted(set(batches) | {1})
    for dt in ("fp32", "bf16"):
        log(f"matmul peak {dt}")
        out["peak_gflops"][dt] = matmul_peak(dt, repeats, matmul_size)
    for (w, h) in resolutions:
        for d in planes:
            log(f"PSV {w}x{h} D={d}")
            out["psv"].append({"width": w, "height": h, "planes": d, "views": 2,
                               "ms_per_frame": measure_psv(w, h, d, 2, repeats)})
        for name in variants:
            log(f"forward {name} {w}x{h}")
            model = get_model(name, allow_untrained=True, precision=precision, device=device)
            prec = model_precision(model, precision)
            flops = count_flops(name, w, h)
            per_batch = {}
            for b in batches:
                per_batch[b] = measure_forward(model, w, h, b, repeats)
            best_b = min(per_batch, key=per_batch.get)
            row = {"model": name, "width": w, "height": h, "precision": prec, "planes": int(model.num_planes),
                   "ms_batch1": per_batch.get(1), "best_batch": best_b, "ms_best": per_batch[best_b],
                   "ms_by_batch": {str(k): v for k, v in per_batch.items()}, "gflop_per_frame": None,
                   "gflops": None, "peak_fraction": None}
            if flops is not None:
                row["gflop_per_frame"] = flops / 1e9
                row["gflops"] = flops / 1e9 / (per_batch[best_b] / 1e3)
                peak = out["peak_gflops"].get(prec) or out["peak_gflops"]["fp32"]
                row["peak_fraction"] = row["gflops"] / peak
            out["forward"].append(row)
            net = getattr(model, "net", model)  # the wrapped network: only some have a mixed-scale mode
            if getattr(model, "has_masks", False) and hasattr(net, "mixed_scale"):
                log(f"mixed scale {name} {w}x{h}")
                mixed = get_model(name, allow_untrained=True, precision=precision, device=device, mixed_scale=True)
                ms = measure_forward(mixed, w, h, 1, repeats)
                out["mixed_scale"].append({"model": name, "width": w, "height": h, "ms_full": per_batch[1],
                                           "ms_mixed": ms, "speedup": per_batch[1] / ms})
            del model
        log(f"video {w}x{h}")
        out["video"].append({"width": w, "height": h, "frames": frames,
                             "ms_per_frame": measure_video(w, h, frames, max(1, min(repeats, 3)))})
        for name in e2e:
            log(f"end to end {name} {w}x{h}")
            model = get_model(name, allow_untrained=True, precision=precision, device=device)
            r = measure_end_to_end(model, w, h, frames)
            out["end_to_end"].append({"model": name, "width": w, "height": h, **r})
    return out


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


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
@click.option("--precision", type=click.Choice(["auto", "fp32", "bf16", "fp16"]), default="auto", show_default=True)
@click.option("--device", default="cpu", show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON on stdout (and nothing else there).")
def speed_cmd(resolutions, variants_spec, planes_spec, batches_spec, repeats, frames, e2e_spec, matmul_size, precision,
              device, as_json):
    """Time every stage: PSV construction, each model's forward (batch 1 and best batch, GFLOP/s
    against a matmul peak measured in the same run), mixed scale, video encoding, end-to-end render."""
    from rich.console import Console

    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.evaluate import parse_list

    res = [parse_resolution(r) for r in resolutions]

    def ints(spec, what):
        try:
            vals = [int(x) for x in parse_list(spec)]
        except ValueError:
            raise BadOptionError(f"{what} must be whole numbers separated by commas, got {spec!r}") from None
        if any(v < 1 for v in vals):
            raise BadOptionError(f"{what} must be >= 1, got {spec!r}")
        return vals

    planes = ints(planes_spec, "--planes")
    batches = sorted(set(ints(batches_spec, "--batches")) | {1})
    if variants_spec.strip() == "all":
        from fadiv_cli.models.registry import list_variants

        variants = ["classic"] + [v.name for v in list_variants() if "test" not in v.name]
    else:
        variants = parse_list(variants_spec)
    e2e = parse_list(e2e_spec)
    from fadiv_cli.models.registry import get_variant

    for name in set(variants) | set(e2e):
        if name != "classic":
            get_variant(name)  # unknown names fail here, before any timing
    console = stderr_console()
    console.print("[dim]timings are medians; on a shared machine they are noisy[/dim]")
    out = run_speed(res, variants, planes, batches, repeats, frames, e2e, precision, device,
                    log=lambda m: console.print(f"[dim]measuring {m}[/dim]", highlight=False), matmul_size=matmul_size)
    if as_json:
        click.echo(json.dumps(out, indent=2))
        return
    stdout = Console(width=max(110, Console().width))
    stdout.print(f"{out['cpu']}, {out['threads']} threads, torch {out['torch']}, median of {out['repeats']} runs",
                 markup=False, highlight=False)
    for t in speed_tables(out):
        stdout.print(t)


COMMANDS = [bench_group]
