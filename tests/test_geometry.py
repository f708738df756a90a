"""Camera convention, plane homographies, the sampling helper and rotations: known answers, and scipy agreement."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from fadiv_cli.geometry import Camera
from fadiv_cli.geometry.rotations import look_at, mean_rotation, rotation_about, slerp
from fadiv_cli.geometry.warp import plane_homography_terms, sample_pixels

f64 = torch.float64


def rot(axis: str, a: float) -> torch.Tensor:
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        m = [[1, 0, 0], [0, c, -s], [0, s, c]]
    elif axis == "y":
        m = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    else:
        m = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    return torch.tensor(m, dtype=f64)


def cam(K=None, R=None, t=None, w=64, h=48) -> Camera:
    K = torch.tensor([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]], dtype=f64) if K is None else K
    R = torch.eye(3, dtype=f64) if R is None else R
    t = torch.zeros(3, dtype=f64) if t is None else torch.as_tensor(t, dtype=f64)
    return Camera(K=K, R=R, t=t, width=w, height=h)


# --- the camera convention -------------------------------------------------------------------


def test_convention_projects_a_known_point():
    """x ~ K (R X + t), OpenCV axes: x right, y down, z forward; R, t world -> camera."""
    K = torch.tensor([[100.0, 0, 50], [0, 200.0, 40], [0, 0, 1]], dtype=f64)
    c = cam(K=K)
    # a point 1 right, 2 down, 10 ahead lands right of and below the principal point
    assert torch.allclose(c.project(torch.tensor([[1.0, 2.0, 10.0]], dtype=f64)), torch.tensor([[60.0, 80.0]], dtype=f64))
    # camera centre at C = (1, 0, 0), axes as the world's: t = -R C
    c2 = cam(K=K, t=[-1.0, 0, 0])
    assert torch.allclose(c2.center, torch.tensor([1.0, 0, 0], dtype=f64))
    assert torch.allclose(c2.project(torch.tensor([[1.0, 0.0, 5.0]], dtype=f64)), torch.tensor([[50.0, 40.0]], dtype=f64))
    # rotated camera: the point straight ahead of it (along its +z axis) projects to the principal point
    R = rot("y", 0.3) @ rot("x", -0.2)
    C = torch.tensor([0.5, -1.0, 2.0], dtype=f64)
    c3 = cam(K=K, R=R, t=-R @ C)
    ahead = C + R.T @ torch.tensor([0.0, 0, 3.0], dtype=f64)
    assert torch.allclose(c3.project(ahead[None]), torch.tensor([[50.0, 40.0]], dtype=f64))


def test_scaled_round_trip_and_pixel_centres():
    c = cam(R=rot("z", 0.1), t=[0.1, 0.2, 0.3])
    up = c.scaled(128, 96)
    back = up.scaled(64, 48)
    assert torch.allclose(back.K, c.K) and (back.width, back.height) == (64, 48)
    # with integer pixel centres, doubling the size maps x -> 2 (x + 0.5) - 0.5
    X = torch.tensor([[0.3, -0.2, 4.0], [1.0, 1.0, 9.0]], dtype=f64)
    assert torch.allclose(up.project(X), 2 * (c.project(X) + 0.5) - 0.5)
    # the image spans [-0.5, W - 0.5]: its edges stay its edges
    assert torch.allclose(c.scaled(32, 24).K[0, 2], torch.tensor((31.5 + 0.5) / 2 - 0.5, dtype=f64))


# --- plane homographies ----------------------------------------------------------------------


def plane_homography(K_src, R_src, t_src, K_tgt, R_tgt, t_tgt, depth: float) -> torch.Tensor:
    """Full homography (3, 3) target -> source pixels for the plane z = depth, from the PSV's terms."""
    H, b = plane_homography_terms(K_src, R_src, t_src, K_tgt, R_tgt, t_tgt)
    # x_src ~ H x + b / d = (H + b e3^T / d) x, since x_3 = 1 for pixels
    Hd = H.clone()
    Hd[..., :, 2] = Hd[..., :, 2] + b / depth
    return Hd


def random_pair(seed: int):
    g = torch.Generator().manual_seed(seed)
    Rt = rot("y", 0.2 * float(torch.rand(1, generator=g)) - 0.1) @ rot("x", 0.1)
    Rs = rot("y", 0.3) @ rot("z", -0.05)
    tgt = cam(R=Rt, t=torch.rand(3, generator=g, dtype=f64) - 0.5)
    src = cam(R=Rs, t=torch.rand(3, generator=g, dtype=f64) - 0.5)
    return src, tgt


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_homography_maps_plane_points_to_their_source_pixels(seed):
    src, tgt = random_pair(seed)
    d = 3.7
    Hm = plane_homography(src.K, src.R, src.t, tgt.K, tgt.R, tgt.t, d)
    px = torch.tensor([[0.0, 0.0], [63.0, 47.0], [10.25, 30.5]], dtype=f64)
    ray = (torch.linalg.inv(tgt.K) @ torch.cat([px, torch.ones(3, 1, dtype=f64)], 1).T).T  # (3, 3), z = 1
    X_tgt = d * ray  # points on the plane z = d of the target camera
    X_world = (tgt.R.T @ (X_tgt - tgt.t).T).T
    want = src.project(X_world)
    h = (Hm @ torch.cat([px, torch.ones(3, 1, dtype=f64)], 1).T).T
    assert torch.allclose(h[:, :2] / h[:, 2:], want, atol=1e-9)
    # the target camera itself sees the point where it started
    assert torch.allclose(tgt.project(X_world), px, atol=1e-9)


def test_identity_pose_gives_identity_homography():
    c = cam(R=rot("x", 0.3), t=[1.0, 2.0, 3.0])
    for d in (0.5, 2.0, 100.0):
        Hm = plane_homography(c.K, c.R, c.t, c.K, c.R, c.t, d)
        assert torch.allclose(Hm, torch.eye(3, dtype=f64), atol=1e-12)


def test_pure_rotation_is_the_same_at_every_depth():
    C = torch.tensor([0.3, -0.1, 0.2], dtype=f64)
    Rt, Rs = rot("y", 0.1), rot("x", 0.2) @ rot("y", -0.15)
    tgt, src = cam(R=Rt, t=-Rt @ C), cam(R=Rs, t=-Rs @ C)
    H1 = plane_homography(src.K, src.R, src.t, tgt.K, tgt.R, tgt.t, 1.0)
    H2 = plane_homography(src.K, src.R, src.t, tgt.K, tgt.R, tgt.t, 50.0)
    assert torch.allclose(H1, H2, atol=1e-12)
    _, b = plane_homography_terms(src.K, src.R, src.t, tgt.K, tgt.R, tgt.t)
    assert torch.allclose(b, torch.zeros(3, dtype=f64), atol=1e-12)


def test_baseline_shift_is_f_b_over_d():
    f, b = 100.0, 0.3
    tgt, src = cam(), cam(t=[-b, 0.0, 0.0])  # source centre at x = +b
    for d in (2.0, 7.5, 40.0):
        Hm = plane_homography(src.K, src.R, src.t, tgt.K, tgt.R, tgt.t, d)
        p = Hm @ torch.tensor([20.0, 10.0, 1.0], dtype=f64)
        # a point on the plane appears f b / d pixels further left in the camera to the right
        assert torch.allclose(p[:2] / p[2], torch.tensor([20.0 - f * b / d, 10.0], dtype=f64), atol=1e-12)


def test_homography_gradcheck():
    src, tgt = random_pair(3)
    Ks, Rs, ts = (x.clone().requires_grad_(True) for x in (src.K, src.R, src.t))

    def fn(Ks, Rs, ts):
        return plane_homography(Ks, Rs, ts, tgt.K, tgt.R, tgt.t, 2.5)

    assert torch.autograd.gradcheck(fn, (Ks, Rs, ts))


# --- sampling helper ----------------------------------------------------------------------------


def test_sample_pixels_uses_integer_pixel_centres():
    img = torch.arange(12, dtype=f64).reshape(1, 1, 3, 4)
    xy = torch.tensor([[[[0.0, 0.0], [3.0, 2.0], [1.5, 0.0], [2.0, 1.5]]]], dtype=f64)  # (1, 1, 4, 2)
    out = sample_pixels(img, xy)[0, 0, 0]
    assert torch.allclose(out, torch.tensor([0.0, 11.0, 1.5, 8.0], dtype=f64))


def test_sample_pixels_gradcheck():
    g = torch.Generator().manual_seed(0)
    img = torch.rand(1, 2, 4, 5, dtype=f64, generator=g, requires_grad=True)
    xy = (torch.rand(1, 3, 2, 2, dtype=f64, generator=g) * torch.tensor([3.6, 2.6], dtype=f64) + 0.2).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda i, p: sample_pixels(i, p), (img, xy))


# --- rotations --------------------------------------------------------------------------------


def test_slerp_endpoints_and_constant_speed():
    R0, R1 = rot("y", 0.1), rot("y", 0.1) @ rot("x", 1.2)
    assert torch.allclose(slerp(R0, R1, 0.0), R0, atol=1e-12)
    assert torch.allclose(slerp(R0, R1, 1.0), R1, atol=1e-12)
    mid = slerp(R0, R1, 0.25)
    assert torch.allclose(mid, rot("y", 0.1) @ rot("x", 0.3), atol=1e-12)
    assert torch.allclose(mid @ mid.T, torch.eye(3, dtype=f64), atol=1e-12)
    assert abs(float(torch.linalg.det(mid)) - 1.0) < 1e-12
    # the shorter arc, also when the quaternions have opposite signs
    assert torch.allclose(slerp(rot("z", 3.0), rot("z", -3.0), 0.5), rot("z", math.pi), atol=1e-9)
    A, B = rot("z", 0.0), rot("z", math.pi / 2)
    assert torch.allclose(slerp(A, B, 0.5), rot("z", math.pi / 4), atol=1e-12)
    assert torch.allclose(slerp(A, B, 1.5), rot("z", 3 * math.pi / 4), atol=1e-12)  # extended geodesic
    assert torch.allclose(slerp(rot("z", math.radians(170)), rot("z", math.radians(-170)), 0.5), rot("z", math.pi),
                          atol=1e-12)  # short arc


def test_slerp_agrees_with_scipy_and_extends_its_geodesic():
    g = np.random.default_rng(0)
    for _ in range(5):
        r0, r1 = Rotation.random(2, random_state=g)
        R0, R1 = (torch.from_numpy(r.as_matrix()) for r in (r0, r1))
        ref = Slerp([0.0, 1.0], Rotation.concatenate([r0, r1]))
        for s in (0.0, 0.2, 0.5, 0.9, 1.0):
            np.testing.assert_allclose(slerp(R0, R1, s).numpy(), ref(s).as_matrix(), atol=1e-12)
        # beyond [0, 1]: the same constant-speed geodesic, so two steps of 0.5 past R1 land at s = 2
        angle = (r1 * r0.inv()).magnitude()
        if angle < 0.9 * math.pi / 2:  # 2 * angle stays below pi: still the shorter arc from R0
            np.testing.assert_allclose(slerp(R0, R1, 2.0).numpy(), (r1 * r0.inv() * r1).as_matrix(), atol=1e-12)


def test_mean_rotation_is_the_chordal_mean():
    assert torch.allclose(mean_rotation([rot("z", math.radians(10)), rot("z", math.radians(30))]),
                          rot("z", math.radians(20)), atol=1e-12)
    g = np.random.default_rng(1)
    base = Rotation.random(random_state=g)
    Rs = [torch.from_numpy((Rotation.from_rotvec(0.3 * g.normal(size=3)) * base).as_matrix()) for _ in range(4)]
    U, _, Vh = torch.linalg.svd(torch.stack(Rs).sum(0))  # projection of the sum onto SO(3)
    D = torch.diag(torch.tensor([1.0, 1.0, float(torch.linalg.det(U @ Vh))], dtype=f64))
    assert torch.allclose(mean_rotation(Rs), U @ D @ Vh, atol=1e-12)


def test_rotation_about_agrees_with_rodrigues():
    for rv in ([0.1, -0.2, 0.3], [3.0, 0.1, 0.0], [0.0, 3.1, 0.2], [0.1, 0.0, -3.1]):
        rv = np.array(rv)
        R = rotation_about(2.5 * rv, float(np.linalg.norm(rv)))  # the axis need not be a unit vector
        np.testing.assert_allclose(R.numpy(), cv2.Rodrigues(rv)[0], atol=1e-12)
    assert torch.equal(rotation_about([0.0, 0.0, 0.0], 1.0), torch.eye(3, dtype=f64))
    assert torch.allclose(rotation_about([0, 0, 1], math.pi / 2) @ torch.tensor([1.0, 0, 0], dtype=f64),
                          torch.tensor([0.0, 1, 0], dtype=f64), atol=1e-15)  # right-handed


def test_look_at_points_the_camera_at_the_target():
    eye = torch.tensor([1.0, -0.5, -4.0], dtype=f64)
    target = torch.tensor([0.2, 0.1, 3.0], dtype=f64)
    R, t = look_at(eye, target)
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=f64), atol=1e-12)
    assert abs(float(torch.linalg.det(R)) - 1.0) < 1e-12
    c = cam(R=R, t=t)
    assert torch.allclose(c.center, eye, atol=1e-12)
    assert torch.allclose(c.project(target[None]), c.K[:2, 2][None], atol=1e-9)
    # world -y (up) appears up in the image: a point above the target has a smaller image y
    above = c.project((target + torch.tensor([0.0, -1.0, 0.0], dtype=f64))[None])
    assert float(above[0, 1]) < float(c.K[1, 2])
    # another down vector: world +x appears down in the image
    R2, t2 = look_at(eye, target, torch.tensor([1.0, 0.0, 0.0], dtype=f64))
    c2 = cam(R=R2, t=t2)
    assert float(c2.project((target + torch.tensor([1.0, 0, 0], dtype=f64))[None])[0, 1]) > float(c2.K[1, 2])
    with pytest.raises(ValueError, match="coincides"):
        look_at(eye, eye)
    with pytest.raises(ValueError, match="parallel"):
        look_at(eye, eye + torch.tensor([0.0, 2.0, 0.0], dtype=f64))
