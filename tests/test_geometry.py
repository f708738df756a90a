"""Camera convention, plane homographies, the sampling helper and rigid transforms: known answers."""

from __future__ import annotations

import math

import pytest
import torch

from fadiv_cli.geometry import Camera
from fadiv_cli.geometry.transforms import compose, invert, look_at, make_pose, quaternion_to_rotation, slerp
from fadiv_cli.geometry.warp import plane_homography, plane_homography_terms, sample_pixels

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
    T = c3.cam_from_world() @ c3.world_from_cam()
    assert torch.allclose(T, torch.eye(4, dtype=f64))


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


# --- rigid transforms -----------------------------------------------------------------------------


def test_compose_and_invert():
    A = make_pose(rot("x", 0.4) @ rot("z", 0.2), torch.tensor([1.0, -2.0, 0.5], dtype=f64))
    B = make_pose(rot("y", -0.7), torch.tensor([0.0, 3.0, 1.0], dtype=f64))
    assert torch.allclose(compose(A, invert(A)), torch.eye(4, dtype=f64), atol=1e-12)
    assert torch.allclose(invert(compose(A, B)), compose(invert(B), invert(A)), atol=1e-12)
    c = cam(R=A[:3, :3], t=A[:3, 3])
    assert torch.allclose(invert(c.cam_from_world()), c.world_from_cam(), atol=1e-12)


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
    q = torch.tensor([0.5, 0.5, 0.5, 0.5], dtype=f64)
    assert abs(float(torch.linalg.det(quaternion_to_rotation(q))) - 1.0) < 1e-12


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
    with pytest.raises(ValueError):
        look_at(eye, eye)
