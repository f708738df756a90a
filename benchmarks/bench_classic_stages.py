"""Where the time of a classic frame goes: CPU time per stage on one thread, a real 504x378 frame (llff_fern),
or with `--rig WxH` a frame of the synthetic rig of `fadiv bench speed` (`fadiv_cli.speed.rig`) at that size.

Each stage is a function of `fadiv_cli.models.classic` (or `fadiv_cli.psv`) wrapped in a timer of
the calling thread's CPU time (`time.thread_time`, so other processes on the machine count less);
the renderer runs on one worker thread (`threads=1`), so the stages add up to the frame. Indented
stages are parts of the one above. Medians of `--runs` frames after one warm-up.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_classic_stages.py [--runs 3] [--rig 1920x1080] [--torch]
"""

from __future__ import annotations

import argparse
import collections
import statistics
import time
from pathlib import Path

import torch

from fadiv_cli import psv
from fadiv_cli.models import get_model
from fadiv_cli.models.classic import colour, cost, kernels, renderer
from fadiv_cli.psv import plane_depths
from fadiv_cli.runtime import keep_freed_memory
from fadiv_cli.scenes import load_scene

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
STAGES = [  # (owner, function name, label)
    (psv.PlaneWarper, "warp_rgba", "warps of the shrunk inputs"),
    (renderer, "fold_chunk", "cost and all-plane soft-argmin (cost resolution)"),
    (cost, "cost_logits", "  logits (matching error, windows, texture, shift)"),
    (cost, "pair_errors", "    matching error of the pairs"),
    (cost.PlaneSums, "add", "  folded into the sums (best plane, soft-argmin)"),
    (colour, "_window_plane", "window planes and logits (full resolution)"),
    (renderer, "window_blend", "window soft-argmin and colours"),
    (psv.PixelPlaneSampler, "sample", "  sampling the inputs"),
    (colour, "pixel_errors", "  per-pixel agreement (sharpen)"),
    (renderer, "window_share", "window's share of the weight"),
    (renderer, "finish", "finish (tail, unsupported pixels, fill)"),
    (psv.PixelPlaneSampler, "__init__", "sampler set-up"),
]
TIMES: dict = collections.defaultdict(float)


def timed(owner, name: str, label: str) -> None:
    f = getattr(owner, name)

    def g(*a, **k):
        t = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            TIMES[label] += time.thread_time() - t

    setattr(owner, name, g)


def frame_inputs(rig: str | None, data: Path) -> tuple:
    """(images (2, 3, H, W), their cameras, the target camera, the depth range, a label) of the
    benchmarked frame: with `rig` "WxH" the middle of the synthetic rig's two views (as `fadiv bench
    speed --e2e` renders it), else fern's image001 from image000 + image002 (under `data`)."""
    if rig:
        from fadiv_cli import speed

        width, height = (int(x) for x in rig.lower().split("x"))
        cams = speed.rig(width, height, 2)
        c0 = cams[0]
        target = c0.with_pose(c0.R, torch.tensor([-0.05, 0.0, 0.0], dtype=torch.float64))
        return speed.rig_images(width, height, 2), cams, target, (1.0, 100.0), f"rig {width}x{height}"
    scene = load_scene(data / "llff_fern")
    a, t, b = scene.views[0], scene.views[1], scene.views[2]
    return torch.stack([a.image(), b.image()]), [a.camera, b.camera], t.camera, scene.depth_range, "fern 504x378"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--rig", default=None, metavar="WxH", help="the synthetic rig at this size instead of fern")
    ap.add_argument("--torch", action="store_true", help="the torch path, not the compiled kernels (ClassicConfig.compiled)")
    args = ap.parse_args()
    keep_freed_memory()
    torch.set_num_threads(1)
    for owner, name, label in STAGES:
        timed(owner, name, label)
    model = get_model("classic")
    model.threads = 1
    model.compiled = not args.torch
    images, cams, target, depth_range, what = frame_inputs(args.rig, args.data)
    rows = []
    for i in range(args.runs + 1):
        TIMES.clear()
        t0 = time.thread_time()
        placement = model.place_planes(images, cams, [target], plane_depths(*depth_range, model.num_planes))
        t1 = time.thread_time()
        model.render(images, cams, [target], placement.depths, placement)
        t2 = time.thread_time()
        if i:
            rows.append(dict(TIMES, **{"frame (all of the above and the rest)": t2 - t1, "plane placement (once per render)": t1 - t0}))
    path = "torch path" if args.torch else ("compiled kernels" if kernels.available() else "torch path (kernels not built)")
    print(f"classic, {what}, {model.num_planes} planes, one thread, {path}, CPU ms, median of {args.runs}:")
    for label in rows[0]:
        print(f"  {label:50s} {1e3 * statistics.median(r.get(label, 0.0) for r in rows):7.1f}")


if __name__ == "__main__":
    main()
