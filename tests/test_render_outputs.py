"""What `fadiv render` says about its outputs: the size a video is really written at (odd sizes),
the --json summary's fields, and --report's overwrite rule."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from conftest import write_tiny_scene
from fadiv_cli.cli import cli


def render(*args):
    return CliRunner().invoke(cli, ["render", *map(str, args)])


def test_odd_size_video_states_the_padded_size_it_writes(tmp_path):
    import imageio.v3 as iio

    scene = write_tiny_scene(tmp_path / "scene", width=47, height=31)
    out = tmp_path / "v.mp4"
    r = render(scene, "--views", "v0,v2", "-n", "3", "-o", out, "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert (s["width"], s["height"]) == (47, 31)
    assert (s["written_width"], s["written_height"]) == (48, 32)
    frame = next(iter(iio.imiter(out)))
    assert frame.shape[:2] == (32, 48)  # what the summary says is what is in the file
    note = ("the frames are 47x31, an odd size H.264 cannot hold: the video is written 48x32, padded by repeating "
            "the last column and row of pixels (write frames with -o DIR/ to keep the exact size)")
    assert note in s["notes"]
    assert r.stderr.index("odd size") < r.stderr.index("rendering")  # said before the render starts
    assert "48x32 (H.264 needs an even size" in r.stderr


def test_odd_size_frames_are_written_as_they_are(tmp_path):
    scene = write_tiny_scene(tmp_path / "scene", width=47, height=31)
    r = render(scene, "--views", "v0,v2", "-n", "2", "-o", f"{tmp_path}/f/", "--json")
    s = json.loads(r.stdout)
    assert (s["written_width"], s["written_height"]) == (47, 31) and s["notes"] == []


def test_json_summary_carries_fps_scale_views_warnings_and_report(tmp_path):
    scene = write_tiny_scene(tmp_path / "scene", width=48, height=32)
    report = tmp_path / "r.html"
    r = render(scene, "--views", "v0,v2", "-n", "2", "--scale", "0.5", "--fps", "12", "-o", f"{tmp_path}/f/",
               "--json", "--report", report)
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["fps"] == 12 and s["scale"] == 0.5 and s["views"] == ["v0", "v2"]
    assert s["warnings"] == [] and s["report"] == str(report) and report.is_file()
    assert (s["width"], s["height"]) == (24, 16)
    r = render(scene, "--views", "v0,v2", "-n", "2", "-o", f"{tmp_path}/g/", "--json")
    assert json.loads(r.stdout)["report"] is None


def test_report_is_not_overwritten_without_overwrite(tmp_path):
    scene = write_tiny_scene(tmp_path / "scene")
    report = tmp_path / "r.html"
    report.write_text("mine")
    r = render(scene, "--views", "v0,v2", "-n", "2", "-o", tmp_path / "v.mp4", "--report", report)
    assert r.exit_code == 1
    assert r.output.strip() == f"Error: report {report} already exists: pass --overwrite to replace it"
    assert report.read_text() == "mine" and not (tmp_path / "v.mp4").exists()
    r = render(scene, "--views", "v0,v2", "-n", "2", "-o", tmp_path / "v.mp4", "--report", report, "--overwrite")
    assert r.exit_code == 0, r.output
    assert "<!DOCTYPE html>" in report.read_text()


def test_a_resumed_render_replaces_its_report(tmp_path):
    scene = write_tiny_scene(tmp_path / "scene")
    report = tmp_path / "r.html"
    args = [scene, "--views", "v0,v2", "-n", "3", "-o", f"{tmp_path}/f/", "--report", report]
    assert render(*args).exit_code == 0
    report.write_text("old")
    r = render(*args, "--resume")
    assert r.exit_code == 0, r.output
    assert "<!DOCTYPE html>" in report.read_text()


@pytest.mark.parametrize("flag", ["--mask-video", "--depth-video"])
def test_existing_side_videos_need_overwrite(tmp_path, flag):
    scene = write_tiny_scene(tmp_path / "scene")
    side = tmp_path / ("v_masks.mp4" if flag == "--mask-video" else "v_depth.mp4")
    side.write_bytes(b"old")
    model = ["--model", "plane-select-tiny", "--allow-untrained"]
    r = render(scene, "--views", "v0,v2", "-n", "2", "-o", tmp_path / "v.mp4", flag, *model)
    assert r.exit_code == 1 and "already exists: pass --overwrite to replace it" in r.output
    assert side.read_bytes() == b"old"
    r = render(scene, "--views", "v0,v2", "-n", "2", "-o", tmp_path / "v.mp4", flag, *model, "--overwrite")
    assert r.exit_code == 0, r.output
    assert side.read_bytes() != b"old"
