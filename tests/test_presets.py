"""`fadiv train --preset paper-interp|paper-extrap`, --print-config, --init-from, the RealEstate10k
validation hold-out and best.safetensors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from click.testing import CliRunner

from fadiv_cli.models.loading import load_checkpoint
from fadiv_cli.cli import cli
from fadiv_cli.data import RealEstate10k, is_held_out
from fadiv_cli.train import TrainConfig, Trainer, per_process_batch, resolved_config, validation_samples


def write_re10k(root, names, n=24, w=40, h=30):
    """RealEstate10k camera files and frames: a camera moving along +x, textured frames."""
    import cv2

    rng = np.random.default_rng(0)
    for name in names:
        (root / name).mkdir(parents=True)
        lines = ["https://www.youtube.com/watch?v=test"]
        base = rng.integers(0, 255, (h, w * 2, 3), dtype=np.uint8)
        for i in range(n):
            ts = str(1000000 + 33366 * i)
            pose = [1, 0, 0, -0.02 * i, 0, 1, 0, 0, 0, 0, 1, 0]
            lines.append(" ".join([ts, "0.9", "1.2", "0.5", "0.5", "0", "0"] + [str(v) for v in pose]))
            cv2.imwrite(str(root / name / f"{ts}.png"), np.ascontiguousarray(base[:, i % w : i % w + w]))
        (root / f"{name}.txt").write_text("\n".join(lines) + "\n")
    return root


def _names(fraction=0.5):
    """Four sequence names held out at `fraction` and four not."""
    held = [f"s{i}" for i in range(200) if is_held_out(f"s{i}", fraction)][:2]
    kept = [f"s{i}" for i in range(200) if not is_held_out(f"s{i}", fraction)][:2]
    return held, kept


def _print(args):
    r = CliRunner().invoke(cli, ["train", "--print-config", *args])
    assert r.exit_code == 0, r.output
    return yaml.safe_load(r.stdout), r.stderr


@pytest.mark.parametrize("preset, extrap", [("paper-interp", 0.0), ("paper-extrap", 0.8)])
def test_print_config_shows_the_paper_settings(preset, extrap, tmp_path):
    cfg, err = _print(["--preset", preset])
    assert cfg["variant"] == "fadiv-32" and cfg["synthetic"] is False
    assert (cfg["width"], cfg["height"]) == (512, 288)
    assert cfg["global_batch_size"] == 20 and cfg["batch_size"] == 20  # one process
    assert cfg["lr"] == 1e-4 and cfg["betas"] == [0.4, 0.9]
    assert cfg["loss_perceptual"] > 0 and cfg["extrapolation_prob"] == extrap
    assert cfg["re10k_val_fraction"] == 0.2 and cfg["best_from_step"] == 300000
    assert cfg["iterations"] == 350000 and cfg["preset"] == preset
    assert "--re10k ROOT" in err and "--vgg-weights" in err
    assert ("--init-from" in err) == (preset == "paper-extrap")
    assert not list(tmp_path.iterdir())


def test_explicit_options_override_the_preset():
    cfg, _ = _print(["--preset", "paper-interp", "--width", "64", "--variant", "fadiv-19", "--batch-size", "3"])
    assert (cfg["width"], cfg["height"], cfg["variant"]) == (64, 288, "fadiv-19")
    assert cfg["batch_size"] == 3 and cfg["global_batch_size"] == 0
    cfg, err = _print(["--width", "48"])  # no preset: the defaults
    assert cfg["width"] == 48 and cfg["variant"] == TrainConfig().variant and err == ""


def test_global_batch_is_split_over_processes():
    data, _ = resolved_config(".", preset="paper-interp", world_size=2)
    assert data["batch_size"] == 10
    assert per_process_batch(TrainConfig(global_batch_size=20), 4).batch_size == 5
    with pytest.raises(Exception, match="cannot be split over 3 processes"):
        per_process_batch(TrainConfig(global_batch_size=20), 3)


def test_preset_refuses_to_start_without_what_it_needs(tmp_path):
    root = write_re10k(tmp_path / "re", ["a"])
    run = lambda *a: CliRunner().invoke(cli, ["train", "-o", str(tmp_path / "run"), *a])
    r = run("--preset", "paper-interp", "--re10k", str(root))
    assert r.exit_code == 2 and "--vgg-weights" in r.output and "--allow-ssim-loss" in r.output
    assert "Traceback" not in r.output
    r = run("--preset", "paper-interp", "--allow-ssim-loss")
    assert r.exit_code == 2 and "RealEstate10k only" in r.output and "--re10k ROOT" in r.output
    r = run("--preset", "paper-extrap", "--allow-ssim-loss", "--re10k", str(root))
    assert r.exit_code == 2 and "--init-from CKPT" in r.output
    r = run("--preset", "paper-extrap", "--allow-ssim-loss", "--re10k", str(root), "--init-from",
            str(tmp_path / "nope.safetensors"))
    assert r.exit_code == 2 and "no such checkpoint" in r.output
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_validation_draws_from_held_out_sequences_only(tmp_path):
    held, kept = _names()
    root = write_re10k(tmp_path, held + kept)
    assert {s.name for s in RealEstate10k(root, 32, 24, holdout=0.5).sequences} == set(kept)
    assert {s.name for s in RealEstate10k(root, 32, 24, holdout=0.5, part="val").sequences} == set(held)
    cfg = TrainConfig(synthetic=False, re10k_root=str(root), re10k_val_fraction=0.5, width=32, height=24,
                      val_scenes=3, extrapolation_prob=0.0)
    val = validation_samples(cfg, 2)
    assert len(val) == 3 and all(s.task == "interpolation" for s in val)


SMALL = ["--variant", "fadiv-test-tiny", "--width", "32", "--height", "24", "--global-batch-size", "2",
         "--iterations", "2", "--val-every", "1", "--val-scenes", "2", "--best-from-step", "0", "--threads", "1",
         "--precision", "fp32", "--re10k-val-fraction", "0.5", "--allow-ssim-loss", "--checkpoint-every", "100"]


def _train_interp(tmp_path):
    """(the RealEstate10k root, the run folder) of a small paper-interp run on written sequences."""
    held, kept = _names()
    root = write_re10k(tmp_path / "re", held + kept)
    interp = tmp_path / "interp"
    r = CliRunner().invoke(cli, ["train", "--preset", "paper-interp", "--re10k", str(root), "-o", str(interp), *SMALL])
    assert r.exit_code == 0, r.output
    return root, interp


def test_paper_presets_train_interpolation_then_extrapolation_from_it(tmp_path):
    root, interp = _train_interp(tmp_path)
    saved = yaml.safe_load((interp / "config.yaml").read_text())
    assert saved["preset"] == "paper-interp" and saved["synthetic"] is False and saved["batch_size"] == 2
    log = [json.loads(x) for x in (interp / "log.jsonl").read_text().splitlines()]
    vals = {e["step"]: e["val_psnr"] for e in log if e["event"] == "val"}
    bests = [e for e in log if e["event"] == "best"]
    assert sorted(vals) == [0, 1, 2] and bests
    best = max(vals.values())
    assert bests[-1]["val_psnr"] == best
    best_ck = load_checkpoint(interp / "checkpoints" / "best.safetensors")
    assert best_ck.step == bests[-1]["step"]
    r = CliRunner().invoke(cli, ["train", "-o", str(interp), "--resume", "auto", "--iterations", "3"])
    assert r.exit_code == 0, r.output  # checked when it started: not asked for --allow-ssim-loss again

    # extrapolation: weights of the interpolation network, fresh optimizer and step
    cfg = TrainConfig(variant="fadiv-test-tiny", synthetic=False, re10k_root=str(root), width=32, height=24,
                      batch_size=2, iterations=0, val_scenes=0, threads=1, precision="fp32",
                      init_from=str(interp / "checkpoints" / "best.safetensors"), extrapolation_prob=0.8)
    t = Trainer(cfg, tmp_path / "extrap")
    assert t.step_count == 0 and not t.optimizer.state
    for k, v in t.model.state_dict().items():
        assert torch.equal(v, best_ck.state_dict[k].to(v.dtype)), k
    r = CliRunner().invoke(cli, ["train", "--preset", "paper-extrap", "--re10k", str(root), "-o",
                                 str(tmp_path / "extrap2"), "--init-from", cfg.init_from, *SMALL])
    assert r.exit_code == 0, r.output
    assert "weights from" in r.output


def test_init_from_refuses_another_variant(tmp_path):
    root, interp = _train_interp(tmp_path)
    r = CliRunner().invoke(cli, ["train", "--preset", "paper-extrap", "--re10k", str(root), "-o", str(tmp_path / "x"),
                                 "--init-from", str(interp / "checkpoints" / "last.safetensors"),
                                 *SMALL[2:], "--variant", "fadiv-test-tiny-nosm"])
    assert r.exit_code == 1 and "holds variant 'fadiv-test-tiny'" in r.output


OPEN_SETTINGS = {"vgg_layers", "vgg_layer_weights", "lambda_1", "lambda_p", "loss_without_vgg_weights",
                 "time_reversal", "mixed_precision", "validation_size", "third_source_rule"}


def test_print_config_names_the_settings_the_paper_leaves_open(tmp_path):
    cfg, _ = _print(["--preset", "paper-interp", "--precision", "auto"])
    block = cfg["defaults_not_from_paper"]
    assert set(block) == OPEN_SETTINGS and all(set(v) == {"value", "paper"} for v in block.values())
    assert block["vgg_layers"]["value"] == ["relu1_2", "relu2_2", "relu3_4", "relu4_4", "relu5_4"]
    assert len(block["vgg_layer_weights"]["value"]) == 5
    assert block["lambda_1"]["value"] == 1.0 and block["lambda_p"]["value"] == 0.1
    assert "50%" in block["time_reversal"]["value"]
    assert "GradScaler" in block["mixed_precision"]["value"]
    assert block["validation_size"]["value"].startswith("256 triplets of the held-out RealEstate10k")
    assert "4-13 frames" in block["third_source_rule"]["value"]
    cfg, _ = _print(["--loss-perceptual", "0.3", "--precision", "fp32", "--val-scenes", "7"])
    block = cfg["defaults_not_from_paper"]
    assert block["lambda_p"]["value"] == 0.3 and block["mixed_precision"]["value"].startswith("none")
    assert block["validation_size"]["value"] == "7 held-out synthetic scenes"


def test_printed_config_reads_back_as_a_config_file(tmp_path):
    r = CliRunner().invoke(cli, ["train", "--print-config", "--width", "48", "--variant", "fadiv-test-tiny"])
    assert r.exit_code == 0, r.output
    (tmp_path / "c.yaml").write_text(r.stdout)
    again, _ = _print(["--config", str(tmp_path / "c.yaml")])
    assert yaml.safe_load(r.stdout) == again and again["width"] == 48


def test_readme_table_of_open_settings_matches_the_code():
    from pathlib import Path

    from fadiv_cli.data import THIRD_SOURCE_GAP, TIME_REVERSAL_PROB
    from fadiv_cli.losses import VGG_LAYER_NAMES

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    row = next(line for line in readme.splitlines() if line.startswith("| VGG-19 layers"))
    assert row.endswith("| " + ", ".join(VGG_LAYER_NAMES) + " |")
    assert f"{TIME_REVERSAL_PROB:.0%}".replace("%", " %") + " of the RealEstate10k triplets" in readme
    assert f"{THIRD_SOURCE_GAP[0]}-{THIRD_SOURCE_GAP[1]} frames beyond the nearest source" in readme
