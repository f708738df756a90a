"""Classic renderer at its defaults on a real 504x378 frame (llff_fern): ms per frame.

The plane placement (`ClassicRenderer.place_planes`, coarse sweeps once per render) is timed on its
own: a video pays it once, a single frame once per frame ("total, 1-frame render"). A frame is
`model.render` (the warps, the per-pixel plane bounds from the plan, the cost and the blend), as
`fadiv render` runs it. "PSV" times a separate `plane_sweep` of the same planes, for scale: a
renderer that builds the whole PSV pays it inside its frame (the classic renderer on the CPU
warps plane by plane and builds none).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_classic_speed.py [--runs 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from fadiv_cli.models import get_model
from fadiv_cli.psv import plane_depths, plane_sweep
from fadiv_cli.scenes import load_scene

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a ClassicRenderer argument, e.g. --set chunk=4 (repeatable)")
    ap.add_argument("--system-malloc", action="store_true", help="leave the C library's allocator as it is")
    args = ap.parse_args()
    if not args.system_malloc:  # as the fadiv command does (fadiv_cli.runtime)
        from fadiv_cli.runtime import keep_freed_memory

        keep_freed_memory()
    scene = load_scene(args.data / "llff_fern")
    a, t, b = scene.views[0], scene.views[1], scene.views[2]
    model = get_model("classic")
    if args.set:
        from fadiv_cli.models.classic import ClassicRenderer

        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from classic_experiments import parse_value  # (this folder's; benchmarks are scripts)

        kwargs = {k: parse_value(v) for k, v in (a.split("=", 1) for a in args.set)}
        model = ClassicRenderer(**kwargs).eval()
    depths = plane_depths(*scene.depth_range, model.num_planes)
    images = torch.stack([a.image(), b.image()])
    psv_ms, total_ms, plan_ms = [], [], []
    for i in range(args.runs + 1):
        tp = time.perf_counter()
        given = plane_depths(*scene.depth_range, model.num_planes)
        if getattr(model, "places_planes", False):
            placement = model.place_planes(images, [a.camera, b.camera], [t.camera], given)
            depths, extra = placement.depths, (placement,)
        else:  # a tree from before the plane placement was a value (the plan kept in the renderer)
            depths, extra = model.plan_planes(images, [a.camera, b.camera], [t.camera], given), ()
        t0 = time.perf_counter()
        model.render(images, [a.camera, b.camera], [t.camera], depths, *extra)  # PSV, plane bounds, render
        t1 = time.perf_counter()
        plane_sweep(images, [a.camera, b.camera], [t.camera], depths)
        t2 = time.perf_counter()
        if i:  # the first run warms up
            psv_ms.append((t2 - t1) * 1e3)
            total_ms.append((t1 - t0) * 1e3)
            plan_ms.append((t0 - tp) * 1e3)
    w, h = t.camera.width, t.camera.height
    print(f"classic{' ' + ' '.join(args.set) if args.set else ''}, {model.num_planes} planes, {w}x{h}, {torch.get_num_threads()} threads, median of {args.runs}:")
    print(f"  PSV     {statistics.median(psv_ms):7.1f} ms (a whole plane_sweep of the same planes, for scale)")
    print(f"  total   {statistics.median(total_ms):7.1f} ms per frame (min {min(total_ms):.1f})")
    print(f"  plan    {statistics.median(plan_ms):7.1f} ms once per render")
    one = [p + q for p, q in zip(plan_ms, total_ms)]
    print(f"  total, 1-frame render {statistics.median(one):7.1f} ms (min {min(one):.1f})")


if __name__ == "__main__":
    main()
