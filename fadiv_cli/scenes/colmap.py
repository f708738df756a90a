"""COLMAP text model: `cameras.txt` + `images.txt` (+ optional `points3D.txt`).

Source format:
    cameras.txt  CAMERA_ID MODEL WIDTH HEIGHT PARAMS...
    images.txt   IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, then a line of 2D points (may be empty)
    points3D.txt POINT3D_ID X Y Z R G B ERROR TRACK...
Source convention: R (from the unit quaternion QW, QX, QY, QZ) and t map world to camera, OpenCV
axes: as ours. COLMAP's pixel origin is the top-left corner of the image, so the centre of the
top-left pixel is (0.5, 0.5): cx_ours = cx - 0.5, cy_ours = cy - 0.5. K is for WIDTH x HEIGHT and
is rescaled to the images found when their aspect ratio matches.

Camera models: SIMPLE_PINHOLE (f, cx, cy), PINHOLE (fx, fy, cx, cy), and the radial models
SIMPLE_RADIAL (f, cx, cy, k), RADIAL (f, cx, cy, k1, k2), OPENCV (fx, fy, cx, cy, k1, k2, p1, p2),
FULL_OPENCV (fx, fy, cx, cy, k1..k6 with p1, p2). Lens distortion is ignored (a warning in
`Scene.warnings` says so); undistort with `colmap image_undistorter` for exact geometry.
Fisheye models are refused.

Images are looked for beside the model, in `images/` there, and in `images/` of the folder above
`sparse/` (the usual COLMAP project layout). Views are sorted by image name. With points3D.txt the
depth range spans the 1st to 99th percentile of the point depths over all views, with a 10% margin.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.middlebury import read_text
from fadiv_cli.scenes.validate import check_camera, finish_scene, fit_to_image, unique_names

# model -> (number of parameters, index of fx, fy (None: = fx), cx, cy)
MODELS = {
    "SIMPLE_PINHOLE": (3, 0, None, 1, 2),
    "PINHOLE": (4, 0, 1, 2, 3),
    "SIMPLE_RADIAL": (4, 0, None, 1, 2),
    "RADIAL": (5, 0, None, 1, 2),
    "OPENCV": (8, 0, 1, 2, 3),
    "FULL_OPENCV": (12, 0, 1, 2, 3),
}
FISHEYE = ("SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "OPENCV_FISHEYE", "FOV", "THIN_PRISM_FISHEYE")


def quat_to_rotation(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix (3, 3)."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def data_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of the lines that are not comments, blank lines kept (images.txt needs them)."""
    return [(i + 1, ln) for i, ln in enumerate(read_text(path).splitlines()) if not ln.lstrip().startswith("#")]


def read_cameras(path: Path) -> tuple[dict, list[str]]:
    """cameras.txt -> ({id: (K (3, 3) in our pixel convention, width, height)}, warnings)."""
    cams, warnings = {}, []
    for lineno, ln in data_lines(path):
        tok = ln.split()
        if not tok:
            continue
        where = f"camera file {path}, line {lineno}"
        if len(tok) < 4:
            raise SceneError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS..., got {len(tok)} fields")
        model = tok[1]
        if model in FISHEYE:
            raise SceneError(f"{where}: camera model {model} is a fisheye model, which fadiv cannot use: "
                             "undistort the images with `colmap image_undistorter` and load its output")
        if model not in MODELS:
            raise SceneError(f"{where}: unknown camera model {model!r}: supported are {', '.join(MODELS)}")
        n, ifx, ify, icx, icy = MODELS[model]
        try:
            cid, W, H = int(tok[0]), int(tok[2]), int(tok[3])
            params = [float(x) for x in tok[4:]]
        except ValueError:
            raise SceneError(f"{where}: a field is not a number") from None
        if len(params) != n:
            raise SceneError(f"{where}: {model} takes {n} parameters, got {len(params)} (a truncated line?)")
        fx = params[ifx]
        fy = params[ify] if ify is not None else fx
        K = [[fx, 0.0, params[icx] - 0.5], [0.0, fy, params[icy] - 0.5], [0.0, 0.0, 1.0]]
        dist = params[max(icx, icy) + 1:]
        if any(abs(d) > 0 for d in dist):
            warnings.append(f"camera file {path}: camera {cid} is {model} with lens distortion "
                            f"({', '.join(f'{d:.3g}' for d in dist)}), which is ignored: expect errors of a few "
                            "pixels near the image borders (undistort with `colmap image_undistorter` for exact geometry)")
        cams[cid] = (K, W, H)
    if not cams:
        raise SceneError(f"camera file {path} holds no cameras: expected lines CAMERA_ID MODEL WIDTH HEIGHT PARAMS...")
    return cams, warnings


def read_images(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, int, int]]:
    """images.txt -> [(name, R (3, 3), t (3,), camera id, line number)]."""
    lines = data_lines(path)
    out = []
    i = 0
    while i < len(lines):
        lineno, ln = lines[i]
        tok = ln.split()
        if not tok:
            i += 1
            continue
        where = f"image file {path}, line {lineno}"
        if len(tok) < 10:
            raise SceneError(f"{where}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got {len(tok)} fields "
                             "(a truncated line?)")
        try:
            q = np.array([float(x) for x in tok[1:5]])
            t = np.array([float(x) for x in tok[5:8]])
            cid = int(tok[8])
        except ValueError:
            raise SceneError(f"{where}: a pose field is not a number") from None
        name = " ".join(tok[9:])
        if not (np.isfinite(q).all() and np.isfinite(t).all()):
            raise SceneError(f"{where} (image {name!r}): the pose contains NaN or inf: fix the pose or remove the image")
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > 1e-3:
            raise SceneError(f"{where} (image {name!r}): the quaternion has norm {norm:.4g}, not 1, so R is not "
                             "a rotation: write a unit quaternion QW QX QY QZ")
        out.append((name, quat_to_rotation(q), t, cid, lineno))
        # The next line lists the image's 2D points (possibly empty); an image line always has
        # 10 fields, a points line a multiple of 3, so a missing points line is recognised.
        nxt = lines[i + 1][1].split() if i + 1 < len(lines) else []
        i += 1 if len(nxt) == 10 else 2
    if not out:
        raise SceneError(f"image file {path} holds no images: expected lines IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
    return out


def read_point_depths(path: Path, poses: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """Depths (N,) of the points3D.txt points in front of each camera, or None if unusable."""
    pts = []
    for _, ln in data_lines(path):
        tok = ln.split()
        if len(tok) >= 4:
            try:
                pts.append([float(x) for x in tok[1:4]])
            except ValueError:
                return None
    if not pts:
        return None
    X = np.asarray(pts)  # (P, 3)
    depths = [(X @ R[2] + t[2]) for R, t in poses]  # z of each point in each camera
    z = np.concatenate(depths)
    z = z[np.isfinite(z) & (z > 0)]
    return z if z.size else None


def image_folders(model_dir: Path) -> list[Path]:
    cands = [model_dir, model_dir / "images"]
    for up in (model_dir.parent, model_dir.parent.parent):
        cands += [up / "images", up]
    out = []
    for c in cands:
        if c not in out:
            out.append(c)
    return out


def load_colmap(model_dir: Path, images: Path | None = None) -> Scene:
    """Load a COLMAP text model from the folder holding cameras.txt and images.txt.

    Args:
        model_dir: the model folder (e.g. `sparse/0`).
        images: the image folder; default: see the module docstring.
    """
    model_dir = Path(model_dir)
    cam_file, img_file = model_dir / "cameras.txt", model_dir / "images.txt"
    for f in (cam_file, img_file):
        if not f.is_file():
            raise SceneError(f"COLMAP model {model_dir} has no {f.name}: export the model as text "
                             "(colmap model_converter --output_type TXT)")
    cams, warnings = read_cameras(cam_file)
    entries = sorted(read_images(img_file), key=lambda e: e[0])
    folders = [Path(images)] if images is not None else image_folders(model_dir)
    names = unique_names([e[0] for e in entries])
    views = []
    for (img_name, R, t, cid, lineno), name in zip(entries, names):
        where = f"image file {img_file}, line {lineno} (image {img_name!r})"
        if cid not in cams:
            raise SceneError(f"{where}: camera {cid} is not in {cam_file}: fix CAMERA_ID")
        img = next((d / img_name for d in folders if (d / img_name).is_file()), None)
        if img is None:
            raise SceneError(f"{where}: image {img_name} was not found in {', '.join(str(d) for d in folders)}: "
                             "put the images there or pass the image folder (--frames)")
        K, W, H = cams[cid]
        cam = check_camera(Camera.from_lists(K, R, t, W, H), where)
        cam = fit_to_image(cam, image_size(img), where, img)
        views.append(View(name=name, image_path=img, camera=cam))
    depth_range = None
    pts_file = model_dir / "points3D.txt"
    if pts_file.is_file():
        z = read_point_depths(pts_file, [(e[1], e[2]) for e in entries])
        if z is not None and z.size >= 10:
            lo, hi = np.percentile(z, [1, 99])
            if hi > lo > 0:
                depth_range = (0.9 * float(lo), 1.1 * float(hi))
        if depth_range is None:
            warnings.append(f"point file {pts_file} gives no usable depths (unreadable, or fewer than 10 points "
                            "in front of the cameras): so the scene gives no depth range")
    return finish_scene(views, depth_range, model_dir, "colmap", warnings=warnings,
                        where=f"COLMAP model {model_dir}")


def is_colmap_cameras(path: Path) -> bool:
    """Whether a cameras.txt is a COLMAP one (first data line `ID MODEL W H ...`) rather than Middlebury's."""
    try:
        for _, ln in data_lines(path):
            tok = ln.split()
            if tok:
                return len(tok) >= 4 and tok[1].isupper() and tok[1].replace("_", "").isalpha()
    except (SceneError, OSError):
        return False
    return False

