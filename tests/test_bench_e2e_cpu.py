"""benchmarks/bench_e2e_cpu.py at tiny sizes: the chain of `fadiv` commands runs and prints its table."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # about 15 subprocesses that import torch and 15 s of training: a minute or two on 2 cores
def test_bench_e2e_cpu_runs_the_chain_and_prints_the_table(tmp_path):
    out = tmp_path / "e2e"
    args = [sys.executable, str(ROOT / "benchmarks" / "bench_e2e_cpu.py"), "--out", str(out), "--minutes",
            str(10 / 60), "--variant", "fadiv-test-tiny", "--width", "32", "--height", "24", "--train-scenes", "5",
            "--test-scenes", "1", "--frames", "20", "--triplets", "2", "--val-scenes", "2", "--val-every", "2",
            "--threads", "1"]
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert ("| task | triplets | trained PSNR / SSIM | untrained PSNR / SSIM | classic PSNR / SSIM | "
            "nearest PSNR / SSIM |") in r.stdout
    assert "| interpolation | 2 |" in r.stdout and "| extrapolation | 2 |" in r.stdout
    res = json.loads((out / "results.json").read_text())
    assert res["variant"] == "fadiv-test-tiny" and res["steps"] >= 1 and res["validation"][0][0] == 0
    for run in ("trained", "untrained", "classic", "nearest"):
        for m in res["results"][run]["tasks"].values():
            assert m["count"] == 2 and math.isfinite(m["psnr"])
    assert (out / "trained" / "checkpoints" / "best.safetensors").is_file()
    steps = res["steps"]
    r = subprocess.run(args + ["--resume", "--minutes", str(5 / 60)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    again = json.loads((out / "results.json").read_text())
    assert again["resumed"] is True and again["steps"] > steps and "more (resumed)" in r.stdout
