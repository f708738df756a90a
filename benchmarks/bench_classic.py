"""The classic renderer on the held-out views of benchmarks/quality.yaml: PSNR per task, nearest-input baseline, speed.

For each task of the benchmark definition the inputs are swept into the target camera (depth range
estimated from the inputs by `fadiv_cli.depth_range`, or with --known-range the definition's
range), rendered with `ClassicRenderer` (its options below), and compared with the real photo by
`fadiv_cli.metrics.psnr` over the full frame and with a 16 px border cropped. "nearest" is the
input view nearest to the target (`nearest_input`, the `nearest` renderer's choice), shown unchanged.

    .venv/bin/python benchmarks/bench_classic.py [--known-range] [--quick] [--planes 96 --window 21 ...]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from fadiv_cli.depth_range import estimate_depth_range
from fadiv_cli.evaluation.definition import load_definition, quick_tasks
from fadiv_cli.evaluation.cameras import nearest_input
from fadiv_cli.evaluation.targets import find_views
from fadiv_cli.metrics import psnr
from fadiv_cli.models.classic import ClassicRenderer
from fadiv_cli.psv import plane_depths, plane_sweep
from fadiv_cli.scenes import load_scene

DEFINITION = Path(__file__).resolve().parent / "quality.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--definition", type=Path, default=DEFINITION)
    ap.add_argument("--data", type=Path, default=None, help="scene folder (default: the definition's)")
    ap.add_argument("--known-range", action="store_true", help="use the definition's depth range instead of estimating")
    ap.add_argument("--quick", action="store_true", help="the first 2-view task of each kind per scene")
    ap.add_argument("--scenes", nargs="+", default=None, help="scene keys of the definition (default: all)")
    ap.add_argument("--planes", type=int, default=None)
    ap.add_argument("--window", type=int, default=None)
    ap.add_argument("--temperature", type=float, default=None)
    ap.add_argument("--brightness-floor", type=float, default=None)
    ap.add_argument("--min-support", type=float, default=None)
    ap.add_argument("--view-power", type=float, default=None)
    ap.add_argument("--chunk", type=int, default=None)
    ap.add_argument("--shift", type=int, default=None)
    ap.add_argument("--raw", action="store_true", help="plain absolute difference (no normalised cost)")
    ap.add_argument("--mode", choices=["soft", "hard"], default=None)
    args = ap.parse_args()
    definition = load_definition(args.definition, args.data)
    kw = {
        k: v
        for k, v in dict(
            num_planes=args.planes, window=args.window, temperature=args.temperature,
            brightness_floor=args.brightness_floor, min_support=args.min_support, mode=args.mode,
            view_power=args.view_power, chunk=args.chunk, shift=args.shift,
        ).items()
        if v is not None
    }
    if args.raw:
        kw["normalised"] = False
    model = ClassicRenderer(**kw)
    print(f"{model}; depth range: {'known (README)' if args.known_range else 'estimated from the inputs'}")
    print(f"{'scene':8s} {'kind':6s} {'inputs -> target':34s} {'classic':>7s} {'crop16':>7s} {'nearest':>7s} {'crop16':>7s} {'ms':>6s} {'cpu':>6s}")
    rows = []
    scenes = [sc for sc in definition.scenes if args.scenes is None or sc.key in args.scenes]
    for spec in scenes:
        scene = load_scene(spec.path)
        for task in quick_tasks(spec.tasks) if args.quick else spec.tasks:
            views = find_views(scene, task.inputs, "input")
            near, far = spec.depth_range if args.known_range else estimate_depth_range(views)[:2]
            images = torch.stack([v.image() for v in views])
            depths = plane_depths(near, far, model.num_planes)
            for tv in find_views(scene, task.targets, "target"):
                t0, c0 = time.perf_counter(), time.process_time()
                psv = plane_sweep(images, [v.camera for v in views], [tv.camera], depths)
                out = model(psv.volume, psv.valid)["rgb"][0].clamp(0, 1)
                ms = (time.perf_counter() - t0) * 1e3
                cpu_ms = (time.process_time() - c0) * 1e3
                del psv
                gt = tv.image()
                nearest = views[nearest_input([v.camera for v in views], tv.camera)].image()
                r = (spec.key, task.kind[:6], psnr(out, gt)[0], psnr(out, gt, 16)[0], psnr(nearest, gt)[0],
                     psnr(nearest, gt, 16)[0], ms, cpu_ms)
                rows.append(r)
                label = f"{','.join(task.inputs)} -> {tv.name} [{near:.3g},{far:.3g}]"
                print(f"{spec.key[:8]:8s} {r[1]:6s} {label:34s} {r[2]:7.2f} {r[3]:7.2f} {r[4]:7.2f} {r[5]:7.2f} "
                      f"{ms:6.0f} {cpu_ms:6.0f}", flush=True)
    print()
    print(f"{'scene':8s} {'kind':6s} {'n':>3s} {'classic':>7s} {'crop16':>7s} {'nearest':>7s} {'crop16':>7s}")

    def summary(label, kind, sel):
        if not sel:
            return
        n = len(sel)
        means = [sum(r[i] for r in sel) / n for i in (2, 3, 4, 5)]
        print(f"{label[:8]:8s} {kind:6s} {n:3d} " + " ".join(f"{m:7.2f}" for m in means))

    keys = [spec.key for spec in scenes]
    for key in keys:
        for kind in ("interp", "extrap"):
            summary(key, kind, [r for r in rows if r[0] == key and r[1] == kind])
        summary(key, "all", [r for r in rows if r[0] == key])
    summary("ALL", "interp", [r for r in rows if r[1] == "interp"])
    summary("ALL", "extrap", [r for r in rows if r[1] == "extrap"])
    summary("ALL", "all", rows)
    scene_means = [sum(r[2] for r in rows if r[0] == k) / max(1, sum(1 for r in rows if r[0] == k)) for k in keys]
    print(f"mean of scene means: classic {sum(scene_means) / len(scene_means):.2f} dB")
    ms = sorted(r[6] for r in rows)
    cpu = sorted(r[7] for r in rows)
    print(
        f"ms per frame (PSV + render): wall median {ms[len(ms) // 2]:.0f}, max {ms[-1]:.0f}; process CPU "
        f"(all threads) median {cpu[len(cpu) // 2]:.0f}, max {cpu[-1]:.0f}"
    )


if __name__ == "__main__":
    main()
