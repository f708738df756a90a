"""The classic renderer: interface, known behaviour on synthetic sweeps, a two-plane scene, real cones."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from fadiv_cli.geometry import Camera
from fadiv_cli.models.classic import ClassicConfig, ClassicRenderer
from fadiv_cli.models.classic.bounds import depth_prior
from fadiv_cli.models.classic.matching import scene_points
from fadiv_cli.models.classic.planning import sweep_range
from fadiv_cli.psv import plane_depths, plane_sweep

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
f64 = torch.float64


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    return 10 * math.log10(1.0 / max(float(((a - b) ** 2).mean()), 1e-12))


def texture(seed: int, size: int = 256) -> np.ndarray:
    """(3, size, size) float32 random texture with structure at several scales."""
    import cv2

    rng = np.random.default_rng(seed)
    out = np.zeros((3, size, size), np.float32)
    for c in range(3):
        for cell in (2, 4, 8, 16):
            noise = rng.random((size // cell, size // cell)).astype(np.float32)
            out[c] += cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC) / 4
    return np.clip(out, 0, 1)


def two_plane_camera(cx: float, W=128, H=96, f=120.0) -> Camera:
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]], dtype=f64)
    return Camera(K=K, R=torch.eye(3, dtype=f64), t=torch.tensor([-cx, 0.0, 0.0], dtype=f64), width=W, height=H)


def render_two_planes(cam: Camera, near_z=3.0, far_z=8.0) -> torch.Tensor:
    """Exact image (3, H, W) of a textured plane z = far_z partly hidden by a textured plane
    z = near_z covering world x < 0.1, seen by an R = I camera (ray casting)."""
    import cv2

    W, H = cam.width, cam.height
    K = cam.K.numpy()
    cx = float(cam.center[0])
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rx, ry = (xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1]
    on_near = cx + rx * near_z < 0.1
    out = np.zeros((3, H, W), np.float32)
    for z, seed, sel in ((far_z, 2, ~on_near), (near_z, 1, on_near)):
        tex = texture(seed)
        scale = 256 / (1.6 * z)  # texture pixels per world unit: about 1 per image pixel
        mx = ((cx + rx * z) * scale + 128).astype(np.float32)
        my = (ry * z * scale + 128).astype(np.float32)
        for c in range(3):
            out[c][sel] = cv2.remap(tex[c], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)[sel]
    return torch.from_numpy(out)


def rand_psv(B=1, V=2, D=4, H=20, W=24, seed=0):
    g = torch.Generator().manual_seed(seed)
    vol = torch.rand(B, V, D, 3, H, W, generator=g)
    val = torch.ones(B, V, D, 1, H, W)
    return vol, val


def test_interface_and_output_shape():
    m = ClassicRenderer()
    assert m.name == "classic" and m.num_views is None and m.depth_range is None and m.has_masks is False
    assert 40 <= m.num_planes <= 128  # fewer planes lost 0.1-0.2 dB (module docstring)
    assert not list(m.parameters())
    for V in (2, 3):
        vol, val = rand_psv(B=2, V=V)
        out = ClassicRenderer(num_planes=4, window=5)(vol, val)
        assert out["masks"] is None
        rgb = out["rgb"]
        assert rgb.shape == (2, 3, 20, 24) and rgb.dtype == torch.float32
        assert torch.isfinite(rgb).all() and rgb.min() >= 0 and rgb.max() <= 1
    with pytest.raises(ValueError):
        ClassicRenderer()(torch.rand(1, 2, 4, 3, 8, 8), torch.ones(1, 2, 3, 1, 8, 8))


def test_picks_the_plane_where_the_views_agree():
    """Two views agree on plane 2 only: the output is their colour there."""
    vol, val = rand_psv(V=2, D=5, seed=1)
    vol[0, 1, 2] = vol[0, 0, 2]
    out = ClassicRenderer(num_planes=5, window=5, temperature=0.01)(vol, val)["rgb"][0]
    assert torch.allclose(out, vol[0, 0, 2], atol=1e-4)
    # three views, two of which agree on plane 3, the third is noise: still plane 3
    vol3, val3 = rand_psv(V=3, D=5, seed=2)
    vol3[0, 1, 3] = vol3[0, 0, 3]
    vol3[0, 2, 3] = vol3[0, 0, 3]
    out3 = ClassicRenderer(num_planes=5, window=5)(vol3, val3)["rgb"][0]
    assert torch.allclose(out3, vol3[0, 0, 3], atol=1e-4)


def test_plane_index_is_the_plane_where_the_views_agree():
    """The output's plane_index (B, H, W) is the soft-argmin plane: 2 where the views agree on plane 2;
    NaN in holes no view sees."""
    vol, val = rand_psv(B=2, V=2, D=5, seed=1)
    vol[0, 1, 2] = vol[0, 0, 2]
    vol[1, 1, 4] = vol[1, 0, 4]
    val[1, :, :, :, :, 20:] = 0
    vol[1, :, :, :, :, 20:] = 0
    index = ClassicRenderer(num_planes=5, window=5, temperature=0.01)(vol, val)["plane_index"]
    assert index.shape == (2, 20, 24) and index.dtype == torch.float32
    assert torch.allclose(index[0], torch.full((20, 24), 2.0), atol=1e-3)
    assert torch.allclose(index[1, :, :16], torch.full((20, 16), 4.0), atol=1e-3)
    assert bool(torch.isnan(index[1, :, 20:]).all())


def test_single_valid_view_and_holes():
    vol, val = rand_psv(V=2, D=3, H=16, W=40, seed=3)
    vol[0, 1] = vol[0, 0]  # agree everywhere they overlap, on every plane
    # view 1 sees only the left half; on the right only view 0 is valid
    val[0, 1, :, :, :, 20:] = 0
    vol[0, 1, :, :, :, 20:] = 0
    # nothing sees the last 4 columns
    val[0, :, :, :, :, 36:] = 0
    vol[0, :, :, :, :, 36:] = 0
    out = ClassicRenderer(num_planes=3, window=5)(vol, val)["rgb"][0]
    assert torch.isfinite(out).all()
    # right half: view 0's colour at one of the planes (all are consistent here per pixel)
    right = out[:, :, 24:34]
    candidates = vol[0, 0, :, :, :, 24:34]  # (D, 3, H, 10)
    assert float((right[None] - candidates).abs().amin(dim=0).max()) < 0.35
    # holes are filled (inpainted from their surroundings, not left black)
    assert float(out[:, :, 37:].mean()) > 0.2


def test_identity_target_returns_the_input():
    """Target = an input camera: the PSV is that image at every plane for that view."""
    cams = [two_plane_camera(0.0), two_plane_camera(0.3)]
    imgs = torch.stack([render_two_planes(c) for c in cams])
    psv = plane_sweep(imgs, cams, [cams[0]], plane_depths(2.5, 12.0, 32))
    out = ClassicRenderer(num_planes=32, window=11)(psv.volume, psv.valid)["rgb"][0]
    assert psnr(out, imgs[0]) > 30


def test_two_plane_scene_held_out_view_beats_nearest_input():
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_two_planes(c) for c in inputs])
    model = ClassicRenderer(num_planes=48, window=11)
    depths = plane_depths(2.5, 12.0, model.num_planes)
    results = {}
    for name, cx, nearest in (("interp", 0.2, 0), ("extrap", 0.6, 1)):
        tgt = two_plane_camera(cx)
        gt = render_two_planes(tgt)
        psv = plane_sweep(imgs, inputs, [tgt], depths)
        out = model(psv.volume, psv.valid)["rgb"][0]
        results[name] = (psnr(out, gt), psnr(imgs[nearest], gt))
    for name, (ours, base) in results.items():
        assert ours > base + 6.0, (name, ours, base)
    assert results["interp"][0] > 24.0


def _load_cones_half():
    import cv2

    from fadiv_cli.scenes.middlebury import load_middlebury

    if not DATA.is_dir():
        pytest.skip(f"no real data at {DATA}")
    scene = load_middlebury(DATA / "middlebury2003_cones" / "cameras_pseudo.txt")
    out = {}
    for v in scene.views:
        img = v.image().permute(1, 2, 0).numpy()
        W, H = v.camera.width // 2, v.camera.height // 2
        small = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
        out[v.name] = (torch.from_numpy(small).permute(2, 0, 1).contiguous(), v.camera.scaled(W, H))
    return out


def test_real_cones_half_resolution():
    """im2 + im6 -> im4 (interpolation) and im2 + im4 -> im6 (extrapolation) at 225x187.

    Measured with the defaults (README range 30-400): 27.1 and 24.8 dB; the nearest input gives
    14.5 dB. The thresholds leave about 2 dB of room."""
    views = _load_cones_half()
    model = ClassicRenderer()
    depths = plane_depths(30.0, 400.0, model.num_planes)
    for inputs, target, bar in ((("im2", "im6"), "im4", 25.0), (("im2", "im4"), "im6", 22.5)):
        imgs = torch.stack([views[n][0] for n in inputs])
        psv = plane_sweep(imgs, [views[n][1] for n in inputs], [views[target][1]], depths)
        out = model(psv.volume, psv.valid)["rgb"][0]
        gt = views[target][0]
        ours, base = psnr(out, gt), psnr(imgs[-1] if target == "im6" else imgs[0], gt)
        assert ours > bar and ours > base + 6.0, (target, ours, base)


def test_worker_threads_under_inference_mode_match_one_thread():
    """The plane chunks run on worker threads; under torch.inference_mode (as render does) they must
    still work and give the single-threaded result."""
    vol, val = rand_psv(D=16)
    one = ClassicRenderer(num_planes=16, threads=1)(vol, val)["rgb"]
    with torch.inference_mode():
        two = ClassicRenderer(num_planes=16, threads=2)(vol, val)["rgb"]
    assert torch.allclose(one, two, atol=1e-6)


def render_columns(cam: Camera, z: float = 3.0, period: float = 0.5, width: float = 0.3) -> torch.Tensor:
    """Exact image (3, H, W) of bright textured vertical bars (`width` wide every `period` world
    units on the plane z = `z`) in front of a black background, seen by an R = I camera."""
    import cv2

    W, H = cam.width, cam.height
    K = cam.K.numpy()
    xs, ys = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    X = float(cam.center[0]) + (xs - K[0, 2]) / K[0, 0] * z
    Y = (ys - K[1, 2]) / K[1, 1] * z
    on = np.mod(X, period) < width
    tex = texture(1)
    scale = 256 / (1.6 * z)
    mx, my = (X * scale + 128).astype(np.float32), (Y * scale + 128).astype(np.float32)
    out = np.zeros((3, H, W), np.float32)
    for c in range(3):
        out[c][on] = 0.4 + 0.6 * cv2.remap(tex[c], mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)[on]
    return torch.from_numpy(out)


def test_black_background_is_not_painted_over_textured_bars_with_a_loose_range():
    """Black seen through the gaps matches black on planes in front of the bars; a flat match counts
    little, so the bars stay. Measured: tight range [2.5, 12] 26.2 dB; loose [1, 12] 24.4 dB with the
    texture term and 14.0 dB without it (with a box window, `window_passes` 1: 22.1, 21.5, 13.4)."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_columns(c) for c in inputs])
    tgt = two_plane_camera(0.2)
    gt = render_columns(tgt)
    psv = plane_sweep(imgs, inputs, [tgt], plane_depths(1.0, 12.0, 48))
    ours = psnr(ClassicRenderer(num_planes=48, window=11)(psv.volume, psv.valid)["rgb"][0], gt)
    flat = psnr(ClassicRenderer(num_planes=48, window=11, texture=0.0)(psv.volume, psv.valid)["rgb"][0], gt)
    assert ours > 19.0 and ours > flat + 4.0, (ours, flat)


def test_planes_go_where_the_scene_is_with_a_loose_range():
    """Two planes at z = 3 and 8 swept with the range [0.5, 100]: the coarse pass puts most planes
    between them, and the render (an extrapolated view) gains from it. Measured with 32 planes:
    26 of them in [2.7, 9] (4 when spread over the given range), 27.7 dB against 22.6 dB."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_two_planes(c) for c in inputs])
    tgt = two_plane_camera(0.6)
    gt = render_two_planes(tgt)
    model = ClassicRenderer(num_planes=32, window=11)
    given = plane_depths(0.5, 100.0, 32)
    planned = model.place_planes(imgs, inputs, [tgt], given).depths
    assert planned.shape == given.shape and planned.dtype == torch.float64
    assert bool((planned[1:] > planned[:-1]).all()) and planned[0] >= given[0] and planned[-1] <= given[-1]
    assert int(((planned > 2.7) & (planned < 9.0)).sum()) >= 20
    assert int(((given > 2.7) & (given < 9.0)).sum()) < 10
    scores = []
    for depths in (given, planned):
        psv = plane_sweep(imgs, inputs, [tgt], depths)
        scores.append(psnr(model(psv.volume, psv.valid)["rgb"][0], gt))
    assert scores[1] > scores[0] + 3.0, scores
    # a tight range is left about as it is, and no planning at all returns the given planes
    tight = plane_depths(2.5, 12.0, 32)
    none = ClassicRenderer(num_planes=32, plan=False).place_planes(imgs, inputs, [tgt], tight)
    assert torch.equal(none.depths, tight) and none.points is None and none.bounds([tgt]) is None


def test_unseen_border_fill_is_steady_along_a_path():
    """Targets stepping beyond input 0 see a border strip that no input sees. The default fill (the
    nearest seen colour, lightly smoothed) changes less from frame to frame there than cv2
    inpainting: measured second difference over the strip 0.0018 against 0.0029 (with a box
    window, `window_passes` 1: 0.0010 against 0.0022; over the seen pixels 0.0078 against 0.0080)."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_two_planes(c) for c in inputs])
    depths = plane_depths(2.5, 12.0, 32)
    psvs = [plane_sweep(imgs, inputs, [two_plane_camera(cx)], depths) for cx in (-0.3, -0.31, -0.32, -0.33)]
    holes = [p.valid[0, :, :, 0].amax(dim=(0, 1)) == 0 for p in psvs]  # (H, W): no view, no plane
    strip = holes[0] | holes[-1]
    assert int(strip.sum()) > 100

    def second_difference(model):
        outs = [model(p.volume, p.valid)["rgb"][0] for p in psvs]
        return max(float((outs[i + 2] - 2 * outs[i + 1] + outs[i]).abs()[:, strip].mean()) for i in range(2))

    steady = second_difference(ClassicRenderer(num_planes=32, window=11))
    inpainted = second_difference(ClassicRenderer(num_planes=32, window=11, fill="telea"))
    assert steady < 0.7 * inpainted, (steady, inpainted)


def test_left_right_check_and_uniqueness_drop_false_coarse_matches():
    """Bars repeating every 0.5 units at z = 3, swept over [0.5, 100]: many windows also match a
    shifted bar. Measured share of coarse matches off z = 3: 0.51 unchecked, 0.06 with the
    left-right check, 0.025 with the uniqueness test as well."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_columns(c) for c in inputs])

    def false_share(**kw):
        z = scene_points(ClassicConfig(num_planes=32, window=11, **kw), imgs, inputs, 0.5, 100.0)[:, 2]
        return float(((z - 3.0).abs() > 0.3).float().mean())

    unchecked = false_share(plan_check=0.0, plan_unique=1.0)
    checked = false_share(plan_check=1.5, plan_unique=1.0)
    unique = false_share(plan_check=1.5, plan_unique=0.6)
    assert unchecked > 0.3 and checked < 0.15 and unique < 0.6 * checked, (unchecked, checked, unique)


def test_depth_prior_keeps_each_pixel_near_the_scene_points_around_it():
    """Points on the plane z = 3 over the left half of the view: pixels there may use only the
    planes around z = 3; pixels with no point near them take the points' overall range."""
    cam = two_plane_camera(0.0)
    W, H = cam.width, cam.height
    ys, xs = torch.meshgrid(torch.arange(0, H, 2.0, dtype=f64), torch.arange(0, W // 2, 2.0, dtype=f64), indexing="ij")
    pix = torch.stack([xs.flatten(), ys.flatten(), torch.ones(xs.numel(), dtype=f64)])
    points = (torch.linalg.solve(cam.K, pix) * 3.0).T  # (N, 3), camera = world
    depths = plane_depths(0.5, 100.0, 64)
    cfg = ClassicConfig(num_planes=64, prior_cell=8, prior_reach=1, prior_pad=2.0)
    rng = depth_prior(cfg, points, cam, depths, H, W)
    assert rng.shape == (2, H, W)
    j3 = int((depths - 3.0).abs().argmin())
    first, last = rng[0, H // 2, 10], rng[1, H // 2, 10]
    assert first <= j3 <= last and last - first <= 6, (first, last, j3)
    # far from every point: the overall range of the points (all at z = 3), not the given one
    first, last = rng[0, H // 2, W - 5], rng[1, H // 2, W - 5]
    assert first <= j3 <= last and last - first <= 6, (first, last, j3)
    # no points at all: every plane
    none = depth_prior(cfg, points[:10] + 1e3, cam, depths, H, W)
    assert int(none[0].max()) == 0 and int(none[1].min()) == 63
    # on a smaller grid (the costs'): the full bounds shrunk, without the full map; odd sizes too
    from fadiv_cli.models.classic.cost import shrink_bounds

    for h, w in ((-(-H // 2), -(-W // 2)), (H // 3, W // 3 + 1), (7, 5)):
        small = depth_prior(cfg, points, cam, depths, H, W, size=(h, w))
        assert small.shape == (2, h, w) and torch.equal(small, shrink_bounds(rng, h, w))
        assert torch.equal(depth_prior(cfg, points[:10] + 1e3, cam, depths, H, W, size=(h, w)),
                           shrink_bounds(none, h, w))


def test_ambiguous_matches_widen_the_bounds_only_near_them():
    """Checked points on z = 3 over the whole view and ambiguous matches (4th column 1) on z = 6 in
    a patch: cells within prior_ambiguous_reach of the patch may use the planes around z = 6 as
    well, cells farther away, and every cell without the flagged rows, may not."""
    cam = two_plane_camera(0.0)
    W, H = cam.width, cam.height

    def plane_points(z, x0, x1, y0, y1):
        ys, xs = torch.meshgrid(torch.arange(y0, y1, 2.0, dtype=f64), torch.arange(x0, x1, 2.0, dtype=f64), indexing="ij")
        pix = torch.stack([xs.flatten(), ys.flatten(), torch.ones(xs.numel(), dtype=f64)])
        return (torch.linalg.solve(cam.K, pix) * z).T  # (N, 3), camera = world

    checked = plane_points(3.0, 0, W, 0, H)
    amb = plane_points(6.0, 96, 112, 40, 56)  # cells (5..6, 12..13) of 8 px
    flagged = torch.cat([torch.cat([checked, torch.zeros(len(checked), 1, dtype=f64)], 1),
                         torch.cat([amb, torch.ones(len(amb), 1, dtype=f64)], 1)])
    depths = plane_depths(0.5, 100.0, 64)
    cfg = ClassicConfig(num_planes=64, prior_cell=8, prior_reach=1, prior_pad=2.0, prior_ambiguous_reach=1)
    j3, j6 = (int((depths - z).abs().argmin()) for z in (3.0, 6.0))
    wide = depth_prior(cfg, flagged, cam, depths, H, W)
    plain = depth_prior(cfg, checked, cam, depths, H, W)
    for y, x in ((48, 104), (48, 90)):  # in the patch; one cell beside it
        assert wide[0, y, x] <= j3 and wide[1, y, x] >= j6, (y, x, wide[:, y, x], j3, j6)
        assert plain[0, y, x] <= j3 <= plain[1, y, x] < j6, (y, x, plain[:, y, x], j3, j6)
    for y, x in ((48, 40), (10, 104)):  # far from the patch: as without it
        assert torch.equal(wide[:, y, x], plain[:, y, x]) and wide[1, y, x] < j6, (y, x, wide[:, y, x])


def test_points_outside_the_planes_open_the_bounds_but_not_their_core():
    """Checked points on z = 3 over the whole view, planes over [2.5, 12], and a few checked
    points at z = 2 in a patch (nearer than the nearest plane: false matches, as in front of
    templeR0026's beam): the bounds (rows 0-1) of the cells near the patch open to plane 0, the
    core (rows 2-3: the planes free of `prior_soft`'s cost) keeps them at the planes around
    z = 3; the core lies within the bounds everywhere, and is them where no point is outside."""
    cam = two_plane_camera(0.0)
    W, H = cam.width, cam.height

    def plane_points(z, x0, x1, y0, y1, step=2.0):
        ys, xs = torch.meshgrid(torch.arange(y0, y1, step, dtype=f64), torch.arange(x0, x1, step, dtype=f64),
                                indexing="ij")
        pix = torch.stack([xs.flatten(), ys.flatten(), torch.ones(xs.numel(), dtype=f64)])
        return (torch.linalg.solve(cam.K, pix) * z).T  # (N, 3), camera = world

    checked = plane_points(3.0, 0, W, 0, H)
    near = plane_points(2.0, 96, 104, 40, 48, step=4.0)  # 4 points in cell (5, 12)
    depths = plane_depths(2.5, 12.0, 32)
    cfg = ClassicConfig(num_planes=32, prior_cell=8, prior_reach=1, prior_pad=2.0)
    j3 = int((depths - 3.0).abs().argmin())
    both = depth_prior(cfg, torch.cat([checked, near]), cam, depths, H, W, core=True)
    assert both.shape == (4, H, W)
    y, x = 44, 100
    assert both[0, y, x] == 0 and both[2, y, x] > 0 and both[2, y, x] <= j3 <= both[3, y, x], both[:, y, x]
    assert bool((both[2] >= both[0]).all() and (both[3] <= both[1]).all() and (both[2] <= both[3]).all())
    assert torch.equal(both[:2], depth_prior(cfg, torch.cat([checked, near]), cam, depths, H, W))
    far_off = both[:, 10, 10]  # far from the patch: nothing outside the planes near it
    assert far_off[0] == far_off[2] and far_off[1] == far_off[3], far_off
    plain = depth_prior(cfg, checked, cam, depths, H, W, core=True)
    assert torch.equal(plain[:2], plain[2:])
    small = depth_prior(cfg, torch.cat([checked, near]), cam, depths, H, W, size=(H // 2, W // 2), core=True)
    from fadiv_cli.models.classic.cost import shrink_bounds

    assert torch.equal(small, shrink_bounds(both, H // 2, W // 2))
    # cells whose points near are all outside the planes, far from the others: the core (there the
    # inner points' overall range, beyond the cells' bounds) is clamped into the bounds
    split = depth_prior(cfg, torch.cat([plane_points(3.0, 0, 48, 0, H), plane_points(2.0, 80, W, 0, H)]), cam,
                        depths, H, W, core=True)
    assert int(split[1, 40, 120]) < j3 - 2  # the bounds there: planes near z = 2 only
    assert bool((split[2] >= split[0]).all() and (split[3] <= split[1]).all() and (split[2] <= split[3]).all())


def test_the_soft_prior_costs_planes_past_the_core_per_plane():
    """`fold_chunk` with bounds of four rows (torch path and kernels): the logits of planes past a
    pixel's core lose prior_soft per plane past it, in place; those within it, those with too
    little support and (as before) those outside the bounds are left as they were; prior_soft 0
    is the two-row fold."""
    from fadiv_cli.models.classic.cost import CostScratch, PlaneSums, fold_chunk

    D, h, w = 6, 5, 7
    g = torch.Generator().manual_seed(3)
    vol = torch.rand(2, D, 4, h, w, generator=g)
    vol[:, :, 3] = 1.0
    rng = torch.tensor([0, 5, 2, 3], dtype=torch.int16)[:, None, None].expand(4, h, w).contiguous()
    for compiled in (False, True):
        got = {}
        for soft in (0.0, 1.5):
            cfg = ClassicConfig(num_planes=D, window=3, shift=0, texture=0.0, compiled=compiled, prior_soft=soft)
            logits, sums = torch.empty(D, h, w), PlaneSums(h, w)
            fold_chunk(cfg, vol, logits, 0, rng, [1.0, 1.0], sums, CostScratch(D, h, w))
            got[soft] = logits, sums
        (plain, ps), (soft, ss) = got[0.0], got[1.5]
        past = torch.tensor([2.0, 1.0, 0.0, 0.0, 1.0, 2.0])[:, None, None]
        supported = plain > -0.5e4
        assert bool(supported.any())
        assert torch.equal(torch.where(supported, plain - 1.5 * past, plain), soft), compiled
        ref = PlaneSums(h, w)
        ref.add(torch.where(supported, soft, -torch.inf), 0, vol, [1.0, 1.0])
        assert torch.equal(ss.arg, ref.arg) and torch.allclose(ss.sum, ref.sum, rtol=1e-5)


def test_scene_points_keep_ambiguous_matches_apart():
    """Repeated bars: matches that fail the uniqueness test but pass the looser one come back as a
    separate set (the checked points are unchanged); with the looser test off there is none, and
    the plan keeps them flagged for the bounds (4th column)."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_columns(c) for c in inputs])
    model = ClassicRenderer(num_planes=32, window=11)
    P, A = scene_points(model.config, imgs, inputs, 0.5, 100.0, ambiguous=True)
    assert torch.equal(P, scene_points(model.config, imgs, inputs, 0.5, 100.0))
    assert A is not None and A.shape[1] == 3 and len(A) > 0
    assert not bool((torch.cdist(A, P) < 1e-9).any())  # none of them is a checked point
    off = ClassicConfig(num_planes=32, window=11, prior_ambiguous=0.6)
    assert scene_points(off, imgs, inputs, 0.5, 100.0, ambiguous=True)[1] is None
    model.plan_passes = 1  # (the second sweep spans z = 3 alone: no repeat left in it)
    state = model.place_planes(imgs, inputs, [two_plane_camera(0.2)], plane_depths(0.5, 100.0, 32)).points
    assert state.shape[1] == 4 and bool((state[:, 3] == 1).any()) and bool((state[:, 3] == 0).any())


@pytest.mark.slow
def test_ambiguous_matches_restore_the_three_view_temple(shared_data):
    """Temple ring, inputs templeR0016, 0018, 0020, target templeR0017, the benchmark's range: the
    top of a beam has no unique coarse match and the checked points of its front edge excluded
    it. Measured: 28.45 dB with the ambiguous matches widening the bounds, 25.86 without, 28.66
    with no bounds at all."""
    from fadiv_cli import metrics
    from fadiv_cli.render import render_views
    from fadiv_cli.scenes import load_scene

    scene = load_scene(shared_data / "middlebury_temple_ring" / "cameras.txt")
    by = {Path(v.name).stem: v for v in scene.views}
    inputs = [by[f"templeR00{n}"] for n in (16, 18, 20)]
    target = by["templeR0017"]

    def score(**kw):
        out = {}
        render_views(inputs, [target.camera], ClassicRenderer(**kw), near=0.48, far=0.67,
                     on_frame=lambda i, rgb, masks: out.__setitem__(i, rgb))
        return float(metrics.psnr(out[0], target.image())[0])

    widened, narrow = score(), score(prior_ambiguous=0.6)
    assert widened > narrow + 1.5 and widened > 27.5, (widened, narrow)


@pytest.mark.slow
def test_false_matches_nearer_than_the_planes_do_not_paint_the_background_over_a_beam(shared_data):
    """Temple ring, templeR0026 from templeR0025 + 0027, the benchmark's range loosened as
    `classic_experiments.py` does (near x0.7, far x2): a few checked matches nearer than the
    nearest placed plane, in the gap above the lower beam, open the bounds there to plane 0,
    where both views see the black background, and the beam's band went black. With the soft
    prior those planes cost a logit per plane past the other points' bounds. Measured: 27.19 dB
    with it, 25.93 without (prior_soft 0); the tight range 28.28."""
    from fadiv_cli import metrics
    from fadiv_cli.render import render_views
    from fadiv_cli.scenes import load_scene

    scene = load_scene(shared_data / "middlebury_temple_ring" / "cameras.txt")
    by = {Path(v.name).stem: v for v in scene.views}
    inputs, target = [by["templeR0025"], by["templeR0027"]], by["templeR0026"]

    def score(**kw):
        out = {}
        render_views(inputs, [target.camera], ClassicRenderer(**kw), near=0.48 * 0.7, far=0.67 * 2.0,
                     on_frame=lambda i, rgb, masks: out.__setitem__(i, rgb))
        return float(metrics.psnr(out[0], target.image())[0])

    soft, hard = score(), score(prior_soft=0.0)
    assert soft > hard + 0.8 and soft > 26.5, (soft, hard)


def test_loose_range_bars_render_as_with_a_tight_one():
    """Bars before black, the range loosened to [0.5, 100]: the plan's checked scene points limit
    each pixel's planes, so the flat black seen through the gaps no longer wins on planes in front of
    the bars. Measured: 48.4 dB (65.9 with [2.5, 12]); 20.1 dB without the checks and the prior."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_columns(c) for c in inputs])
    tgt = two_plane_camera(0.2)
    gt = render_columns(tgt)
    scores = {}
    for name, kw in (("ours", {}), ("plain", dict(prior=False, plan_check=0.0, plan_unique=1.0, plan_passes=1))):
        model = ClassicRenderer(num_planes=32, window=11, **kw)
        placement = model.place_planes(imgs, inputs, [tgt], plane_depths(0.5, 100.0, 32))
        out = model.render(imgs, inputs, [tgt], placement.depths, placement)
        assert out["plane_index"].shape == (1, gt.shape[1], gt.shape[2])
        scores[name] = psnr(out["rgb"][0], gt)
    assert scores["ours"] > 40.0 and scores["plain"] < 30.0, scores


def test_plan_on_worker_threads_matches_one_thread():
    """The coarse sweeps into the input cameras run on worker threads; the planes and the checked
    points are those of one thread."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_two_planes(c) for c in inputs])
    tgt = two_plane_camera(0.6)
    given = plane_depths(0.5, 100.0, 32)
    one, two = ClassicRenderer(num_planes=32, threads=1), ClassicRenderer(num_planes=32, threads=2)
    a, b = one.place_planes(imgs, inputs, [tgt], given), two.place_planes(imgs, inputs, [tgt], given)
    assert not torch.equal(a.depths, given)
    assert torch.equal(a.depths, b.depths) and torch.equal(a.points, b.points)


def test_a_placement_keeps_the_inputs_layouts_for_its_frames():
    """The inputs' warp layouts (`psv.SourceLayouts`) are made on a placement's first frame and
    reused by its later ones: the same frames bit for bit as each frame rendered with a fresh
    placement; made again for other images, or for the same tensor written in place."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_two_planes(c) for c in inputs])
    tgts = [two_plane_camera(0.1), two_plane_camera(0.3)]
    model = ClassicRenderer(num_planes=24, window=11, threads=2)
    given = plane_depths(2.5, 12.0, 24)
    kept = model.place_planes(imgs, inputs, tgts, given)
    made = []
    for tgt in tgts:
        a = model.render(imgs, inputs, [tgt], kept.depths, kept)
        made.append(kept._kept.layouts)
        b = model.render(imgs, inputs, [tgt], kept.depths, model.place_planes(imgs, inputs, tgts, given))
        assert torch.equal(a["rgb"], b["rgb"]) and torch.equal(a["plane_index"], b["plane_index"])
    assert made[0] is not None and made[1] is made[0]  # the second frame used the first one's
    layouts = kept.source_layouts(imgs, inputs)
    assert layouts is made[0]
    assert kept.source_layouts(imgs.clone(), inputs) is not layouts
    assert copy.deepcopy(kept)._kept.layouts is None and pickle.loads(pickle.dumps(kept))._kept.layouts is None
    moved = [inputs[0], dataclasses.replace(inputs[1], t=inputs[1].t.clone())]
    fresh = kept.source_layouts(imgs, moved)
    assert kept.source_layouts(imgs, moved) is fresh
    moved[1].t[0] += 0.01  # a camera written in place: made again
    assert kept.source_layouts(imgs, moved) is not fresh
    darker = imgs.clone()
    model.render(darker, inputs, tgts[:1], kept.depths, kept)  # its layouts made
    darker.mul_(0.5)  # written in place: they are made again
    a = model.render(darker, inputs, tgts[:1], kept.depths, kept)
    b = model.render(darker, inputs, tgts[:1], kept.depths, model.place_planes(imgs, inputs, tgts, given))
    assert torch.equal(a["rgb"], b["rgb"])


def _three_view_scene():
    inputs = [two_plane_camera(0.0), two_plane_camera(0.25), two_plane_camera(0.5)]
    return inputs, torch.stack([render_two_planes(c) for c in inputs])


@pytest.mark.parametrize("views,mode,threads", [(2, "soft", 2), (3, "soft", 1), (2, "hard", 1)])
def test_render_without_the_psv_gives_forward_on_the_psv(views, mode, threads):
    """`render` on the CPU warps the planes of the shrunk inputs for the costs and samples the
    colours of each pixel's planes from the inputs; with the costs at full resolution it gives what
    `forward` gives on the whole PSV (colours gathered from it), with the plan's per-pixel plane
    bounds too, to cv2's rounding of sample positions (1/32 px). With the costs on views shrunk 2x
    (the default) the costs differ a little (warps of shrunk views, not shrunk warps): the
    renders still agree closely. A fifth of the points is moved nearer than the nearest plane, so
    that the soft prior's cost (`prior_soft`, the bounds' core) is in play too."""
    inputs, imgs = _three_view_scene()
    inputs, imgs = inputs[:views], imgs[:views]
    tgt = two_plane_camera(0.1 if views == 2 else 0.35)
    for scale in (1, 2):
        model = ClassicRenderer(num_planes=24, window=11, mode=mode, threads=threads, cost_scale=scale)
        placement = model.place_planes(imgs, inputs, [tgt], plane_depths(2.5, 12.0, model.num_planes))
        depths = placement.depths
        assert placement.points is not None  # the bounds are in play
        pts = placement.points.clone()
        pts[::5, :3] *= 0.6 * float(depths[0]) / pts[::5, 2:3]  # nearer than the nearest plane
        placement = dataclasses.replace(placement, points=pts)
        fused = model.render(imgs, inputs, [tgt], depths, placement)
        psv = plane_sweep(imgs, inputs, [tgt], depths)
        rng = depth_prior(model.config, placement.points, tgt, depths, tgt.height, tgt.width, core=True)[None]
        assert bool((rng[:, 2] > rng[:, 0]).any())  # the core is narrower than the bounds somewhere
        ref = model(psv.volume, psv.valid, plane_range=rng)
        diff = (fused["rgb"] - ref["rgb"]).abs()
        a, b = fused["plane_index"], ref["plane_index"]
        assert torch.equal(a.isnan(), b.isnan())
        if scale == 1:
            assert diff.max() < 5e-3 and diff.mean() < 2e-4
            assert (a - b).nan_to_num().abs().max() < 2e-2
        else:
            assert diff.mean() < 3e-3 and psnr(fused["rgb"][0], ref["rgb"][0]) > 40.0


def test_render_without_the_psv_fills_unsupported_pixels_like_forward():
    """Where no plane has enough support (a window the views barely share) both paths take the
    neighbours' plane and sample the views there: the PSV path from the volume, the other from the
    input images directly (with the costs at full resolution, so that both have the same costs)."""
    inputs, imgs = _three_view_scene()
    tgt = two_plane_camera(0.8)  # far beyond the inputs: a wide strip seen by one view only
    model = ClassicRenderer(num_planes=12, window=11, min_support=0.9, threads=1, plan=False, cost_scale=1)
    depths = plane_depths(2.5, 12.0, model.num_planes)
    fused = model.render(imgs[:2], inputs[:2], [tgt], depths)
    psv = plane_sweep(imgs[:2], inputs[:2], [tgt], depths)
    ref = model(psv.volume, psv.valid)
    seen = ~ref["plane_index"].isnan()
    assert bool(seen.any())
    assert (fused["rgb"] - ref["rgb"]).abs().max() < 2e-3


def test_online_soft_argmin_matches_the_softmax_over_all_planes():
    """`cost.PlaneSums` folded plane by plane on two workers, then merged: the softmax over all
    planes of the colours, and each pixel's best plane."""
    from fadiv_cli.models.classic.cost import PlaneSums

    g = torch.Generator().manual_seed(3)
    D, H, W = 10, 6, 7
    logits = -torch.rand(D, H, W, generator=g) * 300
    logits[:, 0, 0] = -torch.inf  # never supported
    logits[:7, 1, 1] = -torch.inf  # supported only in the last planes
    colour = torch.rand(D, 3, H, W, generator=g)
    parts = []
    for planes in ([0, 2, 4, 6, 8], [1, 3, 5, 7, 9]):  # two workers, chunks of one plane
        acc = PlaneSums(H, W)
        for d in planes:
            vol = torch.cat([colour[d], torch.ones(1, H, W)])[None, None]  # (V=1, n=1, 4, H, W)
            acc.add(logits[d:d + 1].clone(), d, vol, [1.0])
        parts.append(acc)
    acc = PlaneSums.total(parts)
    w = torch.softmax(logits, dim=0)  # NaN where every logit is -inf
    ok = torch.isfinite(logits).any(0)
    assert torch.allclose((acc.rgb / acc.cnt)[:, ok], (w[:, None] * colour).sum(0)[:, ok], atol=1e-5)
    assert torch.allclose(acc.cnt[ok], acc.sum[ok])
    assert torch.equal(acc.arg[ok], logits.argmax(0)[ok])
    assert acc.ref[0, 0] == PlaneSums.NONE and float(acc.sum[0, 0]) == 0.0


def test_one_plane_chunks_fold_as_the_general_path():
    """`PlaneSums.add` of one-plane chunks (the 1080p costs' path: no max or sums over the plane)
    gives the same floats as a two-plane chunk whose second plane is closed (-inf)."""
    from fadiv_cli.models.classic.cost import PlaneSums

    g = torch.Generator().manual_seed(5)
    D, H, W = 6, 5, 9
    logits = -torch.rand(D, H, W, generator=g) * 80
    logits[2, :2] = -torch.inf
    vols = torch.rand(2, D, 4, H, W, generator=g)
    vols[:, :, 3] = (vols[:, :, 3] > 0.3).float()
    one, two = PlaneSums(H, W), PlaneSums(H, W)
    for d in range(D):
        one.add(logits[d:d + 1].clone(), d, vols[:, d:d + 1], [0.7, 1.3])
        closed = torch.cat([logits[d:d + 1], torch.full((1, H, W), -torch.inf)])
        two.add(closed, d, torch.cat([vols[:, d:d + 1], vols[:, d:d + 1]], dim=1), [0.7, 1.3])
    for name in ("best", "arg", "ref", "sum", "cnt", "rgb"):
        assert torch.equal(getattr(one, name), getattr(two, name)), name
    assert bool((one.sum > 0).all())


def test_two_view_pixel_errors_match_the_pairs_sum():
    """`colour.pixel_errors` of two views (one pair, no pair count) gives the floats of the general
    sum over pairs: the same two views beside a third that sees nothing."""
    from fadiv_cli.models.classic.colour import pixel_errors

    g = torch.Generator().manual_seed(9)
    K, r, W = 3, 4, 6
    c = torch.rand(K, 3, 3, r, W, generator=g)
    valid = (torch.rand(K, 3, r, W, generator=g) > 0.3).float()
    valid[:, 2] = 0.0
    two = pixel_errors(c[:, :2].contiguous(), valid[:, :2].contiguous(), 0.3)
    assert torch.equal(two, pixel_errors(c, valid, 0.3))
    assert bool((two > 0).any()) and bool((two[valid[:, 0] * valid[:, 1] == 0] == 0).all())


def test_plane_warper_gives_the_planes_of_the_sweep():
    from fadiv_cli.psv import plane_warper

    inputs, imgs = _three_view_scene()
    tgt = two_plane_camera(0.3)
    depths = plane_depths(2.5, 12.0, 7)
    psv = plane_sweep(imgs, inputs, [tgt], depths, backend="cv2")
    warper = plane_warper(imgs, inputs, tgt, depths)
    vol, val = torch.empty(3, 4, 3, tgt.height, tgt.width), torch.empty(3, 4, 1, tgt.height, tgt.width)
    warper.warp(3, 7, vol, val)
    assert torch.equal(vol, psv.volume[0, :, 3:7]) and torch.equal(val, psv.valid[0, :, 3:7])


def test_rgba_warps_and_per_pixel_planes_give_the_planes_of_the_sweep():
    """`warp_rgba` (colour and validity in one warp) gives the sweep's planes: the colours exactly,
    the validity but within half a pixel of the inputs' corners; the shrunk warper those of the
    shrunk views; `PixelPlaneSampler` at one plane for every pixel the same plane, to cv2's 1/32 px
    rounding of the sample positions, and a plane per pixel as well."""
    from fadiv_cli.psv import PixelPlaneSampler, plane_warper, shrink_views

    inputs, imgs = _three_view_scene()
    tgt = two_plane_camera(0.3)
    depths = plane_depths(2.5, 12.0, 7)
    psv = plane_sweep(imgs, inputs, [tgt], depths, backend="cv2")
    out = np.empty((3, 4, 4, tgt.height, tgt.width), np.float32)
    plane_warper(imgs, inputs, tgt, depths).warp_rgba(3, 7, out)
    rgba = torch.from_numpy(out)
    same = rgba[:, :, 3:] == psv.valid[0, :, 3:7]
    assert same.float().mean() > 0.999
    assert (rgba[:, :, :3] - psv.volume[0, :, 3:7]).abs().amax(2, keepdim=True)[same].max() < 1e-5
    # left unzeroed where invalid: the same validity, and the same colours wherever it is 1
    raw = np.empty_like(out)
    plane_warper(imgs, inputs, tgt, depths).warp_rgba(3, 7, raw, zero_invalid=False)
    raw_t = torch.from_numpy(raw)
    assert torch.equal(raw_t[:, :, 3], rgba[:, :, 3]) and set(raw_t[:, :, 3].unique().tolist()) == {0.0, 1.0}
    assert torch.equal(raw_t[:, :, :3] * raw_t[:, :, 3:], rgba[:, :, :3])
    assert bool(torch.isfinite(raw_t).all()) and bool((raw_t[:, :, :3] * (1 - raw_t[:, :, 3:])).abs().max() > 0)
    small_imgs, small_cams = shrink_views(imgs, inputs, 2)
    small_tgt = tgt.scaled(-(-tgt.width // 2), -(-tgt.height // 2))
    ref = plane_sweep(small_imgs, small_cams, [small_tgt], depths, backend="cv2")
    out = np.empty((3, 7, 4, small_tgt.height, small_tgt.width), np.float32)
    plane_warper(imgs, inputs, tgt, depths, scale=2).warp_rgba(0, 7, out)
    assert ((torch.from_numpy(out[:, :, :3]) - ref.volume[0]).abs() * ref.valid[0]).max() < 1e-6
    sampler = PixelPlaneSampler(imgs, inputs, tgt)
    col = np.empty((3, tgt.height, tgt.width), np.float32)
    planes = torch.randint(0, 7, (tgt.height, tgt.width))
    for v in range(3):
        got = []
        for d in range(7):
            ok = sampler.sample(v, torch.full((tgt.height, tgt.width), 1.0 / float(depths[d])), slice(0, tgt.height), col)
            both = (ok > 0) & (psv.valid[0, v, d, 0] > 0)
            assert (ok != psv.valid[0, v, d, 0]).float().mean() < 1e-3
            assert (torch.from_numpy(col) - psv.volume[0, v, d]).abs()[:, both].max() < 2e-2
            got.append(torch.from_numpy(col.copy()))
        mixed = sampler.sample(v, (1.0 / depths.float())[planes], slice(0, tgt.height), col)
        expect = torch.stack(got).gather(0, planes[None, None].expand(1, 3, *planes.shape))[0]
        assert (torch.from_numpy(col) - expect).abs()[:, mixed > 0].max() < 1e-5


def test_cost_scale_renders_close_to_full_resolution_cost():
    """Costs on views shrunk 2x (window and shift alike): the two-plane scene still beats the
    nearest input by far and stays near the full-resolution render; both paths agree closely (the
    PSV path shrinks the warps, the other warps the shrunk views)."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_two_planes(c) for c in inputs])
    tgt = two_plane_camera(0.2)
    gt = render_two_planes(tgt)
    depths = plane_depths(2.5, 12.0, 32)
    full = ClassicRenderer(num_planes=32, window=11, plan=False).render(imgs, inputs, [tgt], depths)["rgb"][0]
    model = ClassicRenderer(num_planes=32, window=11, plan=False, cost_scale=2)
    half = model.render(imgs, inputs, [tgt], depths)["rgb"][0]
    psv = plane_sweep(imgs, inputs, [tgt], depths)
    assert psnr(model(psv.volume, psv.valid)["rgb"][0], half) > 40.0
    assert psnr(half, gt) > psnr(imgs[0], gt) + 6.0
    assert psnr(half, gt) > psnr(full, gt) - 1.5
    with pytest.raises(ValueError, match="cost_scale"):
        ClassicRenderer(cost_scale=0)


def test_plane_select_takes_the_classic_plan_and_bounds_with_a_loose_range():
    """plane-select places its planes with the classical plan and bounds each pixel's planes by its
    checked points: untrained (the classical selection), the bars before black with the range
    loosened to [0.5, 100] render better than with the same net without the bounds; the inference
    wrapper passes plan and bounds through."""
    from fadiv_cli.models.inference import prepare
    from fadiv_cli.models.plane_select import PlaneSelectConfig, PlaneSelectNet

    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_columns(c) for c in inputs])
    tgt = two_plane_camera(0.2)
    gt = render_columns(tgt)
    cfg = PlaneSelectConfig(num_planes=32, plane_group=2, widths=(8, 8, 8), cost_windows=(3, 11), shift=3)
    net = PlaneSelectNet(cfg).eval()
    model = prepare(net, precision="fp32")
    assert model.places_planes and net.places_planes
    given = plane_depths(0.5, 100.0, 32)
    placement = model.place_planes(imgs, inputs, [tgt], given)
    # the classical renderer's own placement for these planes, the same value
    classic = ClassicRenderer(num_planes=32).place_planes(imgs, inputs, [tgt], given)
    assert torch.equal(placement.depths, classic.depths) and torch.equal(placement.points, classic.points)
    depths = placement.depths
    rng = placement.bounds([tgt])
    assert rng.shape == (1, 2, gt.shape[1], gt.shape[2]) and bool((rng[:, 0] <= rng[:, 1]).all())
    bounded = model.render(imgs, inputs, [tgt], depths, placement)["rgb"][0]
    torch.testing.assert_close(bounded, net.render(imgs, inputs, [tgt], depths, placement)["rgb"][0])
    unbounded = net.render(imgs, inputs, [tgt], depths)["rgb"][0]  # no placement: no bounds
    with pytest.raises(ValueError, match="not those of the plane placement"):
        net.render(imgs, inputs, [tgt], depths * 1.01, placement)
    # measured: 47.1 dB bounded, 41.8 without the bounds
    assert psnr(bounded, gt) > 42.0 and psnr(bounded, gt) > psnr(unbounded, gt) + 3.0, (psnr(bounded, gt), psnr(unbounded, gt))


def test_plane_select_plan_leaves_its_modules_and_weights_alone():
    from fadiv_cli.models.plane_select import PlaneSelectConfig, PlaneSelectNet

    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_columns(c) for c in inputs])
    net = PlaneSelectNet(PlaneSelectConfig(num_planes=16, plane_group=2, widths=(8, 8), cost_windows=(3, 7), shift=3))
    keys, mods = list(net.state_dict()), [n for n, _ in net.named_modules()]
    net.place_planes(imgs, inputs, [two_plane_camera(0.2)], plane_depths(2.0, 20.0, 16))
    assert list(net.state_dict()) == keys and [n for n, _ in net.named_modules()] == mods


def test_very_loose_range_sweeps_where_the_features_are():
    """[0.1, 1000] over a scene at 3-8: the coarse planes would step ~10 px, over the scene; the
    first sweep then spans the triangulated features' range (widened to 2 px steps) and the render
    is as with a tight range. Measured: 34.96 dB (tight [2.5, 12]: 34.54); without it 21.24."""
    inputs = [two_plane_camera(0.0), two_plane_camera(0.4)]
    imgs = torch.stack([render_two_planes(c) for c in inputs])
    tgt = two_plane_camera(0.2)
    gt = render_two_planes(tgt)
    scores = {}
    for step in (2.0, 0.0):
        model = ClassicRenderer(num_planes=32, window=11, plan_max_step=step)
        near, far = sweep_range(model.config, imgs, inputs, 0.1, 1000.0)
        if step:
            assert 0.1 < near < 3.0 and far <= 1000.0  # narrowed on the near side, around the scene
        else:
            assert (near, far) == (0.1, 1000.0)
        assert sweep_range(model.config, imgs, inputs, 2.5, 12.0) == (2.5, 12.0)  # a tight range is kept
        placement = model.place_planes(imgs, inputs, [tgt], plane_depths(0.1, 1000.0, 32))
        scores[step] = psnr(model.render(imgs, inputs, [tgt], placement.depths, placement)["rgb"][0], gt)
    assert scores[2.0] > 32.0 and scores[0.0] < scores[2.0] - 6.0, scores


def test_config_and_keywords_build_the_same_renderer():
    """`ClassicRenderer(config)` and `ClassicRenderer(**settings)` are one renderer; a setting set
    on the renderer replaces its config, validated as on construction."""
    from fadiv_cli.models.classic import ClassicConfig

    cfg = ClassicConfig(num_planes=16, window=10, mode="hard")
    assert cfg.window == 11  # made odd
    a, b = ClassicRenderer(cfg), ClassicRenderer(num_planes=16, window=10, mode="hard")
    assert a.config == b.config and a.num_planes == 16 and repr(a) == repr(b)
    assert ClassicRenderer(cfg, window=5).config.window == 5 and cfg.window == 11  # the config stays
    a.plan_passes = 1
    assert a.config.plan_passes == 1 and a.plan_passes == 1
    a.num_planes = 8
    assert a.num_planes == 8 and a.config.num_planes == 8
    with pytest.raises(ValueError, match="mode must be"):
        a.mode = "median"
    with pytest.raises(ValueError, match="fill must be"):
        ClassicConfig(fill="blur")
    with pytest.raises(TypeError):
        ClassicRenderer(48)
    with pytest.raises(ValueError, match="window_passes"):
        ClassicConfig(window_passes=0)


@pytest.mark.parametrize("k,passes", [(15, 3), (9, 3), (31, 3), (15, 2), (15, 1)])
def test_the_matching_window_is_box_filters_in_a_row_as_wide_as_one_box(k, passes):
    """`cost.window_sums` of a single bright pixel is the window's weights: the outer product of
    `passes` m-tap boxes convolved (a near-Gaussian for three), total m^2 (as one box's sum, so the
    support test's threshold keeps its meaning), spread as far as one k x k box (its variance
    (k^2 - 1) / 12 per axis, to the rounding of m to an odd side); one pass is the box itself."""
    import cv2

    from fadiv_cli.models.classic.cost import window_side, window_sums

    m = window_side(k, passes)
    assert m % 2 == 1 and (m == k) == (passes == 1)
    n = 3 * (m - 1) + 11
    src = np.zeros((n, n), np.float32)
    src[n // 2, n // 2] = 1.0
    dst = np.empty_like(src)
    window_sums(src.copy(), dst, m, passes)
    taps = np.ones(1)
    for _ in range(passes):
        taps = np.convolve(taps, np.ones(m))
    taps /= m ** (passes - 1)  # per axis: the first pass a sum, the others means
    lo = n // 2 - len(taps) // 2
    t = np.pad(taps, (lo, n - lo - len(taps)))
    want = np.outer(t, t)
    assert np.allclose(dst, want, rtol=1e-5, atol=1e-7)
    assert math.isclose(float(dst.sum()), m * m, rel_tol=1e-5)
    x = np.arange(n) - n // 2
    var = float((dst.sum(0) * x * x).sum() / dst.sum())
    assert abs(var - (k * k - 1) / 12) <= 0.2 * (k * k - 1) / 12 + 1.0
    if passes == 1:
        img = np.random.default_rng(0).random((20, 23)).astype(np.float32)
        box = cv2.boxFilter(img, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
        out = np.empty_like(img)
        window_sums(img.copy(), out, m, 1)
        assert np.array_equal(out, box)


def test_no_function_of_the_classic_package_is_over_60_lines():
    import ast
    from pathlib import Path

    import fadiv_cli.models.classic as pkg

    long = []
    for path in sorted(Path(pkg.__file__).parent.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 60:
                long.append(f"{path.name}:{node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert long == []


def test_batch_in_either_order_renders_the_frames_of_separate_renders(tmp_path):
    """The plane placement is a value of one render: `fadiv batch` over two scenes (one model for
    both) renders, in either order, exactly the frames that a separate `fadiv render` of each gives."""
    import numpy as np
    from click.testing import CliRunner
    from PIL import Image

    from conftest import write_tiny_scene
    from fadiv_cli.cli import cli
    from fadiv_cli.scenes import load_scene

    scenes = {"x": write_tiny_scene(tmp_path / "x", width=96, height=64, seed=1, depth_range=(2.0, 20.0)),
              "y": write_tiny_scene(tmp_path / "y", width=96, height=64, seed=2, depth_range=(1.0, 60.0))}
    for path in scenes.values():  # each scene's placement has points: the bounds are in play
        sc = load_scene(path)
        model = ClassicRenderer()
        placement = model.place_planes(torch.stack([v.image() for v in sc.views[:2]]), [v.camera for v in sc.views[:2]],
                                       [sc.views[2].camera], plane_depths(*sc.depth_range, model.num_planes))
        assert placement.points is not None and placement.bounds([sc.views[2].camera]) is not None

    def frames(folder):
        return [np.asarray(Image.open(p)) for p in sorted(folder.glob("*.png"))]

    alone = {}
    for name, path in scenes.items():
        r = CliRunner().invoke(cli, ["render", str(path.parent), "-o", str(tmp_path / f"alone_{name}") + "/", "-n", "3"])
        assert r.exit_code == 0, r.output
        alone[name] = frames(tmp_path / f"alone_{name}")
        assert len(alone[name]) == 3
    for order in (("x", "y"), ("y", "x")):
        root = tmp_path / ("root_" + "".join(order))
        for slot, name in zip(("a", "b"), order):  # batch renders its scenes in sorted order: a, then b
            (root / slot).mkdir(parents=True)
            for f in scenes[name].parent.iterdir():
                (root / slot / f.name).write_bytes(f.read_bytes())
        out = tmp_path / ("out_" + "".join(order))
        r = CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "3", "--no-preview"])
        assert r.exit_code == 0, r.output
        for slot, name in zip(("a", "b"), order):
            got = frames(out / slot / "frames")
            assert len(got) == 3 and all(np.array_equal(g, w) for g, w in zip(got, alone[name])), (order, name)
    assert not all(np.array_equal(a, b) for a, b in zip(alone["x"], alone["y"]))


@pytest.mark.parametrize("views,mode", [(2, "soft"), (3, "soft"), (2, "hard")])
def test_psv_path_through_torch_gives_the_cpu_render(views, mode):
    """Images on a GPU go through whole PSVs built by torch (`render_psv`: one of the views shrunk
    for the costs, one for the colours) and `forward`; built by torch on the CPU they give the
    frames of the CPU path (the shrunk views warped plane by plane with cv2, the colours sampled
    from the inputs), with the placement's bounds. Measured: rgb within 1.3e-5, plane index within
    4e-4 planes (with the box window, before `window_passes`: 2e-6 / 8e-6 and 3e-4; on a fern
    frame, 504x378, 48 planes, 2.3e-5 and 0.004)."""
    inputs, imgs = _three_view_scene()
    inputs, imgs = inputs[:views], imgs[:views]
    tgt = two_plane_camera(0.1 if views == 2 else 0.35)
    model = ClassicRenderer(num_planes=24, window=11, mode=mode)
    placement = model.place_planes(imgs, inputs, [tgt], plane_depths(2.5, 12.0, model.num_planes))
    assert placement.bounds([tgt]) is not None
    cpu = model.render(imgs, inputs, [tgt], placement.depths, placement)
    psv = model.render_psv(imgs, inputs, [tgt], placement.depths, placement, backend="torch")
    assert (cpu["rgb"] - psv["rgb"]).abs().max() < 5e-5
    a, b = cpu["plane_index"], psv["plane_index"]
    assert torch.equal(a.isnan(), b.isnan()) and (a - b).nan_to_num().abs().max() < 2e-3
    # the same path is what `render` takes for images that need a gradient (torch backend then)
    grad = model.render(imgs.clone().requires_grad_(True), inputs, [tgt], placement.depths, placement)
    assert (grad["rgb"] - psv["rgb"]).abs().max() < 3e-5  # float rounding of the two sweeps' inputs (measured 1.4e-5)


def test_plane_groups_and_the_needed_planes():
    from fadiv_cli.models.classic.bounds import needed_planes
    from fadiv_cli.models.classic.threads import plane_groups

    assert plane_groups(10, 2, 2) == [[(0, 2), (4, 6), (8, 10)], [(2, 4), (6, 8)]]
    needed = torch.tensor([0, 1, 1, 0, 0, 0, 0, 0, 1, 0], dtype=torch.bool)
    assert plane_groups(10, 2, 2, needed) == [[(0, 2), (8, 10)], [(2, 4)]]
    assert plane_groups(10, 4, 3, torch.zeros(10, dtype=torch.bool)) == [[], [], []]
    rng = torch.tensor([[[2, 7]], [[3, 7]]], dtype=torch.int16)  # (2, 1, 2): pixels [2, 3] and [7, 7]
    assert needed_planes(rng, 12, 1).tolist() == [i in (0, 1, 2, 3, 4, 6, 7, 8) for i in range(12)]
    empty = torch.tensor([[[5]], [[4]]], dtype=torch.int16)  # no allowed plane: only 0..reach (its best stays 0)
    assert needed_planes(empty, 12, 2).tolist() == [i <= 2 for i in range(12)]
    gen = torch.Generator().manual_seed(0)
    for D, reach in ((48, 2), (7, 0), (30, 3)):  # against the planes each pixel opens, one by one
        rng = torch.randint(0, D, (2, 9, 11), generator=gen, dtype=torch.int16)
        rng[1] = torch.where(torch.rand(9, 11, generator=gen) < 0.8, torch.maximum(rng[0], rng[1]), rng[1])
        want = torch.zeros(D, dtype=torch.bool)
        want[: reach + 1] = True
        for a, b in zip(rng[0].flatten().tolist(), rng[1].flatten().tolist()):
            if a <= b:
                want[max(0, a - reach): b + reach + 1] = True
        assert torch.equal(needed_planes(rng, D, reach), want)


def test_planes_no_pixel_may_weigh_get_no_cost_and_the_frame_is_the_same(monkeypatch):
    """On the synthetic rig (a scene at one depth, bounds around it) most planes are outside every
    pixel's bounds and colour window: they are skipped, and the frame is bit for bit the one of
    costing every plane."""
    from fadiv_cli.models.classic import renderer
    from fadiv_cli.speed import rig, rig_images

    cams, images = rig(160, 96, 2), rig_images(160, 96, 2)
    target = cams[0].with_pose(cams[0].R, torch.tensor([-0.05, 0.0, 0.0], dtype=torch.float64))
    model = ClassicRenderer(threads=2, chunk=2)
    placement = model.place_planes(images, cams, [target], plane_depths(1.0, 100.0, 48))
    folded = []
    real_fold = renderer.fold_chunk

    def counting(cfg, vol, out, d0, *rest):
        folded.append(vol.shape[1])
        return real_fold(cfg, vol, out, d0, *rest)

    monkeypatch.setattr(renderer, "fold_chunk", counting)
    skipped = model.render(images, cams, [target], placement.depths, placement)
    costed = sum(folded)
    assert 0 < costed <= 36
    folded.clear()
    monkeypatch.setattr(renderer, "needed_planes", lambda rng, D, reach: torch.ones(D, dtype=torch.bool))
    every = model.render(images, cams, [target], placement.depths, placement)
    assert sum(folded) == 48
    assert torch.equal(skipped["rgb"], every["rgb"])
    assert torch.equal(torch.isnan(skipped["plane_index"]), torch.isnan(every["plane_index"]))
    assert torch.equal(skipped["plane_index"].nan_to_num(-1.0), every["plane_index"].nan_to_num(-1.0))


def test_exp_cut_is_exp_with_the_weights_below_e_minus_40_cut():
    from fadiv_cli.models.classic.cost import exp_cut

    lo, hi = torch.tensor(-39.0).view(torch.int32).item(), torch.tensor(-41.0).view(torch.int32).item()
    x = torch.arange(lo, hi + 1, dtype=torch.int32).view(torch.float32)  # every float32 in [-41, -39]
    x = torch.cat([x, torch.tensor([float("nan"), 0.0, 3.0])])
    want = x.exp().masked_fill_(x < -40, 0.0)
    got = exp_cut(x.clone())
    assert torch.equal(torch.isnan(got), torch.isnan(want))
    assert torch.equal(got.nan_to_num(-1.0), want.nan_to_num(-1.0))
    assert got[x == -40.0].item() > 0 and got[x < -40].abs().sum() == 0


@pytest.mark.parametrize("seed", range(4))
def test_nearest_seen_pixel_matches_a_full_label_lookup(seed):
    """fill_nearest's shortcut: cv2 labels the seen pixels 1, 2, ... in row-major order, so a hole's
    label gives its nearest seen pixel without a lookup table over the image; the same pixels as
    the table (the property checked on random masks, and the shortcut against the table)."""
    import cv2

    from fadiv_cli.models.classic.colour import _nearest_seen

    rng = np.random.default_rng(seed)
    hole = (rng.random((37, 53)) < [0.05, 0.4, 0.8, 0.97][seed]).astype(np.uint8)
    _, labels = cv2.distanceTransformWithLabels(hole, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    seen = np.flatnonzero(hole.reshape(-1) == 0)
    assert np.array_equal(labels.reshape(-1)[seen], np.arange(1, seen.size + 1))
    lut = np.zeros(labels.max() + 1, np.int64)
    lut[labels.reshape(-1)[seen]] = seen
    hy, hx = np.nonzero(hole)
    want = labels[hy, hx]
    assert np.array_equal(_nearest_seen(labels, hole, want), lut[want])
    shuffled = labels.copy()  # labels in another order: the table is used, not the shortcut
    shuffled.reshape(-1)[seen] = seen.size + 1 - labels.reshape(-1)[seen]
    want_s = shuffled[hy, hx]
    lut_s = np.zeros(shuffled.max() + 1, np.int64)
    lut_s[shuffled.reshape(-1)[seen]] = seen
    assert np.array_equal(_nearest_seen(shuffled, hole, want_s), lut_s[want_s])


def test_plane_sums_total_by_row_bands_is_the_merge_of_whole_maps():
    """Three workers' sums merged in bands of rows on several threads: the floats of merging the
    whole maps one part after another (better plane, common reference, sums added)."""
    from fadiv_cli.models.classic.cost import PlaneSums, exp_cut

    gen = torch.Generator().manual_seed(1)
    h, w = 37, 23

    def part(seed):
        p = PlaneSums(h, w)
        p.best = torch.randn(h, w, generator=gen) * 3
        p.best[seed::5] = p.best[0]  # ties, settled by the first plane
        p.arg = torch.randint(0, 48, (h, w), generator=gen)
        p.ref = p.best + torch.rand(h, w, generator=gen) * 50 * (seed - 1)  # some rescales below e^-40
        p.sum, p.cnt = torch.rand(h, w, generator=gen), torch.rand(h, w, generator=gen)
        p.rgb = torch.rand(3, h, w, generator=gen)
        return p

    parts = [part(s) for s in range(3)]
    ref = copy.deepcopy(parts)
    acc = ref[0]
    for p in ref[1:]:
        better = (p.best > acc.best) | ((p.best == acc.best) & (p.arg < acc.arg))
        acc.best, acc.arg = torch.where(better, p.best, acc.best), torch.where(better, p.arg, acc.arg)
        for a, b in ((acc, p.ref), (p, None)):
            new = torch.maximum(a.ref, acc.ref if b is None else b)
            f = exp_cut((a.ref - new).clamp_(min=-41.0))
            a.sum, a.cnt, a.rgb, a.ref = a.sum * f, a.cnt * f, a.rgb * f, new
        acc.sum, acc.cnt, acc.rgb = acc.sum + p.sum, acc.cnt + p.cnt, acc.rgb + p.rgb
    for workers in (1, 3):
        got = PlaneSums.total(copy.deepcopy(parts), workers)
        for name in ("best", "arg", "ref", "sum", "cnt", "rgb"):
            assert torch.equal(getattr(got, name), getattr(acc, name)), (workers, name)


def test_worker_threads_are_kept_and_safe_to_nest_and_fork():
    """The renderer's worker threads are started once for the process (not per step of a frame),
    a job that asks for workers itself gets threads of its own (no wait on jobs queued behind it),
    and a forked child starts its own pool."""
    import os
    import signal
    import threading
    import time

    from fadiv_cli.models.classic.threads import in_background, run_jobs

    from fadiv_cli.models.classic.threads import _POOLS

    lock, running, most = threading.Lock(), [0], [0]

    def ident():
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.01)  # the threads take a job each
        with lock:
            running[0] -= 1
        return threading.get_ident()

    seen = set()
    for _ in range(3):
        seen |= set(run_jobs([ident] * 6, 2))
    assert most[0] == 2  # two at a time, as asked
    assert threading.get_ident() not in seen and 2 <= len(seen) <= _POOLS.main._max_workers  # the same threads
    nested = run_jobs([lambda: sum(run_jobs([lambda: 1] * 3, 2)) for _ in range(3)], 2)
    assert nested == [3, 3, 3]
    assert in_background(lambda x: x + 1, 41).result(timeout=10) == 42
    pid = os.fork()
    if pid == 0:  # the child: the parent's threads do not exist here
        signal.alarm(20)  # a child that waits on threads that are not there dies, and fails the test
        try:
            ok = run_jobs([lambda: 5] * 3, 2) == [5, 5, 5] and in_background(lambda: 7).result(timeout=10) == 7
        finally:
            os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0


def test_worker_threads_nest_deeply_and_finish_their_jobs_before_an_error():
    """Work asked for from any worker thread (three levels deep, or from the background thread)
    gets threads of its own instead of waiting on its own pool; when one job raises, the jobs
    already running finish before the error reaches the caller."""
    import threading
    import time

    from fadiv_cli.models.classic.threads import _POOLS, in_background, run_jobs

    result = {}

    def nested():
        deep = run_jobs([lambda: sum(run_jobs([lambda: sum(run_jobs([lambda: 1] * 2, 2))] * 2, 2))] * 2, 2)
        side = run_jobs([lambda: in_background(lambda: run_jobs([lambda: 2] * 3, 2)).result()] * 2, 2)
        result["v"] = (deep, side)

    t = threading.Thread(target=nested, daemon=True)
    t.start()
    t.join(30)
    assert not t.is_alive(), "nested worker threads waited for ever"
    assert result["v"] == ([4, 4], [[2, 2, 2], [2, 2, 2]])

    done = []

    def slow():
        time.sleep(0.2)
        done.append(1)

    def fail():
        raise RuntimeError("job failed")

    with pytest.raises(RuntimeError, match="job failed"):
        run_jobs([slow, fail], 2)
    assert done == [1]  # the running job finished first
    held = _POOLS.workers(2)
    _POOLS.workers(held._max_workers + 1)  # grown: the pool a caller holds still takes jobs
    assert held.submit(lambda: 3).result(timeout=10) == 3


@pytest.mark.parametrize("share", [0.004, 0.05, 0.5])
def test_the_border_fill_takes_the_same_box_means_at_few_holes_as_over_the_frame(share):
    """fill_nearest's box means at the holes alone (few holes) and from a box filter of the whole
    frame: the same colours to float rounding, the seen pixels untouched, holes at the image's
    borders (the box's replicated border) and inside; with None, the path chosen by the count."""
    from fadiv_cli.models.classic.colour import fill_nearest

    g = torch.Generator().manual_seed(int(share * 1000))
    rgb = torch.rand(3, 41, 57, generator=g)
    holes = torch.rand(41, 57, generator=g) < share
    holes[:, :2] = True
    holes[-1, 10:30] = True
    at_holes, whole = fill_nearest(rgb, holes, True), fill_nearest(rgb, holes, False)
    assert torch.allclose(at_holes, whole, atol=1e-6, rtol=0)
    assert torch.equal(at_holes[:, ~holes], rgb[:, ~holes])
    assert not torch.allclose(whole[:, holes], rgb[:, holes])  # the holes were filled
    assert torch.equal(fill_nearest(rgb, torch.zeros_like(holes)), rgb)  # no hole: as it was


def test_the_border_fill_takes_the_box_means_at_the_holes_where_they_are_few():
    """fill_nearest without `box_at_holes` takes the means at the holes alone where the holes x 81
    are at most the frame's pixels, else the box filter of the whole frame (the same floats as
    the path it picks)."""
    from fadiv_cli.models.classic.colour import fill_nearest

    g = torch.Generator().manual_seed(3)
    rgb = torch.rand(3, 41, 57, generator=g)
    few = torch.zeros(41, 57, dtype=torch.bool)
    few[0, :20] = True  # 20 x 81 <= 41 x 57
    few[30, 40] = True
    many = few.clone()
    many[:, :3] = True  # 142 holes: 142 x 81 > 41 x 57
    assert torch.equal(fill_nearest(rgb, few), fill_nearest(rgb, few, True))
    assert not torch.equal(fill_nearest(rgb, few), fill_nearest(rgb, few, False))  # the two paths' float orders differ
    assert torch.equal(fill_nearest(rgb, many), fill_nearest(rgb, many, False))


def _holes(seed: int, H: int = 150, W: int = 200) -> np.ndarray:
    """A mask (H, W) uint8: a band at the left border, a blob near the right one, and a few blobs
    and scattered pixels between (apart or near one another, by the seed)."""
    rng = np.random.default_rng(seed)
    mask = np.zeros((H, W), np.uint8)
    mask[:, : int(rng.integers(1, 6))] = 1
    y = int(rng.integers(0, H - 10))
    mask[y:y + 8, W - 12:W - 3] = 1
    for _ in range(int(rng.integers(1, 6))):
        y, x = int(rng.integers(0, H)), int(rng.integers(40, W - 40))
        mask[y:y + int(rng.integers(1, 12)), x:x + int(rng.integers(1, 12))] = 1
    mask[rng.random((H, W)) < 0.0002] = 1
    return mask


@pytest.mark.parametrize("seed", range(6))
def test_the_inpaintings_in_crops_give_the_whole_images_values(seed):
    """fill_index and the telea fill inpaint crops around the unknown pixels: the same values, to
    the bit, as cv2.inpaint over the whole image; every unknown pixel is in one of the boxes."""
    import cv2

    from fadiv_cli.models.classic.colour import INPAINT_RADIUS, fill_index, inpaint, mask_boxes

    mask = _holes(seed)
    H, W = mask.shape
    g = torch.Generator().manual_seed(seed)
    index = torch.nn.functional.avg_pool2d(torch.rand(1, H, W, generator=g) * 40, 9, 1, 4)[0]
    known = torch.from_numpy(mask == 0)
    img = (index.clamp(0, 47) * (255.0 / 47) + 0.5).to(torch.uint8).numpy()
    whole = cv2.inpaint(img, mask, INPAINT_RADIUS, cv2.INPAINT_TELEA).astype(np.float32) / (255.0 / 47)
    want = torch.where(known, index, torch.from_numpy(whole))
    assert torch.equal(fill_index(index, known, 48), want)

    rgb = torch.nn.functional.avg_pool2d(torch.rand(3, H, W, generator=g), 5, 1, 2)
    img = (rgb.permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)
    whole = torch.from_numpy(cv2.inpaint(img, mask, INPAINT_RADIUS, cv2.INPAINT_TELEA).astype(np.float32) / 255.0)
    want = torch.where(known, rgb, whole.permute(2, 0, 1))
    assert torch.equal(inpaint(rgb, ~known), want)

    boxes = mask_boxes(mask, 26)
    covered = np.zeros_like(mask)
    for y0, y1, x0, x1 in boxes:
        covered[y0:y1, x0:x1] = 1
    assert not bool((mask & (1 - covered)).any()) and len(boxes) >= 2
    assert covered.sum() < 0.8 * mask.size  # crops, not the whole image


def test_the_mask_boxes_split_at_wide_gaps_only():
    from fadiv_cli.models.classic.colour import mask_boxes

    mask = np.zeros((50, 80), np.uint8)
    mask[5:8, 2:4] = 1
    mask[5:8, 60:70] = 1  # 56 empty columns away: a box of its own
    mask[40:42, 2:4] = 1  # 32 empty rows below the first: a box of its own at gap 26
    mask[10, 7] = 1  # 3 columns and 2 rows from the first: in its box
    assert sorted(mask_boxes(mask, 26)) == sorted([(5, 11, 2, 8), (5, 8, 60, 70), (40, 42, 2, 4)])
    assert sorted(mask_boxes(mask, 40)) == sorted([(5, 42, 2, 8), (5, 8, 60, 70)])
    assert mask_boxes(np.zeros((4, 4), np.uint8), 3) == []
