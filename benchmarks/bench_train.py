"""A trained model against the classic renderer on held-out real views of ../shared/data, and data speed.

    .venv/bin/python benchmarks/bench_train.py quality [--checkpoint RUN/checkpoints/last.pt | --bundled]
        [--quick] [--scale 1.0] [--known-range] [--json OUT.json]
    .venv/bin/python benchmarks/bench_train.py data [--width 128 --height 96 --n 40]

`quality`: for each task (the held-out views of benchmarks/bench_classic.py: temple, fern, cones,
tsukuba; interpolation and extrapolation) the inputs are swept into the target camera, over the
depth range estimated from the inputs (`fadiv_cli.depth_range`) unless --known-range, and rendered
by `--model classic` and by the trained network; PSNR on [0, 1] RGB over the full frame. The network
gets a PSV with its own number of planes, classic with its own. Prints per task, per scene and the
mean over tasks (the criterion of the default model: trained mean minus classic mean).

`data`: synthetic training samples per second (render + PSV) on one thread.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

T, F, C, S = "templeR00", "image0", "im", "scene1.row3.col"
# the same held-out views as benchmarks/bench_classic.py
SCENES = {
    "temple": ("middlebury_temple_ring/cameras.txt", (0.48, 0.67), [
        ([T + "13", T + "15"], [T + "14"], "interp"), ([T + "17", T + "19"], [T + "18"], "interp"),
        ([T + "21", T + "23"], [T + "22"], "interp"), ([T + "13", T + "14"], [T + "15"], "extrap"),
        ([T + "20", T + "21"], [T + "19"], "extrap"), ([T + "28", T + "29"], [T + "30"], "extrap")]),
    "fern": ("llff_fern/cameras.txt", (16.0, 100.0), [
        ([F + "00", F + "02"], [F + "01"], "interp"), ([F + "06", F + "08"], [F + "07"], "interp"),
        ([F + "11", F + "13"], [F + "12"], "interp"), ([F + "00", F + "01"], [F + "02"], "extrap"),
        ([F + "07", F + "08"], [F + "09"], "extrap"), ([F + "12", F + "13"], [F + "14"], "extrap")]),
    "cones": ("middlebury2003_cones/cameras_pseudo.txt", (30.0, 400.0), [
        ([C + "2", C + "6"], [C + "4"], "interp"), ([C + "2", C + "4"], [C + "6"], "extrap"),
        ([C + "4", C + "6"], [C + "2"], "extrap")]),
    "tsukuba": ("tsukuba_row3/cameras_pseudo.txt", (25.0, 100.0), [
        ([S + "1", S + "3"], [S + "2"], "interp"), ([S + "3", S + "5"], [S + "4"], "interp"),
        ([S + "1", S + "5"], [S + "3"], "interp"), ([S + "1", S + "2"], [S + "3"], "extrap"),
        ([S + "4", S + "5"], [S + "3"], "extrap"), ([S + "2", S + "3"], [S + "4"], "extrap")]),
}
QUICK = {"temple": [0, 3], "fern": [0, 3], "cones": [0, 1], "tsukuba": [0, 3]}


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    mse = float(((a.clamp(0, 1) - b) ** 2).mean())
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def load_net(checkpoint: Path | None, bundled: bool, variant: str):
    from fadiv_cli.models.registry import get_variant

    if bundled:
        from fadiv_cli.models import get_model

        return get_model(variant, precision="fp32")
    model = get_variant(variant).build().eval()
    if checkpoint is not None:
        from fadiv_cli.train import load_state

        model.load_state_dict(load_state(checkpoint)["model"])
    return model


def quality(args) -> None:
    from fadiv_cli.depth_range import estimate_depth_range
    from fadiv_cli.models.classic import ClassicRenderer
    from fadiv_cli.psv import plane_depths, plane_sweep
    from fadiv_cli.scenes.middlebury import load_middlebury

    torch.set_num_threads(args.threads)
    net = load_net(args.checkpoint, args.bundled, args.variant) if not args.classic_only else None
    classic = ClassicRenderer()
    cache = {}
    if args.classic_cache is not None and args.classic_cache.is_file():
        cache = json.loads(args.classic_cache.read_text())
    rows = []
    print(f"{'scene':8s} {'kind':6s} {'target':18s} {'classic':>7s} {'net':>7s} {'diff':>6s}")
    for key in args.scenes:
        path, known, tasks = SCENES[key]
        scene = load_middlebury(args.data / path)
        by_name = {v.name: v for v in scene.views}
        for ti, (inputs, targets, kind) in enumerate(tasks):
            if args.quick and ti not in QUICK[key]:
                continue
            views = [by_name[n] for n in inputs]
            if len(views) != (net.num_views if net is not None else 2):
                continue
            near, far = known if args.known_range else estimate_depth_range(views)[:2]
            W0, H0 = views[0].camera.width, views[0].camera.height
            W, H = round(W0 * args.scale), round(H0 * args.scale)
            cams = [v.camera.scaled(W, H) for v in views]
            images = torch.nn.functional.interpolate(torch.stack([v.image() for v in views]), size=(H, W),
                                                     mode="area") if args.scale != 1 else torch.stack(
                [v.image() for v in views])
            for tname in targets:
                tv = by_name[tname]
                tcam = tv.camera.scaled(W, H)
                gt = tv.image()
                if args.scale != 1:
                    gt = torch.nn.functional.interpolate(gt[None], size=(H, W), mode="area")[0]
                res = {}
                key_c = f"{key}|{','.join(inputs)}|{tname}|{args.known_range}|{args.scale}|{classic!r}"
                todo = [("net", net)] if net is not None else []
                if key_c in cache:
                    res["classic"] = cache[key_c]
                else:
                    todo.insert(0, ("classic", classic))
                for label, model in todo:
                    psv = plane_sweep(images, cams, [tcam], plane_depths(near, far, model.num_planes))
                    with torch.no_grad():
                        res[label] = psnr(model(psv.volume, psv.valid)["rgb"][0], gt)
                    del psv
                cache[key_c] = res["classic"]
                if args.classic_cache is not None:
                    args.classic_cache.write_text(json.dumps(cache, indent=1))
                res.setdefault("net", float("nan"))
                rows.append({"scene": key, "kind": kind, "inputs": inputs, "target": tname, **res})
                print(f"{key:8s} {kind:6s} {tname:18s} {res['classic']:7.2f} {res['net']:7.2f} "
                      f"{res['net'] - res['classic']:+6.2f}", flush=True)
    print()
    for key in args.scenes:
        sel = [r for r in rows if r["scene"] == key]
        if sel:
            c = sum(r["classic"] for r in sel) / len(sel)
            n = sum(r["net"] for r in sel) / len(sel)
            print(f"{key:8s} n={len(sel):2d} classic {c:6.2f}  net {n:6.2f}  diff {n - c:+5.2f}")
    c = sum(r["classic"] for r in rows) / len(rows)
    n = sum(r["net"] for r in rows) / len(rows)
    print(f"ALL      n={len(rows):2d} classic {c:6.2f}  net {n:6.2f}  diff {n - c:+5.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "classic_mean": c, "net_mean": n}, indent=1))


def data_speed(args) -> None:
    from fadiv_cli.psv import plane_depths, plane_sweep
    from fadiv_cli.synthetic import SynthConfig, make_sample

    torch.set_num_threads(1)
    cfg = SynthConfig(width=args.width, height=args.height)
    times = []
    for rep in range(3):
        t0 = time.perf_counter()
        for i in range(args.n):
            s = make_sample(rep * 100000 + i, cfg)
            plane_sweep(s.images, s.sources, [s.target], plane_depths(*s.depth_range, args.planes))
        times.append(args.n / (time.perf_counter() - t0))
    times.sort()
    print(f"synthetic samples/s at {args.width}x{args.height} incl. {args.planes}-plane PSV, 1 thread: "
          f"median {times[1]:.1f} (runs: {', '.join(f'{t:.1f}' for t in times)})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    q = sub.add_parser("quality")
    q.add_argument("--data", type=Path, default=DATA)
    q.add_argument("--checkpoint", type=Path, default=None)
    q.add_argument("--bundled", action="store_true", help="the bundled weights of --variant")
    q.add_argument("--variant", default="fadiv-default")
    q.add_argument("--quick", action="store_true")
    q.add_argument("--known-range", action="store_true")
    q.add_argument("--scale", type=float, default=1.0)
    q.add_argument("--threads", type=int, default=1)
    q.add_argument("--scenes", nargs="+", default=list(SCENES))
    q.add_argument("--json", type=Path, default=None)
    q.add_argument("--classic-cache", type=Path, default=None,
                   help="JSON file of classic PSNRs per task: reused when present, written otherwise")
    q.add_argument("--classic-only", action="store_true", help="only the classic renderer (e.g. to fill the cache)")
    d = sub.add_parser("data")
    d.add_argument("--width", type=int, default=128)
    d.add_argument("--height", type=int, default=96)
    d.add_argument("--n", type=int, default=40)
    d.add_argument("--planes", type=int, default=96)
    args = ap.parse_args()
    if args.cmd == "quality":
        if not args.data.is_dir():
            raise SystemExit(f"no data folder at {args.data}: pass --data")
        quality(args)
    else:
        data_speed(args)


if __name__ == "__main__":
    main()
