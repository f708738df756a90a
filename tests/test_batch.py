"""fadiv batch: discovery, failure isolation, exit code, report, resume, shards."""

from __future__ import annotations

import json

import pytest
import torch
from click.testing import CliRunner
from torch import nn

import fadiv_cli.cli.batch as batch_cli
from conftest import StandIn, write_tiny_scene
from fadiv_cli.batch import discover_scenes, parse_shard, shard
from fadiv_cli.cli import cli
from fadiv_cli.errors import BadOptionError


@pytest.fixture
def root(tmp_path):
    r = tmp_path / "scenes"
    write_tiny_scene(r / "a", seed=1)
    write_tiny_scene(r / "b" / "nested", seed=2, inputs=["v1", "v2"])
    bad = r / "c"
    write_tiny_scene(bad, seed=3)
    (bad / "v1.png").write_bytes(b"broken")
    (r / "notes").mkdir()
    (r / "notes" / "readme.txt").write_text("not a scene")
    return r


@pytest.fixture(autouse=True)
def stand_in_model(monkeypatch):
    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    return model


def test_discovery_and_shards(root):
    found = discover_scenes(root)
    assert [p.relative_to(root).as_posix() for p in found] == ["a", "b/nested", "c"]
    parts = [shard(found, k, 2) for k in (1, 2)]
    assert sorted(sum(parts, [])) == found and not set(parts[0]) & set(parts[1])
    assert parse_shard("2/5") == (2, 5)
    for bad in ("0/3", "4/3", "x", "1/0"):
        with pytest.raises(BadOptionError):
            parse_shard(bad)


def test_batch_isolates_failures_reports_and_resumes(root, tmp_path, stand_in_model):
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "3", "--json"])
    assert r.exit_code == 1, r.output  # one scene failed
    rep = json.loads((out / "batch_report.json").read_text())
    status = {s["scene"]: s["status"] for s in rep["scenes"]}
    assert status == {"a": "done", "b/nested": "done", "c": "failed"}
    bad = next(s for s in rep["scenes"] if s["scene"] == "c")
    assert "v1.png" in bad["error"]
    assert sorted(p.name for p in (out / "a" / "frames").iterdir()) == ["000000.png", "000001.png", "000002.png"]
    assert sum(stand_in_model.batches) == 6
    # re-run: complete scenes are skipped, the broken one is tried again
    r = CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "3"])
    assert r.exit_code == 1
    rep = json.loads((out / "batch_report.json").read_text())
    assert {s["scene"]: s["status"] for s in rep["scenes"]} == {"a": "skipped", "b/nested": "skipped", "c": "failed"}
    assert sum(stand_in_model.batches) == 6
    # a scene whose frames are half done resumes at the frame level
    (out / "a" / "done.json").unlink()
    (out / "a" / "frames" / "000002.png").unlink()
    CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "3"])
    assert sum(stand_in_model.batches) == 7


def test_batch_shard_and_video(root, tmp_path):
    out = tmp_path / "out"
    r = CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "2", "--shard", "1/2", "--video"])
    assert r.exit_code == 1, r.output  # round robin: shard 1 of 2 holds a and c, and c is broken
    rep = json.loads((out / "batch_report_1_of_2.json").read_text())
    assert [s["scene"] for s in rep["scenes"]] == ["a", "c"]
    import imageio.v3 as iio

    assert len(list(iio.imiter(out / "a" / "video.mp4"))) == 2
    assert not (out / "b").exists()


def test_batch_errors(tmp_path):
    r = CliRunner().invoke(cli, ["batch", str(tmp_path / "nope"), "-o", str(tmp_path / "o")])
    assert r.exit_code == 1 and "batch root" in r.output and "does not exist" in r.output
    (tmp_path / "empty").mkdir()
    r = CliRunner().invoke(cli, ["batch", str(tmp_path / "empty"), "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no scene found under" in r.output
    r = CliRunner().invoke(cli, ["batch", str(tmp_path / "empty"), "-o", str(tmp_path / "o"), "--shard", "3/2"])
    assert r.exit_code == 2 and "--shard 3/2: need 1 <= K <= N" in r.output


def test_report_carries_views_fps_scale_and_warnings_also_for_skipped_scenes(root, tmp_path):
    out = tmp_path / "out"
    args = ["batch", str(root), "-o", str(out), "-n", "2", "--fps", "12", "--scale", "0.5", "--no-preview"]
    CliRunner().invoke(cli, args)
    first = {s["scene"]: s for s in json.loads((out / "batch_report.json").read_text())["scenes"]}
    assert first["a"]["views"] == ["v0", "v1"] and first["b/nested"]["views"] == ["v1", "v2"]
    assert (first["a"]["fps"], first["a"]["scale"], first["a"]["warnings"]) == (12.0, 0.5, [])
    CliRunner().invoke(cli, args)  # the complete scenes are skipped: their figures come from done.json
    again = {s["scene"]: s for s in json.loads((out / "batch_report.json").read_text())["scenes"]}
    assert again["a"]["status"] == "skipped"
    assert {k: again["a"][k] for k in ("views", "fps", "scale", "warnings")} == \
           {k: first["a"][k] for k in ("views", "fps", "scale", "warnings")}


def test_batch_video_of_an_odd_size_says_the_size_written(tmp_path):
    import imageio.v3 as iio

    root = tmp_path / "scenes"
    write_tiny_scene(root / "odd", width=47, height=31)
    out = tmp_path / "out"
    CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "2", "--video", "--no-preview"])
    scene = json.loads((out / "batch_report.json").read_text())["scenes"][0]
    assert scene["status"] == "done"
    assert ("video.mp4 is 48x32: the frames are 47x31, an odd size H.264 cannot hold, padded by repeating the "
            "edge pixels") in scene["warnings"]
    assert next(iter(iio.imiter(out / "odd" / "video.mp4"))).shape[:2] == (32, 48)
