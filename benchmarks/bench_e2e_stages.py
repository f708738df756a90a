"""Where the time of an end-to-end classic render goes outside the renderer's own call (`model.render`).

One run is `fadiv_cli.speed.measure_end_to_end` (the synthetic rig of `fadiv bench speed --e2e
classic`: `--frames` target poses rendered into an H.264 MP4) with the pipeline's functions wrapped
in timers of the calling thread's CPU time (`time.thread_time`): the stages are inclusive (an
indented stage is part of the one above it), and "outside model.render" is the render's main-thread
CPU time less the renderer's call. Also the process's CPU time (all its threads), the CPU time of
ffmpeg (the child, counted when it is waited for at close) and the wall time. One torch thread
(`torch.set_num_threads(1)`, so the classic renderer works on one thread too); each figure is the
median of `--runs` runs (after one warm-up at the smallest size, which
starts ffmpeg once). With `--against TREE` the same measurement runs in a fresh process per tree, the
trees alternating, so both see the same machine load.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_e2e_stages.py [--sizes 1920x1080,960x540]
        [--frames 4] [--runs 3] [--against /work/wt/base]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()

# (module, owner attribute path, label): wrapped when the tree has them; inclusive main-thread CPU
STAGES = [
    ("fadiv_cli.speed", "render_views", "render_views (plan, placement, frames, on_frame)"),
    ("fadiv_cli.render", "_sweep_setup", "  set-up: depth plan, images, plane placement"),
    ("MODEL", "place_planes", "    plane placement (once per render)"),
    ("MODEL", "render", "  model.render (the renderer's call)"),
    ("fadiv_cli.psv", "plane_warper", "    plane_warper (the shrunk, padded inputs made once per render)"),
    ("fadiv_cli.psv", "shrink_views", "      shrink_views"),
    ("fadiv_cli.psv", "PixelPlaneSampler.__init__", "    PixelPlaneSampler set-up (its padded inputs once per render)"),
    ("fadiv_cli.render", "_frame_outputs", "  _frame_outputs (clamp, copies, depth)"),
    ("fadiv_cli.writers", "VideoWriter.write", "  VideoWriter.write (on_frame)"),
    ("fadiv_cli.writers", "to_uint8", "    to_uint8 (float -> uint8 HWC)"),
    ("fadiv_cli.writers", "VideoWriter._start", "    ffmpeg start"),
    ("fadiv_cli.writers", "VideoWriter._send", "    pipe to ffmpeg"),
    ("fadiv_cli.writers", "VideoWriter.close", "VideoWriter.close (waits for ffmpeg)"),
]


PROC = "process CPU: "  # the key prefix of a stage's process CPU time (every thread's, while it runs)
WALL = "wall: "  # and of its wall time


def _wrap(times: dict, owner, name: str, label: str) -> None:
    f = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)

    def g(*a, **k):
        t, p, w = time.thread_time(), time.process_time(), time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            for prefix, now, then in (("", time.thread_time(), t), (PROC, time.process_time(), p),
                                      (WALL, time.perf_counter(), w)):
                key = prefix + (label if not prefix else label.strip())
                times[key] = times.get(key, 0.0) + now - then

    setattr(owner, name, g)


def _resolve(module: str, path: str, model):
    import importlib

    owner = type(model) if module == "MODEL" else importlib.import_module(module)
    *parents, name = path.split(".")
    for p in parents:
        owner = getattr(owner, p, None)
        if owner is None:
            return None, name
    return (owner, name) if (name in owner.__dict__ if isinstance(owner, type) else hasattr(owner, name)) else (None, name)


def measure(sizes: list[tuple[int, int]], frames: int, threads: int = 1) -> dict:
    """This process's tree: per size, CPU seconds per stage (main thread), process CPU, ffmpeg CPU, wall."""
    import resource

    import torch

    torch.set_num_threads(threads)
    from fadiv_cli.models import get_model
    from fadiv_cli.runtime import keep_freed_memory
    from fadiv_cli.speed import measure_end_to_end

    keep_freed_memory()
    model = get_model("classic")
    times: dict = {}
    for module, path, label in STAGES:
        owner, name = _resolve(module, path, model)
        if owner is not None:
            _wrap(times, owner, name, label)
    measure_end_to_end(model, 160, 90, 2)  # warm-up: ffmpeg's first start
    out = {}
    for w, h in sizes:
        times.clear()
        ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0, p0 = time.thread_time(), time.process_time()
        r = measure_end_to_end(model, w, h, frames)
        t1, p1 = time.thread_time(), time.process_time()
        ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        row = dict(times)
        rv, close, call = "render_views (plan, placement, frames, on_frame)", "VideoWriter.close (waits for ffmpeg)", \
            "model.render (the renderer's call)"
        for prefix, what in (("", "main-thread CPU"), (PROC, "process CPU"), (WALL, "wall")):
            key = (lambda label: prefix + label) if prefix else (lambda label: next(x for _, _, x in STAGES if x.strip() == label))
            e2e = r["seconds"] if prefix == WALL else row[key(rv)] + row[key(close)]
            row[f"END TO END ({what}): render_views + close"] = e2e
            row[f"OUTSIDE model.render ({what})"] = e2e - row[key(call)]
        row["ffmpeg CPU (the child, while the process ran)"] = (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime)
        row["whole measure_end_to_end incl. its set-up, main-thread CPU"] = t1 - t0
        row["whole measure_end_to_end incl. its set-up, process CPU"] = p1 - p0
        out[f"{w}x{h}"] = {k: v / frames for k, v in row.items()}  # per frame
    return out


def frame_hashes(width: int, height: int, frames: int) -> list[str]:
    """sha256 of each rendered frame (float32 rgb as on_frame gets it) of the rig of
    `measure_end_to_end`, to compare trees bit for bit."""
    import hashlib

    import torch

    from fadiv_cli.models import get_model
    from fadiv_cli.render import render_views
    from fadiv_cli.scenes.base import View
    from fadiv_cli.speed import rig, rig_images

    model = get_model("classic")
    cams, imgs = rig(width, height, 2), rig_images(width, height, 2)
    views = [View(name=f"v{i}", image_path=Path(f"v{i}.png"), camera=c, _image=imgs[i]) for i, c in enumerate(cams)]
    c0 = cams[0]
    targets = [c0.with_pose(c0.R, torch.tensor([-0.1 * k / max(frames - 1, 1), 0.0, 0.0], dtype=torch.float64))
               for k in range(frames)]
    out = []
    render_views(views, targets, model, scene_range=(1.0, 100.0),
                 on_frame=lambda i, rgb, m: out.append(hashlib.sha256(rgb.contiguous().numpy().tobytes()).hexdigest()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1920x1080,960x540")
    ap.add_argument("--frames", type=int, default=4, help="target poses of each end-to-end render")
    ap.add_argument("--runs", type=int, default=3, help="runs per tree (medians)")
    ap.add_argument("--against", type=Path, help="another tree (its fadiv_cli is imported), measured alternately")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (the renderer's workers follow)")
    ap.add_argument("--check", default="960x540x3", help="WxHxN: hash N frames at WxH per tree and compare ('': no)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",") if s]
    if args.child:
        res = measure(sizes, args.frames, args.threads)
        if args.check:
            res["frame hashes"] = frame_hashes(*(int(x) for x in args.check.split("x")))
        print(json.dumps(res))
        return
    trees = {"this": HERE.parents[1]}
    if args.against is not None:
        trees["against"] = args.against.resolve()
    runs = {k: [] for k in trees}
    for r in range(args.runs):
        for name in (list(trees) if r % 2 == 0 else list(trees)[::-1]):
            cmd = [sys.executable, str(HERE), "--child", "--sizes", args.sizes, "--frames", str(args.frames),
                   "--threads", str(args.threads), "--check", args.check if r == 0 else ""]
            env = dict(os.environ, PYTHONPATH=str(trees[name]), OMP_NUM_THREADS=str(args.threads))
            res = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=trees[name])
            if res.returncode != 0:
                sys.exit(f"{name} ({trees[name]}) failed:\n{res.stderr[-3000:]}")
            runs[name].append(json.loads(res.stdout.strip().splitlines()[-1]))
            print(f"run {r + 1} {name} done", file=sys.stderr, flush=True)
    print(f"ms per frame, {args.frames} frames per render, {args.threads} torch thread(s), median of {args.runs} "
          "runs; stages inclusive, as main-thread CPU (time.thread_time), process CPU (all threads) and wall")
    for size in (f"{w}x{h}" for w, h in sizes):
        labels = [prefix + (label if not prefix else label.strip()) for prefix in ("", PROC, WALL)
                  for _, _, label in STAGES]
        for name in trees:
            for run in runs[name]:
                labels += [k for k in run[size] if k not in labels]
        print(f"\n{size}" + "".join(f"  {name:>10s}" for name in trees))
        for label in labels:
            if not any(label in run[size] for name in trees for run in runs[name]):
                continue
            cells = []
            for name in trees:
                vals = [run[size][label] for run in runs[name] if label in run[size]]
                cells.append(f"{1e3 * statistics.median(vals):10.1f}" if vals else f"{'-':>10s}")
            print(f"  {label:52s}" + "  ".join(cells))
    for name, tree in trees.items():
        print(f"{name}: {tree}")
    if args.check:
        hashes = {name: runs[name][0]["frame hashes"] for name in trees}
        same = len({tuple(h) for h in hashes.values()}) == 1
        print(f"frames of a {args.check} render (WxHxN), sha256 of the float32 rgb: "
              + ("identical in every tree" if same else "DIFFER: " + json.dumps(hashes)))


if __name__ == "__main__":
    main()
