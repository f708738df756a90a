"""`--cameras`: every frame's camera out of fadiv render and batch, read back through fadiv's own
loaders (COLMAP text model, nerfstudio transforms.json) as the same cameras; output folders that do
not exist yet are made (and said)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import write_tiny_scene
from fadiv_cli.cli import cli
from fadiv_cli.render_job import InputOptions, prepare_inputs
from fadiv_cli.scenes import load_scene


def run(*args):
    return CliRunner().invoke(cli, [*map(str, args)])


def expected_cameras(scene, trajectory="swing", n=4, scale=1.0):
    return prepare_inputs(InputOptions(scene=scene, trajectory=trajectory, views="v0,v2", num_frames=n,
                                       scale=scale)).targets


def assert_same_cameras(got, want):
    assert len(got) == len(want)
    for a, b in zip(got, want):
        assert (a.width, a.height) == (b.width, b.height)
        for x, y in ((a.K, b.K), (a.R, b.R), (a.t, b.t)):
            np.testing.assert_allclose(x.numpy(), y.numpy(), atol=1e-9)


@pytest.fixture
def scene(tmp_path):
    return write_tiny_scene(tmp_path / "scene")


def test_fadiv_cameras_file_holds_every_frame_in_the_stated_convention(scene, tmp_path):
    out = tmp_path / "c.json"
    r = run("render", scene, "--views", "v0,v2", "-t", "swing", "-n", "4", "--scale", "0.5", "-o",
            f"{tmp_path}/f/", "--cameras", out, "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["convention"].startswith("fadiv: OpenCV camera axes") and "x ~ K (R X + t)" in data["convention"]
    assert [f["index"] for f in data["frames"]] == [0, 1, 2, 3]
    assert data["frames"][2]["file"] == "f/000002.png" and (tmp_path / data["frames"][2]["file"]).is_file()
    want = expected_cameras(scene, scale=0.5)
    from fadiv_cli.frame_cameras import read_cameras

    assert_same_cameras(read_cameras(out), want)
    assert data["frames"][0]["width"] == 24  # the frames' own size (--scale 0.5)
    assert json.loads(r.stdout)["cameras"] == str(out)
    assert not list(tmp_path.glob("*.tmp*"))  # written atomically


def test_colmap_cameras_read_back_by_the_colmap_loader(scene, tmp_path):
    proj = tmp_path / "proj"
    r = run("render", scene, "--views", "v0,v2", "-t", "swing", "-n", "4", "-o", f"{proj}/images/",
            "--cameras", proj / "sparse" / "0", "--cameras-format", "colmap")
    assert r.exit_code == 0, r.output
    back = load_scene(proj)
    assert back.format == "colmap"
    assert not back.warnings  # a model of no points (as COLMAP's known-poses models) is not warned about
    assert [v.image_path.name for v in back.views] == [f"{i:06d}.png" for i in range(4)]
    assert_same_cameras([v.camera for v in back.views], expected_cameras(scene))


def test_nerfstudio_cameras_read_back_by_the_nerfstudio_loader(scene, tmp_path):
    r = run("render", scene, "--views", "v0,v2", "-t", "swing", "-n", "3", "-o", f"{tmp_path}/frames/",
            "--cameras", tmp_path / "ns" / "transforms.json", "--cameras-format", "nerfstudio")
    assert r.exit_code == 0, r.output
    assert "created" not in r.stderr or "ns" in r.stderr
    back = load_scene(tmp_path / "ns")
    assert back.format == "nerfstudio"
    assert_same_cameras([v.camera for v in back.views], expected_cameras(scene, n=3))
    data = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    assert data["frames"][0]["file_path"] == "../frames/000000.png"
    assert data["frames"][0]["cx"] == pytest.approx(expected_cameras(scene, n=3)[0].K[0, 2].item() + 0.5)


def test_cameras_output_checks_come_before_any_work(scene, tmp_path):
    (tmp_path / "c.json").write_text("{}")
    r = run("render", scene, "-n", "2", "-o", tmp_path / "v.mp4", "--cameras", tmp_path / "c.json")
    assert r.exit_code == 1
    assert r.output.strip().splitlines()[-1] == f"Error: --cameras {tmp_path / 'c.json'} already exists: pass " \
                                               "--overwrite to replace it"
    r = run("render", scene, "-n", "2", "-o", tmp_path / "v.mp4", "--cameras", tmp_path / "c.txt")
    assert r.exit_code == 1 and "must be a .json file for --cameras-format fadiv" in r.output
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "images.txt").write_text("")
    r = run("render", scene, "-n", "2", "-o", tmp_path / "v.mp4", "--cameras", tmp_path / "m",
            "--cameras-format", "colmap")
    assert r.exit_code == 1 and "already holds a COLMAP model (images.txt)" in r.output
    assert not (tmp_path / "v.mp4").exists()


def test_video_output_names_the_frames_it_holds(scene, tmp_path):
    r = run("render", scene, "--views", "v0,v2", "-n", "2", "-o", tmp_path / "v.mp4", "--cameras", tmp_path / "c.json")
    assert r.exit_code == 0, r.output
    data = json.loads((tmp_path / "c.json").read_text())
    assert data["video"] == "v.mp4" and data["frames"][1]["file"] == "v/000001.png"


def test_missing_output_and_report_folders_are_made_and_said(scene, tmp_path):
    out = tmp_path / "new" / "deeper" / "v.mp4"
    report = tmp_path / "rep" / "r.html"
    r = run("render", scene, "--views", "v0,v2", "-n", "2", "-o", out, "--report", report, "--json")
    assert r.exit_code == 0, r.output
    assert out.is_file() and report.is_file()
    assert f"created the output folder {tmp_path / 'new' / 'deeper'}" in json.loads(r.stdout)["notes"]
    assert f"Note: created the report folder {tmp_path / 'rep'}" in " ".join(r.stderr.split())


def test_a_failing_render_leaves_no_folder_it_made(tmp_path):
    r = run("render", tmp_path / "no-scene", "-n", "2", "-o", tmp_path / "new" / "v.mp4")
    assert r.exit_code == 1 and "does not exist" in r.output
    assert not (tmp_path / "new").exists()


def test_output_under_a_file_is_still_refused(scene, tmp_path):
    (tmp_path / "afile").write_text("x")
    r = run("render", scene, "-n", "2", "-o", tmp_path / "afile" / "a" / "v.mp4")
    assert r.exit_code == 1
    assert r.output.strip().splitlines()[-1] == (f"Error: output folder {tmp_path / 'afile' / 'a'} cannot be made: "
                                                 f"{tmp_path / 'afile'} is a file, not a folder: choose another -o")


def test_batch_cameras_per_scene_and_a_rerun_adds_them_without_rendering(tmp_path):
    root = tmp_path / "root"
    scene = write_tiny_scene(root / "a")
    out = tmp_path / "new" / "out"
    r = run("batch", root, "-o", out, "-n", "3", "--views", "v0,v2", "--no-preview")
    assert r.exit_code == 0, r.output
    assert f"Note: created the output folder {out}" in " ".join(r.stderr.split())
    r = run("batch", root, "-o", out, "-n", "3", "--views", "v0,v2", "--no-preview", "--cameras", "colmap",
            "--json")
    assert r.exit_code == 0, r.output
    rep = json.loads(r.stdout)["scenes"][0]
    assert rep["status"] == "done" and rep["rendered"] == 0  # the frames were kept; only the cameras are new
    back = load_scene(out / "a")
    assert back.format == "colmap" and back.views[0].image_path == out / "a" / "frames" / "000000.png"
    assert_same_cameras([v.camera for v in back.views], expected_cameras(scene, "interpolate", 3))
    r = run("batch", root, "-o", out, "-n", "3", "--views", "v0,v2", "--no-preview", "--cameras", "colmap",
            "--json")
    assert json.loads(r.stdout)["scenes"][0]["status"] == "skipped"


def test_report_heads_plane_weights_by_their_kind(scene, tmp_path):
    r = run("render", scene, "--views", "v0,v2", "-n", "2", "-o", f"{tmp_path}/f/", "--model", "plane-select",
            "--masks", tmp_path / "m", "--report", tmp_path / "r.html")
    assert r.exit_code == 0, r.output
    html = (tmp_path / "r.html").read_text()
    assert "<h3>Plane weights (softmax over the planes)</h3>" in html and "Soft masks" not in html


def test_batch_html_report_gives_the_padded_video_size(tmp_path):
    root = tmp_path / "scenes"
    write_tiny_scene(root / "odd", width=47, height=31)
    r = run("batch", root, "-o", tmp_path / "out", "-n", "2", "--video", "--no-preview")
    assert r.exit_code == 0, r.output
    html = (tmp_path / "out" / "report.html").read_text()
    assert "47x31 (the video is 48x32: H.264 needs an even size, padded)" in html
