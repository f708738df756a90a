"""Middlebury camera files.

Multi-view `cameras.txt` / `cameras_pseudo.txt` / `*_par.txt`: a count line, then one line per view,
`name k11 k12 k13 k21 k22 k23 k31 k32 k33 r11 ... r33 t1 t2 t3`.
Source convention: x ~ K (R X + t), R, t world-to-camera, OpenCV axes, K in pixels of the image as
stored, pixel (0, 0) the centre of the top-left pixel: the fadiv convention, no conversion.

Middlebury 2014 stereo `calib.txt` (`cam0=[f 0 cx0; 0 f cy; 0 0 1]`, `cam1=[...]`, `doffs`,
`baseline` in mm, `width`, `height`, optional `vmin`/`vmax`/`ndisp`) beside `im0.png`, `im1.png`:
a rectified pair, R = I for both, the right camera centre at (+baseline, 0, 0). We use metres:
t0 = 0, t1 = (-baseline / 1000, 0, 0), K0 = cam0, K1 = cam1 (cx1 - cx0 = doffs). Depth is
Z = baseline f / (d + doffs); the depth range comes from vmin/vmax when the file has them.
"""

from __future__ import annotations

import re
from pathlib import Path

import torch

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.validate import check_camera, finish_scene, fit_to_image, is_image_file
from fadiv_cli.textio import clip, shorten

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".tif", ".tiff", ".bmp", ".JPG", ".PNG", ".JPEG")


def find_image(folder: Path, name: str, where: str | None = None) -> Path:
    """The image file for a view name, looked up beside the pose file, in `images/`, then in `images_*/`."""
    bases = [folder, folder / "images"] + sorted(d for d in folder.glob("images_*") if d.is_dir())
    where = where or "the pose file"
    for base in bases:
        for p in [base / name] + [base / (name + ext) for ext in IMAGE_EXTS]:
            if is_image_file(p, name, where, "fix the view's name"):
                return p
    raise SceneError(f"{where}: image {shorten(name, 60)} was not found in {folder} or its images/ folder: "
                     "put the image there or remove its line")


def read_text(path: Path) -> str:
    from fadiv_cli.textio import read_text as read

    return read(path, "pose file", SceneError, expect="a camera text file")


def load_middlebury(path: Path) -> Scene:
    """Load a Middlebury multi-view camera file (`cameras.txt`, `cameras_pseudo.txt`, `*_par.txt`)."""
    path = Path(path)
    lines = [ln.split() for ln in read_text(path).splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise SceneError(f"pose file {path} is empty: expected a count line and one line per view")
    try:
        n = int(lines[0][0])
    except ValueError:
        raise SceneError(f"pose file {path}: first line must be the number of views, got {shorten(lines[0][0], 40)}") from None
    if n <= 0:
        raise SceneError(f"pose file {path} announces {n} views: it needs at least one view line")
    rows = lines[1:]
    if len(rows) < n:
        raise SceneError(f"pose file {path} is truncated: it announces {n} views but has {len(rows)}: "
                         "restore the missing lines or fix the count")
    views = []
    for i, row in enumerate(rows[:n]):
        if len(row) != 22:
            raise SceneError(f"pose file {path}, view line {i + 1}: expected a name and 21 numbers, "
                             f"got {len(row)} fields (a truncated line?)")
        try:
            nums = [float(v) for v in row[1:]]
        except ValueError:
            raise SceneError(f"pose file {path}, view line {i + 1}: a field is not a number") from None
        name = Path(row[0]).stem if Path(row[0]).suffix else row[0]
        where = f"pose file {path}, view {clip(name, 100)!r}"
        img = find_image(path.parent, row[0], where)
        w, h = image_size(img)
        cam = check_camera(Camera.from_lists(nums[0:9], nums[9:18], nums[18:21], w, h), where)
        views.append(View(name=name, image_path=img, camera=cam))
    return finish_scene(views, None, path, "middlebury")


def parse_calib(path: Path) -> dict:
    """The key=value pairs of a Middlebury 2014 `calib.txt`; matrices as (3, 3) lists."""
    text = read_text(path)
    out: dict = {}
    for m in re.finditer(r"(\w+)\s*=\s*(\[[^\]]*\]|[^\s]+)", text):
        key, val = m.group(1), m.group(2)
        if val.startswith("["):
            rows = [r.split() for r in val.strip("[]").split(";")]
            try:
                out[key] = [[float(x) for x in r] for r in rows]
            except ValueError:
                raise SceneError(f"calibration file {path}: {key} is not a matrix of numbers") from None
        else:
            try:
                out[key] = float(val)
            except ValueError:
                raise SceneError(f"calibration file {path}: {clip(key, 40)}={shorten(val, 40)} is not a number") from None
    return out


def load_middlebury2014(path: Path) -> Scene:
    """Load a Middlebury 2014 stereo pair from its `calib.txt` (images `im0.*`, `im1.*` beside it)."""
    path = Path(path)
    c = parse_calib(path)
    for key in ("cam0", "cam1", "baseline"):
        if key not in c:
            raise SceneError(f"calibration file {path} has no {key}: expected the Middlebury 2014 calib.txt "
                             "(cam0, cam1, doffs, baseline, width, height)")
    for key in ("cam0", "cam1"):
        if not isinstance(c[key], list):
            raise SceneError(f"calibration file {path}: {key} must be a 3x3 matrix [fx 0 cx; 0 fy cy; 0 0 1], "
                             f"got {shorten(c[key], 40)}")
    if not isinstance(c["baseline"], float):
        raise SceneError(f"calibration file {path}: baseline must be a number (millimetres), not a matrix")
    b = c["baseline"] / 1000.0  # mm -> m
    if not b > 0:
        raise SceneError(f"calibration file {path}: baseline must be positive, got {c['baseline']:g}")
    views = []
    for i, key in enumerate(("cam0", "cam1")):
        K = c[key]
        if len(K) != 3 or any(len(r) != 3 for r in K):
            raise SceneError(f"calibration file {path}: {key} must be a 3x3 matrix")
        name = f"im{i}"
        where = f"calibration file {path}, view {name!r}"
        img = find_image(path.parent, name, where)
        w, h = image_size(img)
        W, H = int(c.get("width", w)), int(c.get("height", h))
        t = [-b * i, 0.0, 0.0]
        cam = check_camera(Camera.from_lists(K, torch.eye(3), t, W, H), where)
        views.append(View(name=name, image_path=img, camera=fit_to_image(cam, (w, h), where, img)))
    depth_range = None
    f = float(c["cam0"][0][0])
    doffs = c.get("doffs", float(c["cam1"][0][2]) - float(c["cam0"][0][2]))
    if "vmin" in c and "vmax" in c and c["vmin"] + doffs > 0:
        near = b * f / (c["vmax"] + doffs)
        far = b * f / (c["vmin"] + doffs)
        depth_range = (0.9 * near, 1.1 * far)
    return finish_scene(views, depth_range, path, "middlebury2014", where=f"calibration file {path}")
