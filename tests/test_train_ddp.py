"""`fadiv train` under DDP, two gloo processes on the CPU (as torchrun starts them): one stop decision
for every rank (--max-hours by rank 0's clock, a signal), the checkpoint written before exit, the
logged loss the mean over the global batch, --print-config printed once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import free_port

ROOT = Path(__file__).resolve().parents[1]

RUNNER = """
import json, os, sys, time, types
import fadiv_cli.train as t

rank = int(os.environ["RANK"])
if os.environ.get("FAST_CLOCK") == str(rank):  # this rank's clock runs 1000 times fast: it must decide nothing
    real, t0 = time.time, time.time()
    fast = types.ModuleType("fast_time")
    fast.__dict__.update(vars(time))
    fast.time = lambda: t0 + (real() - t0) * 1000
    t.time = fast
step = t.Trainer.step

def recorded(self, batch):  # every rank's own loss, to compare with what rank 0 logs
    loss, terms = step(self, batch)
    with open(os.environ["LOSSES"] + f".{rank}", "a") as f:
        f.write(json.dumps([self.step_count, float(loss)]) + "\\n")
    return loss, terms

t.Trainer.step = recorded
from fadiv_cli.cli import main
sys.argv = ["fadiv"] + sys.argv[1:]
main()
"""

CONFIG = ("variant: plane-select-tiny\nwidth: 32\nheight: 24\nbatch_size: 2\nval_scenes: 0\nthreads: 1\n"
          "precision: fp32\nlog_every: 1\ncheckpoint_every: 100000\nval_every: 100000\n")


def start_ranks(tmp_path, *args, extra_env=None, world=2):
    script = tmp_path / "run_rank.py"
    script.write_text(RUNNER)
    (tmp_path / "c.yaml").write_text(CONFIG)
    port = free_port()
    procs = []
    for rank in range(world):
        env = dict(os.environ, PYTHONPATH=str(ROOT), RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world),
                   LOCAL_WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
                   LOSSES=str(tmp_path / "losses"), COLUMNS="200", **(extra_env or {}))
        procs.append(subprocess.Popen([sys.executable, str(script), "train", "-c", str(tmp_path / "c.yaml"), *args],
                                      cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True))
    return procs


def finish(procs, timeout=240):
    out = []
    t0 = time.monotonic()
    for p in procs:
        try:
            out.append(p.communicate(timeout=max(1, timeout - (time.monotonic() - t0))))
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise AssertionError("a rank hangs (waiting in a collective for a rank that left?)") from None
    return [p.returncode for p in procs], out


def logged_steps(run: Path) -> list[dict]:
    if not (run / "log.jsonl").is_file():
        return []
    return [r for r in map(json.loads, (run / "log.jsonl").read_text().splitlines()) if r["event"] == "step"]


@pytest.mark.slow
def test_max_hours_is_one_decision_with_a_checkpoint_and_the_global_mean_loss(tmp_path):
    from fadiv_cli.train import load_state

    run = tmp_path / "run"
    procs = start_ranks(tmp_path, "-o", str(run), "--iterations", "100000", "--max-hours", str(4 / 3600),
                        "--global-batch-size", "4", extra_env={"FAST_CLOCK": "1"})
    codes, out = finish(procs)
    assert codes == [0, 0], out
    state = load_state(run / "checkpoints" / "last.safetensors")
    steps = logged_steps(run)
    assert state["step"] == steps[-1]["step"] >= 1  # the checkpoint holds the last step both ranks took
    ends = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    per_rank = [dict(json.loads(x) for x in Path(f"{tmp_path / 'losses'}.{r}").read_text().splitlines())
                for r in (0, 1)]
    assert len(per_rank[0]) == len(per_rank[1]) == state["step"]  # rank 1's fast clock stopped nobody early
    for rec in steps:  # rank 0 logs the mean over the global batch, not its own half
        mean = (per_rank[0][rec["step"]] + per_rank[1][rec["step"]]) / 2
        assert rec["loss"] == pytest.approx(mean, rel=1e-6), (rec, per_rank)
    assert per_rank[0][1] != pytest.approx(per_rank[1][1], rel=1e-6)
    assert ends and "done: step" in out[0][1]


@pytest.mark.slow
def test_sigterm_to_a_rank_stops_every_rank_after_the_same_step_with_a_checkpoint(tmp_path):
    from fadiv_cli.train import load_state

    run = tmp_path / "run"
    procs = start_ranks(tmp_path, "-o", str(run), "--iterations", "100000")
    t0 = time.monotonic()
    while len(logged_steps(run)) < 2:
        assert all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        assert time.monotonic() - t0 < 180, "training did not start"
        time.sleep(0.1)
    procs[1].send_signal(signal.SIGTERM)  # one rank told to stop: every rank stops (torchrun tells them all)
    codes, out = finish(procs)
    assert codes == [143, 143], out
    assert "Terminated." in out[0][1] and "Traceback" not in out[0][1] + out[1][1]
    state = load_state(run / "checkpoints" / "last.safetensors")
    lens = [len(Path(f"{tmp_path / 'losses'}.{r}").read_text().splitlines()) for r in (0, 1)]
    assert lens[0] == lens[1] == state["step"]  # both ranks stopped after the same step, which was saved


def test_print_config_under_torchrun_is_printed_by_rank_0_only(tmp_path):
    from click.testing import CliRunner

    from fadiv_cli.cli import cli

    (tmp_path / "c.yaml").write_text(CONFIG)
    for rank, printed in (("0", True), ("1", False)):
        r = CliRunner().invoke(cli, ["train", "-c", str(tmp_path / "c.yaml"), "--print-config"],
                               env={"RANK": rank, "WORLD_SIZE": "2"})
        assert r.exit_code == 0, r.output
        assert ("variant: plane-select-tiny" in r.output) == printed
