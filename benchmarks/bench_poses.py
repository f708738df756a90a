"""`fadiv poses` on real photos with their poses removed: held-out PSNR with the estimated poses
against the dataset's own poses, and seconds per run.

For each case three photos are posed together (the two inputs and the held-out view, so that the
held-out view has a pose in the estimated world), then `fadiv eval` renders the held-out view from
the two inputs in the estimated scene and in the dataset's scene (same model, same options).
Prints one line per case; needs pycolmap (the `sfm` extra) and ../shared/data.

    python benchmarks/bench_poses.py [--data ../shared/data] [--model classic]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = [  # (name, dataset scene folder, photos folder, inputs, held-out)
    ("temple 16/17/18", "middlebury_temple_ring", "images", ("templeR0016", "templeR0018"), "templeR0017"),
    ("fern 3/4/5", "llff_fern", "images_8", ("image003", "image005"), "image004"),
    ("temple 16+18 (two-view)", "middlebury_temple_ring", "images", ("templeR0016", "templeR0018"), None),
]


def fadiv(*args) -> dict:
    r = subprocess.run([sys.executable, "-m", "fadiv_cli", *map(str, args), "--json"], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"fadiv {' '.join(map(str, args))} failed: {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout)


def psnr(scene, inputs, target, model, near_far=None) -> float:
    extra = ["--near", near_far[0], "--far", near_far[1]] if near_far else []
    out = fadiv("eval", scene, "--inputs", ",".join(inputs), "--targets", target, "--model", model, *extra)
    return float(out["targets"][0]["psnr"])


def baseline(scene, a, b) -> float:
    from fadiv_cli.scenes import load_scene

    views = {v.name: v.camera for v in load_scene(Path(scene)).views}
    return float((views[a].center - views[b].center).norm())


def mapped_range(est_scene, data_scene, inputs, depth_range):
    """The estimated scene's depth range in the dataset's units (scaled by the ratio of the inputs' baselines)."""
    k = baseline(data_scene, *inputs) / baseline(est_scene, *inputs)
    return depth_range[0] * k, depth_range[1] * k


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--model", default="classic")
    a = ap.parse_args()
    data = Path(a.data)
    print(f"{'case':26s} {'method':22s} {'focal (prior)':>16s} {'err px':>7s} {'seconds':>8s} "
          f"{'PSNR est.':>9s} {'PSNR data':>9s} {'same range':>10s}")
    for name, folder, photos, inputs, held in CASES:
        names = list(inputs) + ([held] if held else [])
        files = [next((data / folder / photos).glob(f"{n}.*")) for n in names]
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            r = fadiv("poses", *files, "-o", Path(tmp) / "scene")
            sec = time.perf_counter() - t0
            est = psnr(Path(tmp) / "scene", inputs, held, a.model) if held else float("nan")
            same = mapped_range(Path(tmp) / "scene", data / folder, inputs, r["depth_range"]) if held else None
        ref = psnr(data / folder, inputs, held, a.model) if held else float("nan")
        ref_same = psnr(data / folder, inputs, held, a.model, same) if held else float("nan")
        print(f"{name:26s} {r['method']:22s} {r['focal']:7.1f} ({r['focal_prior']:6.1f}) "
              f"{r['reprojection_error']:7.2f} {sec:8.1f} {est:9.2f} {ref:9.2f} {ref_same:10.2f}")


if __name__ == "__main__":
    main()
