"""Classic renderer on every task of benchmarks/quality.yaml with the tight and a loosened depth range.

The tight range is each scene's `depth_range` in quality.yaml; the loosened one is near x0.7,
far x2 (as the range-robustness column of `fadiv bench quality`). Prints PSNR per (views, scene,
kind) group, tight / loose / loose - tight, and the means over scenes (each scene weighs the same,
as in the README table). Renderer options are set with --set NAME=VALUE (ClassicRenderer
arguments), so that variants can be compared without editing code.

    .venv/bin/python benchmarks/classic_experiments.py [--views 2] [--scenes temple,fern]
        [--ranges tight,loose] [--loose 0.7,2.0] [--set window=21 --set texture=0.5] [--save DIR] [--json OUT]
        [--ssim] [--digits 3]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch
import yaml

from fadiv_cli import metrics
from fadiv_cli.models.classic import ClassicRenderer
from fadiv_cli.render import render_views
from fadiv_cli.scenes import load_scene

HERE = Path(__file__).resolve().parent
LOOSE = (0.7, 2.0)


def parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    if text in ("True", "False", "true", "false"):
        return text.lower() == "true"
    return text


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--definition", type=Path, default=HERE / "quality.yaml")
    ap.add_argument("--views", default="2,3", help="input view counts to run (comma list)")
    ap.add_argument("--scenes", default="", help="substrings of scene keys to keep (comma list)")
    ap.add_argument("--kinds", default="interpolation,extrapolation")
    ap.add_argument("--ranges", default="tight,loose")
    ap.add_argument("--loose", default="0.7,2.0", help="near and far factors of the loosened range")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    ap.add_argument("--save", type=Path, help="write every rendered target as PNG here")
    ap.add_argument("--json", type=Path, help="write the per-target figures here")
    ap.add_argument("--ssim", action="store_true", help="also SSIM (scikit-image's, as `fadiv bench quality`), a table of its own")
    ap.add_argument("--digits", type=int, default=2, help="decimals of the figures")
    args = ap.parse_args()
    kwargs = {k: parse_value(v) for k, v in (s.split("=", 1) for s in args.set)}
    model = ClassicRenderer(**kwargs)
    doc = yaml.safe_load(args.definition.read_text())
    data = (args.definition.parent / doc["data"]).resolve()
    views_keep = {int(v) for v in args.views.split(",")}
    scene_keep = [s for s in args.scenes.split(",") if s]
    kinds = args.kinds.split(",")
    ranges = args.ranges.split(",")
    loose = tuple(float(x) for x in args.loose.split(","))
    results = []  # (views, scene, kind, range, target, psnr)
    t_all = time.perf_counter()
    for key, spec in doc["scenes"].items():
        if scene_keep and not any(s in key for s in scene_keep):
            continue
        scene = load_scene(data / spec["path"])
        by_name = {v.name: v for v in scene.views}
        by_stem = {Path(v.name).stem: v for v in scene.views}
        near, far = spec["depth_range"]
        for task in spec["tasks"]:
            if len(task["inputs"]) not in views_keep or task["kind"] not in kinds:
                continue
            inputs = [by_name.get(n) or by_stem[n] for n in task["inputs"]]
            targets = [by_name.get(n) or by_stem[n] for n in task["targets"]]
            for rname in ranges:
                n_, f_ = (near, far) if rname == "tight" else (near * loose[0], far * loose[1])
                preds = {}
                render_views(inputs, [t.camera for t in targets], model, near=n_, far=f_,
                             on_frame=lambda i, rgb, masks: preds.__setitem__(i, rgb))
                for i, t in enumerate(targets):
                    p = metrics.psnr(preds[i], t.image())[0]
                    q = metrics.ssim(preds[i], t.image())[0] if args.ssim else None
                    results.append((len(inputs), key, task["kind"], rname, Path(t.name).stem,
                                    "+".join(Path(v.name).stem for v in inputs), p, q))
                    if args.save:
                        import cv2
                        import numpy as np

                        args.save.mkdir(parents=True, exist_ok=True)
                        img = (preds[i].permute(1, 2, 0).numpy()[..., ::-1] * 255 + 0.5).astype(np.uint8)
                        name = f"{key}_{results[-1][5]}_{results[-1][4]}_{rname}.png"
                        cv2.imwrite(str(args.save / name), img)
    seconds = time.perf_counter() - t_all

    def mean(xs):
        return math.fsum(xs) / len(xs) if xs else math.nan

    print(f"classic {model.extra_repr()}")
    for col, label in [(6, "PSNR")] + ([(7, "SSIM")] if args.ssim else []):
        print_table(results, col, label, views_keep, kinds, ranges, 3 if col == 7 else args.digits, mean)
    print(f"{seconds:.0f} s")
    if args.json:
        args.json.write_text(json.dumps({"options": kwargs, "results": results}, indent=1))


def print_table(results, col: int, label: str, views_keep, kinds, ranges, digits: int, mean) -> None:
    """One figure (results' column `col`) per (views, scene, kind) group and the means over scenes."""
    print(f"{label}:")
    f = f"7.{digits}f"
    print(f"{'views':>5} {'scene':<24} {'kind':<14} {'n':>3} " + " ".join(f"{r:>7}" for r in ranges)
          + ("   loose-tight" if len(ranges) == 2 else ""))
    for views in sorted(views_keep):
        keys = list(dict.fromkeys(r[1] for r in results if r[0] == views))
        scene_means = {}
        for key in keys:
            for kind in kinds + ["all"]:
                cells = []
                for rname in ranges:
                    xs = [r[col] for r in results if r[0] == views and r[1] == key and r[3] == rname
                          and (kind == "all" or r[2] == kind)]
                    cells.append(mean(xs))
                    n = len(xs)
                scene_means[(key, kind)] = cells
                if kind != "all" and n:
                    line = f"{views:>5} {key:<24} {kind:<14} {n:>3} " + " ".join(f"{c:{f}}" for c in cells)
                    if len(cells) == 2:
                        line += f"   {cells[1] - cells[0]:+6.{digits}f}"
                    print(line)
        for kind in kinds + ["all"]:
            cells = []
            for j in range(len(ranges)):
                vals = [scene_means[(k, kind)][j] for k in keys if not math.isnan(scene_means[(k, kind)][j])]
                cells.append(mean(vals))
            line = f"{views:>5} {'mean':<24} {kind:<14} {'':>3} " + " ".join(f"{c:{f}}" for c in cells)
            if len(cells) == 2:
                line += f"   {cells[1] - cells[0]:+6.{digits}f}"
            print(line)


if __name__ == "__main__":
    main()
