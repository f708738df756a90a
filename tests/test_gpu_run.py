"""benchmarks/gpu_run.sh --dry-run on CPU: every stage runs at tiny sizes, on a Python where
imageio-ffmpeg and matplotlib cannot be imported (as on the GPU machine), and the split
checkpoint it writes loads with --checkpoint."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BLOCKER = '''
import importlib.abc, sys
class _Absent(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("imageio_ffmpeg", "matplotlib"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, _Absent())
'''


@pytest.mark.slow  # five subprocesses that import torch, 5 s of training: about 40 s on a quiet 2-core CPU
def test_gpu_run_dry_run_without_ffmpeg_or_matplotlib(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BLOCKER)
    out = tmp_path / "out"
    env = dict(os.environ, OUT=str(out), PYTHON=sys.executable, PYTHONPATH=str(site), FADIV_GPU_TRAIN_S="5")
    p = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_run.sh"), "--dry-run"], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    res = json.loads((out / "results.json").read_text())
    assert res["dry_run"] and res["env"]["imageio_ffmpeg"] is False and res["env"]["matplotlib"] is False
    st = res["stages"]
    assert st["cuda_tests"]["rc"] == 0 and "skipped" in st["cuda_tests"]["last_line"]  # no CUDA here
    timed = [r for r in st["speed"]["rows"] if "ms" in r]
    assert {(r["variant"], r["precision"]) for r in timed} == {
        (v, p) for v in ("fadiv-test-tiny", "fadiv-test-tiny-nosm") for p in ("plain-fp32", "fp32")}
    assert all(r["ms"] > 0 for r in timed) and not any("error" in r for r in st["speed"]["rows"])
    train = st["train"]
    assert train["rc"] == 0 and len(train["val_psnr"]) >= 2  # validated before and after training
    files = train["checkpoint_files"]
    assert len(files) >= 2 and all(size < 40_000 + 16_384 for size in files.values())  # split under the limit
    assert train["render"]["rc"] == 0 and len(train["render"]["frames"]) == 3
    assert len(list((out / "render_masks").glob("000000_plane*.png"))) == 4  # soft masks of the 4 planes
    summary = (out / "summary.md").read_text()
    assert "paper Torch 288p / 540p" in summary and "imageio-ffmpeg absent" in summary
