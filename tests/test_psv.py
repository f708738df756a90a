"""Plane sweep volumes: known answers for both backends, validity at the borders, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from fadiv_cli.errors import DepthRangeError
from fadiv_cli.geometry import Camera
from fadiv_cli.psv import plane_depths, plane_homographies, plane_sweep

f64 = torch.float64
W, H, F = 48, 32, 100.0
BACKENDS = ["cv2", "torch"]


def K(f=F, w=W, h=H):
    return torch.tensor([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]], dtype=f64)


def cam(R=None, C=(0.0, 0.0, 0.0), w=W, h=H, f=F) -> Camera:
    R = torch.eye(3, dtype=f64) if R is None else R
    C = torch.as_tensor(C, dtype=f64)
    return Camera(K=K(f, w, h), R=R, t=-R @ C, width=w, height=h)


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=f64)


def rand_images(V, h=H, w=W, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(V, 3, h, w, generator=g)


def test_plane_depths_linear_in_disparity():
    d = plane_depths(2.0, 50.0, 5)
    assert d.dtype == f64 and d.shape == (5,)
    assert math.isclose(float(d[0]), 2.0) and math.isclose(float(d[-1]), 50.0)
    disp = 1.0 / d
    assert torch.allclose(disp[1:] - disp[:-1], torch.full((4,), (1 / 50 - 1 / 2) / 4, dtype=f64))
    for near, far in [(0.0, 1.0), (5.0, 5.0), (5.0, 2.0), (1.0, math.inf)]:
        with pytest.raises(DepthRangeError, match="give 0 < near < far"):
            plane_depths(near, far, 8)


@pytest.mark.parametrize("backend", BACKENDS)
def test_identity_pose_is_identity_warp(backend):
    imgs = rand_images(1)
    c = cam(R=rot_y(0.2), C=(0.5, 0.1, -0.3))
    psv = plane_sweep(imgs, [c], [c], plane_depths(1.0, 20.0, 4), backend=backend)
    assert psv.volume.shape == (1, 1, 4, 3, H, W) and psv.valid.shape == (1, 1, 4, 1, H, W)
    assert psv.volume.dtype == torch.float32 and psv.valid.dtype == torch.float32
    assert torch.all(psv.valid == 1)
    for d in range(4):
        assert torch.allclose(psv.volume[0, 0, d], imgs[0], atol=1e-5)  # grid_sample in float32: ~3e-6


@pytest.mark.parametrize("backend", BACKENDS)
def test_baseline_shifts_by_f_b_over_d(backend):
    """Source centre at x = +b: a target pixel u on the plane z = d is seen at u - f b / d."""
    imgs = rand_images(1)
    b = 0.12
    depths = torch.tensor([3.0, 4.0, 6.0], dtype=f64)  # shifts 4, 3, 2 px: integers, so exact
    psv = plane_sweep(imgs, [cam(C=(b, 0, 0))], [cam()], depths, backend=backend)
    for j, d in enumerate(depths.tolist()):
        s = round(F * b / d)
        assert math.isclose(F * b / d, s)
        vol, val = psv.volume[0, 0, j], psv.valid[0, 0, j, 0]
        assert torch.allclose(vol[:, :, s:], imgs[0, :, :, : W - s], atol=1e-5)
        assert torch.all(val[:, s:] == 1) and torch.all(val[:, :s] == 0)
        assert torch.all(vol[:, :, :s] == 0)  # zero where invalid


@pytest.mark.parametrize("backend", BACKENDS)
def test_validity_at_the_borders_half_pixel_rule(backend):
    """Valid iff the source location lies in [-0.5, W - 0.5]; within half a pixel of the edge the
    edge pixel repeats."""
    imgs = rand_images(1, seed=1)
    f = 100.0
    # shift of 2.3 px to the right (source at +b) and 2.3 px to the left (source at -b)
    d = 10.0
    b = 2.3 * d / f
    for sign in (+1, -1):
        psv = plane_sweep(imgs, [cam(C=(sign * b, 0, 0))], [cam()], torch.tensor([d], dtype=f64), backend=backend)
        val, vol = psv.valid[0, 0, 0, 0], psv.volume[0, 0, 0]
        cols = val.all(dim=0)
        if sign > 0:  # source x = u - 2.3: valid from u = 2 (x = -0.3) on
            assert not cols[:2].any() and cols[2:].all()
            assert torch.allclose(vol[:, :, 2], imgs[0, :, :, 0], atol=1e-6)  # x = -0.3 repeats column 0
            assert torch.allclose(vol[:, :, 3], 0.3 * imgs[0, :, :, 0] + 0.7 * imgs[0, :, :, 1], atol=1e-5)
        else:  # source x = u + 2.3: valid up to u = W - 3 (x = W - 0.7)
            assert cols[: W - 2].all() and not cols[W - 2 :].any()
            assert torch.allclose(vol[:, :, W - 3], imgs[0, :, :, W - 1], atol=1e-6)
        assert torch.all(vol[:, :, ~cols] == 0)


def textured_plane_views(cams: list[Camera], depth: float, freq: float = 0.15):
    """Images of the world plane Z = depth (fronto-parallel for R = I cameras) with a smooth texture
    tex(X, Y), rendered exactly by intersecting each pixel's ray with the plane."""

    def tex(X, Y):
        u, v = X * F / depth, Y * F / depth  # about target pixels
        r = 0.5 + 0.25 * torch.sin(freq * u + 0.3) * torch.cos(0.7 * freq * v) + 0.2 * torch.sin(0.45 * freq * (u + 2 * v))
        g = 0.5 + 0.3 * torch.cos(0.8 * freq * u - 0.6 * freq * v)
        bl = 0.5 + 0.3 * torch.sin(0.6 * freq * v + 1.0)
        return torch.stack([r, g, bl])

    out = []
    for c in cams:
        ys, xs = torch.meshgrid(torch.arange(c.height, dtype=f64), torch.arange(c.width, dtype=f64), indexing="ij")
        pix = torch.stack([xs, ys, torch.ones_like(xs)]).reshape(3, -1)
        rays = c.R.T @ torch.linalg.inv(c.K) @ pix  # world directions
        C = c.center
        s = (depth - C[2]) / rays[2]
        X, Y = C[0] + s * rays[0], C[1] + s * rays[1]
        out.append(tex(X, Y).reshape(3, c.height, c.width).to(torch.float32))
    return torch.stack(out)


@pytest.mark.parametrize("backend", BACKENDS)
def test_textured_plane_aligns_exactly_at_its_depth_only(backend):
    d_true = 5.0
    b = 0.2  # f b / d = 4 px at the true depth: an exact integer shift
    sources = [cam(C=(-b, 0, 0)), cam(C=(b, 0, 0))]
    target = cam()
    imgs = textured_plane_views(sources, d_true)
    want = textured_plane_views([target], d_true)[0]
    depths = 1.0 / torch.linspace(1 / 3.0, 1 / 10.0, 15, dtype=f64)
    depths[7] = d_true  # its neighbours: 4.29 and 5.45 (the original plane 8 at 5.0 is moved away)
    depths[8] = 5.45
    psv = plane_sweep(imgs, sources, [target], depths, backend=backend)
    both = (psv.valid[0, 0] * psv.valid[0, 1])[:, 0]  # (D, H, W)
    diff = ((psv.volume[0, 0] - psv.volume[0, 1]).abs().sum(1) * both).sum((1, 2)) / both.sum((1, 2))
    assert int(diff.argmin()) == 7
    assert float(diff[7]) < 1e-5
    assert float(diff[6]) > 100 * float(diff[7]) + 0.01 and float(diff[8]) > 100 * float(diff[7]) + 0.01
    m = both[7].bool()
    assert torch.allclose(psv.volume[0, 0, 7][:, m], want[:, m], atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_general_pose_plane_aligns_at_its_depth(backend):
    """Rotated, translated cameras (sub-pixel warps): agreement within the bilinear error of a
    smooth texture at the true plane, clear disagreement at its neighbours."""
    d_true = 6.0
    sources = [cam(R=rot_y(0.05), C=(-0.3, 0.05, 0.2)), cam(R=rot_y(-0.04), C=(0.35, -0.05, -0.1))]
    target = cam(R=rot_y(0.01), C=(0.0, 0.02, 0.0))
    imgs = textured_plane_views(sources, d_true, freq=0.1)
    want = textured_plane_views([target], d_true, freq=0.1)[0]
    depths = torch.tensor([4.0, 5.0, d_true, 7.5, 9.0], dtype=f64)
    psv = plane_sweep(imgs, sources, [target], depths, backend=backend)
    for v in range(2):
        m = psv.valid[0, v, 2, 0].bool()
        assert m.float().mean() > 0.5
        err = (psv.volume[0, v, 2][:, m] - want[:, m]).abs()
        assert float(err.max()) < 0.01
    both = (psv.valid[0, 0] * psv.valid[0, 1])[:, 0]
    diff = ((psv.volume[0, 0] - psv.volume[0, 1]).abs().sum(1) * both).sum((1, 2)) / both.sum((1, 2))
    assert int(diff.argmin()) == 2 and float(diff[1]) > 5 * float(diff[2]) and float(diff[3]) > 5 * float(diff[2])


@pytest.mark.parametrize("backend", BACKENDS)
def test_pure_rotation_same_warp_at_every_depth(backend):
    imgs = rand_images(1, seed=2)
    C = (0.3, -0.2, 0.1)
    psv = plane_sweep(imgs, [cam(R=rot_y(0.08), C=C)], [cam(C=C)], plane_depths(0.5, 100.0, 6), backend=backend)
    for d in range(1, 6):
        assert torch.allclose(psv.volume[0, 0, d], psv.volume[0, 0, 0], atol=1e-6)
        assert torch.equal(psv.valid[0, 0, d], psv.valid[0, 0, 0])
    assert 0.5 < float(psv.valid.mean()) < 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_points_behind_the_source_are_invalid(backend):
    imgs = rand_images(1, seed=3)
    # the source looks the other way: nothing of the target's planes is in front of it
    back = plane_sweep(imgs, [cam(R=rot_y(math.pi), C=(0, 0, 0.5))], [cam()], plane_depths(1.0, 10.0, 3), backend=backend)
    assert torch.all(back.valid == 0) and torch.all(back.volume == 0)


def test_backends_agree_on_general_scenes():
    imgs = rand_images(3, h=30, w=40, seed=4)
    sources = [
        cam(R=rot_y(0.1), C=(-0.4, 0, 0), w=40, h=30),
        cam(R=rot_y(-0.1), C=(0.4, 0.1, 0.1), w=40, h=30),
        cam(R=rot_y(0.5), C=(0.0, 0.0, 0.6), w=40, h=30),
    ]
    # targets of a different size and focal length; one sees part of the planes behind a source
    targets = [cam(R=rot_y(0.02 * i), C=(0.1 * i, 0, -0.2), w=W, h=H, f=60.0) for i in range(2)]
    targets.append(cam(R=rot_y(1.3), C=(0.0, 0.0, 0.9), w=W, h=H, f=30.0))
    depths = plane_depths(0.3, 30.0, 7)
    a = plane_sweep(imgs, sources, targets, depths, backend="cv2")
    b = plane_sweep(imgs, sources, targets, depths, backend="torch")
    assert a.volume.shape == b.volume.shape == (3, 3, 7, 3, H, W)
    mismatch = (a.valid != b.valid).float().mean()
    assert float(mismatch) < 1e-3  # only pixels exactly on the half-pixel boundary may differ
    same = (a.valid == b.valid).expand_as(a.volume)
    assert float((a.volume - b.volume)[same].abs().max()) < 1e-4
    # the behind-the-camera case does occur in this set, and both backends mask it
    homs = plane_homographies(sources, targets, depths)
    assert bool((homs[2, :, :, 2, 2] < 0).any() or (homs[2, :, :, 2, 0] * (W - 1) + homs[2, :, :, 2, 2] < 0).any())


def test_torch_backend_gradcheck():
    g = torch.Generator().manual_seed(5)
    imgs = torch.rand(2, 3, 5, 6, generator=g, dtype=f64).requires_grad_(True)
    s = [cam(C=(-0.013, 0, 0), w=6, h=5, f=10.0), cam(C=(0.021, 0.004, 0), w=6, h=5, f=10.0)]
    tgt = cam(w=6, h=5, f=10.0)
    depths = torch.tensor([0.37, 0.9], dtype=f64)
    tx = torch.tensor(0.0123, dtype=f64, requires_grad=True)

    def fn(images, tx):
        moved = Camera(K=tgt.K, R=tgt.R, t=tgt.t + torch.stack([tx, tx * 0, tx * 0]), width=6, height=5)
        return plane_sweep(images, s, [moved], depths, backend="auto").volume

    assert torch.autograd.gradcheck(fn, (imgs, tx))


def test_auto_backend_and_input_checks():
    imgs = rand_images(1)
    c = cam()
    out = plane_sweep(imgs.clone().requires_grad_(True), [c], [c], torch.tensor([2.0], dtype=f64))
    assert out.volume.requires_grad  # auto chose the differentiable backend
    with pytest.raises(ValueError):
        plane_sweep(imgs, [c, c], [c], torch.tensor([2.0], dtype=f64))
    with pytest.raises(ValueError):
        plane_sweep(imgs, [c], [c, cam(w=20, h=10)], torch.tensor([2.0], dtype=f64))
    with pytest.raises(ValueError):
        plane_sweep(imgs, [c], [c], torch.tensor([2.0], dtype=f64), backend="gpu")


def test_cv2_worker_threads_give_the_same_volume():
    from fadiv_cli.psv import _sweep_cv2

    imgs = rand_images(2)
    homs = plane_homographies([cam(), cam(C=(0.3, 0.0, 0.0))], [cam(C=(0.1, 0.05, 0.0)), cam(R=rot_y(0.05))],
                              plane_depths(1.0, 50.0, 7))
    one = _sweep_cv2(imgs, homs, W, H, workers=1)
    two = _sweep_cv2(imgs, homs, W, H, workers=2)
    assert torch.equal(one[0], two[0]) and torch.equal(one[1], two[1])
