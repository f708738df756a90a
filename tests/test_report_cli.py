"""The report and preview through the commands: `fadiv batch` writes OUTDIR/report.html, `fadiv render
--report FILE` and `--preview`; links resolve, failures are shown, and Chromium plays the videos."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from conftest import write_tiny_scene
from fadiv_cli.cli import cli
from test_report import CHROMIUM, broken_links, browser_view, parse

pytest.importorskip("matplotlib")


@pytest.fixture
def root(tmp_path):
    r = tmp_path / "scenes"
    write_tiny_scene(r / "a", seed=1)
    write_tiny_scene(r / "b <odd> & name", seed=2)
    bad = r / "c"
    write_tiny_scene(bad, seed=3)
    (bad / "v1.png").write_bytes(b"broken")
    return r


def text_of(report):
    return "".join(parse(report).text)


def test_batch_writes_an_html_report(root, tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "3", "--video"])
    assert res.exit_code == 1, res.output  # one scene failed
    report = out / "report.html"
    assert report.is_file()
    assert broken_links(report) == []
    p = parse(report)
    text = text_of(report)
    assert "b <odd> & name" in text and "script" not in p.tags
    assert "failed" in text and "v1.png" in text
    assert p.tags.count("video") == 2
    for key in ("a", "b <odd> & name"):
        assert (out / key / "preview.png").is_file()
        assert (out / key / "video.mp4").is_file()
    page = report.read_text(encoding="utf-8")
    assert "a/preview.png" in page and "report_files/a/input_0_v0.jpg" in page
    # a second run skips the complete scenes; the report still shows them with their video and preview
    again = CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "3", "--video"])
    assert again.exit_code == 1
    assert broken_links(report) == []
    p2 = parse(report)
    assert p2.tags.count("video") == 2
    assert "skipped" in text_of(report)
    assert report.read_text(encoding="utf-8").count("report_files/a/input_") >= 2


def test_batch_without_preview(root, tmp_path):
    out = tmp_path / "out"
    CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "2", "--no-preview"])
    assert not (out / "a" / "preview.png").exists()
    report = out / "report.html"
    assert broken_links(report) == [] and parse(report).tags.count("img") >= 2  # frames and thumbnails


def test_render_preview_and_report(tmp_path):
    scene = write_tiny_scene(tmp_path / "scene")
    out = tmp_path / "out"
    out.mkdir()
    res = CliRunner().invoke(cli, ["render", str(scene), "-n", "4", "-o", str(out / "v.mp4"), "--preview",
                                   "--report", str(out / "r.html")])
    assert res.exit_code == 0, res.output
    assert (out / "v_preview.png").is_file()
    img = cv2.imread(str(out / "v_preview.png"))
    assert img is not None and img.shape[1] == 1300
    report = out / "r.html"
    assert broken_links(report) == []
    page = report.read_text(encoding="utf-8")
    assert 'src="v.mp4"' in page and 'src="v_preview.png"' in page
    if CHROMIUM:
        seen = browser_view(report)
        assert seen["videos"][0]["ready"] >= 1 and seen["videos"][0]["duration"] > 0
        assert all(i["ok"] for i in seen["images"])


def test_render_report_of_frames_draws_its_own_preview(tmp_path):
    scene = write_tiny_scene(tmp_path / "scene")
    res = CliRunner().invoke(cli, ["render", str(scene), "-n", "3", "-o", f"{tmp_path}/frames/",
                                   "--report", str(tmp_path / "r.html")])
    assert res.exit_code == 0, res.output
    report = tmp_path / "r.html"
    assert broken_links(report) == []
    page = report.read_text(encoding="utf-8")
    assert "frames/000000.png" in page and "r_files/" in page and "preview.png" in page


def test_render_report_of_a_failure(tmp_path):
    scene = write_tiny_scene(tmp_path / "flat", depth_range=None)
    for i in range(3):
        cv2.imwrite(str(tmp_path / "flat" / f"v{i}.png"), np.full((32, 48, 3), 128, np.uint8))
    res = CliRunner().invoke(cli, ["render", str(scene), "-n", "3", "-o", f"{tmp_path}/f/",
                                   "--report", str(tmp_path / "r.html")])
    assert res.exit_code == 1
    report = tmp_path / "r.html"
    text = text_of(report)
    assert "failed" in text and "pass --near and --far" in text
    assert broken_links(report) == []


def test_render_report_path_is_checked_first(tmp_path):
    scene = write_tiny_scene(tmp_path / "scene")
    res = CliRunner().invoke(cli, ["render", str(scene), "-o", f"{tmp_path}/f/", "--report", str(tmp_path / "r.txt")])
    assert res.exit_code == 1
    assert res.output.strip() == f"Error: report {tmp_path / 'r.txt'} must be an .html file: e.g. --report {tmp_path / 'r.html'}"
    assert not (tmp_path / "f").exists()
