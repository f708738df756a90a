"""Depth ranges: the checked DepthRange value; estimation on a synthetic two-plane scene with known depths,
textureless failure, real scenes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from fadiv_cli.depth_range import DepthRange, estimate_depth_range
from fadiv_cli.errors import BadOptionError, DepthRangeError, SceneError
from fadiv_cli.geometry import Camera

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
f64 = torch.float64


@dataclass
class FakeView:
    name: str
    camera: Camera
    img: torch.Tensor

    def image(self) -> torch.Tensor:
        return self.img


@pytest.mark.parametrize("near, far, problem", [
    (0, 10, "near must be positive, got near=0: give 0 < near < far"),
    (-1, 10, "near must be positive, got near=-1: give 0 < near < far"),
    (5, 5, "near (5) must be less than far (5): give 0 < near < far"),
    (8, 2, "near (8) must be less than far (2): give 0 < near < far"),
    (1, float("inf"), "depth range must be finite, got near=1, far=inf: give 0 < near < far"),
    (float("nan"), 2, "depth range must be finite, got near=nan, far=2: give 0 < near < far"),
    ("a", 2, "depth range must be two numbers [near, far], got 'a', 2"),
    ([1], 2, "depth range must be two numbers [near, far], got [1], 2"),
    (1e-300, 1e308, "depth range [1e-300, 1e+308] is outside [1e-12, 1e+12]: give the depths in the scene's units "
                    "(e.g. metres)"),
    (1e-4, 1e5, "far (100000) is 1e+09 times near (0.0001): planes cannot cover such a range; give far/near of at "
                "most 1e+06"),
])
def test_depth_range_check_names_the_source_and_the_fix(near, far, problem):
    with pytest.raises(DepthRangeError) as e:
        DepthRange(near, far, "pose file x.json, depth_range")
    assert str(e.value) == f"pose file x.json, depth_range: {problem}"
    assert isinstance(e.value, SceneError) and e.value.exit_code == 1
    with pytest.raises(DepthRangeError) as e:
        DepthRange.from_options(near, far)
    assert str(e.value) == f"--near/--far: {problem}" and e.value.exit_code == 2  # a bad option


def test_depth_range_value_and_options():
    assert DepthRange(1e-3, 999.0).far == 999.0  # a ratio just below the limit
    r = DepthRange(2, 20)
    assert (r.near, r.far) == (2.0, 20.0) and isinstance(r.near, float)
    near, far = r
    assert (near, far) == (2.0, 20.0)
    assert DepthRange(2, 20, "a") == DepthRange(2.0, 20.0, "b")  # where it came from is not part of the value
    assert DepthRange.from_options(None, None) is None
    assert DepthRange.from_options(1.5, 3.0) == DepthRange(1.5, 3.0)
    for near, far in ((1.0, None), (None, 3.0)):
        with pytest.raises(BadOptionError) as e:
            DepthRange.from_options(near, far)
        assert str(e.value) == "give both --near and --far, or neither"


def texture(seed: int, size: int = 512) -> np.ndarray:
    """A blotchy random texture (3, size, size) float32 with corners and blobs for SIFT."""
    import cv2

    rng = np.random.default_rng(seed)
    layers = []
    for c in range(3):
        acc = np.zeros((size, size), np.float32)
        for cell in (4, 8, 16, 32):
            noise = rng.random((size // cell, size // cell)).astype(np.float32)
            acc += cv2.resize(noise, (size, size), interpolation=cv2.INTER_NEAREST if cell == 8 else cv2.INTER_CUBIC)
        layers.append(acc / 4)
    return np.clip(np.stack(layers), 0, 1)


def two_plane_views(near_z=4.0, far_z=9.0, baseline=0.4, W=320, H=240, f=300.0, flat=False):
    """Two cameras (R = I, centres (0, 0, 0) and (baseline, 0, 0)) looking at a plane z = far_z
    that is partly hidden by a plane z = near_z covering world x < 0.2; images by ray casting."""
    import cv2

    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]], dtype=f64)
    tex_near, tex_far = texture(1), texture(2)
    views = []
    for i, cx in enumerate((0.0, baseline)):
        cam = Camera(K=K, R=torch.eye(3, dtype=f64), t=torch.tensor([-cx, 0.0, 0.0], dtype=f64), width=W, height=H)
        xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
        rx, ry = (xs - K[0, 2].item()) / f, (ys - K[1, 2].item()) / f
        out = np.zeros((3, H, W), np.float32)
        Xn = cx + rx * near_z
        on_near = Xn < 0.2
        for z, tex, sel in ((far_z, tex_far, ~on_near), (near_z, tex_near, on_near)):
            X, Y = cx + rx * z, ry * z
            scale = 512 / (2.5 * z)  # texture pixels per world unit
            mx = (X * scale + 256).astype(np.float32)
            my = (Y * scale + 256).astype(np.float32)
            for c in range(3):
                s = cv2.remap(tex[c], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
                out[c][sel] = s[sel]
        if flat:
            out[:] = 0.5
        views.append(FakeView(name=f"cam{i}", camera=cam, img=torch.from_numpy(out)))
    return views


def test_two_plane_scene_range_contains_both_planes():
    views = two_plane_views()
    near, far, info = estimate_depth_range(views)
    lo, hi = info.depth_percentiles
    # the points lie on the two planes; a few mismatches at the occlusion edge pull p99 a little beyond
    assert 3.9 < lo < 4.1 and 8.8 < hi < 10.0
    assert 3.0 < near < 4.0 and 9.0 < far < 18.0  # widened by the margin, not absurdly
    assert info.num_points >= 50 and info.pairs[0][:2] == ("cam0", "cam1")
    assert "triangulated" in str(info)


def test_three_views_use_every_pair():
    v = two_plane_views(baseline=0.3)
    w = two_plane_views(baseline=0.6)
    views = [v[0], v[1], FakeView("cam2", w[1].camera, w[1].img)]
    near, far, info = estimate_depth_range(views)
    assert len(info.pairs) == 3 and all(n > 0 for _, _, n in info.pairs)
    assert 3.0 < near < 4.0 and 9.0 < far < 18.0


def test_textureless_views_raise_a_scene_error_naming_the_fix():
    views = two_plane_views(flat=True)
    with pytest.raises(SceneError, match="--near and --far"):
        estimate_depth_range(views)
    with pytest.raises(SceneError, match="at least 2"):
        estimate_depth_range(views[:1])


def test_wrong_poses_do_not_give_a_range():
    """With the second camera's pose wrong (shifted vertically), matches fail the epipolar check."""
    views = two_plane_views()
    bad = views[1].camera
    moved = Camera(K=bad.K, R=bad.R, t=bad.t + torch.tensor([0.0, 0.3, 0.0], dtype=f64), width=bad.width, height=bad.height)
    with pytest.raises(SceneError, match="--near and --far"):
        estimate_depth_range([views[0], FakeView("cam1", moved, views[1].img)])


def _scene(rel: str):
    if not DATA.is_dir():
        pytest.skip(f"no real data at {DATA}")
    from fadiv_cli.scenes.middlebury import load_middlebury

    scene = load_middlebury(DATA / rel)
    return {v.name: v for v in scene.views}


def _gt_depth_percentiles(disp_file: str, scale: float, f: float) -> tuple[float, float]:
    import cv2

    d = cv2.imread(str(DATA / disp_file), cv2.IMREAD_UNCHANGED).astype(np.float64) / scale
    z = f / d[d > 0]
    return float(np.percentile(z, 1)), float(np.percentile(z, 99))


def test_temple_range():
    v = _scene("middlebury_temple_ring/cameras.txt")
    near, far, _ = estimate_depth_range([v["templeR0013"], v["templeR0015"]])
    # README: the object's depth range from these cameras is 0.495-0.649
    assert 0.40 < near < 0.515 and 0.60 < far < 0.90


def test_fern_range():
    v = _scene("llff_fern/cameras.txt")
    near, far, _ = estimate_depth_range([v["image000"], v["image002"]])
    bounds = np.loadtxt(DATA / "llff_fern/bounds.txt", usecols=(1, 2))
    # COLMAP's per-view near (16.99-18.92) and far (65-80) bounds from poses_bounds.npy
    assert 0.7 * bounds[:, 0].min() < near < bounds[:, 0].max()
    assert 0.75 * bounds[:, 1].min() < far < 3 * bounds[:, 1].max()


def test_cones_range_against_ground_truth_disparity():
    v = _scene("middlebury2003_cones/cameras_pseudo.txt")
    # disp2.png holds 4 x the im2-im6 disparity (4 view steps): per step = value / 16; Z = 450 / d1
    lo, hi = _gt_depth_percentiles("middlebury2003_cones/disp2.png", 16.0, 450.0)
    near, far, _ = estimate_depth_range([v["im2"], v["im6"]])
    assert 0.6 * lo < near < 1.05 * lo and hi < far < 4 * hi


def test_tsukuba_range_against_ground_truth_disparity():
    v = _scene("tsukuba_row3/cameras_pseudo.txt")
    # truedisp holds 16 x the disparity of one view step; Z = 384 / d
    lo, hi = _gt_depth_percentiles("tsukuba_row3/truedisp.row3.col3.pgm", 16.0, 384.0)
    near, far, _ = estimate_depth_range([v["scene1.row3.col1"], v["scene1.row3.col3"]])
    assert 0.6 * lo < near < 1.1 * lo and hi < far < 4 * hi


@pytest.mark.parametrize("command", [
    ["render", "{tmp}/nope", "-o", "{tmp}/out.mp4"],
    ["eval", "{tmp}/nope", "--inputs", "a,b", "--targets", "c"],
    ["batch", "{tmp}/nope", "-o", "{tmp}/outdir"],
    ["preview", "{tmp}/nope", "-o", "{tmp}/preview.png"],
])
def test_every_command_checks_near_far_alike_before_reading_anything(tmp_path, command):
    from click.testing import CliRunner

    from fadiv_cli.cli import cli

    argv = [a.replace("{tmp}", str(tmp_path)) for a in command]
    for extra, message in ((["--near", "5", "--far", "2"], "--near/--far: near (5) must be less than far (2): give 0 < near < far"),
                           (["--near", "0", "--far", "2"], "--near/--far: near must be positive, got near=0: give 0 < near < far"),
                           (["--near", "1"], "give both --near and --far, or neither")):
        r = CliRunner().invoke(cli, argv + extra)
        assert r.exit_code == 2, r.output
        assert r.stderr.strip() == f"Error: {message}"
    assert list(tmp_path.iterdir()) == []
