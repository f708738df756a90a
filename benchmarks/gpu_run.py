"""One GPU session in one command (run by benchmarks/gpu_run.sh): CUDA tests, forward times beside
the paper's Table 5, and a fadiv-19 training run on synthetic scenes for the minutes left.

    OUT=/some/dir benchmarks/gpu_run.sh             # on a CUDA machine (default OUT: ./gpu_out)
    benchmarks/gpu_run.sh --dry-run                 # CPU, tiny variant, tiny sizes, seconds

Stages (each writes its files under OUT and its lines to OUT/summary.md, so a run cut short
still leaves what it did):
1. `pytest -m cuda tests/test_cuda.py` (fp16 / bf16 inference against fp32 for every variant,
   mixed scale, masks) -> OUT/cuda_tests.txt.
2. Forward time of every paper variant at 512x288 and 960x540, fp32 / fp16 / bf16 as
   `fadiv render --device cuda` runs it (`get_model`: BN folded, channels-last, the precision),
   and fp32 of the plain eval network (closest to the paper's "Torch" column), the PSV given:
   the paper's times exclude the plane sweep too. Median of 10 calls after 3 warm-up calls.
   -> OUT/speed.json, OUT/speed.md, beside Table 5 (RTX 3090: Torch fp32, TensorRT fp32 / fp16).
3. `fadiv train` of fadiv-19 on procedural synthetic scenes (rendered with their PSVs by CPU
   data-loader workers, 2 cores left to the main process) until the budget's end, then the
   weights in float16, split into files under 16 MiB (`--checkpoint OUT/fadiv-19-synthetic.safetensors`
   loads them, parts found beside it), a 3-frame render of skimage:motorcycle with its soft masks
   through that checkpoint, and the validation PSNR before / after.

Budget: FADIV_GPU_BUDGET_S seconds in all (default 510: 9 minutes less start-up); the training
gets what stages 1-2 leave, less FADIV_GPU_TAIL_S (default 60) for saving and the render, or
FADIV_GPU_TRAIN_S seconds when set (the dry run: 20 s of training, the other stages unbounded).
Nothing is downloaded; imageio-ffmpeg and matplotlib are not needed (frames only, no plot).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Table 5 of the paper (RTX 3090), ms: Torch fp32, TensorRT fp32, TensorRT fp16 at 288p / 540p
PAPER_TABLE5 = {
    "fadiv-32": {"torch": (28.7, 96.8), "trt32": (27.1, 92.2), "trt16": (12.3, 40.4)},
    "fadiv-32-nosm": {"torch": (27.1, 94.1), "trt32": (25.9, 89.2), "trt16": (11.3, 39.7)},
    "fadiv-19": {"torch": (16.3, 55.2), "trt32": (14.7, 49.3), "trt16": (7.7, 25.3)},
    "fadiv-19-nosm": {"torch": (15.1, 51.5), "trt32": (12.1, 39.8), "trt16": (5.2, 19.3)},
    "fadiv-17-nosm": {"torch": (13.5, 46.3), "trt32": (11.2, 35.8), "trt16": (4.8, 17.4)},
    "fadiv-13-nosm": {"torch": (10.7, 35.8), "trt32": (9.0, 29.7), "trt16": (3.9, 14.0)},
}
FULL = {
    "variants": ["fadiv-32", "fadiv-32-nosm", "fadiv-19", "fadiv-19-nosm", "fadiv-17-nosm", "fadiv-13-nosm",
                 "fadiv-19-3view"],
    "sizes": [(512, 288), (960, 540)],
    "precisions": ["fp32", "fp16", "bf16"],
    "device": "cuda",
    "train_variant": "fadiv-19",
    "train_size": (256, 144),
    "train_batch": 8,
    "workers": max(1, (os.cpu_count() or 4) - 2),
    "val_scenes": 16,
    "split_bytes": 16 * 2**20 - 2**16,  # under 16 MiB with room for the JSON header
    "warmup": 3,
    "runs": 10,
}
DRY = {
    "variants": ["fadiv-test-tiny", "fadiv-test-tiny-nosm"],
    "sizes": [(64, 48), (96, 64)],
    "precisions": ["fp32"],
    "device": "cpu",
    "train_variant": "fadiv-test-tiny",
    "train_size": (64, 48),
    "train_batch": 2,
    "workers": 0,
    "val_scenes": 2,
    "split_bytes": 40_000,  # the tiny net's 68 kB of fp16 weights: exercises the split into parts
    "warmup": 1,
    "runs": 2,
}


class Run:
    def __init__(self, out: Path, budget_s: float, dry: bool):
        self.out, self.t0, self.budget, self.dry = out, time.time(), budget_s, dry
        self.summary = out / "summary.md"
        self.results: dict = {"dry_run": dry, "stages": {}}

    def left(self) -> float:
        return self.budget - (time.time() - self.t0)

    def note(self, line: str = "") -> None:
        print(line, flush=True)
        with open(self.summary, "a") as f:
            f.write(line + "\n")

    def save(self) -> None:
        self.results["elapsed_s"] = round(time.time() - self.t0, 1)
        tmp = self.out / "results.json.tmp"
        tmp.write_text(json.dumps(self.results, indent=1))
        os.replace(tmp, self.out / "results.json")


def env_stage(run: Run) -> None:
    import torch

    info = {"torch": torch.__version__, "cuda": torch.version.cuda, "cuda_available": torch.cuda.is_available(),
            "device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu",
            "cpu_count": os.cpu_count(), "python": sys.version.split()[0]}
    for mod in ("imageio_ffmpeg", "matplotlib", "onnxruntime"):
        try:
            __import__(mod)
            info[mod] = True
        except ImportError:
            info[mod] = False
    run.results["env"] = info
    run.note(f"# GPU run {'(dry run on CPU)' if run.dry else ''}\n")
    run.note(f"device: {info['device']}; torch {info['torch']} (CUDA {info['cuda']}); {info['cpu_count']} CPUs; "
             f"imageio-ffmpeg {'present' if info['imageio_ffmpeg'] else 'absent'}")


def tests_stage(run: Run, timeout_s: float) -> None:
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "cuda", "-p", "no:cacheprovider", "tests/test_cuda.py"]
    t = time.time()
    try:
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=max(timeout_s, 10))
        text, rc = p.stdout + p.stderr, p.returncode
    except subprocess.TimeoutExpired as e:
        text, rc = f"{e.stdout or ''}{e.stderr or ''}\n(timed out after {timeout_s:.0f} s)", 124
    (run.out / "cuda_tests.txt").write_text(text)
    last = [ln for ln in text.strip().splitlines() if ln.strip()][-1:] or ["(no output)"]
    run.results["stages"]["cuda_tests"] = {"rc": rc, "seconds": round(time.time() - t, 1), "last_line": last[0]}
    run.note(f"\n## 1. CUDA tests (pytest -m cuda tests/test_cuda.py): exit {rc}, {time.time() - t:.0f} s\n")
    run.note(f"    {last[0]}")


def _median_ms(fn, warmup: int, runs: int, sync) -> float:
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - t) * 1000)
    return statistics.median(times)


def speed_stage(run: Run, cfg: dict, deadline: float) -> None:
    import torch

    from fadiv_cli.models import get_model
    from fadiv_cli.models.registry import get_variant

    dev = cfg["device"]
    sync = torch.cuda.synchronize if dev == "cuda" else (lambda: None)
    if dev == "cuda":
        torch.backends.cudnn.benchmark = True
    rows, skipped = [], []
    for name in cfg["variants"]:
        spec = get_variant(name)
        for prec in ["plain-fp32", *cfg["precisions"]]:
            if time.time() > deadline:
                skipped.append(f"{name} {prec}")
                continue
            try:
                torch.manual_seed(0)
                if prec == "plain-fp32":
                    model = spec.build().to(dev).eval()
                else:
                    model = get_model(name, allow_untrained=True, precision=prec, device=dev)
                for W, H in cfg["sizes"]:
                    psv = torch.rand(1, spec.num_views, spec.num_planes, 3, H, W, device=dev)
                    valid = torch.ones(1, spec.num_views, spec.num_planes, 1, H, W, device=dev)

                    def call():
                        with torch.inference_mode():
                            return model(psv, valid)

                    ms = _median_ms(call, cfg["warmup"], cfg["runs"], sync)
                    rows.append({"variant": name, "precision": prec, "width": W, "height": H, "ms": round(ms, 2)})
                del model
                if dev == "cuda":
                    torch.cuda.empty_cache()
            except Exception as e:  # one failing configuration must not end the run
                rows.append({"variant": name, "precision": prec, "error": f"{type(e).__name__}: {e}"[:300]})
    (run.out / "speed.json").write_text(json.dumps(rows, indent=1))
    run.results["stages"]["speed"] = {"rows": rows, "skipped": skipped}
    run.note(f"\n## 2. Forward time, ms (median of {cfg['runs']}; PSV given, batch 1; {run.results['env']['device']})\n")
    sizes = cfg["sizes"]
    precs = ["plain-fp32", *cfg["precisions"]]
    head = ["variant"] + [f"{p} {w}x{h}" for p in precs for w, h in sizes]
    head += ["paper Torch 288p / 540p", "paper TRT-32", "paper TRT-16"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in cfg["variants"]:
        cells = [name]
        for p in precs:
            for w, h in sizes:
                r = next((r for r in rows if r["variant"] == name and r["precision"] == p
                          and r.get("width") == w and r.get("height") == h), None)
                e = next((r for r in rows if r["variant"] == name and r["precision"] == p and "error" in r), None)
                cells.append(f"{r['ms']:.1f}" if r else ("error" if e else "-"))
        paper = PAPER_TABLE5.get(name)
        for k in ("torch", "trt32", "trt16"):
            cells.append(f"{paper[k][0]} / {paper[k][1]}" if paper else "-")
        lines.append("| " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    (run.out / "speed.md").write_text(table + "\n")
    run.note(table)
    run.note("\nplain-fp32: the eval-mode network as built; fp32/fp16/bf16: as `fadiv render` runs it (BN folded, "
             "packed gating, channels-last; fp16 autocast, bf16 weights). Paper: RTX 3090, Torch fp32 and TensorRT.")
    for r in rows:
        if "error" in r:
            run.note(f"- {r['variant']} {r['precision']}: {r['error']}")
    if skipped:
        run.note(f"- not timed (time budget): {', '.join(skipped)}")


def _val_psnr(log: Path) -> list[tuple[int, float]]:
    out = []
    if log.exists():
        for line in log.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            if r.get("event") == "val":
                out.append((int(r["step"]), float(r["val_psnr"])))
    return out


def train_stage(run: Run, cfg: dict, train_s: float, tail_s: float) -> None:
    import torch

    from fadiv_cli.checkpoint import checkpoint_files, save_checkpoint
    from fadiv_cli.models.loading import build_from_checkpoint

    name = cfg["train_variant"]
    W, H = cfg["train_size"]
    run_dir = run.out / "train"
    run.note(f"\n## 3. Training {name} on synthetic scenes, {W}x{H}, batch {cfg['train_batch']}, "
             f"{train_s / 60:.1f} min\n")
    if train_s < 3:
        run.note("- skipped: less than 3 s left")
        run.results["stages"]["train"] = {"skipped": True}
        return
    cmd = [sys.executable, "-m", "fadiv_cli", "train", "-o", str(run_dir), "--variant", name,
           "--width", str(W), "--height", str(H), "--batch-size", str(cfg["train_batch"]),
           "--iterations", "100000000", "--max-hours", f"{train_s / 3600:.6f}", "--workers", str(cfg["workers"]),
           "--device", cfg["device"], "--val-scenes", str(cfg["val_scenes"]), "--val-every", "100000000",
           "--checkpoint-every", "100000000", "--seed", "0"]
    t = time.time()
    with open(run.out / "train_stdout.txt", "w") as log:
        try:
            p = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, timeout=train_s + tail_s)
            rc = p.returncode
        except subprocess.TimeoutExpired:
            rc = 124
    vals = _val_psnr(run_dir / "log.jsonl")
    res = {"rc": rc, "seconds": round(time.time() - t, 1), "val_psnr": vals, "command": " ".join(cmd[1:])}
    run.results["stages"]["train"] = res
    run.note(f"- `fadiv train` exit {rc} after {time.time() - t:.0f} s (log: train/log.jsonl, train_stdout.txt)")
    if vals:
        run.note(f"- validation PSNR on {cfg['val_scenes']} held-out synthetic scenes: step {vals[0][0]}: "
                 f"{vals[0][1]:.2f} dB -> step {vals[-1][0]}: {vals[-1][1]:.2f} dB")
    last = run_dir / "checkpoints" / "last.safetensors"
    if not last.exists():
        run.note("- no checkpoint written")
        return
    net = build_from_checkpoint(last)
    out = run.out / f"{name}-synthetic.safetensors"
    save_checkpoint(out, net, name, config=net.config, step=int(net.checkpoint_meta.get("step", 0)),
                            extra={"trained_by": "benchmarks/gpu_run.py", "train": res},
                            weights_dtype=torch.float16, max_file_bytes=cfg["split_bytes"])
    sizes = {f.name: f.stat().st_size for f in checkpoint_files(out)}
    res["checkpoint_files"] = sizes
    if not run.dry:
        last.unlink()  # the fp32 + optimizer state is over the size limit of what comes back
    run.note(f"- weights (fp16): {', '.join(f'{k} ({v / 2**20:.2f} MiB)' for k, v in sizes.items())}; "
             f"load with `--model {name} --checkpoint {out.name}` (parts beside it)")
    render_dir = run.out / "render"
    cmd = [sys.executable, "-m", "fadiv_cli", "render", "skimage:motorcycle", "--model", name,
           "--checkpoint", str(out), "-o", str(render_dir) + "/", "-n", "3", "--scale", "0.25" if run.dry else "1",
           "--masks", str(run.out / "render_masks"), "--device", cfg["device"], "--overwrite"]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=max(tail_s, 30))
    frames = sorted(p.name for p in render_dir.glob("*.png")) if render_dir.exists() else []
    res["render"] = {"rc": p.returncode, "frames": frames, "stderr_tail": p.stderr[-600:]}
    run.note(f"- render through the checkpoint: exit {p.returncode}, {len(frames)} frames in render/ "
             f"(soft masks in render_masks/)" + ("" if p.returncode == 0 else f": {p.stderr.strip()[-300:]}"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dry-run", action="store_true", help="CPU, tiny variant and sizes, seconds of training")
    ap.add_argument("--out", default=os.environ.get("OUT") or str(ROOT / "gpu_out"))
    args = ap.parse_args(argv)
    cfg = DRY if args.dry_run else FULL
    budget = float(os.environ.get("FADIV_GPU_BUDGET_S", 510))
    tail = float(os.environ.get("FADIV_GPU_TAIL_S", 60))
    if args.dry_run:
        os.environ.setdefault("FADIV_GPU_TRAIN_S", "20")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text("")
    run = Run(out, budget, args.dry_run)
    env_stage(run)
    if not args.dry_run and not run.results["env"]["cuda_available"]:
        run.note("no CUDA device: run with --dry-run on a CPU machine")
        run.save()
        return 2
    try:
        tests_stage(run, timeout_s=120.0 if args.dry_run else min(120.0, 0.25 * run.left()))
        run.save()
        speed_stage(run, cfg, deadline=time.time() + (120.0 if args.dry_run else min(150.0, 0.3 * run.left())))
        run.save()
        train_s = float(os.environ.get("FADIV_GPU_TRAIN_S", 0)) or (run.left() - tail)
        train_stage(run, cfg, train_s=train_s, tail_s=tail)
    finally:
        run.save()
        run.note(f"\ntotal {time.time() - run.t0:.0f} s; results.json, summary.md in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
