"""Inputs users have: COLMAP binary models, lens distortion, Blender folders, nerfstudio camera paths in
the viewer's frame (found or given), scaled camera-to-world, ns-render timing, RealEstate10k paths on
another aspect ratio, trajectories that miss the scene, the default input views, and option aliases."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from fadiv_cli.cli import cli
from fadiv_cli.errors import SceneError, TrajectoryError
from fadiv_cli.scenes import load_scene
from fadiv_cli.scenes.distortion import corner_displacement, undistort_image
from fadiv_cli.scenes.visibility import check_targets_see_inputs, target_coverage
from fadiv_cli.trajectories import load_trajectory
from scene_writers import (known_cameras, known_points, opengl_c2w, rotation_to_quaternion_wxyz, write_blender,
                           write_colmap, write_colmap_bin, write_realestate)
from test_scenes import assert_same_cameras

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


# ----------------------------------------------------------------------------- COLMAP binary

@pytest.mark.parametrize("model", ["PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "OPENCV", "FULL_OPENCV"])
def test_colmap_binary_equals_text(tmp_path, model):
    cams = known_cameras(3, centred=model.startswith("SIMPLE"))
    X = known_points(100)
    text = load_scene(write_colmap(tmp_path / "txt", cams, model=model, points=X))
    binary = load_scene(write_colmap(tmp_path / "bin", cams, model=model, points=X, binary=True))
    assert not (tmp_path / "bin" / "sparse" / "0" / "cameras.txt").exists()
    assert binary.format == "colmap" and binary.names == text.names == ["img00", "img01", "img02"]
    assert_same_cameras(binary, cams)
    assert binary.depth_range == pytest.approx(text.depth_range)
    for a, b in zip(text.views, binary.views):
        assert torch.equal(a.camera.K, b.camera.K) and torch.equal(a.camera.t, b.camera.t)
    # found from the project folder, the model folder and each of its files
    root = tmp_path / "bin"
    for p in (root, root / "sparse" / "0", root / "sparse" / "0" / "images.bin", root / "sparse" / "0" / "cameras.bin"):
        assert load_scene(p).names == text.names


def test_colmap_binary_distortion_matches_text(tmp_path):
    cams = known_cameras(2, centred=True)
    t = load_scene(write_colmap(tmp_path / "t", cams, model="OPENCV", distortion=[0.2, 0.05, 0.001, -0.002]))
    b = load_scene(write_colmap(tmp_path / "b", cams, model="OPENCV", distortion=[0.2, 0.05, 0.001, -0.002],
                                binary=True))
    assert [w.split(": ", 1)[1] for w in t.warnings] == [w.split(": ", 1)[1] for w in b.warnings]
    assert [v.distortion for v in b.views] == [(0.2, 0.05, 0.001, -0.002)] * 2


def test_colmap_binary_errors(tmp_path):
    m = write_colmap(tmp_path, known_cameras(2, centred=True), binary=True)
    data = (m / "images.bin").read_bytes()
    (m / "images.bin").write_bytes(data[:-30])
    with pytest.raises(SceneError) as e:
        load_scene(m)
    assert str(e.value) == (f"COLMAP file {m / 'images.bin'} is truncated (it ends at byte {len(data) - 30}, inside a "
                            "record): write the model again (colmap model_converter)")
    (m / "images.bin").unlink()
    with pytest.raises(SceneError) as e:
        load_scene(m / "cameras.bin")
    assert str(e.value) == (f"{m / 'cameras.bin'} is part of a COLMAP binary model but {m / 'images.bin'} is missing: "
                            "give the whole model folder as COLMAP writes it (cameras.bin, images.bin, points3D.bin)")
    write_colmap_bin(m, [(1, "PINHOLE", 40, 30, [50.0, 50.0, 20.0, 15.0])],
                     [(1, (1.0, 0, 0, 0), (0, 0, 0), 1, "img00.jpg")])
    raw = bytearray((m / "cameras.bin").read_bytes())
    raw[12:16] = (5).to_bytes(4, "little")  # model id 5 = OPENCV_FISHEYE (8 params, the file has 4)
    (m / "cameras.bin").write_bytes(bytes(raw) + b"\0" * 32)
    with pytest.raises(SceneError) as e:
        load_scene(m)
    assert "camera model OPENCV_FISHEYE is a fisheye model" in str(e.value)


def fern_binary_model(tmp_path: Path) -> tuple[Path, Path]:
    """fern's real COLMAP cameras.bin with the LLFF poses written as images.bin."""
    fern = SHARED / "llff_fern"
    if not fern.is_dir():
        pytest.skip(f"{fern} is not present")
    llff = load_scene(fern)
    mdir = tmp_path / "sparse" / "0"
    mdir.mkdir(parents=True)
    shutil.copy(fern / "colmap_cameras.bin", mdir / "cameras.bin")
    imgs = [(i + 1, rotation_to_quaternion_wxyz(v.camera.R.numpy()), v.camera.t.tolist(), 1, v.image_path.name)
            for i, v in enumerate(llff.views)]
    write_colmap_bin(mdir, [], imgs)
    (mdir / "cameras.bin").write_bytes((fern / "colmap_cameras.bin").read_bytes())  # the real file, unchanged
    return mdir, fern


def test_shared_fern_colmap_cameras_bin(tmp_path):
    """fern's own cameras.bin (SIMPLE_RADIAL 4032x3024, k1 = 0.01975): the binary loader gives the LLFF
    cameras at images_8, and the distortion (3.7 px at the corners of 504x378) is undistorted."""
    mdir, fern = fern_binary_model(tmp_path)
    llff = load_scene(fern)
    col = load_scene(mdir, frames=fern / "images_8")
    assert col.names == llff.names
    for a, b in zip(col.views, llff.views):
        np.testing.assert_allclose(a.camera.K.numpy(), b.camera.K.numpy(), atol=1e-9)
        np.testing.assert_allclose(a.camera.R.numpy(), b.camera.R.numpy(), atol=1e-9)
        np.testing.assert_allclose(a.camera.t.numpy(), b.camera.t.numpy(), atol=1e-9)
    assert col.warnings == [
        f"camera file {mdir / 'cameras.bin'}: camera 1 is SIMPLE_RADIAL with lens distortion (0.0198), which moves the "
        "image corners by 3.7 px at 504x378: the images are undistorted (OpenCV, same K) before use (--no-undistort "
        "uses them as they are)"]
    assert col.views[0].distortion == pytest.approx((0.019750, 0.0, 0.0, 0.0), abs=1e-6)
    raw = llff.views[0].image()
    und = col.views[0].image()
    assert und.shape == raw.shape
    assert float((und - raw).abs().mean()) > 0.005  # the corners moved
    c = raw.shape[1] // 2, raw.shape[2] // 2
    assert float((und - raw)[:, c[0] - 20:c[0] + 20, c[1] - 20:c[1] + 20].abs().max()) < 0.05  # the centre barely
    kept = load_scene(mdir, frames=fern / "images_8", undistort=False)
    assert kept.views[0].distortion is None and torch.equal(kept.views[0].image(), raw)
    assert "which is ignored (--no-undistort): expect errors of up to 3.7 px near the image corners at 504x378" \
        in kept.warnings[0]


def test_corner_displacement_formula():
    K = np.array([[400.0, 0, 251.5], [0, 400.0, 188.5], [0, 0, 1]])
    k1, k2 = 0.02, 0.01
    x, y = 251.5 / 400, 188.5 / 400
    r2 = x * x + y * y
    expect = (k1 * r2 + k2 * r2 * r2) * math.sqrt(r2) * 400
    assert corner_displacement(K, (k1, k2, 0, 0), 504, 378) == pytest.approx(expect, rel=1e-9)
    assert corner_displacement(K, (), 504, 378) == 0.0


def test_undistort_image_inverts_the_lens():
    """A smooth pinhole image, photographed through a radial lens (warped with the lens model), is
    recovered by undistort_image away from the borders."""
    w, h = 120, 90
    K = np.array([[80.0, 0, (w - 1) / 2], [0, 80.0, (h - 1) / 2], [0, 0, 1]])
    dist = np.array([0.15, 0.02, 0.0, 0.0])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    pinhole = lambda u, v: np.stack([0.5 + 0.4 * np.sin(u / 9.0), 0.5 + 0.4 * np.cos(v / 7.0),
                                     0.5 + 0.3 * np.sin((u + v) / 13.0)])
    # distorted pixel -> the undistorted pixel it shows
    pts = np.stack([xx.ravel(), yy.ravel()], 1)[:, None]
    und = cv2.undistortPoints(pts, K, dist, P=K).reshape(h, w, 2)
    photo = torch.from_numpy(pinhole(und[..., 0], und[..., 1]).astype(np.float32))
    out = undistort_image(photo, K, dist)
    truth = torch.from_numpy(pinhole(xx, yy).astype(np.float32))
    inner = (slice(None), slice(15, h - 15), slice(15, w - 15))
    assert float((out - truth)[inner].abs().max()) < 0.01
    assert float((photo - truth)[inner].abs().max()) > 0.05  # the lens moved things (8x the error left)


def test_render_no_undistort_flag(tmp_path):
    cams = known_cameras(3, centred=True)
    m = write_colmap(tmp_path / "s", cams, model="SIMPLE_RADIAL", distortion=[0.3])
    r = run("render", m, "-o", f"{tmp_path}/a/", "-n", "2", "--near", "3", "--far", "8", "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert any("images are undistorted" in w for w in s["warnings"])
    r = run("render", m, "-o", f"{tmp_path}/b/", "-n", "2", "--near", "3", "--far", "8", "--json", "--no-undistort")
    assert r.exit_code == 0, r.output
    assert any("ignored (--no-undistort)" in w for w in json.loads(r.stdout)["warnings"])
    a = cv2.imread(str(tmp_path / "a" / "000000.png"))
    b = cv2.imread(str(tmp_path / "b" / "000000.png"))
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 1


# ----------------------------------------------------------------------------- Blender folders

def test_blender_folder_found_with_white_background(tmp_path):
    cams = known_cameras(4, centred=True)
    folder = write_blender(tmp_path / "lego", cams)
    sc = load_scene(folder)
    assert sc.format == "blender" and sc.names == ["r_0", "r_2", "r_1", "r_3"]  # train first, then test
    by_name = {v.name: v for v in sc.views}
    assert_same_cameras(type(sc)(views=[by_name[f"r_{i}"] for i in range(4)], depth_range=None,
                                 source=sc.source, format=sc.format), cams)
    img = by_name["r_0"].image()
    assert torch.all(img[:, :, :20] == 1.0)  # transparent half: white
    assert float(img[:, :, 20:].std()) > 0.1  # opaque half: the texture
    assert load_scene(folder / "transforms_test.json").names == sc.names
    black = load_scene(folder, background=(0.0, 0.0, 0.0))
    assert torch.all(black.views[0].image()[:, :, :20] == 0.0)
    r = run("render", folder, "-o", f"{tmp_path}/out/", "-n", "2", "--views", "r_0,r_1", "--near", "3",
            "--far", "8", "--background", "0,0,255")
    assert r.exit_code == 0, r.output
    r = run("render", folder, "-o", f"{tmp_path}/out2/", "--background", "teal")
    assert r.exit_code == 2 and "--background 'teal': give white, black, or R,G,B" in r.output


def test_blender_repeated_stems_get_split_names(tmp_path):
    cams = known_cameras(2, centred=True)
    folder = write_blender(tmp_path / "s", cams, splits=("train",))
    write_blender(tmp_path / "t", cams, splits=("test",))
    shutil.copytree(tmp_path / "t" / "test", folder / "test")
    shutil.copy(tmp_path / "t" / "transforms_test.json", folder)
    assert load_scene(folder).names == ["train/r_0", "train/r_1", "test/r_0", "test/r_1"]


# ----------------------------------------------------------------------------- nerfstudio camera paths

def tiny_scene_views(tmp_path):
    from conftest import write_tiny_scene

    p = write_tiny_scene(tmp_path / "scene", width=40, height=30)
    sc = load_scene(p)
    return p, sc


def camera_path_file(p: Path, cams, T=None, scale=1.0, c2w_scale=1.0, **extra) -> Path:
    """A nerfstudio camera_path.json for fadiv cameras (K fx = fy, centred), optionally in a viewer frame
    viewer = scale * (T @ world), and with camera_to_world's rotation times c2w_scale."""
    entries = []
    for c in cams:
        M = opengl_c2w(c.R.numpy(), c.t.numpy())
        if T is not None:
            M = T @ M
            M[:3, 3] *= scale
        M[:3, :3] *= c2w_scale
        fov = math.degrees(2 * math.atan(c.height / 2 / float(c.K[1, 1])))
        entries.append({"camera_to_world": M.ravel().tolist(), "fov": fov, "aspect": c.width / c.height})
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps({"camera_type": "perspective", "render_width": cams[0].width,
                             "render_height": cams[0].height, "camera_path": entries, **extra}))
    return p


def viewer_transform():
    """As nerfstudio's dataparser makes one: the mean up direction (-y in OpenCV worlds) turned to +z,
    the mean centre moved to the origin, and a scale."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([-math.pi / 2, 0.0, 0.0]))[0]
    T[:3, 3] = -T[:3, :3] @ np.array([0.2, 0.0, 0.0])
    return T, 0.5


def test_camera_path_in_viewer_frame_is_refused_and_fixed(tmp_path):
    scene, sc = tiny_scene_views(tmp_path)
    targets = [v.camera for v in sc.views]
    T, scale = viewer_transform()
    path = camera_path_file(tmp_path / "paths" / "orbit.json", targets, T=T, scale=scale, seconds=1.0)
    r = run("render", scene, "-t", path, "-o", f"{tmp_path}/o1/", "--views", "v0,v2")
    assert r.exit_code == 1 and not (tmp_path / "o1").exists()
    assert r.output.startswith(f"Error: trajectory {path}: none of its 3 cameras sees what the input views saw "
                               "(between depth 2 and 20), so every frame would be black: the path is in another frame")
    assert "(--dataparser-transforms FILE)" in r.output
    dp = tmp_path / "run" / "dataparser_transforms.json"
    dp.parent.mkdir()
    dp.write_text(json.dumps({"transform": T[:3].tolist(), "scale": scale}))
    r = run("render", scene, "-t", path, "-o", f"{tmp_path}/o2/", "--views", "v0,v2", "--dataparser-transforms", dp,
            "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["frames"] == 3
    traj = load_trajectory(str(path), sc.views[:2], dataparser_transforms=dp)
    for a, b in zip(traj.cameras, targets):
        np.testing.assert_allclose(a.R.numpy(), b.R.numpy(), atol=1e-9)
        np.testing.assert_allclose(a.t.numpy(), b.t.numpy(), atol=1e-9)
    r = run("render", scene, "-t", path, "-o", f"{tmp_path}/o3/", "--dataparser-transforms", tmp_path / "nope.json")
    assert r.exit_code == 1 and "dataparser transforms" in r.output and "does not exist" in r.output
    r = run("render", scene, "-o", f"{tmp_path}/o4/", "--dataparser-transforms", dp)
    assert r.exit_code == 2 and "--dataparser-transforms applies to nerfstudio camera paths" in r.output


@pytest.mark.parametrize("where", ["beside_scene", "scene_outputs", "outputs_above", "camera_paths_folder"])
def test_dataparser_transforms_found_in_the_usual_places(tmp_path, where):
    scene, sc = tiny_scene_views(tmp_path)
    data = scene.parent  # tmp/scene
    T, scale = viewer_transform()
    path = tmp_path / "elsewhere" / "path.json"
    if where == "beside_scene":
        dp = data / "dataparser_transforms.json"
    elif where == "scene_outputs":
        dp = data / "outputs" / "scene" / "nerfacto" / "2024-01-01_000000" / "dataparser_transforms.json"
    elif where == "outputs_above":
        dp = tmp_path / "outputs" / "scene" / "splatfacto" / "2024-02-02_000000" / "dataparser_transforms.json"
    else:
        dp = tmp_path / "outputs" / "scene" / "nerfacto" / "x" / "dataparser_transforms.json"
        path = data / "camera_paths" / "path.json"
    camera_path_file(path, [v.camera for v in sc.views], T=T, scale=scale)
    dp.parent.mkdir(parents=True, exist_ok=True)
    dp.write_text(json.dumps({"transform": T[:3].tolist(), "scale": scale}))
    traj = load_trajectory(str(path), sc.views[:2], scene_source=sc.source if where != "camera_paths_folder" else None)
    np.testing.assert_allclose(traj.cameras[1].t.numpy(), sc.views[1].camera.t.numpy(), atol=1e-9)
    assert traj.warnings == [f"camera path {path}: in nerfstudio's viewer frame, undone with {dp} (scale 0.5)"]


def test_dataparser_transforms_that_disagree(tmp_path):
    scene, sc = tiny_scene_views(tmp_path)
    T, scale = viewer_transform()
    path = camera_path_file(tmp_path / "p.json", [v.camera for v in sc.views], T=T, scale=scale)
    for run_name, s in (("a", scale), ("b", 2 * scale)):
        dp = scene.parent / "outputs" / "scene" / "nerfacto" / run_name / "dataparser_transforms.json"
        dp.parent.mkdir(parents=True)
        dp.write_text(json.dumps({"transform": T[:3].tolist(), "scale": s}))
    with pytest.raises(TrajectoryError) as e:
        load_trajectory(str(path), sc.views[:2], scene_source=sc.source)
    assert "2 nerfstudio runs with different dataparser_transforms.json were found" in str(e.value)
    assert str(e.value).endswith("pass the one of the run the path was made in with --dataparser-transforms FILE")


def test_some_targets_blind_is_a_warning(tmp_path):
    scene, sc = tiny_scene_views(tmp_path)
    cams = [v.camera for v in sc.views[:2]]
    away = cams[0].with_pose(torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64)), cams[0].t)
    targets = [cams[0], away, away, cams[1]]  # two of four look backwards
    cov = target_coverage(cams, targets, (2.0, 20.0))
    assert cov[0] > 0.9 and cov[1] == 0.0 and cov[3] > 0.9
    assert check_targets_see_inputs(cams, targets, (2.0, 20.0), "t.yaml") == [
        "trajectory t.yaml: 2 of its 4 cameras see nothing of the input views (frames 1, 2): those frames will be "
        "black or nearly"]
    with pytest.raises(TrajectoryError):
        check_targets_see_inputs(cams, [away], (2.0, 20.0), "t.yaml")
    p = tmp_path / "poses.json"
    p.write_text(json.dumps({"kind": "poses", "poses": [{"R": c.R.tolist(), "t": c.t.tolist()} for c in targets]}))
    r = run("render", scene, "-t", p, "-o", f"{tmp_path}/o/", "--views", "v0,v1", "--json")
    assert r.exit_code == 0, r.output
    assert f"trajectory {p}: 2 of its 4 cameras see nothing of the input views (frames 1, 2)" in \
        json.loads(r.stdout)["warnings"][0]
    assert r.stderr.index("Warning: trajectory") < r.stderr.index("fadiv render")  # printed before the summary


def test_camera_to_world_with_uniform_scale(tmp_path):
    _, sc = tiny_scene_views(tmp_path)
    targets = [v.camera for v in sc.views]
    plain = load_trajectory(str(camera_path_file(tmp_path / "a.json", targets)), sc.views[:2])
    assert plain.warnings == []
    p = camera_path_file(tmp_path / "b.json", targets, c2w_scale=2.5)
    scaled = load_trajectory(str(p), sc.views[:2])
    for a, b in zip(scaled.cameras, plain.cameras):
        np.testing.assert_allclose(a.R.numpy(), b.R.numpy(), atol=1e-12)
        np.testing.assert_allclose(a.t.numpy(), b.t.numpy(), atol=1e-12)
    assert scaled.warnings == [f"camera path {p}: camera_to_world matrices carry a uniform scale (2.5 at camera 0): "
                               "their rotation is used with the scale divided out"]
    data = json.loads(p.read_text())
    M = np.asarray(data["camera_path"][1]["camera_to_world"]).reshape(4, 4)
    M[0, :3] *= 1.5
    data["camera_path"][1]["camera_to_world"] = M.ravel().tolist()
    p.write_text(json.dumps(data))
    with pytest.raises(TrajectoryError) as e:
        load_trajectory(str(p), sc.views[:2])
    assert str(e.value).startswith(f"camera path {p}, camera 1: the 3x3 part of the camera-to-world matrix is not a "
                                   "rotation (its singular values are ")


def test_transforms_json_with_scaled_camera_to_world(tmp_path):
    from scene_writers import write_nerfstudio

    cams = known_cameras(2, centred=True)
    p = write_nerfstudio(tmp_path, cams)
    data = json.loads(p.read_text())
    for fr in data["frames"]:
        M = np.asarray(fr["transform_matrix"])
        M[:3, :3] *= 0.5
        fr["transform_matrix"] = M.tolist()
    p.write_text(json.dumps(data))
    sc = load_scene(p)
    assert_same_cameras(sc, cams)
    assert sc.warnings == [f"pose file {p}: camera-to-world matrices carry a uniform scale (0.5 in frame 0): their "
                           "rotation is used with the scale divided out"]


def test_camera_path_timing_as_ns_render(tmp_path):
    _, sc = tiny_scene_views(tmp_path)
    targets = [v.camera for v in sc.views] * 4  # 12 cameras
    p = camera_path_file(tmp_path / "p.json", targets, seconds=2.0, fps=24)
    traj = load_trajectory(str(p), sc.views[:2])
    assert len(traj.cameras) == 12 and traj.fps == 6.0  # frames / seconds, as ns-render; not the file's fps
    assert load_trajectory(str(p), sc.views[:2], fps=10).fps == 10.0
    p = camera_path_file(tmp_path / "q.json", targets, fps=24)
    assert load_trajectory(str(p), sc.views[:2]).fps == 24.0


# ----------------------------------------------------------------------------- RealEstate10k path, other aspect

def test_realestate_path_on_other_aspect_keeps_square_pixels(tmp_path):
    _, sc = tiny_scene_views(tmp_path)  # 40x30 (4:3)
    w, h = 64, 36  # a 16:9 video, square pixels, fx = fy = 40 px
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 17.5], [0, 0, 1]])
    cams = [(K, c[1], c[2], w, h) for c in known_cameras(3, seed=3)]
    p = write_realestate(tmp_path, "re", cams, ["0", "33333", "66667"])
    traj = load_trajectory(str(p), sc.views[:2])
    for c in traj.cameras:
        assert (c.width, c.height) == (40, 30)
        assert float(c.K[0, 0]) == pytest.approx(float(c.K[1, 1]))  # square pixels
        assert float(c.K[0, 0]) == pytest.approx(max(40 / 64 * 40, 40 / 36 * 30))  # 33.3: the 16:9 view's middle
        assert float(c.K[0, 2]) == pytest.approx(19.5) and float(c.K[1, 2]) == pytest.approx(14.5)
    assert traj.warnings == [f"camera file {p} is for images of aspect 1.78:1 but the render is 40x30 (1.33:1): its "
                             "intrinsics would make pixels 0.75x wider than tall, so they keep square pixels (focal "
                             "33.33 px for both axes), showing less of the file's view at the sides"]
    same = write_realestate(tmp_path / "same", "re", [(np.array([[30.0, 0, 19.5], [0, 30.0, 14.5], [0, 0, 1]]),
                                                       c[1], c[2], 40, 30) for c in cams], ["0", "1", "2"])
    assert load_trajectory(str(same), sc.views[:2]).warnings == []


# ----------------------------------------------------------------------------- default views, `fadiv views`

def line_scene(tmp_path, n=7):
    """n cameras on a line along x, 0.2 apart, all looking along +z at a textured plane (scene.json)."""
    from conftest import write_tiny_scene

    return write_tiny_scene(tmp_path / "line", width=40, height=30, views=n)


def test_default_views_central_pair_and_trajectory_fit(tmp_path):
    scene = line_scene(tmp_path)
    r = run("render", scene, "-o", f"{tmp_path}/a/", "-n", "2", "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["views"] == ["v2", "v3"] or s["views"] == ["v3", "v4"]
    assert s["views_chosen"].startswith(f"views {', '.join(s['views'])} (indices ")
    assert "the view nearest the middle of the cameras and its nearest neighbour" in s["views_chosen"]
    assert "Note: views" in r.stderr
    # a path near views 5 and 6: that pair
    sc = load_scene(scene)
    c5, c6 = sc.views[5].camera, sc.views[6].camera
    mid = c5.with_pose(c5.R, (c5.t + c6.t) / 2)
    p = tmp_path / "poses.json"
    p.write_text(json.dumps({"kind": "poses", "poses": [{"R": c.R.tolist(), "t": c.t.tolist()} for c in (c5, mid, c6)]}))
    r = run("render", scene, "-t", p, "-o", f"{tmp_path}/b/", "--json")
    assert r.exit_code == 0, r.output
    s = json.loads(r.stdout)
    assert s["views"] == ["v5", "v6"] and "nearest to the trajectory" in s["views_chosen"]
    # named views are used as named
    r = run("render", scene, "-t", p, "-o", f"{tmp_path}/c/", "--inputs", "v0,v1", "--json")
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["views"] == ["v0", "v1"] and json.loads(r.stdout)["views_chosen"] is None


def test_views_command_table_and_json(tmp_path):
    scene = line_scene(tmp_path, n=5)
    r = run("views", scene, "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert [v["name"] for v in d["views"]] == ["v0", "v1", "v2", "v3", "v4"]
    assert d["views"][2]["center"] == pytest.approx([0.4, 0.0, 0.0])
    assert [n["name"] for n in d["views"][2]["neighbours"][:2]] in (["v1", "v3"], ["v3", "v1"])
    assert d["views"][2]["neighbours"][0]["baseline"] == pytest.approx(0.2)
    assert d["median_neighbour_distance"] == pytest.approx(0.2)
    assert d["default_views"] in (["v1", "v2"], ["v2", "v3"])
    r = run("views", scene)
    assert r.exit_code == 0
    assert "v2" in r.stdout and "v1 (0.2)" in r.stdout and "default inputs:" in r.stdout
    r = run("views", tmp_path / "none")
    assert r.exit_code == 1 and r.output.startswith("Error: scene")
    small = line_scene(tmp_path / "small", n=3)
    r = run("views", small)
    assert r.exit_code == 0 and "default inputs: v0, v1 (the first two of the scene's 3 views)" in r.stdout, r.output


# ----------------------------------------------------------------------------- option spellings

def test_option_aliases_and_jpeg(tiny_scene, tmp_path):
    r = run("render", tiny_scene, "-o", f"{tmp_path}/hi/", "-n", "1", "--inputs", "v0,v1", "--format", "jpeg",
            "--jpeg-quality", "100")
    assert r.exit_code == 0, r.output
    r = run("render", tiny_scene, "-o", f"{tmp_path}/lo/", "-n", "1", "--views", "v0,v1", "--format", "jpg",
            "--jpeg-quality", "5")
    assert r.exit_code == 0, r.output
    hi, lo = tmp_path / "hi" / "000000.jpg", tmp_path / "lo" / "000000.jpg"
    assert hi.stat().st_size > 2 * lo.stat().st_size
    r = run("render", tiny_scene, "-o", f"{tmp_path}/x/", "--jpeg-quality", "0")
    assert r.exit_code == 2
    for flag in ("--inputs", "--views"):
        r = run("eval", tiny_scene, flag, "v0,v2", "--targets", "v1", "--json")
        assert r.exit_code == 0, r.output
        assert json.loads(r.stdout)["inputs"] == ["v0", "v2"]


def test_eval_no_undistort(tmp_path):
    cams = known_cameras(3, centred=True)
    m = write_colmap(tmp_path / "s", cams, model="SIMPLE_RADIAL", distortion=[0.3])
    out = []
    for extra in ([], ["--no-undistort"]):
        r = run("eval", m, "--views", "0,2", "--targets", "1", "--near", "3", "--far", "8", "--json", *extra)
        assert r.exit_code == 0, r.output
        out.append(json.loads(r.stdout)["mean"]["psnr"])
        assert "Warning: camera file" in r.stderr and "lens distortion (0.3)" in r.stderr
    assert out[0] != out[1]  # the undistorted photos are other pixels


def test_choose_three_views(tmp_path):
    from fadiv_cli.scenes.choose import choose_views

    sc = load_scene(line_scene(tmp_path, n=7))
    idx, why = choose_views(sc.views, 3)
    assert idx == [2, 3, 4] and why.startswith("views v2, v3, v4 (indices 2, 3, 4) chosen of 7")
    targets = [sc.views[i].camera for i in (0, 1)]
    idx, why = choose_views(sc.views, 3, targets)
    assert idx[:2] == [0, 1] and "nearest to the trajectory" in why


def test_image_read_errors_say_what_to_do(tmp_path, monkeypatch):
    """Reading an image file: a folder, a missing file and an oversized one each get their own advice."""
    from fadiv_cli.errors import ImageError
    from fadiv_cli.scenes import base

    with pytest.raises(ImageError, match=r"is a folder, not an image file: give the path of the image itself$"):
        base.read_image_bytes(tmp_path)
    with pytest.raises(ImageError, match=r"nope.png does not exist: check the path in the pose file$"):
        base.read_image_bytes(tmp_path / "nope.png")
    big = tmp_path / "big.png"
    big.write_bytes(b"\0" * (3 << 20))
    monkeypatch.setattr(base, "MAX_IMAGE_BYTES", 2 << 20)
    with pytest.raises(ImageError, match=r"big.png is larger than 2 MiB: downscale it first$"):
        base.read_image_bytes(big)
