"""`fadiv bench stability` of this tree against another tree's renderer, with this tree's figures.

Each tree renders the trajectory in a fresh process of its own (`fadiv bench stability SCENE -t
TRAJECTORY --json`, its frames kept); this tree then measures both renders alike from their frames
(`fadiv_cli.evaluation.stability`: change, motion and the rigid change, on the middle plane and
frame kinds of the tree's own run), so a tree from before a figure existed (`relative`) gets it
too. Prints per kind of frame the change per px of motion, the rigid change and relative.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_stability_ab.py --against /work/wt/base
        [--scene skimage:motorcycle] [--trajectory trajectories/demo.yaml]   (paths from the current folder)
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
    frames.append(rgb.float().numpy().copy())  # (3, H, W)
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
    """Per kind: (change per px, rigid change, relative) of the frames (N, 3, H, W), as this tree
    measures them (`fadiv_cli.evaluation.stability`), on the middle plane and the kinds of `out`."""
    import torch

    from fadiv_cli.evaluation import stability

    mid = out["middle_depth"]
    kinds = [f["kind"] for f in out["frames"]]
    stats = stability._FrameStats(cameras)
    stats.depth = mid
    for i, f in enumerate(frames):
        stats.add(i, torch.from_numpy(f))
    figs = [stability.FrameFigures(i, kinds[i], stats.change.get(i),
                                   stability.camera_motion_px(cameras[i - 1], cameras[i], mid) if i else None,
                                   stats.second.get(i), stats.rigid.get(i)) for i in range(len(frames))]
    rows = {}
    for kind in dict.fromkeys(kinds):
        m = stability._means([f for f in figs if f.kind == kind])
        rows[kind] = (m["change_per_px"], m["rigid_change"], m["relative"])
    return rows


def _given(text: str) -> str:
    """A scene or trajectory as the children get it: a path that exists here made absolute (they
    run in their own trees), anything else (`skimage:...`, a built-in trajectory) as it is."""
    return str(Path(text).resolve()) if not text.startswith("skimage:") and Path(text).exists() else text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", type=Path, required=True, help="the other tree (e.g. a worktree of an older commit)")
    ap.add_argument("--scene", default="skimage:motorcycle")
    ap.add_argument("--trajectory", default="trajectories/demo.yaml")
    args = ap.parse_args()
    import numpy as np

    from fadiv_cli.evaluation.stability import prepare_stability_job

    scene, trajectory = _given(args.scene), _given(args.trajectory)
    job = prepare_stability_job(scene, trajectory)
    here = HERE.parents[1]
    with tempfile.TemporaryDirectory() as d:
        for name, tree in (("this tree", here), (str(args.against), args.against.resolve())):
            stem = str(Path(d) / "frames")
            out = render(tree, scene, trajectory, stem)
            frames = np.load(stem + ".npy")
            if len(frames) != len(job.cameras):
                raise SystemExit(f"{name} rendered {len(frames)} frames, the trajectory has {len(job.cameras)}")
            print(f"{name}: {out['model']}, {len(frames)} frames")
            for kind, (cpp, rigid, rel) in figures(out, frames, job.cameras).items():
                print(f"  {kind:14s} change / px {_fmt(cpp)}   rigid change {_fmt(rigid)}   relative {_fmt(rel)}")


def _fmt(v) -> str:
    return "   n/a" if v is None else f"{v:6.3f}"


if __name__ == "__main__":
    main()
