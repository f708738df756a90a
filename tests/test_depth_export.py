"""`fadiv render --depth DIR` / `--depth-video`: depth in scene units from the renderers' plane index,
its files and depth.json, refusals, and the render's stop / resume rules applied to it."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from conftest import StandIn, write_tiny_scene
from fadiv_cli.cli import cli
from fadiv_cli.depth_export import colorize, encode_png16, index_to_depth, png16_scale
from fadiv_cli.psv import plane_depths
from fadiv_cli.render_job import InputOptions, prepare_inputs, prepare_render_job, run_render_job


class DepthStandIn(StandIn):
    """The stand-in renderer with a plane index: plane `plane` everywhere but a NaN hole at the top-left
    2x2 pixels."""

    has_depth = True

    def __init__(self, plane=1.5, **kw):
        super().__init__(**kw)
        self.plane = plane

    def forward(self, volume, valid):
        out = super().forward(volume, valid)
        B, _, _, _, H, W = volume.shape
        index = torch.full((B, H, W), float(self.plane))
        index[:, :2, :2] = float("nan")
        return {**out, "plane_index": index}


def read16(path: Path) -> np.ndarray:
    return cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_UNCHANGED)


# ------------------------------------------------------------------------------------------- the maths


def test_index_to_depth_is_linear_in_disparity_between_planes():
    depths = plane_depths(2.0, 20.0, 5)
    idx = torch.tensor([[0.0, 1.0, 4.0], [0.5, 2.25, float("nan")]])
    got = index_to_depth(idx, depths)
    assert got.dtype == torch.float32
    np.testing.assert_allclose(got[0].numpy(), depths[[0, 1, 4]].numpy(), rtol=1e-6)
    half = 1.0 / (0.5 / depths[0] + 0.5 / depths[1])  # the disparity midpoint, not the depth midpoint
    quarter = 1.0 / (0.75 / depths[2] + 0.25 / depths[3])
    np.testing.assert_allclose(got[1, :2].numpy(), [half, quarter], rtol=1e-6)
    assert float(got[1, 0]) != pytest.approx(float(depths[0] + depths[1]) / 2, rel=1e-3)
    assert torch.isnan(got[1, 2])
    assert float(index_to_depth(torch.tensor([-3.0, 9.0]), depths)[1]) == pytest.approx(20.0)  # clamped


def test_png16_round_trip_and_holes():
    scale = png16_scale(20.0)
    d = np.array([[2.0, 7.3], [20.0, np.nan]])
    v = encode_png16(d, scale)
    assert v.dtype == np.uint16 and v[1, 1] == 0 and v[1, 0] == 65535
    np.testing.assert_allclose(v[0] * scale, d[0], atol=scale / 2 + 1e-12)


def test_colour_preview_near_red_far_blue_holes_black():
    rgb = colorize(np.array([[2.0, 20.0, np.nan]]), 2.0, 20.0)
    assert rgb.shape == (1, 3, 3) and rgb.dtype == np.uint8
    near, far, hole = rgb[0]
    assert near[0] > near[2] and far[2] > far[0]  # turbo: red end near, blue end far
    assert hole.tolist() == [0, 0, 0]


# ------------------------------------------------------------------------------------------- a render job


def job_for(scene, out, frames=4, **kw):
    return prepare_render_job(scene=str(scene), trajectory="interpolate", output=str(out), views="v0,v2",
                              num_frames=frames, view_count=2, **kw)


def test_depth_files_and_json_in_scene_units_of_a_rescaled_render(tiny_scene, tmp_path):
    """A model with fixed planes [1, 100] on a scene whose near is 2: the world is scaled by 0.5, so the
    depth written is the plane depth / 0.5, as masks.json's plane_depths_scene_units."""
    ddir = tmp_path / "depth"
    model = DepthStandIn(plane=1.5, planes=4, depth_range=(1.0, 100.0))
    s = run_render_job(job_for(tiny_scene, f"{tmp_path}/f/", depth_dir=ddir), model, batch_size=1)
    info = json.loads((ddir / "depth.json").read_text())
    planes = plane_depths(1.0, 100.0, 4)
    assert info["scene_scale"] == pytest.approx(0.5)
    np.testing.assert_allclose(info["plane_depths_scene_units"], (planes / 0.5).numpy(), rtol=1e-9)
    want = float(index_to_depth(torch.tensor(1.5), planes)) / 0.5
    for i in range(4):
        d = np.load(ddir / f"{i:06d}.npy")
        assert d.dtype == np.float32 and d.shape == (32, 48)
        assert np.isnan(d[:2, :2]).all() and np.isfinite(d[2:, 2:]).all()
        np.testing.assert_allclose(d[5, 5], want, rtol=1e-5)
        v = read16(ddir / f"{i:06d}.png")
        assert v.dtype == np.uint16 and v.shape == (32, 48) and (v[:2, :2] == 0).all()
        np.testing.assert_allclose(v[5, 5] * info["png16_scale"], want, atol=info["png16_scale"])
        col = cv2.imread(str(ddir / f"{i:06d}_color.png"), cv2.IMREAD_UNCHANGED)
        assert col.dtype == np.uint8 and col.shape == (32, 48, 3) and (col[:2, :2] == 0).all()
    assert info["depth_range_scene_units"] == [pytest.approx(2.0), pytest.approx(200.0)]
    assert info["model"] == "stand-in" and "png16_decode" in info and "npy" in info["files"]
    assert str(ddir) in s.outputs


def test_classic_finds_the_plane_of_the_tiny_scene(tmp_path):
    """The tiny scene is a textured plane at depth 4: the classic renderer's exported depth says so."""
    scene = write_tiny_scene(tmp_path / "scene", width=64, height=48)
    from fadiv_cli.models.loading import get_model

    ddir = tmp_path / "depth"
    run_render_job(job_for(scene, f"{tmp_path}/f/", frames=3, depth_dir=ddir), get_model("classic"), batch_size=1)
    d = np.load(ddir / "000001.npy")
    centre = d[12:36, 16:48]
    assert np.isfinite(centre).mean() > 0.95
    assert float(np.nanmedian(centre)) == pytest.approx(4.0, rel=0.05)


def test_depth_video_beside_the_video(tiny_scene, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "v.mp4"
    s = run_render_job(job_for(tiny_scene, out, depth_video=True), DepthStandIn(), batch_size=1)
    dv = tmp_path / "v_depth.mp4"
    frames = list(iio.imiter(dv))
    assert len(frames) == 4 and frames[0].shape == (32, 48, 3)
    assert str(dv) in s.outputs
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene", "v.mp4", "v_depth.mp4"]  # no depth folder
    centre = frames[0][10:20, 10:30].reshape(-1, 3).mean(0)
    assert centre.max() - centre.min() > 40  # a colour, not grey


def test_ctrl_c_keeps_depth_of_finished_frames_and_resume_completes_it(tiny_scene, tmp_path):
    out, ddir = str(tmp_path / "f") + "/", tmp_path / "depth"
    with pytest.raises(KeyboardInterrupt):
        run_render_job(job_for(tiny_scene, out, frames=6, depth_dir=ddir),
                       DepthStandIn(stop_at=3, exc=KeyboardInterrupt()), batch_size=1)
    names = sorted(p.name for p in ddir.iterdir())
    assert names == sorted(["depth.json"] + [f"{i:06d}{x}" for i in range(3) for x in (".npy", ".png", "_color.png")])
    job = job_for(tiny_scene, out, frames=6, depth_dir=ddir, resume=True)
    assert job.skip == {0, 1, 2}
    model = DepthStandIn()
    run_render_job(job, model, batch_size=1)
    assert model.calls == 3 and len(list(ddir.glob("*.npy"))) == 6


def test_interrupted_depth_video_is_finalised_shorter(tiny_scene, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "v.mp4"
    notes = []
    with pytest.raises(KeyboardInterrupt):
        run_render_job(job_for(tiny_scene, out, frames=6, depth_video=True, depth_dir=tmp_path / "d"),
                       DepthStandIn(stop_at=2, exc=KeyboardInterrupt()), batch_size=1, on_stop=notes.append)
    assert notes[0].endswith("; v_depth.mp4 was finalised with the same frames; the depth of every finished frame "
                             f"is in {tmp_path / 'd'}")
    assert len(list(iio.imiter(tmp_path / "v_depth.mp4"))) == 2 and len(list(iio.imiter(out))) == 2
    assert not [p for p in tmp_path.rglob("*") if "partial" in p.name or p.name.startswith(".")]


def test_a_later_failing_frame_keeps_earlier_depth(tiny_scene, tmp_path):
    ddir = tmp_path / "depth"
    with pytest.raises(RuntimeError):
        run_render_job(job_for(tiny_scene, f"{tmp_path}/f/", frames=5, depth_dir=ddir),
                       DepthStandIn(stop_at=2, exc=RuntimeError("boom")), batch_size=1)
    assert sorted(p.name for p in ddir.glob("*.npy")) == ["000000.npy", "000001.npy"]
    assert (ddir / "depth.json").is_file()


def test_resume_renders_again_kept_frames_without_depth(tiny_scene, tmp_path):
    out, ddir = str(tmp_path / "f") + "/", tmp_path / "depth"
    run_render_job(job_for(tiny_scene, out), DepthStandIn(), batch_size=1)  # frames, no depth
    job = job_for(tiny_scene, out, depth_dir=ddir, resume=True)
    assert job.skip == set()
    assert any("4 kept frame(s) have no depth" in n for n in job.output_notes)
    job.release()


@pytest.mark.parametrize("folder", ["v.mp4", "v_depth.mp4", "v_masks.mp4"])
def test_depth_folder_colliding_with_an_output_is_refused(tiny_scene, tmp_path, folder):
    from fadiv_cli.errors import BadOptionError

    with pytest.raises(BadOptionError, match=f"--depth {tmp_path / folder} collides with the output"):
        job_for(tiny_scene, tmp_path / "v.mp4", depth_dir=tmp_path / folder)


def test_depth_and_masks_in_one_folder_are_refused(tiny_scene, tmp_path):
    from fadiv_cli.errors import BadOptionError

    with pytest.raises(BadOptionError, match="both write NNNNNN.npy"):
        job_for(tiny_scene, tmp_path / "v.mp4", depth_dir=tmp_path / "m", masks_dir=tmp_path / "m")


def test_depth_needs_a_renderer_with_a_plane_index(tiny_scene, tmp_path):
    from fadiv_cli.errors import ModelError

    with pytest.raises(ModelError, match="no depth to export"):
        run_render_job(job_for(tiny_scene, f"{tmp_path}/f/", depth_dir=tmp_path / "d"), StandIn(), batch_size=1)
    assert not list((tmp_path / "f").glob("*.png"))


# ------------------------------------------------------------------------------------------- the command line


def render(scene, *args):
    return CliRunner().invoke(cli, ["render", str(scene), "--views", "v0,v2", "-n", "3", *map(str, args)])


@pytest.mark.parametrize("model", [["--model", "fadiv-test-tiny-nosm", "--allow-untrained"], ["--model", "nearest"]],
                         ids=["network", "nearest"])
@pytest.mark.parametrize("flag", [["--depth", "D"], ["--depth-video"]], ids=["depth", "depth-video"])
def test_models_without_depth_are_refused_before_rendering(tiny_scene, tmp_path, model, flag):
    flag = [str(tmp_path / f) if f == "D" else f for f in flag]
    r = render(tiny_scene, "-o", tmp_path / "v.mp4", *model, *flag)
    assert r.exit_code == 2, r.output
    name = model[1]
    assert (f"Error: model {name} does not know which plane each pixel comes from, so it has no depth to export: "
            "drop --depth/--depth-video, or use a model that has one: classic, plane-select") in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_depth_video_needs_a_video_output(tiny_scene, tmp_path):
    r = render(tiny_scene, "-o", f"{tmp_path}/f/", "--depth-video")
    assert r.exit_code == 2
    assert "Error: --depth-video needs a video output (-o OUT.mp4); use --depth DIR with frames" in r.output


def test_cli_depth_with_classic_and_report_tiles(tiny_scene, tmp_path):
    report = tmp_path / "r.html"
    r = render(tiny_scene, "-o", tmp_path / "v.mp4", "--depth", tmp_path / "depth", "--depth-video", "--json",
               "--report", report)
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert str(tmp_path / "v_depth.mp4") in s["outputs"] and str(tmp_path / "depth") in s["outputs"]
    assert (tmp_path / "depth" / "000002_color.png").is_file() and (tmp_path / "depth" / "depth.json").is_file()
    page = report.read_text()
    assert "<h3>Depth</h3>" in page and "depth/000000_color.png" in page and 'src="v_depth.mp4"' in page
    from test_report import CHROMIUM, broken_links, browser_view

    assert broken_links(report) == []
    if CHROMIUM:  # the depth video plays and the depth tiles load in a real browser
        seen = browser_view(report)
        assert len(seen["videos"]) == 2 and all(v["ready"] >= 1 and v["duration"] > 0 for v in seen["videos"])
        assert all(i["ok"] for i in seen["images"])


def test_existing_depth_video_needs_overwrite(tiny_scene, tmp_path):
    (tmp_path / "v_depth.mp4").write_bytes(b"old")
    r = render(tiny_scene, "-o", tmp_path / "v.mp4", "--depth-video")
    assert r.exit_code == 1
    assert f"Error: depth video {tmp_path / 'v_depth.mp4'} already exists: pass --overwrite to replace it" in r.output
    assert (tmp_path / "v_depth.mp4").read_bytes() == b"old"


# ------------------------------------------------------------------------------------------- inputs options


def test_input_options_and_keywords_read_the_same(tiny_scene):
    a = prepare_inputs(scene=str(tiny_scene), trajectory="swing", views="v0,v2", num_frames=5, scale=0.5)
    b = prepare_inputs(InputOptions(scene=str(tiny_scene), trajectory="swing", views="v0,v2", num_frames=5,
                                    scale=0.5))
    assert [v.name for v in a.views] == [v.name for v in b.views] == ["v0", "v2"]
    assert [(c.width, c.height) for c in a.targets] == [(24, 16)] * 5
    for ca, cb in zip(a.targets, b.targets):
        assert torch.equal(ca.R, cb.R) and torch.equal(ca.t, cb.t)
    with pytest.raises(TypeError):
        prepare_inputs(scene=str(tiny_scene), no_such_option=1)


# ------------------------------------------------------------------------------------------- fadiv batch --depth


def test_batch_depth_per_scene_resume_and_report(tmp_path, monkeypatch):
    import fadiv_cli.cli.batch as batch_cli

    root = tmp_path / "scenes"
    write_tiny_scene(root / "a", seed=1)
    write_tiny_scene(root / "b", seed=2)
    model = DepthStandIn(name="depthy")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    out = tmp_path / "out"
    args = ["batch", str(root), "-o", str(out), "-n", "3", "--depth", "--no-preview"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    for key in ("a", "b"):
        assert len(list((out / key / "depth").glob("*_color.png"))) == 3
        assert json.loads((out / key / "depth" / "depth.json").read_text())["model"] == "depthy"
    page = (out / "report.html").read_text()
    assert page.count("<h3>Depth</h3>") == 2 and "a/depth/000000_color.png" in page
    calls = model.calls
    (out / "a" / "depth" / "000001.npy").unlink()  # a lost depth file: scene a is rendered again, b is skipped
    r = CliRunner().invoke(cli, args)
    rep = {s["scene"]: s["status"] for s in json.loads((out / "batch_report.json").read_text())["scenes"]}
    assert rep == {"a": "done", "b": "skipped"} and model.calls == calls + 1
    assert (out / "a" / "depth" / "000001.npy").is_file()
    page = (out / "report.html").read_text()
    assert page.count("<h3>Depth</h3>") == 2 and "b/depth/000002_color.png" in page  # the skipped scene too


def test_batch_depth_refused_for_a_model_without_it(tmp_path):
    root = tmp_path / "scenes"
    write_tiny_scene(root / "a", seed=1)
    r = CliRunner().invoke(cli, ["batch", str(root), "-o", str(tmp_path / "out"), "--depth", "--model", "nearest"])
    assert r.exit_code == 2
    assert "Error: model nearest does not know which plane each pixel comes from" in r.output
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------------- which models have depth


def test_has_depth_is_set_on_every_built_renderer(tmp_path):
    from fadiv_cli.checkpoint import save_checkpoint
    from fadiv_cli.models.loading import get_model
    from fadiv_cli.models.registry import get_variant

    assert get_model("classic").has_depth and not get_model("nearest").has_depth
    assert get_model("plane-select-tiny", allow_untrained=True).has_depth
    assert not get_model("fadiv-test-tiny", allow_untrained=True).has_depth
    spec = get_variant("plane-select-tiny")
    ckpt = tmp_path / "ps.safetensors"
    save_checkpoint(ckpt, spec.build(), spec.name, spec.config)
    assert get_model(None, checkpoint=ckpt).has_depth  # a checkpoint alone: its architecture decides


def test_a_checkpoint_without_depth_is_refused_after_loading_and_nothing_is_written(tiny_scene, tmp_path):
    from fadiv_cli.checkpoint import save_checkpoint
    from fadiv_cli.models.registry import get_variant

    spec = get_variant("fadiv-test-tiny")
    ckpt = tiny_scene.parent / "tiny.safetensors"
    save_checkpoint(ckpt, spec.build(), spec.name, spec.config)
    out = tmp_path / "out"
    out.mkdir()
    r = render(tiny_scene, "-o", out / "v.mp4", "--checkpoint", ckpt, "--depth", out / "d")
    assert r.exit_code == 2, r.output
    assert "Error: model fadiv-test-tiny does not know which plane each pixel comes from" in r.output
    assert list(out.iterdir()) == []
