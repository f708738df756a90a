"""The learning path end to end on the CPU: synthetic RealEstate10k -> triplets -> preset training -> eval.

    .venv/bin/python benchmarks/bench_e2e_cpu.py [--minutes 14] [--variant fadiv-19] [--out out/e2e_cpu]
    make bench-e2e-cpu [MINUTES=14]

Every stage is a `fadiv` command (run as `python -m fadiv_cli`, the repository's package):
1. `fadiv synth OUT/data --format re10k`: --train-scenes + --test-scenes sequences of --frames frames
   (camera .txt files + frame folders, in OUT/data/train and OUT/data/test), at the training size.
2. `fadiv triplets OUT/data/test`: --triplets triplets per task (interpolation and extrapolation,
   the paper's gaps, seed 0) into OUT/triplets.txt.
3. `fadiv train --preset paper-interp --re10k OUT/data/train --allow-ssim-loss` with the variant,
   size (64x36), batch (4), learning rate (1e-3: a few hundred steps, not the preset's 300k at 1e-4)
   and time overridden; everything else is the preset's: RealEstate10k only, interpolation
   triplets, Adam betas (0.4, 0.9), 20 % of the training sequences held out for validation, the
   best validation checkpoint kept (here from step 0 on), for --minutes of wall time; and the same
   command with --iterations 0: the untrained network (the trained run's initial weights, same seed).
4. `fadiv eval OUT/data/test --triplets OUT/triplets.txt --json` for the trained network
   (checkpoints/best.safetensors), the untrained one, `--model classic` and `--model nearest` (the
   closest source frame, unwarped: what a network that only copies an input would score).

Prints PSNR / SSIM per task for the four, the steps trained and the validation PSNR along the
run; writes OUT/results.json. The point is that training and evaluation agree end to end (the
same data, units and planes), not that a few CPU minutes beat the classic renderer. Timings on a
shared machine are noisy: say so when quoting them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def fadiv(args: list[str], log: Path, capture: bool = False) -> str:
    """Run `python -m fadiv_cli ARGS` from the repository root; its stderr goes to `log`."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with open(log, "a") as err:
        err.write("$ fadiv " + " ".join(args) + "\n")
        err.flush()
        r = subprocess.run([sys.executable, "-m", "fadiv_cli", *args], cwd=ROOT, env=env, stderr=err,
                           stdout=subprocess.PIPE if capture else err, text=True)
    if r.returncode != 0:
        sys.exit(f"fadiv {' '.join(args[:2])} failed (exit {r.returncode}); see {log}")
    return r.stdout if capture else ""


def eval_json(out: Path, log: Path, model_args: list[str]) -> dict:
    text = fadiv(["eval", str(out / "data" / "test"), "--triplets", str(out / "triplets.txt"), "--json",
                  *model_args], log, capture=True)
    return json.loads(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "e2e_cpu")
    ap.add_argument("--minutes", type=float, default=14.0, help="training wall time")
    ap.add_argument("--variant", default="fadiv-19")
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--height", type=int, default=36)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--lr", type=float, default=1e-3,
                    help="Adam learning rate (the preset's 1e-4 is for 300k steps; 0: the preset's)")
    ap.add_argument("--train-scenes", type=int, default=40)
    ap.add_argument("--test-scenes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--sweep", type=float, nargs=2, default=(2.0, 7.0),
                    help="near-far disparity (px at the training size) between frames 10 apart")
    ap.add_argument("--triplets", type=int, default=24, help="test triplets per task")
    ap.add_argument("--val-scenes", type=int, default=8)
    ap.add_argument("--val-every", type=int, default=25)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--keep", action="store_true", help="reuse OUT/data and OUT/triplets.txt if present")
    ap.add_argument("--resume", action="store_true",
                    help="continue OUT/trained for --minutes more (`fadiv train --resume auto`; implies --keep)")
    args = ap.parse_args()

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    args.keep = args.keep or args.resume
    log = out / "log.txt"
    t0 = time.time()
    data = out / "data"
    if not (args.keep and (data / "test").is_dir()):
        fadiv(["synth", str(data), "--format", "re10k", "--scenes", str(args.train_scenes + args.test_scenes),
               "--test-scenes", str(args.test_scenes), "--views", str(args.frames), "--width", str(args.width),
               "--height", str(args.height), "--sweep", str(args.sweep[0]), str(args.sweep[1]), "--overwrite"], log)
    t_synth = time.time() - t0
    if not (args.keep and (out / "triplets.txt").is_file()):
        fadiv(["triplets", str(data / "test"), "-o", str(out / "triplets.txt"), "--count", str(args.triplets),
               "--seed", "0"], log)
    common = ["train", "--preset", "paper-interp", "--re10k", str(data / "train"), "--allow-ssim-loss",
              "--variant", args.variant, "--width", str(args.width), "--height", str(args.height),
              "--batch-size", str(args.batch_size), "--val-scenes", str(args.val_scenes),
              "--threads", str(args.threads), "--seed", "0"] + (["--lr", str(args.lr)] if args.lr else [])
    resume = args.resume and (out / "trained" / "checkpoints" / "last.safetensors").is_file()
    if not resume:
        for run in ("untrained", "trained"):
            if (out / run).exists():
                import shutil

                shutil.rmtree(out / run)
        fadiv(common + ["--iterations", "0", "-o", str(out / "untrained")], log)
    t1 = time.time()
    fadiv(common + ["--iterations", "1000000", "--max-hours", str(args.minutes / 60), "--best-from-step", "0",
                    "--val-every", str(args.val_every), "--checkpoint-every", str(args.val_every),
                    "-o", str(out / "trained")] + (["--resume", "auto"] if resume else []), log)
    t_train = time.time() - t1
    events = [json.loads(ln) for ln in (out / "trained" / "log.jsonl").read_text().splitlines()]
    vals = [(e["step"], e["val_psnr"]) for e in events if e["event"] == "val"]
    best = [e for e in events if e["event"] == "best"][-1]
    steps = max(e["step"] for e in events)

    results = {
        "trained": eval_json(out, log, ["--checkpoint", str(out / "trained" / "checkpoints" / "best.safetensors")]),
        "untrained": eval_json(out, log, ["--checkpoint", str(out / "untrained" / "checkpoints" / "last.safetensors")]),
        "classic": eval_json(out, log, ["--model", "classic"]),
        "nearest": eval_json(out, log, ["--model", "nearest"]),
    }
    summary = {"variant": args.variant, "resumed": resume, "size": f"{args.width}x{args.height}",
               "batch_size": args.batch_size,
               "lr": args.lr or 1e-4, "minutes": args.minutes, "train_seconds": round(t_train, 1),
               "synth_seconds": round(t_synth, 1), "steps": steps, "best_step": best["step"],
               "validation": vals, "train_sequences": args.train_scenes, "test_sequences": args.test_scenes,
               "frames": args.frames, "triplets_per_task": args.triplets, "results": results}
    (out / "results.json").write_text(json.dumps(summary, indent=1))

    print(f"learning path on the CPU ({os.cpu_count()} cores; timings under whatever load the machine had)")
    print(f"data: {args.train_scenes} training + {args.test_scenes} test synthetic RealEstate10k sequences of "
          f"{args.frames} frames at {args.width}x{args.height} ({t_synth:.0f} s)")
    print(f"train: fadiv train --preset paper-interp, {args.variant}, batch {args.batch_size}, lr {args.lr or 1e-4:g}, "
          f"{t_train / 60:.1f} min wall{' more (resumed)' if resume else ''}: {steps} steps in all; validation PSNR "
          + ", ".join(f"{v:.2f} (step {s})" for s, v in vals) + f"; best at step {best['step']}")
    print(f"eval: fadiv eval {data / 'test'} --triplets {out / 'triplets.txt'}")
    print("| task | triplets | trained PSNR / SSIM | untrained PSNR / SSIM | classic PSNR / SSIM | "
          "nearest PSNR / SSIM |")
    print("|---|---:|---:|---:|---:|---:|")
    for task in ("interpolation", "extrapolation"):
        cells = []
        for k in ("trained", "untrained", "classic", "nearest"):
            m = results[k]["tasks"].get(task)
            cells.append("n/a" if m is None else f"{m['psnr']:.2f} / {m['ssim']:.3f}")
        n = results["classic"]["tasks"].get(task, {}).get("count", 0)
        print(f"| {task} | {n} | " + " | ".join(cells) + " |")
    print(f"total {time.time() - t0:.0f} s; results in {out / 'results.json'}")


if __name__ == "__main__":
    main()
