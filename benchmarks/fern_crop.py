"""A before/after crop of a classic frame: fern image011 from image010 + image012, this tree's
renderer against another tree's, beside the photo (docs/classic.md).

Each tree renders the frame in a process of its own (`fadiv eval ... --save`, the classic renderer
at its defaults); the crops are set side by side (other tree, this tree, photo), enlarged `--zoom`
times (nearest), with the PSNR / SSIM of each whole frame printed.

    PYTHONPATH=. .venv/bin/python benchmarks/fern_crop.py --against /work/wt/base --out docs/classic_fern_image011_crop.jpg
        [--box X,Y,W,H] [--zoom 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
DATA = HERE.parents[2] / "shared" / "data"


def render(tree: Path, scene: Path, out: Path) -> dict:
    """The frame as tree's `fadiv eval --save` writes it (PNG) and its figures."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-c", "from fadiv_cli.cli import main; main()", "eval", str(scene),
           "--inputs", "image010.png,image012.png", "--targets", "image011.png", "--save", str(out), "--json"]
    r = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"fadiv eval in {tree} failed ({r.returncode}):\n{r.stderr}")
    return json.loads(r.stdout)


def main() -> None:
    import cv2

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", type=Path, required=True, help="the other tree (e.g. a worktree of an older commit)")
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("FADIV_SHARED_DATA", DATA)))
    ap.add_argument("--out", type=Path, required=True, help="the side-by-side image (.jpg or .png)")
    ap.add_argument("--box", default="0,120,200,150", help="crop X,Y,W,H in pixels of the 504x378 frame")
    ap.add_argument("--zoom", type=int, default=2)
    args = ap.parse_args()
    x, y, w, h = (int(v) for v in args.box.split(","))
    scene = args.data / "llff_fern"
    crops = []
    with tempfile.TemporaryDirectory() as d:
        for name, tree in ((str(args.against), args.against.resolve()), ("this tree", HERE.parents[1])):
            out = Path(d) / name.replace("/", "_")
            res = render(tree, scene, out)
            pngs = [out / "image011.png"]
            if not pngs[0].exists():
                raise SystemExit(f"{name}: fadiv eval --save wrote no frame of image011 under {out}")
            saved = cv2.imread(str(pngs[0]))  # the frame, the photo and the error, side by side
            width = saved.shape[1] // 3
            img, photo = saved[:, :width], saved[:, width : 2 * width]
            if x + w > width or y + h > img.shape[0]:
                raise SystemExit(f"--box {args.box} is outside the {width}x{img.shape[0]} frame")
            t = res["targets"][0]
            print(f"{name}: PSNR {t['psnr']:.3f}, SSIM {t['ssim']:.4f}")
            crops.append(img[y:y + h, x:x + w])
    crops.append(photo[y:y + h, x:x + w])  # the photo as fadiv eval compared with it
    gap = np.full((h, 4, 3), 255, np.uint8)
    row = np.concatenate([crops[0], gap, crops[1], gap, crops[2]], axis=1)
    row = cv2.resize(row, None, fx=args.zoom, fy=args.zoom, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(args.out), row, [cv2.IMWRITE_JPEG_QUALITY, 92])
    print(f"wrote {args.out} ({row.shape[1]}x{row.shape[0]}): {args.against}, this tree, photo")


if __name__ == "__main__":
    main()
