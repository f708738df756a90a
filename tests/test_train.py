"""Training: loss goes down, resume continues exactly, Ctrl-C saves, torchrun with 2 gloo processes, losses."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from conftest import forked_child_finishes, free_port
from fadiv_cli.errors import BadOptionError, CheckpointError
from fadiv_cli.losses import VGG19Features, ViewSynthesisLoss, load_vgg19, ssim
from fadiv_cli.models.registry import get_variant
from fadiv_cli.synthetic import SynthConfig, make_sample
from fadiv_cli.train import TrainConfig, load_state, psv_batch, train

TINY = dict(variant="fadiv-default-tiny", width=32, height=24, batch_size=2, val_scenes=2, threads=1,
            precision="fp32", log_every=1, checkpoint_every=100, val_every=100)


def test_two_training_steps_of_the_tiny_variant_lower_the_loss():
    torch.manual_seed(0)
    model = get_variant("fadiv-default-tiny").build()
    cfg = SynthConfig(width=32, height=24, max_layers=3)
    batch = psv_batch([make_sample(s, cfg) for s in range(4)], model.num_planes, None)
    loss_fn = ViewSynthesisLoss()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2, betas=(0.4, 0.9))

    def loss():
        return loss_fn(model(batch.volume, batch.valid)["rgb"], batch.target)[0]

    first = loss()
    for _ in range(2):
        opt.zero_grad()
        loss().backward()
        opt.step()
    with torch.no_grad():
        assert float(loss()) < float(first)


def test_resume_continues_from_the_same_step_and_optimizer_state(tmp_path):
    straight = tmp_path / "straight"
    train(TrainConfig(**TINY, iterations=4), straight)
    part = tmp_path / "part"
    train(TrainConfig(**TINY, iterations=2), part)
    s2 = load_state(part / "checkpoints" / "last.safetensors")
    assert s2["step"] == 2
    exp_avg = s2["optimizer"]["state"][0]["exp_avg"]
    assert float(exp_avg.abs().sum()) > 0
    events = []
    train(TrainConfig(**TINY, iterations=4), part, resume=part / "checkpoints" / "last.safetensors",
          on_event=events.append)
    start = next(e for e in events if e["event"] == "start")
    assert start["step"] == 2 and start["resumed"]
    steps = [e["step"] for e in events if e["event"] == "step"]
    assert steps == [3, 4]
    a = load_state(straight / "checkpoints" / "last.safetensors")
    b = load_state(part / "checkpoints" / "last.safetensors")
    assert a["step"] == b["step"] == 4
    for k in a["model"]:  # same data per step + restored Adam moments = the same weights
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(a["optimizer"]["state"][0]["exp_avg_sq"], b["optimizer"]["state"][0]["exp_avg_sq"])
    log = [json.loads(line) for line in (part / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log if r["event"] == "step"] == [1, 2, 3, 4]
    assert (part / "curve.png").stat().st_size > 1000


def test_interrupt_saves_a_checkpoint_at_the_current_step(tmp_path):
    def stop_at_3(e):
        if e["event"] == "step" and e["step"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(TrainConfig(**TINY, iterations=10), tmp_path, on_event=stop_at_3)
    assert load_state(tmp_path / "checkpoints" / "last.safetensors")["step"] == 3


def test_resume_refuses_another_variant(tmp_path):
    train(TrainConfig(**TINY, iterations=1), tmp_path)
    cfg = TrainConfig(**{**TINY, "variant": "fadiv-test-tiny"}, iterations=2)
    with pytest.raises(CheckpointError, match="holds variant"):
        train(cfg, tmp_path / "x", resume=tmp_path / "checkpoints" / "last.safetensors")


def test_config_validation_and_yaml(tmp_path):
    with pytest.raises(BadOptionError, match="unknown keys"):
        TrainConfig.from_dict({"learning_rate": 1e-3})
    with pytest.raises(BadOptionError, match="no training data"):
        TrainConfig(synthetic=False)
    assert TrainConfig().lr == 1e-4 and TrainConfig().betas == (0.4, 0.9)
    from fadiv_cli.cli import cli

    yml = tmp_path / "t.yaml"
    yml.write_text("variant: fadiv-default-tiny\nwidth: 32\nheight: 24\nbatch_size: 1\niterations: 1\n"
                   "val_scenes: 1\nthreads: 1\nprecision: fp32\n")
    run = tmp_path / "run"
    r = CliRunner().invoke(cli, ["train", "-c", str(yml), "-o", str(run)])
    assert r.exit_code == 0, r.output
    assert load_state(run / "checkpoints" / "last.safetensors")["step"] == 1
    r = CliRunner().invoke(cli, ["train", "-c", str(yml), "-o", str(run)])
    assert r.exit_code == 1 and "already holds a training run" in r.output
    r = CliRunner().invoke(cli, ["train", "-o", str(run), "--resume", "auto", "--iterations", "2"])
    assert r.exit_code == 0, r.output
    assert load_state(run / "checkpoints" / "last.safetensors")["step"] == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("widht: 3\n")
    r = CliRunner().invoke(cli, ["train", "-c", str(bad), "-o", str(tmp_path / "r2")])
    assert r.exit_code == 2 and "unknown keys ['widht']" in r.output


def test_torchrun_two_gloo_processes_run_two_steps(tmp_path):
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(free_port()),
           "-m", "fadiv_cli", "train", "-o", str(out), "--variant", "fadiv-default-tiny", "--width", "32",
           "--height", "24", "--batch-size", "1", "--iterations", "2", "--val-scenes", "1", "--threads", "1",
           "--precision", "fp32", "--device", "cpu"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    st = load_state(out / "checkpoints" / "last.safetensors")
    assert st["step"] == 2 and st["extra"]["samples_seen"] == 4  # 2 steps x 2 processes x 1 sample
    start = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in start if r["event"] == "step"][-1] == 2


def test_vgg19_loads_torchvision_layout_and_adds_the_perceptual_term(tmp_path):
    net = VGG19Features()
    state = {k: torch.randn_like(v) * 0.01 for k, v in net.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(2, 2)  # other torchvision keys are ignored
    path = tmp_path / "vgg19.pth"
    torch.save(state, path)
    vgg = load_vgg19(path)
    assert not any(p.requires_grad for p in vgg.parameters())
    loss_fn = ViewSynthesisLoss(vgg=vgg)
    x, y = torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32)
    loss, terms = loss_fn(x, y)
    assert "perceptual" in terms and terms["perceptual"] > 0
    assert float(loss_fn(x, x)[0]) == pytest.approx(0.0, abs=1e-6)
    del state["features.0.weight"]
    torch.save(state, path)
    with pytest.raises(CheckpointError, match="lack"):
        load_vgg19(path)


def test_ssim_of_identical_images_is_one_and_drops_with_noise():
    x = torch.rand(2, 3, 24, 24)
    assert float(ssim(x, x)) == pytest.approx(1.0, abs=1e-5)
    assert float(ssim(x, (x + 0.3 * torch.randn_like(x)).clamp(0, 1))) < 0.9
    loss, terms = ViewSynthesisLoss()(x, x)
    assert "ssim" in terms and float(loss) == pytest.approx(0.0, abs=1e-5)


def test_untrained_default_net_reproduces_the_classic_renderer():
    """The learned layers start at zero: the output is the classical renderer's (holes aside), with
    its colours mixed over every plane (as the net's classical part mixes them: `colour_reach`
    covering all planes, no per-pixel sharpening) and with its box windows."""
    from fadiv_cli.models.classic import ClassicRenderer
    from fadiv_cli.models.plane_select import PlaneSelectConfig, PlaneSelectNet

    cfg = PlaneSelectConfig(num_planes=24, plane_group=3, widths=(8, 8, 8), cost_windows=(3, 7), shift=3)
    net = PlaneSelectNet(cfg).eval()
    classic = ClassicRenderer(num_planes=24, window=7, cost_scale=1, temperature=cfg.init_temperature,
                              brightness_floor=cfg.brightness_floor, min_support=cfg.min_support,
                              shift=cfg.shift, view_power=cfg.view_power, texture=0.0, colour_reach=24, sharpen=0.0,
                              window_passes=1)
    samples = [make_sample(s, SynthConfig(width=64, height=48), task="interpolation") for s in (1, 2)]
    batch = psv_batch(samples, 24, None)
    with torch.no_grad():
        a = net(batch.volume, batch.valid)
        c = classic(batch.volume, batch.valid)
    b = c["rgb"]
    seen = (batch.valid.amax(dim=(1, 2)) > 0).expand_as(b)  # pixels some view sees on some plane
    diff = (a["rgb"] - b).abs()[seen]
    assert float(diff.median()) < 1e-4 and float(diff.mean()) < 5e-3
    # the plane each pixel comes from (the source of depth export) agrees too
    both = torch.isfinite(a["plane_index"]) & torch.isfinite(c["plane_index"])
    assert float(both.float().mean()) > 0.9
    assert float((a["plane_index"] - c["plane_index"])[both].abs().median()) < 0.05
    assert a["masks"].shape == (2, 24, 48, 64)
    torch.testing.assert_close(a["masks"].sum(1), torch.ones(2, 48, 64))


def test_data_loader_workers_give_the_same_run(tmp_path):
    train(TrainConfig(**TINY, iterations=3), tmp_path / "a")
    train(TrainConfig(**TINY, iterations=3, workers=2), tmp_path / "b")
    a = load_state(tmp_path / "a" / "checkpoints" / "last.safetensors")["model"]
    b = load_state(tmp_path / "b" / "checkpoints" / "last.safetensors")["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k])


def test_resume_from_a_checkpoint_file_reuses_its_training_settings(tmp_path):
    from fadiv_cli.cli import cli

    train(TrainConfig(**TINY, iterations=1), tmp_path / "a")
    ck = tmp_path / "a" / "checkpoints" / "last.safetensors"
    r = CliRunner().invoke(cli, ["train", "-o", str(tmp_path / "b"), "--resume", str(ck), "--iterations", "2"])
    assert r.exit_code == 0, r.output
    st = load_state(tmp_path / "b" / "checkpoints" / "last.safetensors")
    assert st["step"] == 2 and st["variant"] == "fadiv-default-tiny"
    assert st["extra"]["train_config"]["width"] == 32
    r = CliRunner().invoke(cli, ["train", "-o", str(tmp_path / "c"), "--resume", str(tmp_path / "nope.safetensors")])
    assert r.exit_code == 2 and "no such checkpoint file" in r.output


def test_a_batch_of_one_that_batch_norm_cannot_train_is_refused_before_any_file(tmp_path):
    from fadiv_cli.cli import cli

    out = tmp_path / "run"
    args = ["train", "-o", str(out), "--variant", "fadiv-test-tiny", "--width", "16", "--height", "16",
            "--iterations", "1", "--val-scenes", "1", "--threads", "1"]
    r = CliRunner().invoke(cli, args + ["--batch-size", "1"])
    assert r.exit_code == 2, r.output
    assert ("Error: training fadiv-test-tiny at 16x16 with a batch of 1 (per process) leaves its batch normalisation "
            "a single value per channel") in r.output
    assert "--batch-size 2 or more" in r.output and "Traceback" not in r.output
    assert not out.exists()
    r = CliRunner().invoke(cli, args + ["--batch-size", "2"])  # two samples: two values per channel
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["train", "-o", str(tmp_path / "wide"), "--variant", "fadiv-test-tiny", "--width",
                                 "32", "--height", "16", "--batch-size", "1", "--iterations", "1", "--val-scenes", "1",
                                 "--threads", "1"])
    assert r.exit_code == 0, r.output  # 2x1 at the coarsest level: trains


def test_train_notes_a_former_variant_name_and_resumes_under_either(tmp_path):
    from fadiv_cli.cli import cli

    note = "Note: model 'fadiv-default-tiny' is now called 'plane-select-tiny'; the old name still works"
    base = ["--width", "32", "--height", "24", "--batch-size", "2", "--val-scenes", "1", "--threads", "1"]
    r = CliRunner().invoke(cli, ["train", "-o", str(tmp_path / "a"), "--variant", "fadiv-default-tiny",
                                 "--iterations", "1", *base])
    assert r.exit_code == 0, r.output
    assert r.stderr.splitlines()[0] == note
    r = CliRunner().invoke(cli, ["train", "--print-config", "--variant", "fadiv-default-tiny"])
    assert r.exit_code == 0 and r.stderr.splitlines()[0] == note
    r = CliRunner().invoke(cli, ["train", "-o", str(tmp_path / "a"), "--resume", "auto", "--variant",
                                 "plane-select-tiny", "--iterations", "2", *base])
    assert r.exit_code == 0, r.output  # the checkpoint's former name and the current one are the same variant
    assert load_state(tmp_path / "a" / "checkpoints" / "last.safetensors")["step"] == 2
    r = CliRunner().invoke(cli, ["train", "-o", str(tmp_path / "b"), "--variant", "plane-select-tiny",
                                 "--iterations", "1", *base])
    assert r.exit_code == 0 and "Note:" not in r.stderr


def test_data_loader_workers_forked_after_cv2_used_its_threads_can_warp():
    """A DataLoader worker forked while cv2's thread pool has threads (any earlier cv2 call
    split over threads, e.g. a frame written) warps its PSV instead of hanging in
    cv2.setNumThreads: fadiv_cli.train stops the pool around each fork."""
    import cv2
    import numpy as np

    from fadiv_cli.psv import plane_sweep

    prev = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        cv2.GaussianBlur(np.random.rand(1080, 1920).astype(np.float32), (9, 9), 0)  # the pool has threads now
        sample = make_sample(0, SynthConfig(width=32, height=24))

        def child():
            vol = plane_sweep(sample.images, sample.sources, [sample.target], torch.tensor([1.0, 2.0]))
            assert vol.volume.shape[2] == 2

        assert forked_child_finishes(child), "the forked worker hung in cv2"
        assert cv2.getNumThreads() == 2  # the parent's count is back after the fork
    finally:
        cv2.setNumThreads(prev)
