"""Scene loaders: every format written from known cameras and loaded back, the real scenes in
../shared/data, cross-checks between loaders, image handling, and view selection."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from fadiv_cli.errors import BadOptionError, SceneError
from fadiv_cli.scenes import load_scene, select_views
from fadiv_cli.scenes.base import load_image
from scene_writers import (known_cameras, known_points, project, write_colmap, write_image, write_llff,
                           write_middlebury, write_nerfstudio, write_realestate, write_scene_json)

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def shared(name: str) -> Path:
    p = SHARED / name
    if not p.exists():
        pytest.skip(f"{p} is not present")
    return p


def assert_same_cameras(scene, cams, atol=1e-9):
    """Loaded cameras equal the known ones, and project known points to the same pixels."""
    X = known_points()
    assert len(scene.views) == len(cams)
    for v, (K, R, t, w, h) in zip(scene.views, cams):
        c = v.camera
        assert (c.width, c.height) == (w, h)
        np.testing.assert_allclose(c.K.numpy(), K, atol=atol)
        np.testing.assert_allclose(c.R.numpy(), R, atol=atol)
        np.testing.assert_allclose(c.t.numpy(), t, atol=atol)
        np.testing.assert_allclose(c.project(torch.from_numpy(X)).numpy(), project(K, R, t, X), atol=1e-6)


# ----------------------------------------------------------------------------- each format from known cameras

def test_scene_json_round_trip(tmp_path):
    cams = known_cameras()
    path = write_scene_json(tmp_path, cams, names=["a", "b", "c"], depth_range=(1.5, 20), inputs=["c", "a"])
    for p in (path, tmp_path):
        sc = load_scene(p)
        assert sc.format == "scene.json" and sc.names == ["a", "b", "c"]
        assert sc.depth_range == (1.5, 20.0) and sc.inputs == ["c", "a"] and sc.warnings == []
        assert_same_cameras(sc, cams)


def test_scene_json_stated_size_rescales_K(tmp_path):
    cams = known_cameras()
    path = write_scene_json(tmp_path, cams)
    data = json.loads(path.read_text())
    K0 = np.asarray(data["views"][0]["K"])
    # state K for an image twice as large: our convention maps x -> 2 (x + 0.5) - 0.5
    K2 = K0.copy()
    K2[:2, :2] *= 2
    K2[0, 2] = 2 * (K0[0, 2] + 0.5) - 0.5
    K2[1, 2] = 2 * (K0[1, 2] + 0.5) - 0.5
    data["views"][0].update(K=K2.tolist(), width=80, height=60)
    path.write_text(json.dumps(data))
    assert_same_cameras(load_scene(path), cams)


def test_middlebury_round_trip(tmp_path):
    cams = known_cameras(4)
    sc = load_scene(write_middlebury(tmp_path, cams))
    assert sc.format == "middlebury" and sc.names == ["view0", "view1", "view2", "view3"]
    assert sc.depth_range is None
    assert_same_cameras(sc, cams)


@pytest.mark.parametrize("name", ["cameras_pseudo.txt", "scene_par.txt"])
def test_middlebury_other_file_names_found_from_folder(tmp_path, name):
    cams = known_cameras(2)
    write_middlebury(tmp_path, cams, file_name=name)
    assert_same_cameras(load_scene(tmp_path), cams)


def test_colmap_pinhole_origin_is_corner(tmp_path):
    """A camera whose principal point is the image centre: COLMAP writes cx = W / 2 (corner origin),
    ours is (W - 1) / 2."""
    cams = known_cameras(centred=True)
    model = write_colmap(tmp_path, cams, model="PINHOLE")
    assert model.joinpath("cameras.txt").read_text().split("\n")[1].split()[6] == "20.0"  # cx = W / 2 = 20
    for p in (tmp_path, model, model / "images.txt", model / "cameras.txt"):
        sc = load_scene(p)
        assert sc.format == "colmap" and sc.names == ["img00", "img01", "img02"]
        assert sc.views[0].camera.K[0, 2].item() == pytest.approx(19.5)
        assert sc.warnings == []
        assert_same_cameras(sc, cams)


@pytest.mark.parametrize("model", ["SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"])
def test_colmap_models(tmp_path, model):
    cams = known_cameras(centred=True)
    sc = load_scene(write_colmap(tmp_path, cams, model=model))
    assert_same_cameras(sc, cams)
    assert sc.warnings == []  # zero distortion: nothing ignored


def test_colmap_distortion_is_ignored_with_a_warning(tmp_path):
    cams = known_cameras(2, centred=True)
    model = write_colmap(tmp_path, cams, model="SIMPLE_RADIAL", distortion=[0.0198])
    sc = load_scene(model)
    assert_same_cameras(sc, cams)
    assert len(sc.warnings) == 2
    assert sc.warnings[0] == (
        f"camera file {model / 'cameras.txt'}: camera 1 is SIMPLE_RADIAL with lens distortion (0.0198), which is "
        "ignored: expect errors of up to 0.11 px near the image corners at 40x30 (undistort with "
        "`colmap image_undistorter` for exact geometry)")


def test_colmap_stated_size_rescaled_to_images(tmp_path):
    cams = known_cameras(centred=False)
    sc = load_scene(write_colmap(tmp_path, cams, stated_size=(160, 120)))
    assert_same_cameras(sc, cams)


def test_colmap_depth_range_from_points(tmp_path):
    cams = known_cameras()
    X = known_points(200)
    sc = load_scene(write_colmap(tmp_path, cams, points=X))
    z = np.concatenate([(X @ R[2] + t[2]) for _, R, t, _, _ in cams])
    lo, hi = np.percentile(z, [1, 99])
    assert sc.depth_range == pytest.approx((0.9 * lo, 1.1 * hi))


def test_llff_conversion_and_rescale(tmp_path):
    """LLFF [down, right, backwards] camera-to-world with hwf at 4x the image size; images_4 found,
    K rescaled; the principal point is the image centre, (W - 1) / 2 in our convention."""
    cams = known_cameras(centred=True)
    sc = load_scene(write_llff(tmp_path, cams, factor=4))
    assert sc.format == "llff" and sc.names == ["IMG_0000", "IMG_0001", "IMG_0002"]
    assert sc.views[0].camera.K[0, 2].item() == pytest.approx(19.5)
    assert_same_cameras(sc, cams)
    assert sc.depth_range == pytest.approx((0.9 * 2.0, 1.1 * 10.0))


def test_llff_prefers_smallest_images_folder_and_frames_override(tmp_path):
    cams = known_cameras(centred=True)
    write_llff(tmp_path, cams, factor=4)
    for i, (_, _, _, w, h) in enumerate(cams):
        write_image(tmp_path / "images" / f"IMG_{i:04d}.png", 4 * w, 4 * h)
    assert load_scene(tmp_path).views[0].camera.width == 40  # images_4 is smaller than images
    big = load_scene(tmp_path, frames=tmp_path / "images")
    assert big.views[0].camera.width == 160
    for v, (_, R, t, _, _) in zip(big.views, cams):
        np.testing.assert_allclose(v.camera.R.numpy(), R, atol=1e-9)
        np.testing.assert_allclose(v.camera.t.numpy(), t, atol=1e-9)
    K = big.views[0].camera.K
    assert K[0, 0].item() == pytest.approx(4 * 52.0) and K[0, 2].item() == pytest.approx(79.5)


def test_realestate_normalised_corner_origin(tmp_path):
    """RealEstate10k intrinsics normalised with the origin at the image corner: cx = 0.5 is the centre."""
    cams = known_cameras()
    ts = ["33366667", "66733333", "100100000"]
    path = write_realestate(tmp_path, "seq1", cams, ts)
    sc = load_scene(path)
    assert sc.format == "realestate10k" and sc.names == ts
    assert_same_cameras(sc, cams)
    # frames given elsewhere
    moved = tmp_path / "elsewhere"
    (tmp_path / "seq1").rename(moved)
    assert_same_cameras(load_scene(path, frames=moved), cams)


def test_realestate_centre_is_half(tmp_path):
    cams = known_cameras(1, centred=True)
    path = write_realestate(tmp_path, "seq", cams, ["0"])
    assert path.read_text().split("\n")[1].split()[3:5] == ["0.5", "0.5"]
    assert load_scene(path).views[0].camera.K[0, 2].item() == pytest.approx(19.5)


def test_realestate_missing_frames_skipped_with_warning(tmp_path):
    cams = known_cameras()
    path = write_realestate(tmp_path, "seq", cams, ["1", "2", "3"])
    (tmp_path / "seq" / "2.png").unlink()
    sc = load_scene(path)
    assert sc.names == ["1", "3"]
    assert sc.warnings == [f"camera file {path}: 1 of 3 frames have no image in {tmp_path / 'seq'} and were "
                           "skipped (first: 2)"]


@pytest.mark.parametrize("per_frame", [False, True])
def test_nerfstudio_opengl_and_half_pixel(tmp_path, per_frame):
    cams = known_cameras(centred=not per_frame)  # global intrinsics need one shared K
    path = write_nerfstudio(tmp_path, cams, per_frame=per_frame)
    sc = load_scene(tmp_path)
    assert sc.format == "nerfstudio" and sc.names == ["frame_00000", "frame_00001", "frame_00002"]
    assert_same_cameras(sc, cams)
    assert load_scene(path).names == sc.names


def test_nerfstudio_stated_size_rescaled(tmp_path):
    cams = known_cameras(centred=True)
    sc = load_scene(write_nerfstudio(tmp_path, cams, stated_size=(80, 60)))
    assert_same_cameras(sc, cams)


def test_nerfstudio_camera_angle_x(tmp_path):
    """NeRF-synthetic style: camera_angle_x, no extension on file_path, centred principal point."""
    cams = known_cameras(2, centred=True)
    path = write_nerfstudio(tmp_path, cams)
    data = json.loads(path.read_text())
    for k in ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_model"):
        data.pop(k)
    data["camera_angle_x"] = 2 * np.arctan(0.5 * 40 / 52.0)
    for fr in data["frames"]:
        fr["file_path"] = fr["file_path"][:-4]
    path.write_text(json.dumps(data))
    assert_same_cameras(load_scene(path), cams)


# ----------------------------------------------------------------------------- built-in scene

def test_skimage_motorcycle_matches_ground_truth_disparity():
    """A left pixel at GT disparity d, back-projected to depth f b / (d + dx), lands in the right
    view at x - d on the same row: the calibration, baseline sign and cx offset are right."""
    pytest.importorskip("skimage")
    import skimage

    sc = load_scene("skimage:motorcycle")
    assert sc.names == ["left", "right"] and sc.format == "skimage"
    L, Rc = sc.views[0].camera, sc.views[1].camera
    assert (L.width, L.height) == (741, 500) and sc.views[0].image().shape == (3, 500, 741)
    assert L.K[0, 2].item() == pytest.approx(311.193 - 0.375) and Rc.K[0, 2].item() == pytest.approx(311.193 - 0.375 + 31.086)
    disp = np.load(Path(skimage.__file__).parent / "data" / "motorcycle_disp.npz")["arr_0"]
    ys, xs = np.nonzero(np.isfinite(disp))
    sel = np.arange(0, len(xs), 97)
    x, y, d = xs[sel].astype(float), ys[sel].astype(float), disp[ys[sel], xs[sel]].astype(float)
    Z = 994.978 * 0.193001 / (d + 31.086)
    Kinv = torch.linalg.inv(L.K).numpy()
    X = (Kinv @ np.stack([x, y, np.ones_like(x)])) * Z  # left camera = world
    uv = Rc.project(torch.from_numpy(X.T)).numpy()
    np.testing.assert_allclose(uv[:, 0], x - d, atol=1e-6)
    np.testing.assert_allclose(uv[:, 1], y, atol=1e-6)
    near, far = sc.depth_range
    assert near < Z.min() and far > Z.max() and 1.5 < near < 2.1 and 5.0 < far < 6.0


# ----------------------------------------------------------------------------- real scenes in ../shared/data

def test_shared_fern_llff_matches_cameras_txt():
    """fern: poses_bounds.npy (LLFF loader) and cameras.txt (converted by the data's README with
    cx = W / 2) give the same R, t and focal; cx, cy differ by exactly the half pixel the README
    mentions (our loader puts the principal point at (W - 1) / 2 = 251.5)."""
    fern = shared("llff_fern")
    a = load_scene(fern / "poses_bounds.npy")
    b = load_scene(fern / "cameras.txt")
    assert a.format == "llff" and b.format == "middlebury"
    assert a.names == b.names and len(a.names) == 20
    for va, vb in zip(a.views, b.views):
        ca, cb = va.camera, vb.camera
        assert (ca.width, ca.height) == (cb.width, cb.height) == (504, 378)
        np.testing.assert_allclose(ca.R.numpy(), cb.R.numpy(), atol=1e-9)
        np.testing.assert_allclose(ca.t.numpy(), cb.t.numpy(), atol=1e-9)
        np.testing.assert_allclose(ca.K[:2, :2].numpy(), cb.K[:2, :2].numpy(), atol=1e-9)
        np.testing.assert_allclose(ca.K[:2, 2].numpy(), [251.5, 188.5], atol=1e-9)
        np.testing.assert_allclose((cb.K[:2, 2] - ca.K[:2, 2]).numpy(), [0.5, 0.5], atol=1e-9)
    assert a.depth_range == pytest.approx((0.9 * 16.99, 1.1 * 80.0), rel=0.01)
    assert load_scene(fern).format == "llff"


def read_colmap_cameras_bin(path: Path):
    """COLMAP cameras.bin: uint64 count, then per camera int32 id, int32 model, uint64 w, h, doubles."""
    nparams = {0: 3, 1: 4, 2: 4, 3: 5, 4: 8}
    names = {0: "SIMPLE_PINHOLE", 1: "PINHOLE", 2: "SIMPLE_RADIAL", 3: "RADIAL", 4: "OPENCV"}
    data = path.read_bytes()
    (n,) = struct.unpack_from("<Q", data, 0)
    off, out = 8, []
    for _ in range(n):
        cid, model, w, h = struct.unpack_from("<iiQQ", data, off)
        off += 24
        params = struct.unpack_from(f"<{nparams[model]}d", data, off)
        off += 8 * nparams[model]
        out.append((cid, names[model], w, h, params))
    return out


def test_shared_fern_colmap_model_agrees_with_llff(tmp_path):
    """fern's own COLMAP camera (cameras.bin, 4032x3024, corner origin) with the LLFF poses written as
    a COLMAP text model: the COLMAP loader (cx - 0.5, rescale to images_8) gives exactly the K the LLFF
    loader assumes (principal point at the image centre), and a distortion warning."""
    fern = shared("llff_fern")
    (cid, model, w, h, params), = read_colmap_cameras_bin(fern / "colmap_cameras.bin")
    assert (model, w, h) == ("SIMPLE_RADIAL", 4032, 3024)
    llff = load_scene(fern)
    mdir = tmp_path / "model"
    mdir.mkdir()
    (mdir / "cameras.txt").write_text(f"{cid} {model} {w} {h} " + " ".join(repr(p) for p in params) + "\n")
    from scene_writers import rotation_to_quaternion_wxyz

    lines = []
    for i, v in enumerate(llff.views):
        q = rotation_to_quaternion_wxyz(v.camera.R.numpy())
        lines += [f"{i + 1} " + " ".join(repr(float(x)) for x in list(q) + v.camera.t.tolist()) + f" {cid} {v.image_path.name}", ""]
    (mdir / "images.txt").write_text("\n".join(lines))
    col = load_scene(mdir, frames=fern / "images_8")
    assert col.names == llff.names
    for a, b in zip(col.views, llff.views):
        np.testing.assert_allclose(a.camera.K.numpy(), b.camera.K.numpy(), atol=1e-9)
        np.testing.assert_allclose(a.camera.R.numpy(), b.camera.R.numpy(), atol=1e-9)
        np.testing.assert_allclose(a.camera.t.numpy(), b.camera.t.numpy(), atol=1e-9)
    assert len(col.warnings) == 1 and "SIMPLE_RADIAL with lens distortion (0.0198)" in col.warnings[0]


def test_shared_temple_ring():
    sc = load_scene(shared("middlebury_temple_ring"))
    assert sc.format == "middlebury" and len(sc.views) == 19 and sc.names[0] == "templeR0013"
    c = sc.views[0].camera
    assert (c.width, c.height) == (640, 480) and c.K[0, 0].item() == pytest.approx(1520.4)
    # the full ring file lists the same cameras for these views (and 28 more without images here)
    par = [ln.split() for ln in (sc.source.parent / "templeR_par.txt").read_text().splitlines()[1:]]
    rows = {r[0]: [float(x) for x in r[1:]] for r in par if r}
    for v in sc.views:
        nums = rows[v.name + ".png"]
        np.testing.assert_allclose(v.camera.R.numpy().ravel(), nums[9:18], atol=1e-6)
        np.testing.assert_allclose(v.camera.t.numpy(), nums[18:21], atol=1e-9)


@pytest.mark.parametrize("folder,n,size,step", [("middlebury2003_cones", 3, (450, 375), 2.0),
                                                ("tsukuba_row3", 5, (384, 288), 1.0)])
def test_shared_rectified_pseudo(folder, n, size, step):
    sc = load_scene(shared(folder))
    assert sc.format == "middlebury" and len(sc.views) == n
    for i, v in enumerate(sc.views):
        assert (v.camera.width, v.camera.height) == size
        assert v.camera.R.equal(torch.eye(3, dtype=torch.float64))
        assert v.camera.center[0].item() == pytest.approx(step * (i + 1))


def read_pfm(path: Path) -> np.ndarray:
    with open(path, "rb") as f:
        assert f.readline().strip() == b"Pf"
        w, h = map(int, f.readline().split())
        scale = float(f.readline())
        data = np.fromfile(f, dtype="<f4" if scale < 0 else ">f4").reshape(h, w)
    return data[::-1]  # stored bottom-to-top


def test_shared_motorcycle_calib_matches_ground_truth():
    folder = shared("stereo_middeval3_motorcycle")
    sc = load_scene(folder)
    assert sc.format == "middlebury2014" and sc.names == ["im0", "im1"]
    L, Rc = sc.views[0].camera, sc.views[1].camera
    assert Rc.center[0].item() == pytest.approx(0.193001)
    disp = read_pfm(folder / "disp0GT.pfm")
    ys, xs = np.nonzero(np.isfinite(disp))
    sel = np.arange(0, len(xs), 101)
    x, y, d = xs[sel].astype(float), ys[sel].astype(float), disp[ys[sel], xs[sel]].astype(float)
    Z = 999.421 * 0.193001 / (d + 32.778)
    X = (torch.linalg.inv(L.K).numpy() @ np.stack([x, y, np.ones_like(x)])) * Z
    uv = Rc.project(torch.from_numpy(X.T)).numpy()
    np.testing.assert_allclose(uv[:, 0], x - d, atol=1e-6)
    near, far = sc.depth_range
    assert near < Z.min() and far > Z.max()


# ----------------------------------------------------------------------------- images

def test_load_image_gray_rgba_16bit(tmp_path):
    g = write_image(tmp_path / "g.png", 8, 6, channels=1)
    a = write_image(tmp_path / "a.png", 8, 6, channels=4)
    s = write_image(tmp_path / "s.png", 8, 6, channels=3, dtype=np.uint16)
    ig, ia, is16 = load_image(g), load_image(a), load_image(s)
    raw_g = cv2.imread(str(g), cv2.IMREAD_UNCHANGED)
    raw_a = cv2.imread(str(a), cv2.IMREAD_UNCHANGED)
    raw_s = cv2.imread(str(s), cv2.IMREAD_UNCHANGED)
    for img in (ig, ia, is16):
        assert img.shape == (3, 6, 8) and img.dtype == torch.float32
    for c in range(3):
        np.testing.assert_allclose(ig[c].numpy(), raw_g / 255.0, atol=1e-6)
    np.testing.assert_allclose(ia.permute(1, 2, 0).numpy(), raw_a[..., 2::-1] / 255.0, atol=1e-6)  # BGRA -> RGB
    np.testing.assert_allclose(is16.permute(1, 2, 0).numpy(), raw_s[..., ::-1] / 65535.0, atol=1e-6)
    assert load_image(s, size=(4, 3)).shape == (3, 3, 4)


def test_views_of_different_sizes_brought_to_one(tmp_path):
    cams = known_cameras(3)
    path = write_scene_json(tmp_path, cams)
    write_image(tmp_path / "v1.png", 80, 60, seed=5, channels=1)  # twice the size, grayscale
    write_image(tmp_path / "v2.png", 40, 30, seed=6, channels=4)  # RGBA
    data = json.loads(path.read_text())
    K = np.asarray(data["views"][1]["K"])
    K[:2] *= 2
    K[0, 2], K[1, 2] = 2 * (cams[1][0][0, 2] + 0.5) - 0.5, 2 * (cams[1][0][1, 2] + 0.5) - 0.5
    K[2] = [0, 0, 1]
    data["views"][1]["K"] = K.tolist()  # K of the larger image
    path.write_text(json.dumps(data))
    sc = load_scene(path)
    assert_same_cameras(sc, cams)
    assert sc.warnings == [f"pose file {path}: views of different sizes; resized v1 (80x60) to 40x30 with K scaled"]
    assert all(v.image().shape == (3, 30, 40) for v in sc.views)


def test_jpeg_16bit_and_truncated_detection(tmp_path):
    from fadiv_cli.errors import ImageError

    p = write_image(tmp_path / "x.png", 16, 12)
    data = p.read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageError) as e:
        load_image(tmp_path / "cut.png")
    assert str(e.value) == (f"image {tmp_path / 'cut.png'} is truncated (the PNG has no IEND chunk): "
                            "copy or export the file again")
    j = tmp_path / "x.jpg"
    cv2.imwrite(str(j), cv2.imread(str(p)))
    assert load_image(j).shape == (3, 12, 16)
    jd = j.read_bytes()
    (tmp_path / "cut.jpg").write_bytes(jd[: len(jd) - 40])
    with pytest.raises(ImageError, match="the JPEG has no end marker"):
        load_image(tmp_path / "cut.jpg")


# ----------------------------------------------------------------------------- view selection

@pytest.fixture
def abc_scene(tmp_path):
    return load_scene(write_scene_json(tmp_path, known_cameras(3), names=["a", "b", "c"]))


def test_select_views_by_name_index_and_file(abc_scene):
    assert [v.name for v in select_views(abc_scene, "c,a", 2)] == ["c", "a"]
    assert [v.name for v in select_views(abc_scene, "2, 0,1", 3)] == ["c", "a", "b"]
    assert [v.name for v in select_views(abc_scene, "b.png,0", 2)] == ["b", "a"]
    assert [v.name for v in select_views(abc_scene, None, 2)] == ["a", "b"]
    assert [v.name for v in select_views(abc_scene, "a,b,c", 0)] == ["a", "b", "c"]


def test_select_views_names_before_indices(tmp_path):
    sc = load_scene(write_scene_json(tmp_path, known_cameras(3), names=["1", "0", "x"]))
    assert [v.name for v in select_views(sc, "0,1", 2)] == ["0", "1"]
    assert [v.name for v in select_views(sc, "2,0", 2)] == ["x", "0"]


def test_select_views_uses_inputs(tmp_path):
    sc = load_scene(write_scene_json(tmp_path, known_cameras(3), names=["a", "b", "c"], inputs=["c", "b"]))
    assert [v.name for v in select_views(sc, None, 2)] == ["c", "b"]
    with pytest.raises(BadOptionError) as e:
        select_views(sc, None, 3)
    assert str(e.value) == (f"the 'inputs' of {sc.source}: 2 view(s) given but the model takes 3: "
                            "give exactly 3, e.g. --views 0,1,2")


def test_select_views_errors(abc_scene):
    src = abc_scene.source
    with pytest.raises(SceneError) as e:
        select_views(abc_scene, "a,zz", 2)
    assert str(e.value) == f"--views a,zz: view 'zz' is not in scene {src}: the views are a, b, c (or 0-based indices 0-2)"
    with pytest.raises(SceneError) as e:
        select_views(abc_scene, "0,7", 2)
    assert str(e.value) == f"--views 0,7: view index 7 is out of range: scene {src} has 3 views (indices 0-2)"
    with pytest.raises(BadOptionError) as e:
        select_views(abc_scene, "a,0", 2)
    assert str(e.value) == "--views a,0: view 'a' is given twice ('a' and '0'): pick distinct views"
    with pytest.raises(BadOptionError) as e:
        select_views(abc_scene, "a,b,c", 2)
    assert str(e.value) == "--views a,b,c: 3 view(s) given but the model takes 2: give exactly 2, e.g. --views 0,1"
    with pytest.raises(BadOptionError) as e:
        select_views(abc_scene, "a,,b", 2)
    assert str(e.value) == ("--views 'a,,b' has an empty entry: give view names or 0-based indices separated by "
                            "commas, e.g. --views 0,1")
    with pytest.raises(BadOptionError) as e:
        select_views(abc_scene, "a", 0)
    assert str(e.value) == "--views a: 1 view given, at least 2 are needed: e.g. --views 0,1"


def test_select_views_zero_baseline(tmp_path):
    cams = known_cameras(2)
    cams[1] = (cams[1][0], cams[0][1], cams[0][2], 40, 30)
    sc = load_scene(write_scene_json(tmp_path, cams, names=["a", "b"]))
    with pytest.raises(SceneError) as e:
        select_views(sc, "a,b", 2)
    assert str(e.value) == ("--views a,b: views 'a' and 'b' are at the same position (zero baseline), so depth "
                            "cannot be seen: pick views taken from different places")


def test_one_view_rule_names_files_stems_and_indices(tmp_path):
    """`resolve_view`, the rule of --views, --inputs and --targets: name, image file, name without its
    image extension (either side), then 0-based index."""
    from fadiv_cli.scenes import resolve_view

    sc = load_scene(write_scene_json(tmp_path / "s", known_cameras(3), names=["im0.png", "im1.png", "2"]))
    assert resolve_view(sc, "im1.png", "target").name == "im1.png"  # the name
    assert resolve_view(sc, "im1.png.png", "target").name == "im1.png"  # its image file
    assert resolve_view(sc, " im0 ", "target").name == "im0.png"  # without the extension
    assert resolve_view(sc, "2", "target").name == "2"  # a name wins over an index
    assert resolve_view(sc, "1", "target").name == "im1.png"
    assert [v.name for v in select_views(sc, "im0,1", 2)] == ["im0.png", "im1.png"]
    with pytest.raises(SceneError) as e:
        resolve_view(sc, "9", "--views 0,9:")
    assert str(e.value) == f"--views 0,9: view index 9 is out of range: scene {sc.source} has 3 views (indices 0-2)"
    with pytest.raises(SceneError) as e:
        resolve_view(sc, "im7", "target")
    assert str(e.value) == (f"target view 'im7' is not in scene {sc.source}: the views are im0.png, im1.png, 2 "
                            "(or 0-based indices 0-2)")
