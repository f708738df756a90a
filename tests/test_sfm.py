"""`fadiv poses`: photos without poses -> a COLMAP scene every fadiv command reads.

The checks of the photos and the output need no pycolmap; the structure from motion runs (real
photos of ../shared/data with their poses removed) skip when pycolmap (the `sfm` extra) is missing.
"""

from __future__ import annotations

import shutil
import sys

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from fadiv_cli.cli import cli

TEMPLE = ("middlebury_temple_ring", "images")


def run(*args):
    return CliRunner().invoke(cli, [*map(str, args)])


def last_line(r) -> str:
    return r.output.strip().splitlines()[-1]


def needs_pycolmap():
    return pytest.importorskip("pycolmap", reason="pycolmap (the sfm extra: pip install 'fadiv-cli[sfm]') is not "
                                                  "installed")


def photos(shared_data, names, folder=TEMPLE):
    return [shared_data / folder[0] / folder[1] / n for n in names]


def dataset_camera(shared_data, name):
    from fadiv_cli.scenes import load_scene

    sc = load_scene(shared_data / TEMPLE[0])
    return next(v.camera for v in sc.views if v.name == name)


def relative(c1, c2):
    """(rotation angle in degrees, unit translation direction) of camera 2 relative to camera 1."""
    R1, R2 = c1.R.numpy(), c2.R.numpy()
    R = R2 @ R1.T
    t = c2.t.numpy() - R @ c1.t.numpy()
    return np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))), t / np.linalg.norm(t), R


def test_missing_pycolmap_is_one_line_naming_the_extra(tmp_path, monkeypatch):
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"p{i}.png"), np.zeros((20, 30, 3), np.uint8))
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    r = run("poses", tmp_path, "-o", tmp_path / "scene")
    assert r.exit_code == 1
    assert last_line(r) == "Error: `fadiv poses` needs pycolmap, which is not installed: pip install 'fadiv-cli[sfm]'"
    assert not (tmp_path / "scene").exists()


def test_photo_checks_come_first(tmp_path):
    a, b = tmp_path / "a.png", tmp_path / "b.png"
    cv2.imwrite(str(a), np.zeros((20, 30, 3), np.uint8))
    r = run("poses", a, "-o", tmp_path / "s")
    assert r.exit_code == 1 and last_line(r) == ("Error: 1 photo given: structure from motion needs at least 2 photos "
                                                 "of the scene, taken from different places")
    cv2.imwrite(str(b), np.zeros((21, 30, 3), np.uint8))
    r = run("poses", a, b, "-o", tmp_path / "s")
    assert last_line(r) == ("Error: photos of different cameras: a.png is 30x20 but b.png is 30x21: fadiv poses shares "
                            "one camera between all photos: give photos of one camera at one size")
    r = run("poses", a, tmp_path / "nope.png", "-o", tmp_path / "s")
    assert last_line(r) == f"Error: photo {tmp_path / 'nope.png'} does not exist: give photo files or a folder of photos"
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "x").write_text("x")
    cv2.imwrite(str(b), np.zeros((20, 30, 3), np.uint8))
    r = run("poses", a, b, "-o", tmp_path / "s")
    assert last_line(r) == (f"Error: scene folder {tmp_path / 's'} already exists and is not empty: pass --overwrite "
                            "to replace it, or choose another -o")


def test_render_of_a_photo_folder_says_to_run_poses(tmp_path):
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"p{i}.jpg"), np.zeros((20, 30, 3), np.uint8))
    r = run("render", tmp_path, "-o", tmp_path / "v.mp4")
    assert r.exit_code == 1
    assert last_line(r).endswith(f"it holds 3 photo(s) without poses: estimate them with `fadiv poses {tmp_path} -o "
                                 "SCENE` (pip install 'fadiv-cli[sfm]'), then render SCENE")


def test_three_photos_pose_like_the_dataset_and_render(shared_data, tmp_path):
    needs_pycolmap()
    from fadiv_cli.scenes import load_scene

    scene = tmp_path / "scene"
    names = ["templeR0016.png", "templeR0017.png", "templeR0018.png"]
    r = run("poses", *photos(shared_data, names), "-o", scene, "--json")
    assert r.exit_code == 0, r.output
    import json

    res = json.loads(r.stdout)
    assert res["registered"] == names and res["reprojection_error"] < 1.0 and res["points"] > 100
    assert "photos registered: 3 of 3" in r.stderr and "units arbitrary" in " ".join(r.stderr.split())
    sc = load_scene(scene)
    assert sc.format == "colmap" and sc.depth_range is not None and len(sc.views) == 3
    assert all(v.image_path.parent == scene / "images" for v in sc.views)
    est = relative(sc.views[0].camera, sc.views[2].camera)
    ref = relative(dataset_camera(shared_data, "templeR0016"), dataset_camera(shared_data, "templeR0018"))
    assert abs(est[0] - ref[0]) < 0.5  # the rotation between the outer photos, degrees
    assert np.degrees(np.arccos(np.clip(est[1] @ ref[1], -1, 1))) < 3  # and the direction of the motion
    assert abs(res["focal"] - 1520.4) / 1520.4 < 0.05  # the dataset's focal, found from a prior of 768
    r = run("render", scene, "--views", "templeR0016,templeR0018", "-n", "2", "-o", f"{tmp_path}/f/", "--scale",
            "0.25")
    assert r.exit_code == 0, r.output


def test_two_photos_take_the_two_view_path(shared_data, tmp_path):
    needs_pycolmap()
    from fadiv_cli.scenes import load_scene

    scene = tmp_path / "scene"
    r = run("poses", *photos(shared_data, ["templeR0016.png", "templeR0018.png"]), "-o", scene, "--focal", "1520",
            "--json")
    assert r.exit_code == 0, r.output
    import json

    res = json.loads(r.stdout)
    assert res["method"] == "two-view" and res["focal"] == 1520 and res["focal_source"] == "--focal"
    sc = load_scene(scene)
    assert len(sc.views) == 2 and sc.depth_range is not None
    est = relative(sc.views[0].camera, sc.views[1].camera)
    ref = relative(dataset_camera(shared_data, "templeR0016"), dataset_camera(shared_data, "templeR0018"))
    assert abs(est[0] - ref[0]) < 1.0
    assert np.degrees(np.arccos(np.clip(est[1] @ ref[1], -1, 1))) < 5


def test_unmatched_photo_is_refused_by_name(shared_data, tmp_path):
    needs_pycolmap()
    src = photos(shared_data, ["templeR0016.png", "templeR0018.png"])
    folder = tmp_path / "in"
    folder.mkdir()
    for p in src:
        shutil.copy(p, folder / p.name)
    noise = (np.random.default_rng(0).random((480, 640, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(folder / "zz_noise.png"), noise)
    r = run("poses", folder, "-o", tmp_path / "scene")
    assert r.exit_code == 1
    assert last_line(r).startswith("Error: too few matches: zz_noise.png (")
    assert "leave it out" in last_line(r)
    assert not (tmp_path / "scene").exists() and not list(tmp_path.glob(".scene*"))


def exif_photo(path, model="EOS 5D", focal_35mm=36):
    from PIL import Image

    ex = Image.Exif()
    ex[0x010F], ex[0x0110] = "Canon", model
    ex.get_ifd(0x8769)[0xA405] = focal_35mm
    Image.fromarray(np.zeros((30, 40, 3), np.uint8)).save(path, exif=ex)
    return path


def test_exif_gives_the_focal_prior_and_tells_cameras_apart(tmp_path):
    from fadiv_cli.sfm import check_photos

    a, b = exif_photo(tmp_path / "a.jpg"), exif_photo(tmp_path / "b.jpg")
    assert check_photos([a, b]) == (40, 30, 40.0, "EXIF")  # 36 mm equivalent: f = 36 / 36 x the longer side
    exif_photo(b, focal_35mm=72)
    r = run("poses", a, b, "-o", tmp_path / "s")
    assert last_line(r) == ("Error: the photos were taken at different focal lengths (EXIF: 40, 80 px): fadiv poses "
                            "shares one camera: give photos taken at one zoom")
    exif_photo(b, model="EOS 6D")
    r = run("poses", a, b, "-o", tmp_path / "s")
    assert last_line(r) == ("Error: photos of different cameras: the EXIF names Canon EOS 5D and Canon EOS 6D: give "
                            "the photos of one camera")


def test_photos_that_share_nothing_are_refused(shared_data, tmp_path):
    needs_pycolmap()
    noise = (np.random.default_rng(0).random((480, 640, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "noise.png"), noise)
    r = run("poses", photos(shared_data, ["templeR0016.png"])[0], tmp_path / "noise.png", "-o", tmp_path / "scene",
            "--json")
    assert r.exit_code == 1 and r.stdout == ""
    assert last_line(r).startswith("Error: too few matches: no two of the 2 photos share 15 verified feature matches")
    assert not (tmp_path / "scene").exists()
