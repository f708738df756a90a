"""The classic renderer on held-out real views of ../shared/data: PSNR per task, nearest-input baseline, speed.

For each task the inputs are swept into the target camera (depth range estimated from the inputs
by `fadiv_cli.depth_range`, or with --known-range the range each scene's README gives), rendered
with `ClassicRenderer`, and compared with the real photo: PSNR = 10 log10(1 / MSE) on [0, 1] RGB
over the full frame and with a 16 px border cropped. "nearest" is the input view whose camera
centre is nearest to the target's, shown unchanged.

    .venv/bin/python benchmarks/bench_classic.py [--known-range] [--quick] [--planes 96 --window 21 ...]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch

from fadiv_cli.depth_range import estimate_depth_range
from fadiv_cli.models.classic import ClassicRenderer
from fadiv_cli.psv import plane_depths, plane_sweep
from fadiv_cli.scenes.middlebury import load_middlebury

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

# scene key: (pose file, known depth range from the scene's README, tasks (inputs, targets, kind))
T, F, C, S = "templeR00", "image0", "im", "scene1.row3.col"
SCENES = {
    "temple": (
        "middlebury_temple_ring/cameras.txt",
        (0.48, 0.67),
        [
            ([T + "13", T + "15"], [T + "14"], "interp"),
            ([T + "17", T + "19"], [T + "18"], "interp"),
            ([T + "21", T + "23"], [T + "22"], "interp"),
            ([T + "13", T + "14"], [T + "15"], "extrap"),
            ([T + "20", T + "21"], [T + "19"], "extrap"),
            ([T + "28", T + "29"], [T + "30"], "extrap"),
            ([T + "16", T + "18", T + "20"], [T + "17", T + "19"], "interp"),
            ([T + "22", T + "23", T + "24"], [T + "25"], "extrap"),
        ],
    ),
    "fern": (
        "llff_fern/cameras.txt",
        (16.0, 100.0),
        [
            ([F + "00", F + "02"], [F + "01"], "interp"),
            ([F + "06", F + "08"], [F + "07"], "interp"),
            ([F + "11", F + "13"], [F + "12"], "interp"),
            ([F + "00", F + "01"], [F + "02"], "extrap"),
            ([F + "07", F + "08"], [F + "09"], "extrap"),
            ([F + "12", F + "13"], [F + "14"], "extrap"),
            ([F + "00", F + "02", F + "04"], [F + "01", F + "03"], "interp"),
            ([F + "11", F + "12", F + "13"], [F + "14"], "extrap"),
        ],
    ),
    "cones": (
        "middlebury2003_cones/cameras_pseudo.txt",
        (30.0, 400.0),
        [
            ([C + "2", C + "6"], [C + "4"], "interp"),
            ([C + "2", C + "4"], [C + "6"], "extrap"),
            ([C + "4", C + "6"], [C + "2"], "extrap"),
        ],
    ),
    "tsukuba": (
        "tsukuba_row3/cameras_pseudo.txt",
        (25.0, 100.0),
        [
            ([S + "1", S + "3"], [S + "2"], "interp"),
            ([S + "3", S + "5"], [S + "4"], "interp"),
            ([S + "1", S + "5"], [S + "3"], "interp"),
            ([S + "1", S + "2"], [S + "3"], "extrap"),
            ([S + "4", S + "5"], [S + "3"], "extrap"),
            ([S + "2", S + "3"], [S + "4"], "extrap"),
            ([S + "1", S + "3", S + "5"], [S + "2", S + "4"], "interp"),
            ([S + "1", S + "2", S + "3"], [S + "4"], "extrap"),
        ],
    ),
}
QUICK = {"temple": [0, 3], "fern": [0, 3], "cones": [0, 1], "tsukuba": [0, 3]}


def psnr(a: torch.Tensor, b: torch.Tensor, crop: int = 0) -> float:
    if crop:
        a, b = a[..., crop:-crop, crop:-crop], b[..., crop:-crop, crop:-crop]
    mse = float(((a.clamp(0, 1) - b) ** 2).mean())
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--known-range", action="store_true", help="use each README's depth range instead of estimating")
    ap.add_argument("--quick", action="store_true", help="2 tasks per scene")
    ap.add_argument("--scenes", nargs="+", default=list(SCENES))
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
    if not args.data.is_dir():
        raise SystemExit(f"no data folder at {args.data}: pass --data")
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
    for key in args.scenes:
        path, known, tasks = SCENES[key]
        scene = load_middlebury(args.data / path)
        by_name = {v.name: v for v in scene.views}
        for ti, (inputs, targets, kind) in enumerate(tasks):
            if args.quick and ti not in QUICK[key]:
                continue
            views = [by_name[n] for n in inputs]
            near, far = known if args.known_range else estimate_depth_range(views)[:2]
            images = torch.stack([v.image() for v in views])
            depths = plane_depths(near, far, model.num_planes)
            for tname in targets:
                tv = by_name[tname]
                t0, c0 = time.perf_counter(), time.process_time()
                psv = plane_sweep(images, [v.camera for v in views], [tv.camera], depths)
                out = model(psv.volume, psv.valid)["rgb"][0]
                ms = (time.perf_counter() - t0) * 1e3
                cpu_ms = (time.process_time() - c0) * 1e3
                del psv
                gt = tv.image()
                dist = [float(torch.linalg.norm(v.camera.center - tv.camera.center)) for v in views]
                nearest = views[dist.index(min(dist))].image()
                r = (key, kind, psnr(out, gt), psnr(out, gt, 16), psnr(nearest, gt), psnr(nearest, gt, 16), ms, cpu_ms)
                rows.append(r)
                short = ",".join(n.replace(T, "").replace(F, "").replace(S, "c") for n in inputs)
                label = f"{short} -> {tname.replace(T, '').replace(F, '').replace(S, 'c')} [{near:.3g},{far:.3g}]"
                print(f"{key:8s} {kind:6s} {label:34s} {r[2]:7.2f} {r[3]:7.2f} {r[4]:7.2f} {r[5]:7.2f} {ms:6.0f} {cpu_ms:6.0f}", flush=True)
    print()
    print(f"{'scene':8s} {'kind':6s} {'n':>3s} {'classic':>7s} {'crop16':>7s} {'nearest':>7s} {'crop16':>7s}")

    def summary(label, kind, sel):
        if not sel:
            return
        n = len(sel)
        means = [sum(r[i] for r in sel) / n for i in (2, 3, 4, 5)]
        print(f"{label:8s} {kind:6s} {n:3d} " + " ".join(f"{m:7.2f}" for m in means))

    for key in args.scenes:
        for kind in ("interp", "extrap"):
            summary(key, kind, [r for r in rows if r[0] == key and r[1] == kind])
        summary(key, "all", [r for r in rows if r[0] == key])
    summary("ALL", "interp", [r for r in rows if r[1] == "interp"])
    summary("ALL", "extrap", [r for r in rows if r[1] == "extrap"])
    summary("ALL", "all", rows)
    scene_means = [sum(r[2] for r in rows if r[0] == k) / max(1, sum(1 for r in rows if r[0] == k)) for k in args.scenes]
    print(f"mean of scene means: classic {sum(scene_means) / len(scene_means):.2f} dB")
    ms = sorted(r[6] for r in rows)
    cpu = sorted(r[7] for r in rows)
    print(
        f"ms per frame (PSV + render): wall median {ms[len(ms) // 2]:.0f}, max {ms[-1]:.0f}; process CPU "
        f"(all threads) median {cpu[len(cpu) // 2]:.0f}, max {cpu[-1]:.0f}"
    )


if __name__ == "__main__":
    main()
