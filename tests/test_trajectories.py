"""Trajectories: endpoints, rotations, spacing, ranges, spiral geometry, file formats and their errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml

from fadiv_cli.errors import TrajectoryError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import View
from fadiv_cli.geometry.rotations import mean_rotation
from fadiv_cli.trajectories import load_trajectory
from scene_writers import known_cameras, opengl_c2w

REPO = Path(__file__).resolve().parents[1]


def make_views(n=2, seed=0, centred=False):
    views = []
    for i, (K, R, t, w, h) in enumerate(known_cameras(n, seed=seed, centred=centred)):
        views.append(View(name=f"v{i}", image_path=Path(f"v{i}.png"), camera=Camera.from_lists(K, R, t, w, h)))
    return views


def rotz(deg):
    a = math.radians(deg)
    return torch.tensor([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]], dtype=torch.float64)


def angle_between(R1, R2) -> float:
    c = (float(torch.trace(R1.T @ R2)) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def assert_rotations(cams):
    for c in cams:
        I = torch.eye(3, dtype=torch.float64)
        assert float((c.R.T @ c.R - I).abs().max()) < 1e-12
        assert float(torch.linalg.det(c.R)) == pytest.approx(1.0, abs=1e-12)


def centres(cams):
    return torch.stack([c.center for c in cams])


# ----------------------------------------------------------------------------- built-in kinds

def test_interpolate_endpoints_exact_and_even():
    views = make_views(2)
    cams = load_trajectory("interpolate", views, frames=11).cameras
    assert len(cams) == 11
    A, B = views[0].camera, views[1].camera
    for got, want in ((cams[0], A), (cams[-1], B)):
        assert torch.equal(got.K, want.K) and torch.equal(got.R, want.R) and torch.equal(got.t, want.t)
    assert_rotations(cams)
    C = centres(cams)
    steps = (C[1:] - C[:-1]).norm(dim=1)
    np.testing.assert_allclose(steps.numpy(), float((B.center - A.center).norm()) / 10, rtol=1e-9)
    # centres on the segment, rotation at constant angular speed, K linear
    np.testing.assert_allclose(C[5].numpy(), ((A.center + B.center) / 2).numpy(), atol=1e-12)
    angles = [angle_between(cams[i].R, cams[i + 1].R) for i in range(10)]
    np.testing.assert_allclose(angles, angle_between(A.R, B.R) / 10, rtol=1e-6)
    np.testing.assert_allclose(cams[5].K.numpy(), ((A.K + B.K) / 2).numpy(), atol=1e-12)


def test_interpolate_three_views_even_along_path():
    views = make_views(3)
    # put the three centres on a line with segments 1 and 3 (baseline units of the path)
    for v, x in zip(views, (0.0, 1.0, 4.0)):
        v.camera = v.camera.with_pose(v.camera.R, -v.camera.R @ torch.tensor([x, 0.0, 0.0], dtype=torch.float64))
    cams = load_trajectory("interpolate", views, frames=9).cameras
    C = centres(cams)
    np.testing.assert_allclose(C[:, 0].numpy(), np.linspace(0, 4, 9), atol=1e-12)
    assert torch.equal(cams[0].R, views[0].camera.R) and torch.equal(cams[-1].t, views[2].camera.t)
    assert cams[2].center[0].item() == pytest.approx(1.0)
    np.testing.assert_allclose(cams[2].R.numpy(), views[1].camera.R.numpy(), atol=1e-12)  # passes through B
    assert_rotations(cams)


def test_extrapolate_range():
    views = make_views(2)
    A, B = views[0].camera.center, views[1].camera.center
    traj = load_trajectory("extrapolate", views, frames=21)
    C = centres(traj.cameras)
    s = np.linspace(-0.5, 1.5, 21)
    want = A[None] + torch.from_numpy(s)[:, None] * (B - A)[None]
    np.testing.assert_allclose(C.numpy(), want.numpy(), atol=1e-12)
    assert_rotations(traj.cameras)
    assert traj.kind == "extrapolate" and traj.fps == 30.0
    # rotation follows the same geodesic: at s = 1.5 it is as far beyond B as A is behind it, halved
    RA, RB = views[0].camera.R, views[1].camera.R
    assert angle_between(RB, traj.cameras[-1].R) == pytest.approx(0.5 * angle_between(RA, RB), rel=1e-6)


def test_extrapolate_range_from_file(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("kind: extrapolate\nrange: [1.0, 2.0]\nframes: 3\nfps: 12\n")
    views = make_views(2)
    traj = load_trajectory(str(p), views)
    assert traj.fps == 12.0 and len(traj.cameras) == 3
    assert torch.equal(traj.cameras[0].R, views[1].camera.R)  # s = 1 is view B exactly
    A, B = views[0].camera.center, views[1].camera.center
    np.testing.assert_allclose(traj.cameras[-1].center.numpy(), (2 * B - A).numpy(), atol=1e-12)


def test_swing_loop():
    views = make_views(2)
    cams = load_trajectory("swing", views, frames=8).cameras
    A, B = views[0].camera.center, views[1].camera.center
    assert torch.equal(cams[0].t, views[0].camera.t)
    np.testing.assert_allclose(cams[4].center.numpy(), B.numpy(), atol=1e-12)
    np.testing.assert_allclose(cams[1].center.numpy(), cams[7].center.numpy(), atol=1e-12)  # symmetric loop
    assert_rotations(cams)


def test_spiral_radius_focus_and_loop():
    views = make_views(2)
    b = float((views[1].camera.center - views[0].camera.center).norm())
    traj = load_trajectory("spiral", views, frames=24, depth_range=(2.0, 6.0))
    cams = traj.cameras
    assert len(cams) == 24
    assert_rotations(cams)
    Cm = (views[0].camera.center + views[1].camera.center) / 2
    Rm = mean_rotation([views[0].camera.R, views[1].camera.R])
    focus = 2 / (1 / 2.0 + 1 / 6.0)
    target = Cm + focus * Rm[2]
    for c in cams:
        off = c.center - Cm
        in_plane = torch.stack([off @ Rm[0], off @ Rm[1]])
        assert float(in_plane.norm()) == pytest.approx(0.5 * b, rel=1e-9)
        assert float(off @ Rm[2]) == pytest.approx(0.0, abs=1e-12)
        d = (target - c.center) / (target - c.center).norm()
        np.testing.assert_allclose(c.R[2].numpy(), d.numpy(), atol=1e-12)  # looks at the focus point
    # two turns: frame k and k + 12 coincide; even angular spacing
    np.testing.assert_allclose(cams[3].center.numpy(), cams[15].center.numpy(), atol=1e-12)
    steps = (centres(cams)[1:] - centres(cams)[:-1]).norm(dim=1)
    np.testing.assert_allclose(steps.numpy(), float(steps[0]), rtol=1e-9)


def test_spiral_file_with_depth_radius(tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps({"kind": "spiral", "radius": [1.0, 0.5, 0.25], "turns": 1, "focus": 5.0, "frames": 40}))
    views = make_views(2)
    b = float((views[1].camera.center - views[0].camera.center).norm())
    cams = load_trajectory(str(p), views).cameras
    Cm = (views[0].camera.center + views[1].camera.center) / 2
    Rm = mean_rotation([v.camera.R for v in views])
    x = [float((c.center - Cm) @ Rm[0]) / b for c in cams]
    y = [float((c.center - Cm) @ Rm[1]) / b for c in cams]
    z = [float((c.center - Cm) @ Rm[2]) / b for c in cams]
    assert max(x) == pytest.approx(1.0) and max(y) == pytest.approx(0.5, rel=1e-2)
    assert max(z) == pytest.approx(0.25, rel=1e-2) and min(z) == pytest.approx(-0.25, rel=1e-2)


def test_frames_override():
    views = make_views(2)
    assert len(load_trajectory("interpolate", views).cameras) == 60
    assert len(load_trajectory("interpolate", views, frames=5).cameras) == 5
    one = load_trajectory("interpolate", views, frames=1).cameras
    assert len(one) == 1 and torch.equal(one[0].t, views[0].camera.t)


# ----------------------------------------------------------------------------- files

def test_poses_round_trip(tmp_path):
    views = make_views(2)
    targets = known_cameras(4, seed=3)
    poses = [{"K": K.tolist(), "R": R.tolist(), "t": t.tolist(), "width": w, "height": h} for K, R, t, w, h in targets]
    p = tmp_path / "poses.yaml"
    p.write_text(yaml.safe_dump({"kind": "poses", "fps": 5, "poses": poses}))
    traj = load_trajectory(str(p), views)
    assert traj.kind == "poses" and traj.fps == 5.0 and len(traj.cameras) == 4
    for c, (K, R, t, w, h) in zip(traj.cameras, targets):
        np.testing.assert_allclose(c.K.numpy(), K, atol=1e-12)
        np.testing.assert_allclose(c.R.numpy(), R, atol=1e-12)
        np.testing.assert_allclose(c.t.numpy(), t, atol=1e-12)
        assert (c.width, c.height) == (w, h)
    # K and size default to view A's; a size without K scales view A's K
    p.write_text(json.dumps({"kind": "poses", "poses": [{"R": poses[0]["R"], "t": poses[0]["t"]},
                                                        {"R": poses[1]["R"], "t": poses[1]["t"], "width": 80, "height": 60}]}))
    a, b = load_trajectory(str(p), views).cameras
    A = views[0].camera
    assert torch.equal(a.K, A.K) and (a.width, a.height) == (A.width, A.height)
    np.testing.assert_allclose(b.K.numpy(), A.scaled(80, 60).K.numpy())
    # explicit lists keep N evenly spaced poses when frames is given
    p.write_text(yaml.safe_dump({"kind": "poses", "poses": poses}))
    sub = load_trajectory(str(p), views, frames=2).cameras
    np.testing.assert_allclose(sub[1].t.numpy(), targets[3][2])


def test_nerfstudio_camera_path_round_trip(tmp_path):
    views = make_views(2)
    W, H = 40, 30
    targets = known_cameras(3, seed=5, centred=True)  # nerfstudio paths: fx = fy, centred principal point
    fov = math.degrees(2 * math.atan(H / 2 / 52.0))
    path = [{"camera_to_world": opengl_c2w(R, t).ravel().tolist(), "fov": fov, "aspect": W / H} for _, R, t, _, _ in targets]
    p = tmp_path / "camera_path.json"
    p.write_text(json.dumps({"camera_type": "perspective", "render_width": W, "render_height": H, "fps": 24,
                             "seconds": 0.125, "camera_path": path}))
    traj = load_trajectory(str(p), views)
    assert traj.kind == "nerfstudio" and traj.fps == 24.0

    def check(cams):
        for c, (K, R, t, w, h) in zip(cams, targets):
            np.testing.assert_allclose(c.K.numpy(), K, atol=1e-9)  # cx = W / 2 - 0.5 = 19.5
            np.testing.assert_allclose(c.R.numpy(), R, atol=1e-12)
            np.testing.assert_allclose(c.t.numpy(), t, atol=1e-12)

    check(traj.cameras)
    # with the viewer's dataparser transform beside it: poses are given in scale * (T @ world)
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([0.3, -0.2, 0.5]))[0]
    T[:3, 3] = [0.5, -1.0, 2.0]
    scale = 0.37
    moved = []
    for entry in path:
        M = np.asarray(entry["camera_to_world"]).reshape(4, 4)
        M2 = T @ M
        M2[:3, 3] *= scale
        moved.append(dict(entry, camera_to_world=M2.ravel().tolist()))
    p.write_text(json.dumps({"render_width": W, "render_height": H, "camera_path": moved}))
    (tmp_path / "dataparser_transforms.json").write_text(json.dumps({"transform": T[:3].tolist(), "scale": scale}))
    check(load_trajectory(str(p), views).cameras)


def test_realestate_path(tmp_path):
    from scene_writers import write_realestate

    views = make_views(2)  # 40x30
    targets = known_cameras(3, seed=7)
    p = write_realestate(tmp_path, "path", targets, ["0", "33367", "66733"])
    traj = load_trajectory(str(p), views)
    assert traj.kind == "realestate10k" and traj.fps == pytest.approx(1e6 / 33366.5, rel=1e-3)
    for c, (K, R, t, w, h) in zip(traj.cameras, targets):
        np.testing.assert_allclose(c.K.numpy(), K, atol=1e-9)
        np.testing.assert_allclose(c.R.numpy(), R, atol=1e-12)
        np.testing.assert_allclose(c.t.numpy(), t, atol=1e-12)


def test_shipped_trajectory_files_load():
    files = sorted((REPO / "trajectories").glob("*.*"))
    assert {f.name for f in files} >= {"interpolate.yaml", "extrapolate.yaml", "spiral.yaml", "swing.yaml",
                                      "demo.yaml", "poses_motorcycle.yaml"}
    views = make_views(2)
    for f in files:
        traj = load_trajectory(str(f), views, depth_range=(2.0, 6.0))
        assert traj.cameras and traj.fps > 0
        assert_rotations(traj.cameras)


# ----------------------------------------------------------------------------- errors

def err(spec, views=None, **kw) -> str:
    with pytest.raises(TrajectoryError) as e:
        load_trajectory(str(spec), views or make_views(2), **kw)
    return str(e.value)


def test_zero_frames(tmp_path):
    assert err("interpolate", frames=0) == ("trajectory interpolate has 0 frames: give at least 1 (frames: N in the "
                                            "file, or -n/--num-frames)")
    p = tmp_path / "t.yaml"
    p.write_text("kind: spiral\nframes: 0\n")
    assert err(p) == (f"trajectory file {p} has 0 frames: give at least 1 (frames: N in the file, or "
                      "-n/--num-frames)")
    p.write_text("kind: poses\nposes: []\n")
    assert err(p) == f"trajectory file {p} has 0 frames: 'poses' is empty; give at least one pose"
    p.write_text("kind: interpolate\nframes: 2.5\n")
    assert err(p) == f"trajectory file {p}: frames must be a positive whole number, got 2.5"


def test_unknown_kind_and_key(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("kind: zoom\n")
    assert err(p) == f"trajectory file {p}: unknown kind 'zoom': the known kinds are interpolate, extrapolate, spiral, swing, poses"
    p.write_text("kind: spiral\nradus: 2\n")
    assert err(p) == (f"trajectory file {p}: unknown key 'radus' for kind spiral: the known keys are description, "
                      "focus, fps, frames, kind, name, radius, turns")
    p.write_text("frames: 3\n")
    assert err(p) == f"trajectory file {p} has no 'kind': give one of interpolate, extrapolate, spiral, swing, poses"
    p.write_text("- 1\n- 2\n")
    assert err(p) == f"trajectory file {p} must hold a mapping with a 'kind' (one of interpolate, extrapolate, spiral, swing, poses)"


def test_malformed_and_missing_files(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("kind: [interpolate\n")
    assert err(p).startswith(f"trajectory file {p} is not valid YAML (")
    assert err(p).endswith("): fix the file")
    j = tmp_path / "t.json"
    j.write_text('{"kind": "interpolate", ')
    assert err(j) == (f"trajectory file {j} is not valid JSON (line 1, column 25: Expecting property name enclosed "
                      "in double quotes): fix the file")
    e = tmp_path / "e.yaml"
    e.write_text("")
    assert err(e) == f"trajectory file {e} is empty: give at least `kind: interpolate`"
    m = tmp_path / "missing.yaml"
    assert err(m) == (f"trajectory file {m} does not exist: check the path, or use a built-in name "
                      "(interpolate, extrapolate, spiral, swing)")
    assert err("zoomies") == ("unknown trajectory 'zoomies': give a trajectory file (YAML/JSON, nerfstudio "
                              "camera_path.json, RealEstate10k .txt) or a built-in name (interpolate, extrapolate, "
                              "spiral, swing)")


def test_bad_explicit_pose(tmp_path):
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"kind": "poses", "poses": [{"R": [[1, 0, 0], [0, 2, 0], [0, 0, 1]], "t": [0, 0, 0]}]}))
    assert err(p) == (f"trajectory file {p}, pose 0: R is not a rotation (max |R^T R - I| = 3, must be below "
                      "0.001): give an orthonormal world-to-camera rotation")
    p.write_text(json.dumps({"kind": "poses", "poses": [{"R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}]}))
    assert err(p) == f"trajectory file {p}, pose 0 has no 't': every pose needs R and t (world-to-camera)"
    p.write_text(json.dumps({"kind": "poses", "poses": [{"R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [0, 0, 0]}]}))
    assert err(p, frames=3) == f"trajectory file {p} holds 1 poses, fewer than the 3 frames asked: ask for fewer frames or add poses"


def test_bad_camera_path(tmp_path):
    p = tmp_path / "camera_path.json"
    p.write_text(json.dumps({"render_height": 30, "render_width": 40, "camera_path": [{"camera_to_world": [1, 2]}]}))
    assert err(p) == (f"camera path {p}, camera 0: each camera needs camera_to_world (4x4) and fov (vertical, "
                      "degrees)")
    p.write_text(json.dumps({"render_height": 30, "render_width": 40, "camera_path": []}))
    assert err(p) == f"camera path {p} has 0 frames: camera_path is empty"


def test_zero_baseline():
    views = make_views(2)
    views[1].camera = views[1].camera.with_pose(views[0].camera.R, views[0].camera.t)
    for kind in ("extrapolate", "interpolate", "swing", "spiral"):
        assert err(kind, views) == (f"trajectory {kind}: views 'v0' and 'v1' are at the same position (zero baseline), "
                                    "so depth cannot be seen: pick views taken from different places")


def test_intrinsics_continue_linearly_beyond_the_inputs():
    """A principal point that stopped at an input made the image motion of a swing jump where the
    path crossed it (skimage:motorcycle: 2.5 -> 1.5 px per frame at frames 9 and 27 of the demo)."""
    from fadiv_cli.trajectories import pose_along

    views = make_views(2)
    A, B = views[0].camera, views[1].camera
    B = Camera(K=B.K.clone(), R=B.R, t=B.t, width=B.width, height=B.height)
    B.K[0, 2] += 30.0
    a, b = A.K[0, 2].item(), B.K[0, 2].item()
    assert abs(b - a) > 20
    for s in (-0.2, 0.5, 1.3):
        np.testing.assert_allclose(pose_along(A, B, s).K[0, 2].item(), a + (b - a) * s, atol=1e-9)
    assert pose_along(A, B, -5.0).K[0, 0] > 0
