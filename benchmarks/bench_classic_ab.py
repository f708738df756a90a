"""The classic renderer of this tree against other trees' (e.g. worktrees of older commits), side by side.

Each round runs, in a fresh process per tree and in alternating order (`--against` may be given
more than once), one figure set: a real
504x378 frame (llff_fern, `model.render` after `plan_planes`, the median of `--runs`), the plane
placement, and the end-to-end render of `--frames` frames to MP4 at each `--sizes`
(`fadiv_cli.speed.measure_end_to_end`, the synthetic rig of `fadiv bench speed`) with the peak
resident memory of that process. Prints the median over the rounds of each figure, per tree, and
of each round's ratio of the other tree's figure to this tree's (on a machine whose speed drifts
from round to round, the ratio within a round is the steadier figure).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_classic_ab.py --against ../base [--against ../other] [--rounds 3]
        [--runs 5] [--frames 6] [--sizes 512x288,960x540,1920x1080]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve()
DATA = HERE.parents[2] / "shared" / "data"


def measure(args) -> dict:
    """The figures of this process's tree (`--child`): ms per frame, plan, and per size the
    end-to-end ms per frame and the peak RSS (MiB) after it."""
    import resource
    import time

    import torch

    from fadiv_cli.models import get_model
    from fadiv_cli.psv import plane_depths
    from fadiv_cli.runtime import keep_freed_memory
    from fadiv_cli.scenes import load_scene
    from fadiv_cli.speed import measure_end_to_end

    keep_freed_memory()
    out = {}
    if args.runs:
        scene = load_scene(args.data / "llff_fern")
        a, t, b = scene.views[0], scene.views[1], scene.views[2]
        model = get_model("classic")
        images, cams = torch.stack([a.image(), b.image()]), [a.camera, b.camera]
        given = plane_depths(*scene.depth_range, model.num_planes)
        frame, plan = [], []
        for i in range(args.runs + 1):
            t0 = time.perf_counter()
            if getattr(model, "places_planes", False):
                placement = model.place_planes(images, cams, [t.camera], given)
                depths, extra = placement.depths, (placement,)
            else:  # a tree from before the plane placement was a value (the plan kept in the renderer)
                depths, extra = model.plan_planes(images, cams, [t.camera], given), ()
            t1 = time.perf_counter()
            model.render(images, cams, [t.camera], depths, *extra)
            t2 = time.perf_counter()
            if i:
                plan.append(1e3 * (t1 - t0))
                frame.append(1e3 * (t2 - t1))
        out["frame_ms"], out["plan_ms"] = statistics.median(frame), statistics.median(plan)
    for size in [s for s in args.sizes.split(",") if s]:
        w, h = (int(x) for x in size.split("x"))
        r = measure_end_to_end(get_model("classic"), w, h, args.frames)
        out[f"e2e_{size}_ms"] = 1e3 * r["seconds"] / r["frames"]
        out[f"rss_{size}_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", type=Path, action="append", default=[],
                    help="another tree (its fadiv_cli is imported); repeatable")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=5, help="fern frames per round (0: none)")
    ap.add_argument("--frames", type=int, default=6, help="frames of each end-to-end render")
    ap.add_argument("--sizes", default="512x288,960x540,1920x1080")
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(measure(args)))
        return
    trees = {"this": HERE.parents[1]}
    for i, tree in enumerate(args.against):
        trees["against" if len(args.against) == 1 else f"against {i + 1}"] = tree.resolve()
    rows = {k: [] for k in trees}
    names = list(trees)
    for r in range(args.rounds):
        k = r % len(names)
        order = names[k:] + names[:k]
        for name in (order if r % 2 == 0 else order[::-1]):
            cmd = [sys.executable, str(HERE), "--child", "--runs", str(args.runs), "--frames", str(args.frames),
                   "--sizes", args.sizes, "--data", str(args.data)]
            env = dict(os.environ, PYTHONPATH=str(trees[name]))
            res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd=trees[name])
            rows[name].append(json.loads(res.stdout.strip().splitlines()[-1]))
            print(f"round {r + 1} {name}: " + ", ".join(f"{k} {v:.1f}" for k, v in rows[name][-1].items()), flush=True)
    print(f"medians of {args.rounds} rounds:")
    for name, tree in trees.items():
        keys = rows[name][0].keys()
        print(f"  {name} ({tree}): " + ", ".join(f"{k} {statistics.median(x[k] for x in rows[name]):.1f}" for k in keys))
    for name in names[1:]:
        keys = [k for k in rows[name][0] if k.endswith("_ms")]
        ratios = {k: [o[k] / t[k] for o, t in zip(rows[name], rows["this"])] for k in keys}
        print(f"  {name} / this, median of the rounds' ratios: " + ", ".join(
            f"{k} {statistics.median(v):.2f}x ({min(v):.2f}-{max(v):.2f})" for k, v in ratios.items()))


if __name__ == "__main__":
    main()
