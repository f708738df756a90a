"""A trained model against the classic renderer on held-out real views of ../shared/data, and data speed.

    .venv/bin/python benchmarks/bench_train.py quality [--checkpoint RUN/checkpoints/last.pt | --bundled]
        [--quick] [--scale 1.0] [--known-range] [--json OUT.json]
    .venv/bin/python benchmarks/bench_train.py data [--width 128 --height 96 --n 40]

`quality`: for each two-view task of benchmarks/quality.yaml (temple, fern, cones, tsukuba;
interpolation and extrapolation) the inputs are swept into the target camera, over the
depth range estimated from the inputs (`fadiv_cli.depth_range`) unless --known-range (the
definition's), and rendered by `--model classic` and by the trained network; PSNR by
`fadiv_cli.metrics.psnr` over the full frame. The network
gets a PSV with its own number of planes, classic with its own. Prints per task, per scene and the
mean over tasks (the criterion of the default model: trained mean minus classic mean).

`data`: synthetic training samples per second (render + PSV) on one thread.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

DEFINITION = Path(__file__).resolve().parent / "quality.yaml"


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
    from fadiv_cli.evaluation.definition import load_definition, quick_tasks
    from fadiv_cli.evaluation.targets import find_views
    from fadiv_cli.metrics import psnr
    from fadiv_cli.models.classic import ClassicRenderer
    from fadiv_cli.psv import plane_depths, plane_sweep
    from fadiv_cli.scenes import load_scene

    torch.set_num_threads(args.threads)
    definition = load_definition(args.definition, args.data)
    net = load_net(args.checkpoint, args.bundled, args.variant) if not args.classic_only else None
    classic = ClassicRenderer()
    cache = {}
    if args.classic_cache is not None and args.classic_cache.is_file():
        cache = json.loads(args.classic_cache.read_text())
    rows = []
    print(f"{'scene':8s} {'kind':6s} {'target':18s} {'classic':>7s} {'net':>7s} {'diff':>6s}")
    scenes = [sc for sc in definition.scenes if args.scenes is None or sc.key in args.scenes]
    for spec in scenes:
        scene = load_scene(spec.path)
        for task in quick_tasks(spec.tasks) if args.quick else spec.tasks:
            views = find_views(scene, task.inputs, "input")
            if len(views) != (net.num_views if net is not None else 2):
                continue
            near, far = spec.depth_range if args.known_range else estimate_depth_range(views)[:2]
            W0, H0 = views[0].camera.width, views[0].camera.height
            W, H = round(W0 * args.scale), round(H0 * args.scale)
            cams = [v.camera.scaled(W, H) for v in views]
            images = torch.stack([v.image() for v in views])
            if args.scale != 1:
                images = torch.nn.functional.interpolate(images, size=(H, W), mode="area")
            for tv in find_views(scene, task.targets, "target"):
                tcam = tv.camera.scaled(W, H)
                gt = tv.image()
                if args.scale != 1:
                    gt = torch.nn.functional.interpolate(gt[None], size=(H, W), mode="area")[0]
                res = {}
                key_c = f"{spec.key}|{','.join(task.inputs)}|{tv.name}|{args.known_range}|{args.scale}|{classic!r}"
                todo = [("net", net)] if net is not None else []
                if key_c in cache:
                    res["classic"] = cache[key_c]
                else:
                    todo.insert(0, ("classic", classic))
                for label, model in todo:
                    psv = plane_sweep(images, cams, [tcam], plane_depths(near, far, model.num_planes))
                    with torch.no_grad():
                        res[label] = psnr(model(psv.volume, psv.valid)["rgb"][0].clamp(0, 1), gt)[0]
                    del psv
                cache[key_c] = res["classic"]
                if args.classic_cache is not None:
                    args.classic_cache.write_text(json.dumps(cache, indent=1))
                res.setdefault("net", float("nan"))
                rows.append({"scene": spec.key, "kind": task.kind, "inputs": task.inputs, "target": tv.name, **res})
                print(f"{spec.key[:8]:8s} {task.kind[:6]:6s} {tv.name:18s} {res['classic']:7.2f} {res['net']:7.2f} "
                      f"{res['net'] - res['classic']:+6.2f}", flush=True)
    print()
    for spec in scenes:
        sel = [r for r in rows if r["scene"] == spec.key]
        if sel:
            c = sum(r["classic"] for r in sel) / len(sel)
            n = sum(r["net"] for r in sel) / len(sel)
            print(f"{spec.key[:8]:8s} n={len(sel):2d} classic {c:6.2f}  net {n:6.2f}  diff {n - c:+5.2f}")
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
    q.add_argument("--definition", type=Path, default=DEFINITION)
    q.add_argument("--data", type=Path, default=None, help="scene folder (default: the definition's)")
    q.add_argument("--checkpoint", type=Path, default=None)
    q.add_argument("--bundled", action="store_true", help="the bundled weights of --variant")
    q.add_argument("--variant", default="fadiv-default")
    q.add_argument("--quick", action="store_true")
    q.add_argument("--known-range", action="store_true")
    q.add_argument("--scale", type=float, default=1.0)
    q.add_argument("--threads", type=int, default=1)
    q.add_argument("--scenes", nargs="+", default=None, help="scene keys of the definition (default: all)")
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
        quality(args)
    else:
        data_speed(args)


if __name__ == "__main__":
    main()
