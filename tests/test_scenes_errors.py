"""Bad scene and pose files: each raises a SceneError (or BadOptionError) with the exact message."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from fadiv_cli.errors import BadOptionError, ImageError, SceneError
from fadiv_cli.scenes import load_scene
from scene_writers import known_cameras, write_colmap, write_image, write_llff, write_middlebury, write_realestate, \
    write_scene_json


def message(path, frames=None, error=SceneError) -> str:
    with pytest.raises(error) as e:
        load_scene(path, frames=frames)
    return str(e.value)


@pytest.fixture
def sj(tmp_path):
    """A valid two-view scene.json; returns (path, data) for the test to break."""
    path = write_scene_json(tmp_path, known_cameras(2), names=["a", "b"])
    return path, json.loads(path.read_text())


def rewrite(path, data):
    path.write_text(json.dumps(data))
    return path


def test_missing_path(tmp_path):
    p = tmp_path / "nope"
    assert message(p).startswith(f"scene {p} does not exist: give a scene folder or pose file (scene.json, ")


def test_folder_without_scene(tmp_path):
    assert message(tmp_path).startswith(f"no scene found in folder {tmp_path}: expected scene.json, transforms.json")


def test_unknown_file_type(tmp_path):
    p = write_image(tmp_path / "x.png", 4, 4)
    assert message(p).startswith(f"cannot tell the scene format of {p}: give scene.json")


def test_empty_json(tmp_path):
    p = tmp_path / "scene.json"
    p.write_text("  \n")
    assert message(p) == f"pose file {p} is empty: write the scene as JSON (see the scene.json format)"


def test_truncated_json(sj):
    path, _ = sj
    text = path.read_text()
    path.write_text(text[: len(text) // 2])
    msg = message(path)
    assert msg.startswith(f"pose file {path} is not valid JSON (line 1, column ")
    assert msg.endswith("): fix the file (a truncated file ends early)")


def test_json_without_views_or_frames(tmp_path):
    p = tmp_path / "x.json"
    p.write_text('{"cameras": []}')
    assert message(p) == (f"pose file {p} is neither a fadiv scene.json (a \"views\" list) nor a nerfstudio "
                          "transforms.json (a \"frames\" list)")


def test_camera_path_given_as_scene(tmp_path):
    p = tmp_path / "camera_path.json"
    p.write_text('{"camera_path": []}')
    assert message(p) == f"{p} is a nerfstudio camera path, not a scene: pass it as the trajectory (-t)"


def test_unknown_key(sj):
    path, data = sj
    data["depth-range"] = [1, 2]
    assert message(rewrite(path, data)) == (f"pose file {path}: unknown key 'depth-range': the known keys are "
                                            "depth_range, description, inputs, name, views")


def test_view_missing_K(sj):
    path, data = sj
    del data["views"][1]["K"]
    assert message(rewrite(path, data)) == f"pose file {path}, view 1 has no 'K': every view needs image, K, R and t"


def test_K_wrong_shape(sj):
    path, data = sj
    data["views"][0]["K"] = [[1, 0], [0, 1]]
    assert message(rewrite(path, data)) == (f"pose file {path}, view 'a': K must be a 3x3 list of numbers, "
                                            "got [[1, 0], [0, 1]]")


@pytest.mark.parametrize("field,index,value,what", [("R", (1, 1), math.nan, "R"), ("t", (2,), math.inf, "t"),
                                                    ("K", (0, 2), -math.inf, "K")])
def test_nan_inf_in_pose(tmp_path, field, index, value, what):
    cams = known_cameras(2)
    K, R, t, w, h = cams[1]
    arr = {"K": K, "R": R, "t": t}[field].copy()
    arr[index] = value
    cams[1] = tuple(arr if n == field else x for n, x in zip("KRt", (K, R, t))) + (w, h)
    p = write_middlebury(tmp_path, cams)
    assert message(p) == f"pose file {p}, view 'view1': {what} contains NaN or inf: fix the pose or remove the view"


def test_R_not_rotation(sj):
    path, data = sj
    data["views"][1]["R"] = [[1, 0, 0], [0, 1.1, 0], [0, 0, 1]]
    assert message(rewrite(path, data)) == (f"pose file {path}, view 'b': R is not a rotation (max |R^T R - I| = "
                                            "0.21, must be below 0.001): give an orthonormal world-to-camera rotation")


def test_R_reflection(sj):
    path, data = sj
    data["views"][1]["R"] = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]
    assert message(rewrite(path, data)) == (
        f"pose file {path}, view 'b': R is a reflection (det R = -1), not a rotation: the camera axes must be "
        "right-handed (x right, y down, z forward); flip the sign of one axis in the source")


def test_R_nearly_orthonormal_is_cleaned(sj):
    path, data = sj
    R = np.asarray(data["views"][1]["R"]) + 2e-4
    data["views"][1]["R"] = R.tolist()
    Rl = load_scene(rewrite(path, data)).views[1].camera.R
    assert float((Rl.T @ Rl - torch.eye(3, dtype=torch.float64)).abs().max()) < 1e-12


@pytest.mark.parametrize("fx,fy", [(-50.0, 50.0), (0.0, 50.0), (50.0, -1.0)])
def test_non_positive_focal(sj, fx, fy):
    path, data = sj
    data["views"][0]["K"][0][0] = fx
    data["views"][0]["K"][1][1] = fy
    assert message(rewrite(path, data)) == (f"pose file {path}, view 'a': focal length must be positive, got "
                                            f"fx={fx:g}, fy={fy:g}: fix K (fx = K[0][0] and fy = K[1][1], in pixels)")


def test_singular_K(sj):
    path, data = sj
    data["views"][0]["K"] = [[50, 50, 20], [50, 50, 15], [0, 0, 1]]
    assert message(rewrite(path, data)) == (f"pose file {path}, view 'a': K is singular (det K = 0): give an "
                                            "invertible K, [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")


def test_K_last_row(sj):
    path, data = sj
    data["views"][0]["K"][2] = [0, 0, 2]
    assert message(rewrite(path, data)) == (f"pose file {path}, view 'a': the last row of K must be [0, 0, 1], "
                                            "got [0, 0, 2]: write K as [[fx, s, cx], [0, fy, cy], [0, 0, 1]] in pixels")


def test_duplicate_view_names(sj):
    path, data = sj
    data["views"][1]["name"] = "a"
    assert message(rewrite(path, data)) == (f"pose file {path}: view name 'a' appears 2 times: give every view a "
                                            "unique name")


def test_missing_image(sj):
    path, data = sj
    data["views"][1]["image"] = "gone.png"
    assert message(rewrite(path, data)) == (f"pose file {path}, view 'b': image {path.parent / 'gone.png'} does not "
                                            "exist: fix the 'image' path (relative to scene.json)")


def test_corrupt_image(sj):
    path, data = sj
    (path.parent / "b.png").write_bytes(b"not an image at all")
    msg = message(path, error=ImageError)
    assert msg == f"image {path.parent / 'b.png'} cannot be decoded (corrupt or truncated?): replace the file"


@pytest.mark.parametrize("rng,expected", [
    ([0, 10], "near must be positive, got near=0: give 0 < near < far"),
    ([-1, 10], "near must be positive, got near=-1: give 0 < near < far"),
    ([5, 5], "near (5) must be less than far (5): give 0 < near < far"),
    ([8, 2], "near (8) must be less than far (2): give 0 < near < far"),
])
def test_bad_depth_range(sj, rng, expected):
    path, data = sj
    data["depth_range"] = rng
    assert message(rewrite(path, data)) == f"pose file {path}, depth_range: {expected}"


def test_inputs_unknown_view(sj):
    path, data = sj
    data["inputs"] = ["a", "q"]
    assert message(rewrite(path, data)) == (f"pose file {path}: input 'q' is not one of its views (a, b): "
                                            "fix the 'inputs' list")


def test_stated_size_other_aspect(sj):
    path, data = sj
    data["views"][0].update(width=40, height=40)
    assert message(rewrite(path, data)) == (
        f"pose file {path}, view 'a': image {path.parent / 'a.png'} is 40x30 but the pose file gives its camera for "
        "40x40, a different aspect ratio: use the images the poses were made for, or fix the stated size")


# ----------------------------------------------------------------------------- Middlebury

def test_middlebury_empty(tmp_path):
    p = tmp_path / "cameras.txt"
    p.write_text("\n\n")
    assert message(p) == f"pose file {p} is empty: expected a count line and one line per view"


def test_middlebury_truncated(tmp_path):
    p = write_middlebury(tmp_path, known_cameras(3))
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:3]))
    assert message(p) == (f"pose file {p} is truncated: it announces 3 views but has 2: restore the missing lines "
                          "or fix the count")


def test_middlebury_short_line(tmp_path):
    p = write_middlebury(tmp_path, known_cameras(2))
    lines = p.read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:15])
    p.write_text("\n".join(lines))
    assert message(p) == (f"pose file {p}, view line 2: expected a name and 21 numbers, got 15 fields "
                          "(a truncated line?)")


def test_middlebury_missing_image(tmp_path):
    p = write_middlebury(tmp_path, known_cameras(2))
    (tmp_path / "view1.png").unlink()
    assert message(p) == (f"pose file {p}, view 'view1': image 'view1.png' was not found in {tmp_path} or its "
                          "images/ folder: put the image there or remove its line")


def test_middlebury_image_name_too_long_for_the_file_system(tmp_path):
    p = write_middlebury(tmp_path, known_cameras(2))
    lines = p.read_text().splitlines()
    name = "9" * 5000
    lines[2] = " ".join([name] + lines[2].split()[1:])
    p.write_text("\n".join(lines))
    msg = message(p)
    assert msg.startswith(f"pose file {p}, view '999") and len(msg) < 400
    assert msg.endswith("... cannot be a file here (File name too long): fix the view's name")


def test_middlebury2014_calib_entries_of_the_wrong_kind(tmp_path):
    for i in (0, 1):
        write_image(tmp_path / f"im{i}.png", 40, 30)
    calib = tmp_path / "calib.txt"
    good = "cam0=[52 0 19.5; 0 52 14.5; 0 0 1]\ncam1=[52 0 21.5; 0 52 14.5; 0 0 1]\ndoffs=2\nbaseline=100\n"
    calib.write_text(good.replace("cam0=[52 0 19.5; 0 52 14.5; 0 0 1]", "cam0=52"))
    assert message(calib) == (f"calibration file {calib}: cam0 must be a 3x3 matrix [fx 0 cx; 0 fy cy; 0 0 1], "
                              "got 52.0")
    calib.write_text(good.replace("baseline=100", "baseline=[1 2 3]"))
    assert message(calib) == f"calibration file {calib}: baseline must be a number (millimetres), not a matrix"


def test_numbers_beyond_any_float_are_refused_with_a_message(sj, tmp_path):
    path, data = sj
    data["views"][0]["K"][0][0] = 10 ** 400
    assert message(rewrite(path, data)).startswith(f"pose file {path}, view 'a': K must be a 3x3 list of numbers, got ")
    from fadiv_cli.errors import TrajectoryError
    from fadiv_cli.trajectories import load_trajectory

    scene = load_scene(write_scene_json(tmp_path / "s", known_cameras(2), names=["a", "b"]))
    traj = tmp_path / "t.json"
    traj.write_text('{"kind": "interpolate", "frames": 4, "fps": 1' + "0" * 400 + "}")
    with pytest.raises(TrajectoryError, match=r"t.json: fps is far too large, got an integer of about 400 digits$"):
        load_trajectory(str(traj), scene.views)


def test_middlebury_bad_count(tmp_path):
    p = tmp_path / "cameras.txt"
    p.write_text("two\n")
    assert message(p) == f"pose file {p}: first line must be the number of views, got 'two'"


# ----------------------------------------------------------------------------- LLFF

def test_llff_count_mismatch(tmp_path):
    p = write_llff(tmp_path, known_cameras(3, centred=True))
    (tmp_path / "images_4" / "IMG_0002.png").unlink()
    assert message(p) == (f"pose file {p} has 3 poses but {tmp_path / 'images_4'} holds 2 images: LLFF pairs them "
                          "in sorted order, so the counts must match")


def test_llff_truncated_npy(tmp_path):
    p = write_llff(tmp_path, known_cameras(3, centred=True))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 100])
    assert message(p).startswith(f"pose file {p} cannot be read as a .npy array (")
    assert message(p).endswith("): it may be truncated; copy poses_bounds.npy again")


def test_llff_wrong_shape(tmp_path):
    write_llff(tmp_path, known_cameras(2, centred=True))
    np.save(tmp_path / "poses_bounds.npy", np.zeros((2, 12)))
    p = tmp_path / "poses_bounds.npy"
    assert message(tmp_path) == (f"pose file {p} has shape (2, 12): LLFF poses_bounds.npy is (N, 17) "
                                 "(a 3x5 pose per row, then near and far)")


def test_llff_nan(tmp_path):
    p = write_llff(tmp_path, known_cameras(2, centred=True))
    arr = np.load(p)
    arr[1, 3] = np.nan
    np.save(p, arr)
    assert message(p) == (f"pose file {p}, row 1 (view 'IMG_0001'): the pose contains NaN or inf: fix the pose "
                          "or remove the view")


def test_llff_bad_bounds(tmp_path):
    p = write_llff(tmp_path, known_cameras(2, centred=True), bounds=(-1.0, 10.0))
    assert message(p) == f"pose file {p}, depth_range: near must be positive, got near=-0.9: give 0 < near < far"


# ----------------------------------------------------------------------------- COLMAP

def test_colmap_unknown_and_fisheye_models(tmp_path):
    m = write_colmap(tmp_path, known_cameras(2, centred=True))
    cam = m / "cameras.txt"
    lines = cam.read_text().splitlines()
    lines[1] = "1 WEIRD 40 30 1 2 3"
    cam.write_text("\n".join(lines))
    assert message(m) == (f"camera file {cam}, line 2: unknown camera model 'WEIRD': supported are SIMPLE_PINHOLE, "
                          "PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV")
    lines[1] = "1 OPENCV_FISHEYE 40 30 50 50 20 15 0 0 0 0"
    cam.write_text("\n".join(lines))
    assert message(m) == (f"camera file {cam}, line 2: camera model OPENCV_FISHEYE is a fisheye model, which fadiv "
                          "cannot use: undistort the images with `colmap image_undistorter` and load its output")
    lines[1] = "1 PINHOLE 40 30 50 50 20"
    cam.write_text("\n".join(lines))
    assert message(m) == f"camera file {cam}, line 2: PINHOLE takes 4 parameters, got 3 (a truncated line?)"


def test_colmap_bad_quaternion_and_camera_id(tmp_path):
    m = write_colmap(tmp_path, known_cameras(2, centred=True))
    img = m / "images.txt"
    lines = img.read_text().splitlines()
    tok = lines[1].split()
    lines[1] = " ".join(["1", "2", "0", "0", "0"] + tok[5:])
    img.write_text("\n".join(lines))
    assert message(m) == (f"image file {img}, line 2 (image 'img00.jpg'): the quaternion has norm 2, not 1, so R "
                          "is not a rotation: write a unit quaternion QW QX QY QZ")
    lines[1] = " ".join(tok[:8] + ["9"] + tok[9:])
    img.write_text("\n".join(lines))
    assert message(m) == (f"image file {img}, line 2 (image 'img00.jpg'): camera 9 is not in {m / 'cameras.txt'}: "
                          "fix CAMERA_ID")
    lines[1] = " ".join(tok[:6])
    img.write_text("\n".join(lines))
    assert message(m) == (f"image file {img}, line 2: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got 6 "
                          "fields (a truncated line?)")


def test_colmap_missing_images_txt(tmp_path):
    m = write_colmap(tmp_path, known_cameras(2, centred=True))
    (m / "images.txt").unlink()
    assert message(m / "cameras.txt") == (
        f"{m / 'cameras.txt'} is a COLMAP cameras.txt but {m / 'images.txt'} is missing: export the whole model as "
        "text (colmap model_converter --output_type TXT)")


def test_colmap_missing_image_file(tmp_path):
    m = write_colmap(tmp_path, known_cameras(2, centred=True))
    (tmp_path / "images" / "img01.jpg").unlink()
    msg = message(m)
    assert msg.startswith(f"image file {m / 'images.txt'}, line 4 (image 'img01.jpg'): image img01.jpg was not found in ")
    assert msg.endswith(": put the images there or pass the image folder (--frames)")


def test_colmap_size_other_aspect(tmp_path):
    m = write_colmap(tmp_path, known_cameras(2, centred=True), stated_size=(40, 40))
    img = tmp_path / "images" / "img00.jpg"
    assert message(m) == (f"image file {m / 'images.txt'}, line 2 (image 'img00.jpg'): image {img} is 40x30 but the "
                          "pose file gives its camera for 40x40, a different aspect ratio: use the images the poses "
                          "were made for, or fix the stated size")


# ----------------------------------------------------------------------------- RealEstate10k, nerfstudio, options

def test_realestate_errors(tmp_path):
    p = write_realestate(tmp_path, "seq", known_cameras(2), ["10", "20"])
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:2] + [" ".join(lines[2].split()[:12])]))
    assert message(p) == (f"camera file {p}, line 3: expected 19 numbers (timestamp, fx fy cx cy, 2 unused, 3x4 "
                          "pose), got 12 (a truncated line?)")
    p.write_text(lines[0] + "\n")
    assert message(p) == (f"camera file {p} has no frame lines after the URL: expected one line of 19 numbers per "
                          "frame")
    p.write_text("\n".join(lines))
    (tmp_path / "seq").rename(tmp_path / "other")
    assert message(p) == (f"frames folder {tmp_path / 'seq'} for camera file {p} does not exist: extract the frames "
                          f"as {tmp_path / 'seq'}/<timestamp>.png (or .jpg), or give their folder with --frames")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert message(p, frames=empty) == (f"frames folder {empty} holds none of the 2 frames of {p}: expected files "
                                        "named <timestamp>.png or .jpg, e.g. 10.png")


def test_nerfstudio_missing_image(tmp_path):
    from scene_writers import write_nerfstudio

    p = write_nerfstudio(tmp_path, known_cameras(2, centred=True))
    (tmp_path / "images" / "frame_00001.png").unlink()
    assert message(p) == (f"pose file {p}, frame 1 (images/frame_00001.png): image "
                          f"{tmp_path / 'images/frame_00001.png'} does not exist: fix file_path (relative to "
                          "transforms.json)")


def test_nerfstudio_bad_matrix(tmp_path):
    from scene_writers import write_nerfstudio

    p = write_nerfstudio(tmp_path, known_cameras(2, centred=True))
    data = json.loads(p.read_text())
    data["frames"][0]["transform_matrix"] = [[1, 0, 0], [0, 1, 0]]
    p.write_text(json.dumps(data))
    assert message(p) == (f"pose file {p}, frame 0 (images/frame_00000.png): the camera-to-world matrix must be 4x4 "
                          "(or 3x4) numbers, got [[1, 0, 0], [0, 1, 0]]")


def test_frames_option_for_wrong_format(sj):
    path, _ = sj
    assert message(path, frames=path.parent, error=BadOptionError) == (
        f"--frames applies to RealEstate10k, LLFF and COLMAP scenes, not to scene.json ({path})")


def test_unknown_builtin():
    assert message("skimage:astronaut") == ("unknown built-in scene 'skimage:astronaut': the built-in scenes are "
                                            "skimage:motorcycle")
