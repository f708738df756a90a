"""`fadiv preview` and fadiv_cli.preview: camera layout in the mean input frame, the strip, the figure, the CLI."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from conftest import write_tiny_scene
from fadiv_cli.cli import cli
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes import load_scene, select_views
from fadiv_cli.trajectories import load_trajectory

pytest.importorskip("matplotlib")

from fadiv_cli import preview as P  # noqa: E402


def tiny(tmp_path, **kw):
    path = write_tiny_scene(tmp_path / "scene", **kw)
    sc = load_scene(path)
    views = select_views(sc, "v0,v1", 2)
    return path, sc, views


def test_strip_indices():
    assert P.strip_indices(72) == [0, 14, 28, 43, 57, 71]
    assert P.strip_indices(4) == [0, 1, 2, 3]
    assert P.strip_indices(1) == [0]
    assert P.strip_indices(0) == []
    assert P.strip_indices(10, 2) == [0, 9]


def test_to_frame_keeps_the_images():
    rng = np.random.default_rng(0)
    R = torch.tensor(np.linalg.qr(rng.normal(size=(3, 3)))[0], dtype=torch.float64)
    R = R * torch.sign(torch.linalg.det(R))
    cam = Camera.from_lists([[50, 0, 20], [0, 50, 15], [0, 0, 1]], R, [0.3, -0.2, 1.0], 40, 30)
    R0 = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    c0 = torch.tensor([1.0, 2.0, -0.5], dtype=torch.float64)
    moved = P.to_frame(cam, R0, c0)
    X = torch.tensor(rng.normal(size=(5, 3)) + [0, 0, 4], dtype=torch.float64)
    assert torch.allclose(cam.project(X), moved.project((R0 @ (X - c0).T).T))
    assert torch.allclose(moved.center, R0 @ (cam.center - c0))


def test_build_preview_layout_and_strip(tmp_path):
    _, sc, views = tiny(tmp_path)
    traj = load_trajectory("interpolate", views, frames=9)
    pv = P.build_preview(views, traj.cameras, scene_range=sc.depth_range, frames=6, long_side=24)
    # the preview frame is the mean input pose: mean centre at the origin, mean rotation the identity
    centres = torch.stack([c.center for c in pv.inputs])
    assert torch.allclose(centres.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-12)
    assert torch.allclose(centres[1] - centres[0], torch.tensor([0.2, 0, 0], dtype=torch.float64), atol=1e-12)
    assert (pv.near, pv.far, pv.depth_source) == (2.0, 20.0, "scene file")
    assert [i for i, _ in pv.strip] == [0, 2, 3, 5, 6, 8]
    for _, img in pv.strip:
        assert img.shape == (16, 24, 3) and img.dtype == np.uint8
    # frame 0 is view v0's own pose: its classic render matches v0's image shrunk to the strip size
    small = torch.nn.functional.interpolate(views[0].image()[None], size=(16, 24), mode="bilinear",
                                            antialias=True, align_corners=False)[0]
    ref = (small.permute(1, 2, 0).numpy() * 255).round()
    err = np.abs(pv.strip[0][1].astype(float) - ref)[2:-2, 2:-2].mean()
    assert err < 12, err
    assert pv.strip[0][1].std() > 10  # not a flat (black or grey) frame


def test_build_preview_without_strip_renders_nothing(tmp_path, monkeypatch):
    _, sc, views = tiny(tmp_path)
    import fadiv_cli.render as render

    monkeypatch.setattr(render, "render_views", lambda *a, **k: pytest.fail("rendered"))
    pv = P.build_preview(views, load_trajectory("swing", views, frames=5).cameras, near=1.0, far=9.0, frames=0)
    assert pv.strip == [] and (pv.near, pv.far, pv.depth_source) == (1.0, 9.0, "--near/--far")


def test_figure_has_named_cameras_equal_axes_and_the_depth_overview(tmp_path):
    _, sc, views = tiny(tmp_path)
    traj = load_trajectory("swing", views, frames=20)
    pv = P.build_preview(views, traj.cameras, scene_range=sc.depth_range, frames=3, long_side=24)
    fig = P.draw_preview(pv, title="tiny")
    titles = [ax.get_title() for ax in fig.axes]
    assert titles[:3] == ["top-down (seen from above)", "side (seen from the right)", "whole depth range (top-down)"]
    assert sum(t.startswith("frame ") for t in titles) == 3
    top = fig.axes[0]
    texts = {t.get_text() for t in top.texts}
    assert {"v0", "v1", "0", "19"} <= texts
    (x0, x1), (y0, y1) = top.get_xlim(), top.get_ylim()
    assert (y1 - y0) / (x1 - x0) == pytest.approx(P.BOX_ASPECT)  # one unit is as long on both axes
    assert top.get_box_aspect() == pytest.approx(P.BOX_ASPECT)
    legend = fig.legends[0]
    assert any("depth range [2, 20]" in t.get_text() for t in legend.get_texts())


def test_near_depth_range_needs_no_overview(tmp_path):
    _, sc, views = tiny(tmp_path)
    pv = P.build_preview(views, load_trajectory("interpolate", views, frames=4).cameras, near=0.3, far=0.6, frames=0)
    titles = [ax.get_title() for ax in P.draw_preview(pv).axes]
    assert "whole depth range (top-down)" not in titles


def test_cli_writes_a_png(tmp_path):
    path, _, _ = tiny(tmp_path)
    out = tmp_path / "preview.png"
    res = CliRunner().invoke(cli, ["preview", str(path), "--views", "v0,v1", "-t", "swing", "-n", "12", "-o", str(out),
                                   "--strip-size", "48", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["frames"] == 12 and summary["views"] == ["v0", "v1"] and summary["strip"] == [0, 2, 4, 7, 9, 11]
    assert summary["depth"] == {"near": 2.0, "far": 20.0, "source": "scene file"}
    import cv2

    img = cv2.imread(str(out))
    assert img.shape == (740, 1300, 3)
    assert not list(tmp_path.glob(".preview*"))  # no temporary file left
    # an existing figure is kept unless --overwrite
    again = CliRunner().invoke(cli, ["preview", str(path), "-o", str(out)])
    assert again.exit_code == 1
    assert again.output.strip() == f"Error: output {out} already exists: pass --overwrite to replace it"
    assert CliRunner().invoke(cli, ["preview", str(path), "-o", str(out), "--overwrite", "--strip", "0"]).exit_code == 0


def test_cli_refuses_bad_output_before_any_work(tmp_path):
    path, _, _ = tiny(tmp_path)
    res = CliRunner().invoke(cli, ["preview", str(path), "-o", str(tmp_path / "p.gif")])
    assert res.exit_code == 1
    assert res.output.strip() == f"Error: preview {tmp_path / 'p.gif'} has unsupported extension '.gif': use .png (or .jpg, .svg, .pdf)"
    res = CliRunner().invoke(cli, ["preview", str(path), "-o", str(tmp_path / "nope" / "p.png")])
    assert res.output.strip() == f"Error: output folder {tmp_path / 'nope'} does not exist: create it first"


def test_cli_without_matplotlib_says_how_to_install_it(tmp_path, monkeypatch):
    path, _, _ = tiny(tmp_path)
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    out = tmp_path / "p.png"
    res = CliRunner().invoke(cli, ["preview", str(path), "-o", str(out)])
    assert res.exit_code == 1
    assert res.output.strip() == ("Error: previews and report figures need matplotlib, which is not installed: "
                                  "pip install 'fadiv-cli[plot]' (or pip install matplotlib)")
    assert not out.exists()


def test_strip_from_rendered_files(tmp_path):
    import cv2

    a = np.zeros((100, 200, 3), np.uint8)
    a[..., 2] = 255  # BGR red
    cv2.imwrite(str(tmp_path / "000000.png"), a)
    strip = P.strip_from_files([(0, tmp_path / "000000.png"), (5, tmp_path / "missing.png")], long_side=50)
    assert [i for i, _ in strip] == [0]
    img = strip[0][1]
    assert img.shape == (25, 50, 3) and tuple(img[0, 0]) == (255, 0, 0)  # RGB


def test_preview_path_beside_the_output(tmp_path):
    from fadiv_cli.preview import preview_path

    assert preview_path(tmp_path / "moto.mp4", "video") == tmp_path / "moto_preview.png"
    assert preview_path(tmp_path / "frames", "frames") == tmp_path / "frames_preview.png"
