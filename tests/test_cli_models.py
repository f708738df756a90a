"""Every kind of renderer goes through the commands that take `--model`: render (with masks), eval, batch.
(A regression: a variant whose config has no `soft_masks` field, like plane-select, once crashed them.)"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from fadiv_cli.cli import cli
from conftest import write_tiny_scene

LEARNED = ["fadiv-test-tiny", "plane-select-tiny"]  # paper architecture, plane-select architecture


def run(*args):
    result = CliRunner().invoke(cli, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return result


@pytest.mark.parametrize("model", LEARNED)
def test_render_with_masks(tmp_path, model):
    scene = write_tiny_scene(tmp_path / "scene")
    r = run("render", scene, "-t", "interpolate", "-n", "2", "-o", f"{tmp_path}/out/", "--model", model,
            "--allow-untrained", "--masks", tmp_path / "masks", "--json")
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["000000.png", "000001.png"]
    masks = np.load(tmp_path / "masks" / "000001.npy")
    assert masks.dtype == np.float16 and masks.ndim == 3 and masks.shape[1:] == (32, 48)
    assert np.isfinite(masks.astype(np.float32)).all()


@pytest.mark.parametrize("model", LEARNED)
def test_eval(tmp_path, model):
    scene = write_tiny_scene(tmp_path / "scene")
    r = run("eval", scene, "--inputs", "v0,v2", "--targets", "v1", "--model", model, "--allow-untrained", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["model"] == model and [t["target"] for t in out["targets"]] == ["v1"]
    assert out["targets"][0]["psnr"] > 5


@pytest.mark.parametrize("model", LEARNED)
def test_batch(tmp_path, model):
    write_tiny_scene(tmp_path / "root" / "a")
    r = run("batch", tmp_path / "root", "-o", tmp_path / "out", "-n", "2", "--model", model, "--allow-untrained")
    assert r.exit_code == 0, r.output
    rep = json.loads((tmp_path / "out" / "batch_report.json").read_text())
    assert [s["status"] for s in rep["scenes"]] == ["done"]


def test_former_name_works_with_a_note(tmp_path):
    scene = write_tiny_scene(tmp_path / "scene")
    r = run("eval", scene, "--inputs", "v0,v2", "--targets", "v1", "--model", "fadiv-default-tiny", "--allow-untrained",
            "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["model"] == "plane-select-tiny"
    assert r.stderr.splitlines()[0] == (
        "Note: model 'fadiv-default-tiny' is now called 'plane-select-tiny'; the old name still works")


def test_bench_speed_skips_mixed_scale_where_a_model_has_none():
    r = run("bench", "speed", "--variants", "plane-select-tiny,fadiv-test-tiny", "--e2e", "", "--resolution", "64x48",
            "--frames", "2", "--repeats", "1", "--batches", "1", "--planes", "8", "--matmul-size", "128", "--json")
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert [m["model"] for m in res["mixed_scale"]] == ["fadiv-test-tiny"]
