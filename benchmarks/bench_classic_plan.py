"""Where the time of the classic renderer's plane placement goes, and this tree against another one.

The plan (`ClassicRenderer.place_planes`, in an older tree `ClassicRenderer.plan_planes`) of real
set-ups: llff_fern 504x378 (2 inputs, the view between them the target, the scene's range, 48
planes: as benchmarks/bench_classic_stages.py), middlebury_temple_ring 640x480 with 3 inputs (views
0, 2, 4; targets 1 and 3; the range estimated from the inputs, as `fadiv render` does) and the
1920x1080 synthetic rig of `fadiv_cli.speed.measure_end_to_end` (2 inputs, 30 targets between them,
range [1, 100]). Each tree runs in its own subprocess (PYTHONPATH set to the tree), the trees take
turns plan by plan, and the figures are medians over `--runs` plans after one warm-up: the
calling thread's CPU time (`time.thread_time`) with one thread (`--threads 1`, the default), and
the wall time. With one thread the stages below (functions wrapped in timers; a stage a tree does
not have reads "-") add up to the plan; indented stages are parts of the one above.

`--check` also compares the placements of the two trees: plane depths, points, and the per-pixel
plane bounds of the targets (max abs difference; "identical" when bit for bit).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_classic_plan.py [--cases fern temple rig]
        [--runs 7] [--against /work/wt/base] [--check] [--threads 1]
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
DATA = Path(os.environ.get("FADIV_SHARED_DATA") or ROOT.parent / "shared" / "data")  # ../shared/data
# (label, candidate functions "module:Owner.attr" or "module:attr", first found is timed)
STAGES = [
    ("sweep range (features, when the range is loose)",
     ["fadiv_cli.models.classic.planning:sweep_range", "fadiv_cli.models.classic:ClassicRenderer._sweep_range"]),
    ("shrink the inputs", ["fadiv_cli.models.classic.planning:_shrunk"]),
    ("coarse sweeps (scene points)",
     ["fadiv_cli.models.classic.planning:scene_points", "fadiv_cli.models.classic:ClassicRenderer._scene_points"]),
    ("  depth map of an input",
     ["fadiv_cli.models.classic.matching:plan_depth_map", "fadiv_cli.models.classic:ClassicRenderer._plan_depth_map"]),
    ("    warps", ["fadiv_cli.models.classic.matching:coarse_warps", "fadiv_cli.psv:plane_sweep"]),
    ("    matching errors", ["fadiv_cli.models.classic.matching:plane_errors"]),
    ("    box filters", ["fadiv_cli.models.classic.matching:box_planes", "fadiv_cli.models.classic.matching:box",
                        "fadiv_cli.models.classic:_box"]),
    ("    best view's costs", ["fadiv_cli.models.classic.matching:best_view_costs"]),
    ("    per-pixel decisions", ["fadiv_cli.models.classic.matching:depth_decisions"]),
    ("  left-right check",
     ["fadiv_cli.models.classic.matching:consistent_points", "fadiv_cli.models.classic:_consistent_points"]),
    ("spread the planes",
     ["fadiv_cli.models.classic.planning:spread_planes", "fadiv_cli.models.classic:ClassicRenderer._spread_planes"]),
]
BOUNDS = [  # the per-pixel plane bounds of a target, computed for each frame from the placement
    ("  points into cells", ["fadiv_cli.models.classic.bounds:cell_disparities", "fadiv_cli.models.classic:_cell_disparities"]),
    ("  cell bounds", ["fadiv_cli.models.classic.bounds:cell_bounds", "fadiv_cli.models.classic:_cell_bounds"]),
    ("  spread over cells", ["fadiv_cli.models.classic.bounds:spread", "fadiv_cli.models.classic:_spread"]),
    ("  planes of the cells (full resolution)", ["fadiv_cli.models.classic.bounds:plane_span"]),
]
TOTAL, BOUND = "plane placement", "bounds of one target (per frame)"


def setup(case: str):
    """(images (V, 3, H, W), sources, targets, depths (D,)) of a case."""
    import torch

    from fadiv_cli.psv import plane_depths
    from fadiv_cli.scenes import load_scene

    if case == "fern":
        sc = load_scene(DATA / "llff_fern")
        a, t, b = sc.views[0], sc.views[1], sc.views[2]
        return torch.stack([a.image(), b.image()]), [a.camera, b.camera], [t.camera], plane_depths(*sc.depth_range, 48)
    if case == "temple":
        from fadiv_cli.depth_range import estimate_depth_range

        sc = load_scene(DATA / "middlebury_temple_ring")
        ins = [sc.views[i] for i in (0, 2, 4)]
        rng = sc.depth_range or estimate_depth_range(ins)[:2]
        return (torch.stack([v.image() for v in ins]), [v.camera for v in ins],
                [sc.views[1].camera, sc.views[3].camera], plane_depths(*rng, 48))
    if case == "rig":
        from fadiv_cli.speed import rig, rig_images

        cams, imgs = rig(1920, 1080, 2), rig_images(1920, 1080, 2)
        c0 = cams[0]
        targets = [c0.with_pose(c0.R, torch.tensor([-0.1 * k / 29, 0.0, 0.0], dtype=torch.float64)) for k in range(30)]
        return imgs, cams, targets, plane_depths(1.0, 100.0, 48)
    raise SystemExit(f"Error: unknown case {case!r}: choose fern, temple or rig")


def wrap_stages(times: dict) -> None:
    """Wrap the first existing function of each stage in a timer of the calling thread's CPU time."""
    import importlib

    for label, names in STAGES + BOUNDS:
        for name in names:
            mod_name, attr = name.split(":")
            try:
                owner = importlib.import_module(mod_name)
                path = attr.split(".")
                for p in path[:-1]:
                    owner = getattr(owner, p)
                f = getattr(owner, path[-1])
            except (ImportError, AttributeError):
                continue
            setattr(owner, path[-1], _timed(f, label, times))
            break


def _timed(f, label: str, times: dict):
    def g(*a, **k):
        t = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            times[label] += time.thread_time() - t

    return g


def worker(case: str, threads: int) -> None:
    """Serve one tree: 'time' runs a plan and prints its figures (JSON), 'dump PATH' saves it."""
    import numpy as np
    import torch

    from fadiv_cli.models import get_model

    torch.set_num_threads(threads)
    model = get_model("classic")
    model.threads = threads
    images, sources, targets, depths = setup(case)
    times: dict = collections.defaultdict(float)
    wrap_stages(times)

    def plan():
        if hasattr(model, "place_planes"):
            p = model.place_planes(images, sources, targets, depths)
            return p.depths, p.points, p.bounds
        d = model.plan_planes(images, sources, targets, depths)
        state = getattr(model, "_plan_state", None)
        return d, (state[0] if state else None), lambda cams: model.plane_bounds(cams, d)

    for line in sys.stdin:
        cmd = line.split()
        if cmd[0] == "time":
            times.clear()
            t0, w0 = time.thread_time(), time.perf_counter()
            bounds = plan()[2]
            times[TOTAL], times["wall"] = time.thread_time() - t0, time.perf_counter() - w0
            t0 = time.thread_time()
            bounds(targets[:1])
            times[BOUND] = time.thread_time() - t0
            print(json.dumps(times), flush=True)
        elif cmd[0] == "dump":
            d, P, b = plan()
            b = b(targets)
            np.savez(cmd[1], depths=d.numpy(), points=np.zeros((0, 4)) if P is None else P.numpy(),
                     bounds=np.zeros((0,)) if b is None else b.numpy())
            print("{}", flush=True)


class Tree:
    """A worker subprocess of one tree."""

    def __init__(self, tree: Path, case: str, threads: int):
        env = dict(os.environ, PYTHONPATH=str(tree))
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--worker", case,
                                      "--threads", str(threads)], cwd=tree, env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)

    def ask(self, cmd: str) -> dict:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"Error: the worker failed on {cmd!r} (see its traceback above)")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def compare(a: Path, b: Path) -> str:
    """What differs between two dumped placements."""
    import numpy as np

    x, y = np.load(a), np.load(b)
    out = []
    for k in ("depths", "points", "bounds"):
        if x[k].shape != y[k].shape:
            out.append(f"{k} shapes differ {x[k].shape} vs {y[k].shape}")
        elif np.array_equal(x[k], y[k]):
            out.append(f"{k} identical {x[k].shape}")
        else:
            out.append(f"{k} max abs diff {np.abs(x[k].astype(float) - y[k].astype(float)).max():.3g}")
    return "; ".join(out)


def run_case(case: str, args) -> None:
    trees = {"this": Tree(ROOT, case, args.threads)}
    if args.against:
        trees["against"] = Tree(args.against, case, args.threads)
    rows = collections.defaultdict(list)
    for i in range(args.runs + 1):
        for name, t in trees.items():
            r = t.ask("time")
            if i:
                rows[name].append(r)
    if args.check and args.against:
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            paths = {n: Path(d) / f"{n}.npz" for n in trees}
            for n, t in trees.items():
                t.ask(f"dump {paths[n]}")
            print(f"  check ({case}): {compare(paths['this'], paths['against'])}")
    for t in trees.values():
        t.close()
    print(f"{case}: thread CPU ms ({args.threads} thread{'s' if args.threads > 1 else ''}), median of {args.runs}")
    names = list(trees)
    print(f"  {'stage':50s} " + " ".join(f"{n:>9s}" for n in names))
    for label in [TOTAL] + [s[0] for s in STAGES] + ["wall", BOUND] + [s[0] for s in BOUNDS]:
        cells = []
        for n in names:
            vals = [r[label] for r in rows[n] if label in r]
            cells.append(f"{1e3 * statistics.median(vals):9.1f}" if vals else f"{'-':>9s}")
        print(f"  {label:50s} " + " ".join(cells))
    if args.against:
        a = statistics.median(r[TOTAL] for r in rows["against"])
        b = statistics.median(r[TOTAL] for r in rows["this"])
        wa = statistics.median(r["wall"] for r in rows["against"])
        wb = statistics.median(r["wall"] for r in rows["this"])
        print(f"  speed-up: {a / b:.2f}x thread CPU, {wa / wb:.2f}x wall")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["fern", "temple", "rig"])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--against", type=Path, help="another tree of the project (e.g. /work/wt/base)")
    ap.add_argument("--check", action="store_true", help="compare the two trees' placements")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.worker, args.threads)
        return
    for case in args.cases:
        run_case(case, args)


if __name__ == "__main__":
    main()
