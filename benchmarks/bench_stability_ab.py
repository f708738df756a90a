"""`fadiv bench stability` of this tree against another tree's renderer, with this tree's figures.

Each tree renders the trajectory in a fresh process of its own (`fadiv bench stability SCENE -t
TRAJECTORY --json`, its frames kept); this tree then measures both renders alike, so a tree from
before a figure existed (the 1-px shift, `relative`) gets it too. Prints per kind of frame the
change per px of motion, the 1-px shift change and their ratio (`fadiv_cli.evaluation.stability`).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_stability_ab.py --against /work/wt/base
        [--scene skimage:motorcycle] [--trajectory trajectories/demo.yaml]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve()

CHILD = r"""
import contextlib, io, json, sys
import numpy as np
from fadiv_cli.evaluation import stability
from fadiv_cli.cli import main

scene, trajectory, stem = sys.argv[1:4]
frames = []
add = stability._FrameStats.add
def keep(self, i, rgb):
    frames.append(rgb.float().numpy().copy())
    add(self, i, rgb)
stability._FrameStats.add = keep
out = io.StringIO()
sys.argv = ["fadiv", "bench", "stability", scene, "-t", trajectory, "--json"]
with contextlib.redirect_stdout(out):
    try:
        main()
    except SystemExit as e:
        if e.code:
            raise
np.save(stem + ".npy", np.stack(frames))
open(stem + ".json", "w").write(out.getvalue())
"""


def render(tree: Path, scene: str, trajectory: str, stem: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    subprocess.run([sys.executable, "-c", CHILD, scene, trajectory, stem], cwd=tree, env=env, check=True)
    return json.loads(Path(stem + ".json").read_text())


def figures(out: dict, frames, cameras) -> dict:
    """Per kind: change per px (the tree's own), the 1-px shift change and relative (this tree's)."""
    import torch

    from fadiv_cli.evaluation.stability import shift_change

    mid = out["middle_depth"]
    rows = {}
    for kind, m in out["by_kind"].items():
        idx = [f["index"] for f in out["frames"] if f["kind"] == kind and f["index"] > 0]
        shifts = [shift_change(torch.from_numpy(frames[i - 1]), cameras[i - 1], cameras[i], mid) for i in idx]
        shifts = [s for s in shifts if s is not None]
        s = sum(shifts) / len(shifts)
        rows[kind] = (m["change_per_px"], s, m["change_per_px"] / s)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", type=Path, required=True, help="the other tree (e.g. a worktree of an older commit)")
    ap.add_argument("--scene", default="skimage:motorcycle")
    ap.add_argument("--trajectory", default="trajectories/demo.yaml")
    args = ap.parse_args()
    import numpy as np

    from fadiv_cli.evaluation.stability import prepare_stability_job

    job = prepare_stability_job(args.scene, args.trajectory)
    here = HERE.parents[1]
    with tempfile.TemporaryDirectory() as d:
        for name, tree in (("this tree", here), (str(args.against), args.against.resolve())):
            stem = str(Path(d) / "frames")
            out = render(tree, args.scene, str((here / args.trajectory) if not Path(args.trajectory).is_absolute()
                                                else args.trajectory), stem)
            frames = np.load(stem + ".npy")
            if len(frames) != len(job.cameras):
                raise SystemExit(f"{name} rendered {len(frames)} frames, the trajectory has {len(job.cameras)}")
            print(f"{name}: {out['model']}, {len(frames)} frames")
            for kind, (cpp, s, rel) in figures(out, frames, job.cameras).items():
                print(f"  {kind:14s} change / px {cpp:6.3f}   1-px shift {s:6.3f}   relative {rel:6.3f}")


if __name__ == "__main__":
    main()
