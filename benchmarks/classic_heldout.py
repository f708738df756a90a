"""The classic renderer on fern tasks that `benchmarks/quality.yaml` does not hold: a check on
settings chosen on the benchmark, with views it never judged them by.

Eight two-view tasks of `../shared/data/llff_fern` (neighbours, one or two views apart; the first
two are the issue's pairs: 010 + 012 -> 011 and 001 + 002 -> 003), at the benchmark's depth range
for fern. Prints PSNR / SSIM per task and their means. Another tree's renderer: run this file with
that tree on PYTHONPATH.

    PYTHONPATH=. .venv/bin/python benchmarks/classic_heldout.py [--set window_passes=1] [--data DIR]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import yaml

HERE = Path(__file__).resolve()
DATA = HERE.parents[2] / "shared" / "data"

# (inputs, target): none of them a task of quality.yaml
TASKS = [((10, 12), 11), ((1, 2), 3), ((15, 17), 16), ((4, 6), 5), ((5, 6), 7), ((16, 17), 18), ((8, 10), 9),
         ((13, 15), 14)]


def main() -> None:
    from fadiv_cli import metrics
    from fadiv_cli.models.classic import ClassicRenderer
    from fadiv_cli.render import render_views
    from fadiv_cli.scenes import load_scene

    sys.path.insert(0, str(HERE.parent))
    from classic_experiments import parse_value  # (this folder's; benchmarks are scripts, not a package)

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("FADIV_SHARED_DATA", DATA)))
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a ClassicRenderer setting")
    args = ap.parse_args()
    doc = yaml.safe_load((HERE.parent / "quality.yaml").read_text())
    spec = doc["scenes"]["llff_fern"]
    near, far = spec["depth_range"]
    held = {(tuple(t["inputs"]), tuple(t["targets"])) for t in spec["tasks"]}
    scene = load_scene(args.data / spec["path"])
    by = {Path(v.name).stem: v for v in scene.views}
    model = ClassicRenderer(**{k: parse_value(v) for k, v in (s.split("=", 1) for s in args.set)})
    psnrs, ssims = [], []
    for ins, t in TASKS:
        names = tuple(f"image{i:03d}" for i in ins)
        assert (names, (f"image{t:03d}",)) not in held, "a task of quality.yaml"
        target = by[f"image{t:03d}"]
        frames = {}
        render_views([by[n] for n in names], [target.camera], model, near=near, far=far,
                     on_frame=lambda i, rgb, masks: frames.__setitem__(i, rgb))
        p, s = metrics.psnr(frames[0], target.image())[0], metrics.ssim(frames[0], target.image())[0]
        psnrs.append(p)
        ssims.append(s)
        print(f"{'+'.join(names)} -> image{t:03d}: {p:.3f} / {s:.4f}", flush=True)
    print(f"mean of {len(TASKS)}: {sum(psnrs) / len(psnrs):.3f} / {sum(ssims) / len(ssims):.4f}")


if __name__ == "__main__":
    main()
