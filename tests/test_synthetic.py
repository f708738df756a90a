"""Synthetic scenes: exact geometry, exact compositing, determinism, the task mix, `fadiv synth`."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from fadiv_cli.geometry import Camera
from fadiv_cli.psv import plane_sweep
from fadiv_cli.synthetic import (SynthConfig, _make_layer, composite, make_sample, render_layers, render_view,
                                 sample_scene)

SMALL = SynthConfig(width=48, height=36, max_layers=4)


def _camera(K, R, C, w, h):
    R = np.asarray(R, np.float64)
    return Camera.from_lists(K, R, -R @ np.asarray(C, np.float64), w, h)


def _smooth_texture(h, w, seed=0, sigma=3):
    import cv2

    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.random((h, w, 3)).astype(np.float32), (0, 0), sigma)
    return (tex - tex.min()) / (tex.max() - tex.min())


def test_rendered_view_equals_per_pixel_compositing_of_its_layers():
    scene = sample_scene(3, SMALL)
    cam = scene.cameras[scene.targets[0]]
    rgb, _ = render_view(scene.layers, cam)
    rgba, depth = render_layers(scene.layers, cam)
    L, _, H, W = rgba.shape
    rng = np.random.default_rng(0)
    for y, x in zip(rng.integers(0, H, 40), rng.integers(0, W, 40)):
        order = sorted(range(L), key=lambda i: float(depth[i, y, x]))
        colour, trans = np.zeros(3), 1.0
        for i in order:  # front to back "over"
            a = float(rgba[i, 3, y, x])
            colour += trans * a * rgba[i, :3, y, x].numpy()
            trans *= 1.0 - a
        np.testing.assert_allclose(rgb[:, y, x].numpy(), np.clip(colour, 0, 1), atol=1e-5)


def test_nearer_opaque_layer_hides_the_farther_one_whatever_the_list_order():
    K = [[40.0, 0, 15.5], [0, 40.0, 11.5], [0, 0, 1]]
    cam = _camera(K, np.eye(3), [0, 0, 0], 32, 24)
    ex, ey = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    red = np.zeros((8, 8, 3), np.float32)
    red[..., 0] = 1
    blue = np.zeros((8, 8, 3), np.float32)
    blue[..., 2] = 1
    near = _make_layer(red, np.ones((8, 8), np.float32), np.array([0, 0, 2.0]), ex, ey, 5, 5)
    far = _make_layer(blue, np.ones((8, 8), np.float32), np.array([0, 0, 6.0]), ex, ey, 50, 50)
    for layers in ([far, near], [near, far]):
        rgb, depth = render_view(layers, cam)
        assert torch.allclose(rgb[:, 12, 16], torch.tensor([1.0, 0, 0]), atol=1e-6)
        assert float(depth[12, 16]) == pytest.approx(2.0, rel=1e-6)


def test_fronto_parallel_layer_shifts_by_f_b_over_d():
    """A baseline b moves a plane at depth d by exactly f b / d pixels (here 3 px)."""
    f, d, W, H = 30.0, 5.0, 40, 30
    K = [[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]
    tex = _smooth_texture(120, 160)
    layer = _make_layer(tex, np.ones((120, 160), np.float32), np.array([0, 0, d]), np.array([1.0, 0, 0]),
                        np.array([0, 1.0, 0]), 8.0, 6.0)
    b = 3 * d / f
    i0, _ = render_view([layer], _camera(K, np.eye(3), [0, 0, 0], W, H))
    i1, _ = render_view([layer], _camera(K, np.eye(3), [b, 0, 0], W, H))
    # a point seen at x in view 0 is seen at x - 3 in view 1 (camera moved right)
    assert torch.allclose(i1[:, :, : W - 3], i0[:, :, 3:], atol=1e-5)
    assert not torch.allclose(i1, i0, atol=1e-3)


def test_plane_sweep_at_the_true_depth_aligns_views_of_a_tilted_camera():
    f, d, W, H = 60.0, 5.0, 64, 48
    K = [[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]
    tex = _smooth_texture(200, 300, seed=1, sigma=8)
    layer = _make_layer(tex, np.ones((200, 300), np.float32), np.array([0, 0, d]), np.array([1.0, 0, 0]),
                        np.array([0, 1.0, 0]), 8.0, 6.0)
    c0 = _camera(K, np.eye(3), [0, 0, 0], W, H)
    ang = math.radians(5)
    R1 = np.array([[math.cos(ang), 0, -math.sin(ang)], [0, 1, 0], [math.sin(ang), 0, math.cos(ang)]])
    c1 = _camera(K, R1, [0.4, 0.1, 0.3], W, H)
    i0, _ = render_view([layer], c0)
    i1, _ = render_view([layer], c1)
    psv = plane_sweep(i1[None], [c1], [c0], torch.tensor([d, d * 1.1], dtype=torch.float64))
    errs = []
    for k in range(2):
        v = psv.valid[0, 0, k, 0, 4:-4, 4:-4]
        e = ((psv.volume[0, 0, k] - i0).abs().mean(0)[4:-4, 4:-4] * v).sum() / v.sum()
        errs.append(float(e))
    assert errs[0] < 1e-3 and errs[0] < 0.2 * errs[1]


def test_rerendering_the_same_pose_and_seed_reproduces_the_images():
    a, b = make_sample(11, SMALL), make_sample(11, SMALL)
    assert torch.equal(a.images, b.images) and torch.equal(a.target_image, b.target_image)
    scene = sample_scene(11, SMALL)
    again, _ = render_view(scene.layers, scene.cameras[0])
    assert torch.equal(scene.image(0), again)
    assert not torch.equal(make_sample(12, SMALL).target_image, a.target_image)


def test_task_mix_and_motion_kinds():
    scenes = [sample_scene(s, SynthConfig(width=32, height=24, max_layers=2)) for s in range(60)]
    share = sum(s.task == "extrapolation" for s in scenes) / len(scenes)
    assert 0.6 <= share <= 0.95  # configured 0.8
    assert {s.motion for s in scenes} == {"re10k", "stereo", "orbit"}
    for s in scenes:
        assert len(s.inputs) == 2 and len(s.targets) == 1
        assert 0 < s.sweep_px <= 45.0 * 1.05
        near, far = s.depth_range
        assert 0 < near < far
    three = sample_scene(5, SynthConfig(width=32, height=24, num_inputs=3))
    assert len(three.inputs) == 3


def test_orbit_rotation_stays_within_the_limit():
    cfg = SynthConfig(width=64, height=48, max_orbit_deg=10.0)
    for seed in range(8):
        s = sample_scene(seed, cfg, motion="orbit")
        R0, R1 = s.cameras[0].R, s.cameras[1].R
        cos = float(((torch.trace(R1 @ R0.T) - 1) / 2).clamp(-1, 1))
        assert math.degrees(math.acos(cos)) <= 10.0 + 1.5  # + the small per-camera jitter


def test_fadiv_synth_writes_scenes_that_load_and_render(tmp_path):
    from fadiv_cli.cli import cli
    from fadiv_cli.models.classic import ClassicRenderer
    from fadiv_cli.psv import plane_depths
    from fadiv_cli.scenes import load_scene

    out = tmp_path / "syn"
    r = CliRunner().invoke(cli, ["synth", str(out), "--scenes", "2", "--width", "64", "--height", "48",
                                 "--views", "3", "--seed", "4", "--motion", "stereo"])
    assert r.exit_code == 0, r.output
    data = json.loads((out / "scene_0001" / "scene.json").read_text())
    assert data["inputs"] == ["view_00", "view_02"] and len(data["views"]) == 3
    scene = load_scene(out / "scene_0000")
    assert scene.depth_range is not None and [v.name for v in scene.views] == ["view_00", "view_01", "view_02"]
    by = {v.name: v for v in scene.views}
    ins = [by[n] for n in scene.inputs]
    psv = plane_sweep(torch.stack([v.image() for v in ins]), [v.camera for v in ins], [by["view_01"].camera],
                      plane_depths(*scene.depth_range, 48))
    rgb = ClassicRenderer(num_planes=48, window=5)(psv.volume, psv.valid)["rgb"][0]
    mse = float(((rgb - by["view_01"].image()) ** 2).mean())
    nearest = float(((ins[0].image() - by["view_01"].image()) ** 2).mean())
    assert mse < nearest  # the written poses are consistent with the written images
    r2 = CliRunner().invoke(cli, ["synth", str(out), "--scenes", "1"])
    assert r2.exit_code == 1 and "exists" in r2.output


def test_synth_sequence_keeps_its_path_short_of_the_near_content():
    from fadiv_cli.synthetic import synth_sequence

    cfg = SynthConfig(width=48, height=36, max_layers=3, sweep_px=(20.0, 45.0))
    for seed in range(6):
        seq = synth_sequence(seed, cfg, num_frames=31, frames_per_step=10, motion="re10k")
        assert len(seq.cameras) == 31 and seq.inputs == [] and seq.targets == []
        travel = float((seq.cameras[-1].center - seq.cameras[0].center).norm())
        assert travel <= 0.3 * seq.content_range[0] * 1.05  # 0.3 near over the whole path (+ its curve), not per step
        step = float((seq.cameras[1].center - seq.cameras[0].center).norm())
        assert step == pytest.approx(travel / 30, rel=0.2)  # evenly spaced frames
    # 3 steps of at most 10 degrees each would be 30: the path as a whole is held to 20
    orbit = synth_sequence(1, SynthConfig(width=48, height=36, max_orbit_deg=10.0, sweep_px=(45.0, 45.0)),
                           num_frames=31, frames_per_step=10, motion="orbit")
    R0, R1 = orbit.cameras[0].R, orbit.cameras[-1].R
    assert math.degrees(math.acos(float(((torch.trace(R1 @ R0.T) - 1) / 2).clamp(-1, 1)))) <= 20.0 + 1.5


def test_fadiv_synth_re10k_writes_sequences_the_realestate10k_readers_load(tmp_path):
    from fadiv_cli.cli import cli
    from fadiv_cli.data import RealEstate10k
    from fadiv_cli.scenes import load_scene
    from fadiv_cli.synthetic import synth_sequence

    out = tmp_path / "re"
    args = ["synth", str(out), "--format", "re10k", "--scenes", "3", "--test-scenes", "1", "--views", "12",
            "--width", "40", "--height", "24", "--seed", "7", "--sweep", "2", "6"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (out / "train").iterdir()) == ["synth_0000", "synth_0000.txt", "synth_0001",
                                                                  "synth_0001.txt"]
    assert sorted(p.name for p in (out / "test").iterdir()) == ["synth_0002", "synth_0002.txt"]
    lines = (out / "test" / "synth_0002.txt").read_text().splitlines()
    assert lines[0].startswith("fadiv-synth:seed=9,") and len(lines) == 13
    assert all(len(ln.split()) == 19 for ln in lines[1:])
    # the loader's cameras are the generator's (same seed, same settings), in the dataset's units
    scene = load_scene(out / "test" / "synth_0002.txt")
    assert scene.units == "realestate10k" and len(scene.views) == 12
    ref = synth_sequence(9, SynthConfig(width=40, height=24, sweep_px=(2.0, 6.0)), num_frames=12)
    for v, cam in zip(scene.views, ref.cameras):
        assert torch.allclose(v.camera.K, cam.K, atol=1e-6) and torch.allclose(v.camera.R, cam.R, atol=1e-9)
        assert torch.allclose(v.camera.t, cam.t, atol=1e-9) and (v.camera.width, v.camera.height) == (40, 24)
    img = scene.views[5].image()
    assert float((img - ref.image(5)).abs().max()) <= 1 / 255 + 1e-6  # the PNG is the 8-bit render
    # the training loader reads the train split (and nothing of test)
    ds = RealEstate10k(out / "train", 40, 24)
    assert [s.name for s in ds.sequences] == ["synth_0000", "synth_0001"]
    assert ds.sample(0, "interpolation").images.shape == (2, 3, 24, 40)
    # refusals: existing sequences, --test-scenes without re10k or above --scenes
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 1 and "synth_0000 exists (3 of the scene folders do): pass --overwrite" in r.output
    r = CliRunner().invoke(cli, ["synth", str(tmp_path / "x"), "--test-scenes", "1"])
    assert r.exit_code == 2 and "--test-scenes is for --format re10k" in r.output
    r = CliRunner().invoke(cli, ["synth", str(tmp_path / "x"), "--format", "re10k", "--scenes", "2",
                                 "--test-scenes", "3"])
    assert r.exit_code == 2 and "--test-scenes 3 is more than --scenes 2" in r.output
    r = CliRunner().invoke(cli, ["synth", str(tmp_path / "x"), "--frames-per-step", "4"])
    assert r.exit_code == 2 and "--frames-per-step is for --format re10k" in r.output
    r = CliRunner().invoke(cli, ["synth", str(tmp_path / "x"), "--format", "re10k", "--views", "8"])
    assert r.exit_code == 2 and "--views 8: a RealEstate10k sequence needs at least 9 frames" in r.output
    assert not (tmp_path / "x").exists()
