"""nerfstudio's own files read as nerfstudio reads them: ns-process-data's layout (transforms.json
with `applied_transform`, colmap/sparse/0, images/), a viewer camera path with its
dataparser_transforms.json, lens distortion, `ply_file_path`, and COLMAP `sparse/` folders.

The files are written here from the formats' definitions: ns-process-data's transforms.json holds
frames in the world A @ W (A = `applied_transform`, W the COLMAP world; OpenGL camera axes); the
dataparser's file holds `transform` = T_orient @ A and `scale` = scale_factor * applied_scale, where
the viewer (and a camera path) sees scale_factor * (T_orient @ X) of a transforms.json point X.
"""

from __future__ import annotations

import json
import math
import shutil
import struct

import numpy as np
import pytest

from scene_writers import known_cameras, opengl_c2w, write_colmap
from fadiv_cli.scenes import load_scene
from fadiv_cli.trajectories import load_trajectory

A_NEW = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0]])  # ns-process-data's applied_transform
A_OLD = np.array([[0.0, 1, 0, 0], [1, 0, 0, 0], [0, 0, -1, 0]])  # nerfstudio's default when the key is missing


def four(M3x4):
    M = np.eye(4)
    M[:3] = M3x4
    return M


def rot(axis, deg):
    import cv2

    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * math.radians(deg))[0]


def ns_process_data(root, cams, A, write_key=True, extra=None):
    """DATA/colmap/sparse/0 (COLMAP world), DATA/images/, DATA/transforms.json (world A @ W)."""
    write_colmap(root / "colmap", cams)  # root/colmap/sparse/0 + root/colmap/images
    shutil.move(str(root / "colmap" / "images"), str(root / "images"))
    frames = []
    for i, (K, R, t, w, h) in enumerate(cams):
        frames.append({"file_path": f"images/img{i:02d}.jpg", "transform_matrix": (four(A) @ opengl_c2w(R, t)).tolist(),
                       "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2] + 0.5, "cy": K[1, 2] + 0.5, "w": w, "h": h})
    data = {"camera_model": "OPENCV", "frames": frames, **(extra or {})}
    if write_key:
        data["applied_transform"] = A.tolist()
    (root / "transforms.json").write_text(json.dumps(data))
    return root / "transforms.json"


def viewer_path(folder, scene_views, T_orient, scale_factor, applied, applied_scale=1.0):
    """camera_path.json whose cameras sit at the scene's views, in the viewer frame, and the run's
    dataparser_transforms.json (as ns-train writes it)."""
    cams = []
    for v in scene_views:
        R, t = v.camera.R.numpy(), v.camera.t.numpy()
        c2w = opengl_c2w(R, t)  # in the transforms.json world
        vc = four(T_orient) @ c2w
        vc[:3, 3] *= scale_factor
        fov = math.degrees(2 * math.atan(v.camera.height / 2 / v.camera.K[1, 1].item()))
        cams.append({"camera_to_world": vc.ravel().tolist(), "fov": fov,
                     "aspect": v.camera.width / v.camera.height})
    w, h = scene_views[0].camera.width, scene_views[0].camera.height
    path = folder / "camera_path.json"
    path.write_text(json.dumps({"camera_type": "perspective", "render_width": w, "render_height": h,
                                "seconds": 1.0, "camera_path": cams}))
    dp = folder / "dataparser_transforms.json"
    dp.write_text(json.dumps({"transform": (four(T_orient) @ four(applied))[:3].tolist(),
                              "scale": scale_factor * applied_scale}))
    return path, dp


@pytest.mark.parametrize("A, key", [(A_NEW, True), (A_OLD, False)], ids=["applied_transform", "default"])
def test_viewer_path_over_ns_process_data_gives_the_input_cameras(tmp_path, A, key):
    cams = known_cameras(3, centred=True)
    tj = ns_process_data(tmp_path / "data", cams, A, write_key=key)
    sc = load_scene(tmp_path / "data")
    assert sc.format == "nerfstudio"
    T_orient = np.hstack([rot([0.3, 1, 0.2], 25), [[0.4], [-0.2], [1.1]]])
    (tmp_path / "run").mkdir()
    path, dp = viewer_path(tmp_path / "run", sc.views, T_orient, 0.37, A)
    traj = load_trajectory(str(path), sc.views, scene_source=sc.source, dataparser_transforms=dp)
    for v, c in zip(sc.views, traj.cameras):
        np.testing.assert_allclose(c.R.numpy(), v.camera.R.numpy(), atol=1e-9)
        np.testing.assert_allclose(c.t.numpy(), v.camera.t.numpy(), atol=1e-9)
        np.testing.assert_allclose(c.K.numpy(), v.camera.K.numpy(), atol=1e-6)
    assert tj.is_file()


def test_applied_scale_is_divided_out_of_the_dataparser_scale(tmp_path):
    cams = known_cameras(3, centred=True)
    ns_process_data(tmp_path / "data", cams, A_NEW, extra={"applied_scale": 2.5})
    sc = load_scene(tmp_path / "data")
    (tmp_path / "run").mkdir()
    path, dp = viewer_path(tmp_path / "run", sc.views, np.hstack([np.eye(3), [[0.1], [0], [0]]]), 0.5, A_NEW,
                           applied_scale=2.5)
    traj = load_trajectory(str(path), sc.views, scene_source=sc.source, dataparser_transforms=dp)
    np.testing.assert_allclose(traj.cameras[2].t.numpy(), sc.views[2].camera.t.numpy(), atol=1e-9)


def test_ns_process_data_colmap_model_finds_the_photos_in_data_images(tmp_path):
    cams = known_cameras(3, centred=True)
    ns_process_data(tmp_path / "data", cams, A_NEW)
    for arg in ("colmap/sparse/0", "colmap/sparse", "colmap"):
        sc = load_scene(tmp_path / "data" / arg)
        assert sc.format == "colmap" and sc.views[0].image_path == tmp_path / "data" / "images" / "img00.jpg"
        assert not any("models" in w for w in sc.warnings)
    # the same cameras in both worlds, up to A
    ns = load_scene(tmp_path / "data")
    co = load_scene(tmp_path / "data" / "colmap")
    Ainv = np.linalg.inv(four(A_NEW))[:3, :3]
    np.testing.assert_allclose(ns.views[1].camera.R.numpy(), co.views[1].camera.R.numpy() @ Ainv, atol=1e-9)


def test_sparse_with_several_models_takes_the_largest_and_says_so(tmp_path):
    write_colmap(tmp_path / "small", known_cameras(2))
    write_colmap(tmp_path / "proj", known_cameras(3))
    shutil.move(str(tmp_path / "small" / "sparse" / "0"), str(tmp_path / "proj" / "sparse" / "1"))
    shutil.move(str(tmp_path / "proj" / "sparse" / "0"), str(tmp_path / "proj" / "sparse" / "2"))
    sc = load_scene(tmp_path / "proj" / "sparse")
    assert len(sc.views) == 3 and sc.source == tmp_path / "proj" / "sparse" / "2"
    assert sc.warnings[0] == (f"COLMAP folder {tmp_path / 'proj' / 'sparse'} holds 2 models (1 (2 images), 2 (3 images)):"
                              f" the largest, {tmp_path / 'proj' / 'sparse' / '2'}, is used (give another model's "
                              "folder to use that one)")
    assert len(load_scene(tmp_path / "proj").views) == 3
    assert len(load_scene(tmp_path / "proj" / "sparse" / "1").views) == 2  # a model named is the one used


def test_transforms_distortion_is_undistorted_like_colmap(tmp_path):
    cams = known_cameras(2, centred=True)
    dist = (0.4, -0.05, 0.001, 0.0005)
    write_colmap(tmp_path / "co", cams, model="OPENCV", distortion=dist)
    (tmp_path / "ns").mkdir()
    shutil.copytree(tmp_path / "co" / "images", tmp_path / "ns" / "images")
    frames = [{"file_path": f"images/img{i:02d}.jpg", "transform_matrix": opengl_c2w(R, t).tolist()}
              for i, (K, R, t, w, h) in enumerate(cams)]
    K, _, _, w, h = cams[0]
    (tmp_path / "ns" / "transforms.json").write_text(json.dumps({
        "camera_model": "OPENCV", "fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2] + 0.5, "cy": K[1, 2] + 0.5,
        "w": w, "h": h, "k1": dist[0], "k2": dist[1], "p1": dist[2], "p2": dist[3], "frames": frames}))
    ns, co = load_scene(tmp_path / "ns"), load_scene(tmp_path / "co")
    assert ns.views[0].distortion == co.views[0].distortion == dist
    assert "the images are undistorted" in ns.warnings[0]
    assert np.abs(ns.views[1].image().numpy() - co.views[1].image().numpy()).max() == 0
    off = load_scene(tmp_path / "ns", undistort=False)
    assert off.views[0].distortion is None and "is ignored (--no-undistort)" in off.warnings[0]


def write_ply(path, X, binary=True):
    head = (f"ply\nformat {'binary_little_endian' if binary else 'ascii'} 1.0\nelement vertex {len(X)}\n"
            "property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n"
            "property uchar blue\nend_header\n").encode()
    if binary:
        body = b"".join(struct.pack("<fffBBB", *map(float, p), 10, 20, 30) for p in X)
    else:
        body = "".join(f"{p[0]} {p[1]} {p[2]} 10 20 30\n" for p in X).encode()
    path.write_bytes(head + body)


@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_ply_file_path_gives_the_depth_range(tmp_path, binary):
    cams = known_cameras(3, centred=True)
    tj = ns_process_data(tmp_path / "data", cams, np.hstack([np.eye(3), np.zeros((3, 1))]),
                         extra={"ply_file_path": "sparse_pc.ply"})
    rng = np.random.default_rng(0)
    X = np.stack([rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200), rng.uniform(3, 6, 200)], axis=1)
    write_ply(tmp_path / "data" / "sparse_pc.ply", X, binary)
    sc = load_scene(tj)
    z = np.concatenate([X @ R[2] + t[2] for _, R, t, _, _ in cams])
    lo, hi = np.percentile(z, [1, 99])
    assert sc.depth_range == pytest.approx((0.9 * lo, 1.1 * hi), rel=1e-5)


def test_one_fov_path_over_fx_ne_fy_cameras_is_warned(tmp_path):
    cams = [(np.array([[60.0, 0, 19.5], [0, 45.0, 14.5], [0, 0, 1]]), R, t, w, h)
            for _, R, t, w, h in known_cameras(2, centred=True)]
    write_colmap(tmp_path / "p", cams)
    sc = load_scene(tmp_path / "p")
    c2w = opengl_c2w(cams[0][1], cams[0][2])
    (tmp_path / "cp.json").write_text(json.dumps({"camera_path": [{"camera_to_world": c2w.ravel().tolist(),
                                                                   "fov": 40.0, "aspect": 4 / 3}]}))
    traj = load_trajectory(str(tmp_path / "cp.json"), sc.views, scene_source=sc.source)
    assert any("input cameras have fx 60.0 != fy 45.0 px: each frame's pixels are 1.333 times as wide" in w
               for w in traj.warnings)



def test_render_of_a_viewer_path_over_ns_process_data_is_not_refused(tmp_path):
    from click.testing import CliRunner

    from fadiv_cli.cli import cli

    cams = known_cameras(3, centred=True)
    ns_process_data(tmp_path / "data", cams, A_NEW)
    sc = load_scene(tmp_path / "data")
    (tmp_path / "run").mkdir()
    path, dp = viewer_path(tmp_path / "run", sc.views, np.hstack([rot([0, 1, 0], 40), [[0.3], [0.1], [-0.5]]]),
                           0.25, A_NEW)
    r = CliRunner().invoke(cli, ["render", str(tmp_path / "data"), "-t", str(path), "--dataparser-transforms", str(dp),
                                 "--views", "0,2", "--near", "2", "--far", "8", "-o", f"{tmp_path}/f/", "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["frames"] == 3
