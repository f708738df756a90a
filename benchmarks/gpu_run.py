"""One GPU session in one command (run by benchmarks/gpu_run.sh): the CUDA checks, forward times of
both gating layouts and every precision beside the paper's Table 4 (inference times), and a fadiv-19 training run on
synthetic scenes for the time left; everything packed into the few files a lent machine hands back.

    OUT=/some/dir benchmarks/gpu_run.sh              # CUDA, the full run (budget 500 s: under 9 min)
    OUT=/some/dir benchmarks/gpu_run.sh --quick      # CUDA, a shorter run (budget 210 s: under 4 min)
    benchmarks/gpu_run.sh --dry-run                  # CPU, tiny variant and sizes (budget 90 s)

What comes back (at most 8 files, each under 16 MiB, all directly in OUT; nothing else is written
there, the scratch work goes to a temporary folder that is removed at the end):
    summary.md                        what ran, the tables, what to do with the results
    results.json                      environment, checks (figures), speeds, training curve, timings
    device_defaults.json              fadiv_cli/models/device_defaults.json with the measured gating
                                      layout of this device type (copy it there to adopt it)
    <variant>-synthetic.safetensors   the trained weights in float16, without optimizer state, split
    (+ .part1 ...)                    into files under 16 MiB (`--checkpoint` finds the parts beside it)
    contact.png                       validation samples: sources, target, prediction, soft masks

Time: the budget (`--budget`, else FADIV_GPU_BUDGET_S, else the mode's) counts from the start of
gpu_run.sh (FADIV_GPU_T0), Python's and torch's start-up included. Each stage has a deadline: the
checks end at 16 % of the budget (quick: 20 %), the speed stage at 40 %, the training stops itself
(before every step it checks that the longest step so far still fits) a tail before the end; the tail holds the last save of the weights, the
last validation and the contact sheet. The weights and results.json are rewritten at every
validation, so a run killed at any point still hands back what it did.

Stages:
1. Checks (`fadiv_cli.device_checks`, in this process): gating layouts, fp16 autocast inference,
   one fp16 AMP training step with GradScaler, the torch plane sweep on CUDA against the CPU's cv2,
   classic on CUDA against the CPU path, data-loader workers forked after CUDA is initialised. The
   full run then runs `pytest -m cuda tests/test_cuda.py` (fp16 / bf16 of every variant) in what is
   left of the stage.
2. Speed: forward time (median of `runs` calls after `warmup`, PSV given, batch 1) of each variant
   (in the order of `speed_plan`: fp16 first, so a short stage still decides the layout) in both
   gating layouts ("grouped": one group per plane as the paper; "packed": the CPU's
   `PackedPlaneGating`), in fp32 with TF32 off and on, fp16 autocast, bf16 weights, and the plain
   unfused fp32 network. The faster layout in fp16 (the CUDA default precision), summed over what
   was timed, becomes the device type's default in device_defaults.json.
3. Training: `fadiv_cli.train.Trainer` on procedural synthetic scenes (rendered with their PSVs by
   data-loader workers), validated every `val_period` seconds; no optimizer state is kept.
Nothing is downloaded; imageio-ffmpeg and matplotlib are not needed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

T0 = float(os.environ.get("FADIV_GPU_T0") or time.time())  # gpu_run.sh's start; else this process's
ROOT = Path(__file__).resolve().parents[1]

# what a lent machine hands back from OUT (see the module doc)
MAX_FILES, MAX_FILE_BYTES, MAX_DEPTH = 8, 16 * 2**20, 2
NAME_OK = re.compile(r"^[A-Za-z0-9._-]+$")

# Table 4 of the paper (tab:timing, RTX 3090), ms: Torch fp32, TensorRT fp32, TensorRT fp16 at 288p / 540p
PAPER_TIMES = {
    "fadiv-32": {"torch": (28.7, 96.8), "trt32": (27.1, 92.2), "trt16": (12.3, 40.4)},
    "fadiv-32-nosm": {"torch": (27.1, 94.1), "trt32": (25.9, 89.2), "trt16": (11.3, 39.7)},
    "fadiv-19": {"torch": (16.3, 55.2), "trt32": (14.7, 49.3), "trt16": (7.7, 25.3)},
    "fadiv-19-nosm": {"torch": (15.1, 51.5), "trt32": (12.1, 39.8), "trt16": (5.2, 19.3)},
    "fadiv-17-nosm": {"torch": (13.5, 46.3), "trt32": (11.2, 35.8), "trt16": (4.8, 17.4)},
    "fadiv-13-nosm": {"torch": (10.7, 35.8), "trt32": (9.0, 29.7), "trt16": (3.9, 14.0)},
}
# (column, precision, TF32); "plain": the unfused network as built, fp32, TF32 off
COLUMNS_CUDA = [("fp32", "fp32", False), ("fp32+TF32", "fp32", True), ("fp16", "fp16", False),
                ("bf16", "bf16", False)]
COLUMNS_CPU = [("fp32", "fp32", False)]
FULL = {
    "budget_s": 500.0,
    "checks_end": 0.16,  # stage deadlines, shares of the budget
    "speed_end": 0.40,
    "variants": ["fadiv-19", "fadiv-19-nosm", "fadiv-13-nosm", "fadiv-32", "fadiv-32-nosm", "fadiv-17-nosm",
                 "fadiv-19-3view"],
    "sizes": [(512, 288), (960, 540)],
    "device": "cuda",
    "pytest": True,
    "train_variant": "fadiv-19",
    "train_size": (256, 144),
    "train_batch": 8,
    "workers": max(1, (os.cpu_count() or 4) - 2),
    "val_scenes": 16,
    "val_period_s": 45.0,
    "log_every": 5,  # steps per point of the loss curve
    "tail_s": 40.0,
    "split_bytes": 16 * 2**20 - 2**16,  # under 16 MiB with room for the JSON header
    "warmup": 3,
    "runs": 10,
}
QUICK = dict(FULL, budget_s=210.0, checks_end=0.2, variants=["fadiv-19", "fadiv-13-nosm"], pytest=False, val_scenes=8,
             val_period_s=30.0, tail_s=30.0, runs=6)
DRY = {
    "budget_s": 90.0,
    "checks_end": 0.25,
    "speed_end": 0.45,
    "variants": ["fadiv-test-tiny", "fadiv-test-tiny-nosm"],
    "sizes": [(64, 48), (96, 64)],
    "device": "cpu",
    "pytest": False,
    "train_variant": "fadiv-test-tiny",
    "train_size": (64, 48),
    "train_batch": 2,
    "workers": 0,
    "val_scenes": 2,
    "val_period_s": 4.0,
    "log_every": 1,
    "tail_s": 12.0,
    "split_bytes": 40_000,  # the tiny net's 68 kB of fp16 weights: exercises the split into parts
    "warmup": 1,
    "runs": 2,
}
CONTACT_SAMPLES = 3


class Run:
    """The run's clock, its OUT folder (results.json, summary.md) and its scratch folder."""

    def __init__(self, out: Path, budget_s: float, mode: str, cfg: dict):
        self.out, self.budget, self.mode, self.cfg = out, budget_s, mode, cfg
        self.scratch = Path(tempfile.mkdtemp(prefix="fadiv-gpu-run-"))
        self.lines: list[str] = []
        self.results: dict = {"mode": mode, "budget_s": budget_s, "stages": {}, "timeline": {}}

    def now(self) -> float:
        return time.time() - T0

    def left(self) -> float:
        return self.budget - self.now()

    def at(self, share: float) -> float:
        """Seconds from the start at which `share` of the budget is spent."""
        return share * self.budget

    def mark(self, what: str) -> None:
        self.results["timeline"][what] = round(self.now(), 1)

    def note(self, line: str = "") -> None:
        print(line, flush=True)
        self.lines.append(line)

    def write(self, name: str, data: bytes | str) -> None:
        """Write OUT/name through a temporary name (a run killed meanwhile keeps the older file)."""
        tmp = self.out / f"{name}.tmp"
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
        os.replace(tmp, self.out / name)

    def save(self) -> None:
        self.results["elapsed_s"] = round(self.now(), 1)
        self.write("results.json", json.dumps(self.results, indent=1))
        self.write("summary.md", "\n".join(self.lines) + "\n")


def out_problems(out: Path) -> list[str]:
    """What in `out` would not come back from a lent machine (count, sizes, depth, names)."""
    files = [p for p in out.rglob("*") if p.is_file()]
    bad = [] if len(files) <= MAX_FILES else [f"{len(files)} files (at most {MAX_FILES} come back)"]
    for p in out.rglob("*"):
        rel = p.relative_to(out)
        if p.is_file() and p.stat().st_size > MAX_FILE_BYTES:
            bad.append(f"{rel}: {p.stat().st_size} bytes (over 16 MiB)")
        if len(rel.parts) - (1 if p.is_file() else 0) > MAX_DEPTH:
            bad.append(f"{rel}: more than {MAX_DEPTH} folders deep")
        if not all(NAME_OK.match(part) for part in rel.parts):
            bad.append(f"{rel}: a name with characters other than letters, digits, '.', '_', '-'")
    return bad


# ------------------------------------------------------------------------------------------ stages


def env_stage(run: Run) -> None:
    import torch

    info = {"torch": torch.__version__, "cuda": torch.version.cuda, "cuda_available": torch.cuda.is_available(),
            "device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu",
            "cpu_count": os.cpu_count(), "python": sys.version.split()[0],
            "start_method": torch.multiprocessing.get_start_method()}
    for mod in ("imageio_ffmpeg", "matplotlib", "onnxruntime"):
        try:
            __import__(mod)
            info[mod] = True
        except ImportError:
            info[mod] = False
    run.results["env"] = info
    run.note(f"# GPU run ({run.mode}{', on CPU' if run.cfg['device'] == 'cpu' else ''}), budget {run.budget:.0f} s\n")
    run.note(f"device: {info['device']}; torch {info['torch']} (CUDA {info['cuda']}); {info['cpu_count']} CPUs; "
             f"Python {info['python']}; imageio-ffmpeg {'present' if info['imageio_ffmpeg'] else 'absent'}; "
             f"started {run.now():.1f} s after gpu_run.sh")
    run.mark("env")


def checks_stage(run: Run) -> None:
    import torch

    from fadiv_cli.device_checks import CHECKS, run_check

    dev = run.cfg["device"]
    end = run.at(run.cfg["checks_end"])
    res = {}
    run.note(f"\n## 1. Checks on {dev} (fadiv_cli.device_checks)\n")
    for name in CHECKS:
        if run.now() >= end:
            res[name] = {"status": "not run", "reason": "the checks' share of the budget was spent"}
        else:
            res[name] = run_check(name, dev)
            if dev == "cuda":
                torch.cuda.empty_cache()
        r = res[name]
        detail = r.get("reason") or json.dumps(r.get("figures"))[:300]
        run.note(f"- {name}: **{r['status']}** ({r.get('seconds', 0):.1f} s) {detail}")
    run.results["stages"]["checks"] = res
    if run.cfg["pytest"] and run.now() < end - 10:
        run.results["stages"]["pytest"] = pytest_stage(run, end - run.now())
    run.mark("checks")
    run.save()


def pytest_stage(run: Run, timeout_s: float) -> dict:
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "cuda", "-p", "no:cacheprovider", "tests/test_cuda.py",
           "-k", "not test_device_check and not test_amp_check"]
    t = time.time()
    try:
        p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)
        text, rc = p.stdout + p.stderr, p.returncode
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        text, rc = f"{out}\n(stopped after {timeout_s:.0f} s: the checks' share of the budget)", 124
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    failed = [ln for ln in lines if ln.startswith(("FAILED", "ERROR"))]
    run.note(f"- pytest -m cuda tests/test_cuda.py: exit {rc}, {time.time() - t:.0f} s: "
             f"{lines[-1] if lines else '(no output)'}")
    for ln in failed[:10]:
        run.note(f"    {ln[:200]}")
    return {"rc": rc, "seconds": round(time.time() - t, 1), "last_line": lines[-1] if lines else "",
            "failed": failed[:30], "tail": "\n".join(lines[-40:])[-4000:]}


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


def _model(name: str, layout: str, precision: str, dev: str):
    """The variant with random weights (seed 0): as built ("as built") or as `fadiv render` runs it."""
    import torch

    from fadiv_cli.models import get_model
    from fadiv_cli.models.registry import get_variant

    torch.manual_seed(0)
    if layout == "as built":
        return get_variant(name).build().to(dev).eval()
    return get_model(name, allow_untrained=True, precision=precision, device=dev, gating_layout=layout)


def speed_plan(cfg: dict) -> list[tuple[str, str, str, bool]]:
    """(column, layout, precision, TF32) groups in the order they are timed, each over every variant
    and size: fp16 in both layouts first (it decides the CUDA default layout), then fp32 with TF32
    off and on, the plain network, bf16."""
    columns = COLUMNS_CUDA if cfg["device"] == "cuda" else COLUMNS_CPU
    first = [c for c in columns if c[0] == ("fp16" if cfg["device"] == "cuda" else "fp32")]
    rest = [c for c in columns if c not in first]
    plan = [(c, lay, p, tf) for c, p, tf in first for lay in ("grouped", "packed")]
    for c, p, tf in rest:
        if c == "bf16":
            plan.append(("plain fp32", "as built", "fp32", False))
        plan += [(c, lay, p, tf) for lay in ("grouped", "packed")]
    if not any(g[0] == "plain fp32" for g in plan):
        plan.append(("plain fp32", "as built", "fp32", False))
    return plan


def speed_stage(run: Run) -> None:
    import torch

    from fadiv_cli.device_checks import tf32
    from fadiv_cli.models.registry import get_variant

    cfg, dev = run.cfg, run.cfg["device"]
    sync = torch.cuda.synchronize if dev == "cuda" else (lambda: None)
    if dev == "cuda":
        torch.backends.cudnn.benchmark = True
    end = run.at(cfg["speed_end"])
    rows, skipped = [], []
    plan = speed_plan(cfg)
    for column, layout, precision, tf32_on in plan:
        for name in cfg["variants"]:
            if run.now() >= end:
                skipped.append(f"{name} {layout} {column}")
                continue
            spec = get_variant(name)
            try:
                model = _model(name, layout, precision, dev)
            except Exception as e:
                rows.append({"variant": name, "layout": layout, "column": column, "width": 0, "height": 0,
                             "error": f"{type(e).__name__}: {e}"[:300]})
                continue
            for W, H in cfg["sizes"]:
                if run.now() >= end:
                    skipped.append(f"{name} {layout} {column} {W}x{H}")
                    continue
                row = {"variant": name, "layout": layout, "column": column, "width": W, "height": H}
                try:
                    psv = torch.rand(1, spec.num_views, spec.num_planes, 3, H, W, device=dev)
                    valid = torch.ones(1, spec.num_views, spec.num_planes, 1, H, W, device=dev)

                    def call():
                        with torch.inference_mode():
                            return model(psv, valid)

                    with tf32(tf32_on):
                        row["ms"] = round(_median_ms(call, cfg["warmup"], cfg["runs"], sync), 3)
                except Exception as e:  # one failing configuration (out of memory, say) must not end the run
                    row["error"] = f"{type(e).__name__}: {e}"[:300]
                rows.append(row)
                del psv, valid
            del model
            if dev == "cuda":
                torch.cuda.empty_cache()
    choice = choose_layout(rows, "fp16" if dev == "cuda" else "fp32")
    run.results["stages"]["speed"] = {"rows": rows, "skipped": skipped, "layout_choice": choice,
                                      "warmup": cfg["warmup"], "runs": cfg["runs"]}
    write_device_defaults(run, choice, dev)
    columns = list(dict.fromkeys(["plain fp32"] + [g[0] for g in plan if g[0] != "plain fp32"]))
    run.note(f"\n## 2. Forward time, ms (median of {cfg['runs']}; PSV given, batch 1; {run.results['env']['device']})\n")
    run.note(speed_table(rows, cfg["variants"], cfg["sizes"], columns))
    run.note("\nplain fp32: the eval-mode network as built (TF32 off). The others as `fadiv render` runs them (BN folded, "
             "channels-last; fp16 autocast, bf16 weights) in the gating layout of the row. Paper: RTX 3090, Torch "
             "fp32 and TensorRT.")
    run.note(f"\ngating layout: {choice['summary']}")
    for r in rows:
        if "error" in r:
            run.note(f"- {r['variant']} {r.get('layout', '')} {r.get('column', '')}: {r['error']}")
    if skipped:
        run.note(f"- not timed (the speed stage's share of the budget was spent): {', '.join(skipped)}")
    run.mark("speed")
    run.save()


def choose_layout(rows: list[dict], column: str) -> dict:
    """The faster gating layout in `column`, over the (variant, size) pairs timed in both layouts."""
    t = {}
    for r in rows:
        if r.get("column") == column and "ms" in r:
            t.setdefault((r["variant"], r["width"], r["height"]), {})[r["layout"]] = r["ms"]
    pairs = {k: v for k, v in t.items() if {"grouped", "packed"} <= set(v)}
    if not pairs:
        return {"layout": None, "summary": f"not decided: no {column} pair timed in both layouts", "pairs": []}
    total = {lay: sum(v[lay] for v in pairs.values()) for lay in ("grouped", "packed")}
    best = min(total, key=total.get)
    summary = (f"{best} is faster in {column}: summed over {len(pairs)} variant/size pairs, grouped "
               f"{total['grouped']:.1f} ms, packed {total['packed']:.1f} ms")
    return {"layout": best, "column": column, "total_ms": total, "summary": summary,
            "pairs": [{"variant": k[0], "size": f"{k[1]}x{k[2]}", **v} for k, v in pairs.items()]}


def write_device_defaults(run: Run, choice: dict, dev: str) -> None:
    from fadiv_cli.models.device_defaults import load_defaults, with_measured

    if choice["layout"] is None:
        data = load_defaults()
    else:
        env = run.results["env"]
        note = (f"{env['device']}, torch {env['torch']}, {time.strftime('%Y-%m-%d')}: {choice['summary']} "
                f"(benchmarks/gpu_run.py {run.mode})")
        if run.mode == "dry-run":
            note += "; a dry run at tiny sizes: do not adopt"
        data = with_measured("gating_layout", dev, choice["layout"], note)
    run.write("device_defaults.json", json.dumps(data, indent=1) + "\n")


def speed_table(rows: list[dict], variants: list[str], sizes: list, columns: list[str]) -> str:
    head = ["variant", "layout"] + [f"{c} {w}x{h}" for c in columns for w, h in sizes]
    head += ["paper Torch 288p / 540p", "paper TRT-32", "paper TRT-16"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in variants:
        for layout in ("grouped", "packed"):
            cells = [name, layout]
            for c in columns:
                lay = "as built" if c == "plain fp32" else layout
                for w, h in sizes:
                    r = next((r for r in rows if r["variant"] == name and r.get("layout") == lay
                              and r.get("column") == c and r["width"] == w and r["height"] == h), None)
                    cells.append("-" if r is None else ("error" if "error" in r else f"{r['ms']:.2f}"))
            paper = PAPER_TIMES.get(name)
            cells += [f"{paper[k][0]} / {paper[k][1]}" if paper else "-" for k in ("torch", "trt32", "trt16")]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _save_weights(run: Run, trainer, path: Path, train_res: dict) -> dict:
    import torch

    from fadiv_cli.checkpoint import checkpoint_files, save_checkpoint

    net = trainer.model
    before = {p.name for p in path.parent.glob(f"{path.stem}*")}
    save_checkpoint(path, net, run.cfg["train_variant"], config=net.config, step=trainer.step_count,
                    extra={"trained_by": "benchmarks/gpu_run.py", "train_seconds": train_res["seconds"],
                           "val_psnr": train_res["val_psnr"][-1:]},
                    weights_dtype=torch.float16, max_file_bytes=run.cfg["split_bytes"])
    files = checkpoint_files(path)
    for stale in before - {f.name for f in files}:  # parts of an earlier save no longer listed
        (path.parent / stale).unlink(missing_ok=True)
    return {f.name: f.stat().st_size for f in files}


def train_stage(run: Run):
    """Train until the deadline; returns the Trainer (its validation samples feed the contact sheet)."""
    import torch

    from fadiv_cli.train import Trainer, TrainConfig

    cfg = run.cfg
    name, (W, H) = cfg["train_variant"], cfg["train_size"]
    stop_at = run.budget - cfg["tail_s"]  # seconds from the start: the training's own deadline
    res = {"variant": name, "size": f"{W}x{H}", "batch": cfg["train_batch"], "workers": cfg["workers"],
           "steps": 0, "seconds": 0.0, "val_psnr": [], "loss": [], "stopped": None}
    run.results["stages"]["train"] = res
    run.note(f"\n## 3. Training {name} on synthetic scenes, {W}x{H}, batch {cfg['train_batch']}, "
             f"{cfg['workers']} loader workers, until {stop_at:.0f} s of the budget\n")
    if stop_at - run.now() < 5:
        res["stopped"] = "skipped: less than 5 s left before the tail"
        run.note(f"- {res['stopped']}")
        return None
    if cfg["device"] == "cuda":
        torch.backends.cudnn.benchmark = True
    config = TrainConfig(variant=name, width=W, height=H, batch_size=cfg["train_batch"], iterations=10**8,
                         device=cfg["device"], workers=cfg["workers"], val_scenes=cfg["val_scenes"],
                         val_every=10**8, checkpoint_every=10**8, log_every=cfg["log_every"], best_from_step=10**9, seed=0)
    path = run.out / f"{name}-synthetic.safetensors"
    t = time.time()

    def event(e: dict) -> None:
        if e["event"] == "val":
            res["val_psnr"].append([e["step"], round(e["val_psnr"], 3), round(run.now(), 1)])
        elif e["event"] == "step":
            res["loss"].append([e["step"], round(e["loss"], 5), round(e["samples_per_s"], 2)])

    trainer = Trainer(config, run.scratch / "train", on_event=event)
    res["setup_s"] = round(time.time() - t, 1)
    t = time.time()
    trainer.validate()
    res["validation_s"] = round(time.time() - t, 2)
    res["weights"] = _save_weights(run, trainer, path, res)  # a checkpoint from the start
    run.save()
    next_val = run.now() + cfg["val_period_s"]
    t_loop = time.time()
    batches = iter(trainer.batches())
    step_s = 0.0  # the longest step so far (batch included): no step may start that would end past stop_at
    try:
        while True:
            if run.now() + step_s >= stop_at:
                res["stopped"] = "deadline"
                break
            t_step = time.time()
            batch = next(batches, None)
            if batch is None:
                res["stopped"] = "iterations"
                break
            loss, terms = trainer.step(batch)
            trainer._report_step(loss, terms)
            if trainer.step_count > 1:  # the first step includes the loader's start and kernel selection
                step_s = max(step_s, time.time() - t_step)
            res["steps"] = trainer.step_count
            if run.now() >= next_val and run.now() + res["validation_s"] + step_s < stop_at:
                trainer.validate()
                res["seconds"] = round(time.time() - t_loop, 1)
                res["weights"] = _save_weights(run, trainer, path, res)
                run.save()
                next_val = run.now() + cfg["val_period_s"]
    finally:
        del batches  # the loader's workers end with their iterator
        res["seconds"] = round(time.time() - t_loop, 1)
        res["steps"] = trainer.step_count
        res["longest_step_s"] = round(step_s, 3)
        res["samples_per_s"] = round(trainer.step_count * cfg["train_batch"] / max(res["seconds"], 1e-9), 2)
        res["weights"] = _save_weights(run, trainer, path, res)  # before anything that can overrun
        run.mark("train")
        run.save()
    if not res["val_psnr"] or res["val_psnr"][-1][0] != trainer.step_count:
        trainer.validate()
    res["weights"] = _save_weights(run, trainer, path, res)
    vals = res["val_psnr"]
    run.note(f"- {res['steps']} steps in {res['seconds']:.0f} s ({res['samples_per_s']:.1f} samples/s; set-up "
             f"{res['setup_s']:.0f} s), stopped by the {res['stopped']}")
    run.note(f"- validation PSNR on {cfg['val_scenes']} held-out synthetic scenes: "
             + ", ".join(f"step {s}: {v:.2f} dB" for s, v, _ in vals))
    run.note(f"- weights (fp16, no optimizer state): {', '.join(f'{k} ({v / 2**20:.2f} MiB)' for k, v in res['weights'].items())}; "
             f"load with `--model {name} --checkpoint {path.name}` (parts beside it)")
    run.mark("validated")
    run.save()
    return trainer


def contact_stage(run: Run, trainer) -> None:
    """contact.png: per validation sample, the sources, the target, the prediction of the saved
    checkpoint (loaded as `--checkpoint` does, in the device's default precision and layout) and
    its soft masks."""
    import cv2
    import numpy as np
    import torch

    from fadiv_cli.models import get_model
    from fadiv_cli.train import psv_batch

    cfg = run.cfg
    path = run.out / f"{cfg['train_variant']}-synthetic.safetensors"
    t = time.time()
    model = get_model(None, checkpoint=path, device=cfg["device"])
    samples = trainer.val[:CONTACT_SAMPLES]
    b = psv_batch(samples, model.num_planes, model.depth_range)
    out = model(b.volume, b.valid)

    def img(x: torch.Tensor, label: str) -> np.ndarray:
        a = (x.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy()[..., ::-1] * 255).astype(np.uint8)
        a = np.ascontiguousarray(a)
        cv2.putText(a, label, (2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        return a

    rows = []
    for i, s in enumerate(samples):
        tiles = [img(s.images[v], f"source {v + 1}") for v in range(s.images.shape[0])]
        tiles += [img(s.target_image, f"target ({s.task[:6]})"), img(out["rgb"][i], "prediction")]
        row = np.concatenate(tiles, axis=1)
        masks = out.get("masks")
        if masks is not None:
            H, W = row.shape[0], s.target_image.shape[-1]
            D = masks.shape[1]
            per_row = -(-D // 2)
            mh, mw = H // 2, W // 2
            grid = np.zeros((2 * mh, per_row * mw, 3), np.uint8)
            for d in range(D):
                m = (masks[i, d].float().clamp(0, 1).cpu().numpy() * 255).astype(np.uint8)
                m = cv2.resize(m, (mw, mh), interpolation=cv2.INTER_AREA)
                r, c = divmod(d, per_row)
                grid[r * mh:(r + 1) * mh, c * mw:(c + 1) * mw] = m[..., None]
            cv2.putText(grid, f"soft masks, planes 0-{D - 1} (near first)", (2, 10), cv2.FONT_HERSHEY_SIMPLEX,
                        0.3, (0, 200, 255), 1, cv2.LINE_AA)
            row = np.concatenate([row, grid], axis=1)
        rows.append(row)
    width = max(r.shape[1] for r in rows)
    sheet = np.concatenate([np.pad(r, ((0, 2), (0, width - r.shape[1]), (0, 0))) for r in rows], axis=0)
    ok, png = cv2.imencode(".png", sheet)
    scale = 1.0
    while ok and len(png) > MAX_FILE_BYTES // 2 and scale > 0.1:
        scale *= 0.7
        ok, png = cv2.imencode(".png", cv2.resize(sheet, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    run.write("contact.png", png.tobytes())
    info = {"samples": len(samples), "pixels": [int(sheet.shape[1] * scale), int(sheet.shape[0] * scale)],
            "bytes": len(png), "seconds": round(time.time() - t, 1), "precision": model.precision,
            "gating_layout": getattr(getattr(model, "plan", None), "gating_layout", None)}
    run.results["stages"]["contact"] = info
    run.note(f"- contact.png: {len(samples)} validation samples (sources, target, prediction of the saved "
             f"checkpoint in {info['precision']}, {info['gating_layout']} gating, soft masks), {len(png) / 1024:.0f} kB")


# -------------------------------------------------------------------------------------------- main


def _interrupt(signum, frame):
    raise KeyboardInterrupt  # SIGTERM (a timeout's kill) ends the run as Ctrl-C does: what was done is saved


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--dry-run", action="store_true", help="CPU, tiny variant and sizes (budget 90 s)")
    mode.add_argument("--quick", action="store_true", help="CUDA, fewer variants and a shorter training (210 s)")
    ap.add_argument("--budget", type=float, default=None,
                    help="seconds in all, from the start of gpu_run.sh (default: FADIV_GPU_BUDGET_S or the mode's)")
    ap.add_argument("--out", default=os.environ.get("OUT") or str(ROOT / "gpu_out"))
    args = ap.parse_args(argv)
    name = "dry-run" if args.dry_run else "quick" if args.quick else "full"
    cfg = {"dry-run": DRY, "quick": QUICK, "full": FULL}[name]
    budget = args.budget or float(os.environ.get("FADIV_GPU_BUDGET_S") or cfg["budget_s"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stale = [p for p in out.iterdir()]
    if stale:
        print(f"Error: {out} is not empty ({len(stale)} entries): give an empty OUT folder", file=sys.stderr)
        return 2
    run = Run(out, budget, name, cfg)
    signal.signal(signal.SIGTERM, _interrupt)
    rc = 0
    try:
        env_stage(run)
        if cfg["device"] == "cuda" and not run.results["env"]["cuda_available"]:
            run.note("no CUDA device: run with --dry-run on a CPU machine")
            return 2
        checks_stage(run)
        speed_stage(run)
        trainer = train_stage(run)
        if trainer is not None and trainer.val:
            need = 2 + 2 * run.results["stages"]["train"].get("validation_s", 1.0)  # a checkpoint load and a forward
            if run.left() > need:
                try:
                    contact_stage(run, trainer)
                except Exception as e:  # the sheet is a view of the results, not one of them
                    run.note(f"- contact.png not written: {type(e).__name__}: {e}")
            else:
                run.note(f"- contact.png not written: {run.left():.0f} s left")
    except KeyboardInterrupt:
        run.note(f"\nstopped by a signal at {run.now():.0f} s")
        rc = 130
    finally:
        shutil.rmtree(run.scratch, ignore_errors=True)
        run.mark("end")
        run.note(f"\ntotal {run.now():.0f} s of a {budget:.0f} s budget; files in {out}: "
                 + ", ".join(sorted(p.name for p in out.iterdir() if p.is_file())))
        run.save()
        problems = out_problems(out)
        run.results["out_problems"] = problems
        if problems:
            run.note("- would not all come back: " + "; ".join(problems))
        run.note("\nTo adopt the measured gating layout: copy device_defaults.json to fadiv_cli/models/.")
        run.save()
    return rc


if __name__ == "__main__":
    sys.exit(main())
