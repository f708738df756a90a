"""What a second core gives the classic renderer: a real 504x378 frame (llff_fern, 2 views, 48 planes)
on 1 and 2 worker threads in one process, and two 1-thread processes at once.

For each thread count a fresh process renders `--runs` frames after a warm-up and prints the median
wall time per frame and, per stage, the CPU time summed over the worker threads and the wall time
summed over the calls (`time.thread_time` / `time.perf_counter` around PlaneWarper.warp_rgba,
cost.fold_chunk and colour.window_blend, the stages the workers share out): where the CPU time of
a stage rises with two threads the cores contend for something (memory, caches); where its wall
time exceeds its CPU time a thread waits (the GIL, between small ops). Then two 1-thread processes
run at once: their throughput against one process is the most that two cores give this work.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_classic_threads.py [--runs 5] [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = [("fadiv_cli.psv", "PlaneWarper", "warp_rgba", "warps of the shrunk inputs"),
          ("fadiv_cli.models.classic.renderer", None, "fold_chunk", "cost and all-plane soft-argmin"),
          ("fadiv_cli.models.classic.renderer", None, "window_blend", "window soft-argmin and colours")]


def child(threads: int, runs: int, data: Path) -> dict:
    """Figures of one process: median wall ms per frame, per stage CPU and wall ms per frame."""
    import importlib

    import torch

    from fadiv_cli.models import get_model
    from fadiv_cli.psv import plane_depths
    from fadiv_cli.runtime import keep_freed_memory
    from fadiv_cli.scenes import load_scene

    keep_freed_memory()  # as the command line does
    torch.set_num_threads(threads)
    cpu, wall = collections.defaultdict(float), collections.defaultdict(float)
    for module, owner, name, label in STAGES:
        obj = importlib.import_module(module)
        obj = getattr(obj, owner) if owner else obj
        f = getattr(obj, name)

        def timed(*a, _f=f, _label=label, **k):
            c, w = time.thread_time(), time.perf_counter()
            try:
                return _f(*a, **k)
            finally:
                cpu[_label] += time.thread_time() - c
                wall[_label] += time.perf_counter() - w

        setattr(obj, name, timed)
    sc = load_scene(data / "llff_fern")
    a, t, b = sc.views[0], sc.views[1], sc.views[2]
    images, sources = torch.stack([a.image(), b.image()]), [a.camera, b.camera]
    model = get_model("classic")
    model.threads = threads
    plan = model.place_planes(images, sources, [t.camera], plane_depths(*sc.depth_range, 48))
    frames = []
    with torch.inference_mode():
        model.render(images, sources, [t.camera], plan.depths, plan)  # warm-up
        cpu.clear()
        wall.clear()
        for _ in range(runs):
            t0 = time.perf_counter()
            model.render(images, sources, [t.camera], plan.depths, plan)
            frames.append(time.perf_counter() - t0)
    return {"frame_ms": 1e3 * statistics.median(frames),
            "stages": {k: [1e3 * cpu[k] / runs, 1e3 * wall[k] / runs] for k in cpu}}


def spawn(threads: int, runs: int, data: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, __file__, "--child", str(threads), "--runs", str(runs), "--data", str(data)],
                            stdout=subprocess.PIPE, text=True, env=env)


def result(p: subprocess.Popen) -> dict:
    out, _ = p.communicate()
    if p.returncode != 0:
        raise SystemExit(f"Error: a measuring process failed (exit status {p.returncode})")
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("FADIV_SHARED_DATA") or ROOT.parent / "shared" / "data"))
    ap.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if not (args.data / "llff_fern").is_dir():
        raise SystemExit(f"Error: {args.data / 'llff_fern'} not found: give --data (the shared test data folder)")
    if args.child:
        print(json.dumps(child(args.child, args.runs, args.data)))
        return
    one, two = result(spawn(1, args.runs, args.data)), result(spawn(2, args.runs, args.data))
    pair = [spawn(1, args.runs, args.data) for _ in range(2)]
    both = [result(p) for p in pair]
    print(f"classic, fern 504x378, 48 planes, medians of {args.runs} frames (wall ms per frame)")
    print(f"  one process, 1 worker thread:    {one['frame_ms']:7.1f}")
    print(f"  one process, 2 worker threads:   {two['frame_ms']:7.1f}  ({one['frame_ms'] / two['frame_ms']:.2f}x)")
    each = [r["frame_ms"] for r in both]
    rate = sum(1000.0 / f for f in each) / (1000.0 / one["frame_ms"])
    print(f"  two 1-thread processes at once:  {each[0]:7.1f} / {each[1]:.1f} each  "
          f"(throughput {rate:.2f}x one process)")
    print("  per stage, ms per frame: CPU summed over threads / wall summed over calls")
    for label in one["stages"]:
        c1, w1 = one["stages"][label]
        c2, w2 = two["stages"].get(label, [float("nan")] * 2)
        print(f"    {label:34s} 1 thread {c1:6.1f} / {w1:6.1f}   2 threads {c2:6.1f} / {w2:6.1f}")


if __name__ == "__main__":
    main()
