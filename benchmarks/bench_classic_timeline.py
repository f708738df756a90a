"""Where a classic frame waits: a timeline of one 504x378 fern frame (llff_fern), or with `--rig
WxH` a frame of the synthetic rig of `fadiv bench speed` (`fadiv_cli.speed.rig`), on the worker
threads, each step's start and end (ms from the frame's start, wall clock), the thread it ran on
and its CPU time there (`time.thread_time`). A step whose CPU time is far below its wall time
waited (for the GIL, the cores, or another thread); the calling thread's steps (T0) between the
workers' phases are the frame's serial part.

Each step is a function of `fadiv_cli.models.classic` wrapped in a timer. The frame is the last
of `--frames` (the first ones warm the caches and the threads up).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_classic_timeline.py [--threads 2] [--frames 5] [--rig 1920x1080]
"""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

import torch

from fadiv_cli.models.classic import ClassicRenderer, colour, cost, renderer
from fadiv_cli.psv import PixelPlaneSampler, PlaneWarper, plane_depths
from fadiv_cli.runtime import keep_freed_memory

from bench_classic_stages import DATA, frame_inputs  # (this script's folder is on the path)

STEPS = [  # (owner, function name, label)
    (renderer.ClassicRenderer, "_bounds", "bounds"),
    (PixelPlaneSampler, "__init__", "sampler set-up"),
    (renderer, "_end_view_weights", "view weights"),
    (renderer, "needed_planes", "needed planes"),
    (PlaneWarper, "warp_rgba", "warp"),
    (renderer, "fold_chunk", "fold"),
    (cost.PlaneSums, "total", "sums merged"),
    (renderer, "window_share", "window share"),
    (colour, "_window_plane", "window plane"),
    (renderer, "enlarge", "enlarge"),
    (renderer, "window_blend", "band"),
    (renderer, "finish", "finish"),
    (colour, "fill_index", "  unsupported: plane"),
    (renderer, "colour_at_sampled", "  unsupported: colour"),
    (colour, "fill_nearest", "  border fill"),
]
EVENTS: list = []


def timed(owner, name: str, label: str) -> None:
    f = getattr(owner, name)

    def g(*a, **k):
        t, c = time.perf_counter(), time.thread_time()
        try:
            return f(*a, **k)
        finally:
            EVENTS.append((label, threading.get_ident(), t, time.perf_counter(), time.thread_time() - c))

    setattr(owner, name, g)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--rig", default=None, metavar="WxH", help="the synthetic rig at this size instead of fern")
    args = ap.parse_args()
    keep_freed_memory()
    for owner, name, label in STEPS:
        timed(owner, name, label)
    images, cams, target, depth_range, what = frame_inputs(args.rig, args.data)
    model = ClassicRenderer(threads=args.threads)
    placement = model.place_planes(images, cams, [target], plane_depths(*depth_range, model.num_planes))
    for _ in range(max(1, args.frames)):
        EVENTS.clear()
        t0 = time.perf_counter()
        model.render(images, cams, [target], placement.depths, placement)
        total = time.perf_counter() - t0
    caller, ids = threading.get_ident(), {}
    print(f"classic, {what}, {model.num_planes} planes, {args.threads} worker threads: one frame "
          f"(T0 the calling thread), ms")
    for label, tid, start, end, cpu in sorted(EVENTS, key=lambda e: e[2]):
        ids.setdefault(tid, 0 if tid == caller else len(ids) + (caller not in ids))
        print(f"  {label:22s} T{ids[tid]}  {1e3 * (start - t0):7.1f} -> {1e3 * (end - t0):7.1f}"
              f"   wall {1e3 * (end - start):6.1f}   cpu {1e3 * cpu:6.1f}")
    print(f"  frame {1e3 * total:.1f} ms")


if __name__ == "__main__":
    main()
