"""examples/slurm_array.sh with the job-array variables set by hand and a stand-in for fadiv that records
what it was asked (the script's own logic: shards, resubmission, passthrough, exit codes, signals)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "slurm_array.sh"

STUB = r"""#!/usr/bin/env bash
echo "$*" >> "$STUB_LOG"
case " $* " in *" --count "*) echo "${STUB_COUNT:-3}"; exit 0;; *" --merge-reports "*) exit 0;; esac
out=""; shard=""
while [ $# -gt 0 ]; do case "$1" in -o) out=$2; shift;; --shard) shard=$2; shift;; esac; shift; done
k=${shard%/*}; n=${shard#*/}
if [ -n "${STUB_FAILED:-}" ]; then
    printf '{\n  "scenes": [],\n  "failed": %s,\n  "done": 0\n}\n' "$STUB_FAILED" > "$out/batch_report_${k}_of_${n}.json"
fi
if [ -n "${STUB_SLEEP:-}" ]; then
    sleep "$STUB_SLEEP" &
    trap 'kill $!; echo stub-got-term >> "$STUB_LOG"; exit 143' TERM
    wait $!
fi
exit "${STUB_RC:-0}"
"""


def run(tmp_path, *args, env=None, background=False):
    stub = tmp_path / "fadiv"
    stub.write_text(STUB)
    stub.chmod(0o755)
    (tmp_path / "out").mkdir(exist_ok=True)
    e = {k: v for k, v in os.environ.items() if not k.startswith("SLURM_")}
    e.update(FADIV=str(stub), STUB_LOG=str(tmp_path / "calls"), **(env or {}))
    cmd = ["bash", str(SCRIPT), str(tmp_path / "scenes"), str(tmp_path / "out"), *args]
    if background:
        return subprocess.Popen(cmd, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(cmd, env=e, capture_output=True, text=True, timeout=60)


def calls(tmp_path) -> list[str]:
    p = tmp_path / "calls"
    return p.read_text().splitlines() if p.is_file() else []


def batch_call(tmp_path) -> str:
    return next(c for c in calls(tmp_path) if "--shard" in c)


def test_a_resubmitted_task_takes_the_shard_count_from_the_scenes_not_from_the_array(tmp_path):
    r = run(tmp_path, env={"SLURM_ARRAY_TASK_ID": "2", "SLURM_ARRAY_TASK_COUNT": "1",
                           "SLURM_ARRAY_TASK_MIN": "2", "SLURM_ARRAY_TASK_MAX": "2"})
    assert r.returncode == 0, r.stderr
    assert "--shard 2/3" in batch_call(tmp_path)
    assert calls(tmp_path)[0].endswith("--count")


def test_shards_given_and_a_0_based_array(tmp_path):
    r = run(tmp_path, env={"SLURM_ARRAY_TASK_ID": "0", "ARRAY_BASE": "0", "SHARDS": "4"})
    assert r.returncode == 0, r.stderr
    assert "--shard 1/4" in batch_call(tmp_path) and not any("--count" in c for c in calls(tmp_path))
    r = run(tmp_path, env={"SLURM_ARRAY_TASK_ID": "0"})  # a 0-based array without ARRAY_BASE=0
    assert r.returncode == 2 and "task id 0 is below the array's first id 1: set ARRAY_BASE" in r.stderr


def test_a_task_past_the_last_shard_has_nothing_to_do(tmp_path):
    r = run(tmp_path, env={"SLURM_ARRAY_TASK_ID": "5"})
    assert r.returncode == 0, r.stderr
    assert "Note: task 5 has no shard (3 shard(s) from id 1): nothing to do" in r.stdout
    assert not any("--shard" in c for c in calls(tmp_path))


def test_render_options_pass_through_and_a_gpu_job_uses_cuda(tmp_path):
    r = run(tmp_path, "-t", "spiral", "--video", env={"SLURM_ARRAY_TASK_ID": "1", "SLURM_JOB_GPUS": "0"})
    assert r.returncode == 0, r.stderr
    assert batch_call(tmp_path).endswith("--shard 1/3 --device cuda -t spiral --video")
    (tmp_path / "calls").unlink()
    run(tmp_path, "--device", "cpu", env={"SLURM_ARRAY_TASK_ID": "1", "SLURM_JOB_GPUS": "0"})
    assert batch_call(tmp_path).endswith("--shard 1/3 --device cpu")


def test_no_task_leaves_its_partition_waiting_and_a_requeue_keeps_the_log():
    heads = [ln for ln in SCRIPT.read_text().splitlines() if ln.startswith("#SBATCH")]
    assert not any("--cpus-per-task" in h or "--mem" in h or "--time" in h or "--gres" in h for h in heads)
    assert {"#SBATCH --open-mode=append", "#SBATCH --requeue", "#SBATCH --signal=B:TERM@120"} <= set(heads)


@pytest.mark.parametrize("rc, failed, code", [(2, "2", 1), (2, None, 2), (0, "0", 0), (1, None, 1), (100, "150", 1)])
def test_failed_scenes_and_a_bad_option_exit_differently(tmp_path, rc, failed, code):
    env = {"SLURM_ARRAY_TASK_ID": "1", "STUB_RC": str(rc)}
    if failed is not None:
        env["STUB_FAILED"] = failed
    r = run(tmp_path, env=env)
    assert r.returncode == code, (r.stdout, r.stderr)
    if code == 1 and failed:
        assert f"{failed} scene(s) of shard 1/3 failed: their reasons are in {tmp_path / 'out'}" in r.stdout
    assert any("--merge-reports" in c for c in calls(tmp_path)) == (failed is not None)


def test_sigterm_to_the_task_reaches_fadiv_and_ends_it_as_stopped(tmp_path):
    p = run(tmp_path, env={"SLURM_ARRAY_TASK_ID": "1", "STUB_SLEEP": "30"}, background=True)
    t0 = time.monotonic()
    while not any("--shard" in c for c in calls(tmp_path)):
        assert time.monotonic() - t0 < 20 and p.poll() is None
        time.sleep(0.05)
    time.sleep(0.3)
    p.send_signal(signal.SIGTERM)  # what --signal=B:TERM@120 sends the batch shell
    out, err = p.communicate(timeout=20)
    assert p.returncode == 143, (out, err)
    assert "stub-got-term" in calls(tmp_path)
    assert "Stopped by a signal: every finished frame is kept" in out


def test_merge_reports_gathers_the_shards(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from fadiv_cli.cli import cli

    out = tmp_path / "out"
    out.mkdir()
    for k, status in ((1, "done"), (3, "failed")):
        (out / f"batch_report_{k}_of_3.json").write_text(json.dumps(
            {"scenes": [{"scene": f"s{k}", "status": status}], "failed": int(status == "failed")}))
    r = CliRunner().invoke(cli, ["batch", str(tmp_path), "-o", str(out), "--merge-reports", "--json"])
    assert r.exit_code == 0, r.output
    merged = json.loads((out / "batch_report.json").read_text())
    assert (merged["shards"], merged["shards_missing"], merged["done"], merged["failed"]) == ("2 of 3", [2], 1, 1)
    assert [s["scene"] for s in merged["scenes"]] == ["s1", "s3"]


def test_batch_count_prints_the_number_of_scenes(tmp_path):
    from click.testing import CliRunner

    from conftest import write_tiny_scene
    from fadiv_cli.cli import cli

    for name in "ab":
        write_tiny_scene(tmp_path / "scenes" / name)
    r = CliRunner().invoke(cli, ["batch", str(tmp_path / "scenes"), "--count"])
    assert (r.exit_code, r.output) == (0, "2\n")
