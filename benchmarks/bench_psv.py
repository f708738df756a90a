"""Plane sweep volume construction time, in ms per target pose.

Two input views of a smooth random texture, targets between and beyond them; D = 19 and 32 planes
at 512x288 and 960x540 (inputs at the target size), batch 1 and 4. Prints the median and the
minimum of several runs for each backend asked for.

    .venv/bin/python benchmarks/bench_psv.py [--backend cv2 torch] [--runs 7]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch

from fadiv_cli.geometry import Camera
from fadiv_cli.psv import plane_depths, plane_sweep


def rot_y(a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)


def make_rig(W: int, H: int, batch: int):
    f = 0.8 * W
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]], dtype=torch.float64)
    t = lambda *x: torch.tensor(x, dtype=torch.float64)  # noqa: E731
    sources = [Camera(K, rot_y(0.02), t(-0.5, 0, 0), W, H), Camera(K, rot_y(-0.02), t(0.5, 0.02, 0), W, H)]
    targets = [Camera(K, rot_y(0.01 * i), t(-0.6 + 0.5 * i, 0.05, 0.1), W, H) for i in range(batch)]
    g = torch.Generator().manual_seed(0)
    noise = torch.rand(2, 3, H // 4, W // 4, generator=g)
    images = torch.nn.functional.interpolate(noise, size=(H, W), mode="bilinear", align_corners=False)
    return images.contiguous(), sources, targets


def time_ms(fn, runs: int) -> tuple[float, float, float]:
    """(median wall, min wall, median process CPU) in ms; CPU time helps on a shared machine."""
    fn()  # warm-up
    ts, cs = [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    return float(np.median(ts) * 1e3), float(np.min(ts) * 1e3), float(np.median(cs) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--backend", nargs="+", default=["cv2"], choices=["cv2", "torch"])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--sizes", nargs="+", default=["512x288", "960x540"])
    ap.add_argument("--system-malloc", action="store_true", help="leave the C library's allocator as it is")
    args = ap.parse_args()
    if not args.system_malloc:  # as the fadiv command does (fadiv_cli.runtime)
        from fadiv_cli.runtime import keep_freed_memory

        keep_freed_memory()
    import cv2

    print(
        f"cv2 threads {cv2.getNumThreads()}, torch threads {torch.get_num_threads()}; ms per target pose: "
        f"wall median and min of {args.runs} runs, and process CPU time (all threads) median"
    )
    print(f"{'backend':8s} {'size':>8s} {'D':>3s} {'B':>2s} {'median':>8s} {'min':>8s} {'cpu':>8s}")
    for backend in args.backend:
        for size in args.sizes:
            W, H = (int(v) for v in size.split("x"))
            for D in (19, 32):
                depths = plane_depths(1.0, 100.0, D)
                for B in (1, 4):
                    images, sources, targets = make_rig(W, H, B)
                    runs = args.runs if W * H * D * B <= 512 * 288 * 32 * 4 else max(3, args.runs // 2)
                    med, mn, cpu = time_ms(
                        lambda: plane_sweep(images, sources, targets, depths, backend=backend), runs
                    )
                    print(f"{backend:8s} {size:>8s} {D:3d} {B:2d} {med / B:8.1f} {mn / B:8.1f} {cpu / B:8.1f}", flush=True)


if __name__ == "__main__":
    main()
