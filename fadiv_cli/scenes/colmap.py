"""COLMAP models: text (`cameras.txt` + `images.txt` (+ `points3D.txt`)) or binary (`.bin`, COLMAP's default).

Source format (text):
    cameras.txt  CAMERA_ID MODEL WIDTH HEIGHT PARAMS...
    images.txt   IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, then a line of 2D points (may be empty)
    points3D.txt POINT3D_ID X Y Z R G B ERROR TRACK...
Source format (binary, little-endian, as COLMAP's `read_write_model.py` documents it):
    cameras.bin  uint64 count; per camera int32 id, int32 model id, uint64 width, uint64 height, double params
    images.bin   uint64 count; per image int32 id, double qw qx qy qz tx ty tz, int32 camera id,
                 NUL-terminated name, uint64 n2D, n2D x (double x, double y, int64 point id)
    points3D.bin uint64 count; per point uint64 id, double x y z, uint8 r g b, double error,
                 uint64 track length, track x (int32 image id, int32 point2D index)
A folder with both text and binary files is read from the text files.

Source convention: R (from the unit quaternion QW, QX, QY, QZ) and t map world to camera, OpenCV
axes: as ours. COLMAP's pixel origin is the top-left corner of the image, so the centre of the
top-left pixel is (0.5, 0.5): cx_ours = cx - 0.5, cy_ours = cy - 0.5. K is for WIDTH x HEIGHT and
is rescaled to the images found when their aspect ratio matches.

Camera models: SIMPLE_PINHOLE (f, cx, cy), PINHOLE (fx, fy, cx, cy), and the radial models
SIMPLE_RADIAL (f, cx, cy, k), RADIAL (f, cx, cy, k1, k2), OPENCV (fx, fy, cx, cy, k1, k2, p1, p2),
FULL_OPENCV (fx, fy, cx, cy, k1, k2, p1, p2, k3..k6). Lens distortion is measured as the largest
displacement it causes at the image corners (`fadiv_cli.scenes.distortion`): above
`UNDISTORT_ABOVE_PX` the images are undistorted on reading (OpenCV, same K), unless the caller
asks not to (`undistort=False`); otherwise, or then, it is ignored. Either way a warning in
`Scene.warnings` gives the size. Fisheye models are refused.

Images are looked for beside the model, in `images/` there, in `images/` of the folder above
`sparse/` (the usual COLMAP project layout), and in `images/` above `colmap/sparse/0` (the layout
of nerfstudio's ns-process-data). A folder of numbered models (`sparse/0`, `sparse/1`, ...) gives
its largest (most images; `pick_model`). Views are sorted by image name. With points3D the
depth range spans the 1st to 99th percentile of the point depths over all views, with a 10% margin.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.distortion import distortion_warning as lens_warning
from fadiv_cli.scenes.middlebury import read_text
from fadiv_cli.scenes.validate import check_camera, finish_scene, fit_to_image, is_image_file, unique_names
from fadiv_cli.textio import clip, shorten

# model -> (number of parameters, index of fx, fy (None: = fx), cx, cy)
MODELS = {
    "SIMPLE_PINHOLE": (3, 0, None, 1, 2),
    "PINHOLE": (4, 0, 1, 2, 3),
    "SIMPLE_RADIAL": (4, 0, None, 1, 2),
    "RADIAL": (5, 0, None, 1, 2),
    "OPENCV": (8, 0, 1, 2, 3),
    "FULL_OPENCV": (12, 0, 1, 2, 3),
}
FISHEYE = ("SIMPLE_RADIAL_FISHEYE", "RADIAL_FISHEYE", "OPENCV_FISHEYE", "FOV", "THIN_PRISM_FISHEYE",
           "RAD_TAN_THIN_PRISM_FISHEYE")
# COLMAP's model ids (src/colmap/sensor/models.h) -> (name, number of parameters)
MODEL_IDS = {
    0: ("SIMPLE_PINHOLE", 3), 1: ("PINHOLE", 4), 2: ("SIMPLE_RADIAL", 4), 3: ("RADIAL", 5), 4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8), 6: ("FULL_OPENCV", 12), 7: ("FOV", 5), 8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5), 10: ("THIN_PRISM_FISHEYE", 12), 11: ("RAD_TAN_THIN_PRISM_FISHEYE", 16),
}


@dataclass
class ColmapCamera:
    """One camera of a model, in our pixel convention.

    Attributes:
        K: (3, 3) for width x height, centre of the top-left pixel at (0, 0).
        width, height: the size COLMAP states.
        model: the COLMAP model name.
        distortion: OpenCV distortion coefficients (k1, k2, p1, p2[, k3, k4, k5, k6]), or () for none.
    """

    K: list
    width: int
    height: int
    model: str
    distortion: tuple[float, ...]


def quat_to_rotation(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) -> rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def data_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, text) of the lines that are not comments, blank lines kept (images.txt needs them)."""
    return [(i + 1, ln) for i, ln in enumerate(read_text(path).splitlines()) if not ln.lstrip().startswith("#")]


def make_camera(model: str, W: int, H: int, params: list[float], where: str) -> ColmapCamera:
    """A camera from COLMAP's model name and parameters (SceneError for fisheye or unknown models)."""
    if model in FISHEYE:
        raise SceneError(f"{where}: camera model {model} is a fisheye model, which fadiv cannot use: "
                         "undistort the images with `colmap image_undistorter` and load its output")
    if model not in MODELS:
        raise SceneError(f"{where}: unknown camera model {shorten(model, 60)}: supported are {', '.join(MODELS)}")
    n, ifx, ify, icx, icy = MODELS[model]
    if len(params) != n:
        raise SceneError(f"{where}: {model} takes {n} parameters, got {len(params)} (a truncated line?)")
    fx = params[ifx]
    fy = params[ify] if ify is not None else fx
    K = [[fx, 0.0, params[icx] - 0.5], [0.0, fy, params[icy] - 0.5], [0.0, 0.0, 1.0]]
    extra = list(params[max(icx, icy) + 1:])
    if model == "SIMPLE_RADIAL":
        dist = (extra[0], 0.0, 0.0, 0.0)
    elif model == "RADIAL":
        dist = (extra[0], extra[1], 0.0, 0.0)
    else:
        dist = tuple(extra)  # OPENCV: k1 k2 p1 p2; FULL_OPENCV: k1 k2 p1 p2 k3 k4 k5 k6 (OpenCV's order)
    if not any(abs(d) > 0 for d in dist):
        dist = ()
    return ColmapCamera(K, W, H, model, tuple(float(d) for d in dist))


def read_cameras(path: Path) -> dict[int, ColmapCamera]:
    """cameras.txt -> {id: ColmapCamera}."""
    cams = {}
    for lineno, ln in data_lines(path):
        tok = ln.split()
        if not tok:
            continue
        where = f"camera file {path}, line {lineno}"
        if len(tok) < 4:
            raise SceneError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS..., got {len(tok)} fields")
        model = tok[1]
        if model in FISHEYE or model not in MODELS:
            make_camera(model, 0, 0, [], where)  # raises the model's error
        try:
            cid, W, H = int(tok[0]), int(tok[2]), int(tok[3])
            params = [float(x) for x in tok[4:]]
        except ValueError:
            raise SceneError(f"{where}: a field is not a number") from None
        cams[cid] = make_camera(model, W, H, params, where)
    if not cams:
        raise SceneError(f"camera file {path} holds no cameras: expected lines CAMERA_ID MODEL WIDTH HEIGHT PARAMS...")
    return cams


def read_images(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, int, str]]:
    """images.txt -> [(name, R (3, 3), t (3,), camera id, where)]."""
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
        out.append(image_entry(name, q, t, cid, where))
        # The next line lists the image's 2D points (possibly empty); an image line always has
        # 10 fields, a points line a multiple of 3, so a missing points line is recognised.
        nxt = lines[i + 1][1].split() if i + 1 < len(lines) else []
        i += 1 if len(nxt) == 10 else 2
    if not out:
        raise SceneError(f"image file {path} holds no images: expected lines IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
    return out


def image_entry(name: str, q: np.ndarray, t: np.ndarray, cid: int, where: str):
    """Check one image pose and convert its quaternion: (name, R, t, camera id, where)."""
    if not (np.isfinite(q).all() and np.isfinite(t).all()):
        raise SceneError(f"{where} (image {shorten(name, 60)}): the pose contains NaN or inf: fix the pose or remove the image")
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        raise SceneError(f"{where} (image {shorten(name, 60)}): the quaternion has norm {norm:.4g}, not 1, so R is not "
                         "a rotation: write a unit quaternion QW QX QY QZ")
    return name, quat_to_rotation(q / norm), t, cid, where


def read_points(path: Path) -> np.ndarray | None:
    """points3D.txt -> (P, 3) points (P = 0 for a file of no points), or None if unreadable."""
    pts, short = [], False
    for _, ln in data_lines(path):
        tok = ln.split()
        if len(tok) >= 4:
            try:
                pts.append([float(x) for x in tok[1:4]])
            except ValueError:
                return None
        else:
            short = True
    if short and not pts:
        return None
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)


# ----------------------------------------------------------------------------- binary model

class _Reader:
    """Little-endian struct reads from a file's bytes; a short file is a SceneError naming it."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.data = path.read_bytes()
        except OSError as e:
            raise SceneError(f"cannot read {path}: {e.strerror or e}") from None
        self.off = 0

    def read(self, fmt: str):
        size = struct.calcsize("<" + fmt)
        if self.off + size > len(self.data):
            raise SceneError(f"COLMAP file {self.path} is truncated (it ends at byte {len(self.data)}, inside a "
                             "record): write the model again (colmap model_converter)")
        vals = struct.unpack_from("<" + fmt, self.data, self.off)
        self.off += size
        return vals

    def skip(self, nbytes: int) -> None:
        if self.off + nbytes > len(self.data):
            self.read(f"{nbytes}x")
        self.off += nbytes

    def cstring(self) -> str:
        end = self.data.find(b"\0", self.off)
        if end < 0:
            self.read(f"{len(self.data) - self.off + 1}x")  # raises: truncated
        s = self.data[self.off:end].decode("utf-8", errors="replace")
        self.off = end + 1
        return s

    def count(self, what: str, min_record: int) -> int:
        (n,) = self.read("Q")
        if n * min_record > len(self.data) - self.off:
            raise SceneError(f"COLMAP file {self.path} says it holds {n} {what} but is only {len(self.data)} bytes: "
                             "it is truncated or not a COLMAP binary model; write the model again")
        return n

    def done(self) -> None:
        if self.off != len(self.data):
            raise SceneError(f"COLMAP file {self.path} has {len(self.data) - self.off} bytes after its last record: "
                             "it is not a COLMAP binary model of this layout (or is damaged); export it as text "
                             "(colmap model_converter --output_type TXT)")


def read_cameras_bin(path: Path) -> dict[int, ColmapCamera]:
    """cameras.bin -> {id: ColmapCamera}."""
    r = _Reader(path)
    cams = {}
    for k in range(r.count("cameras", 24)):
        cid, mid, W, H = r.read("iiQQ")
        where = f"camera file {path}, camera {k} (id {cid})"
        if mid not in MODEL_IDS:
            raise SceneError(f"{where}: unknown camera model id {mid}: supported are "
                             + ", ".join(f"{i} ({MODEL_IDS[i][0]})" for i in (0, 1, 2, 3, 4, 6)))
        model, n = MODEL_IDS[mid]
        params = list(r.read(f"{n}d"))
        cams[cid] = make_camera(model, int(W), int(H), params, where)
    r.done()
    if not cams:
        raise SceneError(f"camera file {path} holds no cameras")
    return cams


def read_images_bin(path: Path) -> list[tuple[str, np.ndarray, np.ndarray, int, str]]:
    """images.bin -> [(name, R (3, 3), t (3,), camera id, where)]."""
    r = _Reader(path)
    out = []
    for k in range(r.count("images", 64 + 1 + 8)):
        iid, qw, qx, qy, qz, tx, ty, tz, cid = r.read("i7di")
        name = r.cstring()
        (n2d,) = r.read("Q")
        r.skip(24 * n2d)
        out.append(image_entry(name, np.array([qw, qx, qy, qz]), np.array([tx, ty, tz]), cid,
                               f"image file {path}, image {k} (id {iid})"))
    r.done()
    if not out:
        raise SceneError(f"image file {path} holds no images: the model has no registered image")
    return out


def read_points_bin(path: Path) -> np.ndarray | None:
    """points3D.bin -> (P, 3) points (P = 0 for a file of no points)."""
    r = _Reader(path)
    pts = []
    for _ in range(r.count("points", 43 + 8)):
        _, x, y, z, _, _, _, _, ntrack = r.read("Q3d3BdQ")
        r.skip(8 * ntrack)
        pts.append((x, y, z))
    r.done()
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)


def model_files(model_dir: Path) -> tuple[str, Path, Path, Path] | None:
    """("txt" or "bin", cameras, images, points3D) of a model folder, text first; None if neither is whole."""
    for ext in ("txt", "bin"):
        cam, img = model_dir / f"cameras.{ext}", model_dir / f"images.{ext}"
        if cam.is_file() and img.is_file():
            return ext, cam, img, model_dir / f"points3D.{ext}"
    return None


# ----------------------------------------------------------------------------- loading

def point_depths(X: np.ndarray, poses: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
    """Depths (N,) of the points (P, 3) in front of each camera, or None if none is."""
    z = np.concatenate([(X @ R[2] + t[2]) for R, t in poses])  # z of each point in each camera
    z = z[np.isfinite(z) & (z > 0)]
    return z if z.size else None


def image_folders(model_dir: Path) -> list[Path]:
    cands = [model_dir, model_dir / "images"]
    for up in (model_dir.parent, model_dir.parent.parent):
        cands += [up / "images", up]
    cands.append(model_dir.parent.parent.parent / "images")  # ns-process-data: DATA/colmap/sparse/0, DATA/images
    out = []
    for c in cands:
        if c not in out:
            out.append(c)
    return out


def distortion_warning(cam_file: Path, cid: int, cam: ColmapCamera, fitted: Camera, undistort: bool) -> tuple[str, bool]:
    """(warning, whether to undistort) for a camera with lens distortion, at the image size used (`fitted`)."""
    coeffs = ", ".join(f"{c:.3g}" for c in cam.distortion if c != 0) or "0"
    head = f"camera file {cam_file}: camera {cid} is {cam.model} with lens distortion ({coeffs}), which"
    return lens_warning(head, fitted.K.numpy(), cam.distortion, fitted.width, fitted.height, undistort,
                        " (undistort with `colmap image_undistorter` for exact geometry)")


def load_colmap(model_dir: Path, images: Path | None = None, undistort: bool = True) -> Scene:
    """Load a COLMAP model (text or binary) from the folder holding cameras.* and images.*.

    Args:
        model_dir: the model folder (e.g. `sparse/0`).
        images: the image folder; default: see the module docstring.
        undistort: undistort the images of cameras whose distortion moves the corners by more
            than `UNDISTORT_ABOVE_PX` (False: ignore the distortion, with a warning).
    """
    model_dir = Path(model_dir)
    files = model_files(model_dir)
    if files is None:
        have = "cameras" if (model_dir / "cameras.txt").is_file() or (model_dir / "cameras.bin").is_file() else "images"
        missing = "images" if have == "cameras" else "cameras"
        raise SceneError(f"COLMAP model {model_dir} has no {missing}.txt or {missing}.bin: give the whole model "
                         "folder (cameras, images, and optionally points3D), as COLMAP writes it")
    ext, cam_file, img_file, pts_file = files
    if ext == "txt":
        cams, entries = read_cameras(cam_file), read_images(img_file)
    else:
        cams, entries = read_cameras_bin(cam_file), read_images_bin(img_file)
    entries = sorted(entries, key=lambda e: e[0])
    folders = [Path(images)] if images is not None else image_folders(model_dir)
    names = unique_names([e[0] for e in entries])
    views = []
    warnings: list[str] = []
    undistorted: dict[int, bool] = {}
    for (img_name, R, t, cid, where0), name in zip(entries, names):
        where = f"{where0} (image {shorten(img_name, 60)})"
        if cid not in cams:
            raise SceneError(f"{where}: camera {cid} is not in {cam_file}: fix CAMERA_ID")
        img = next((d / img_name for d in folders
                    if is_image_file(d / img_name, img_name, where, "fix the image's name in the model")), None)
        if img is None:
            raise SceneError(f"{where}: image {clip(img_name, 100)} was not found in {', '.join(str(d) for d in folders)}: "
                             "put the images there or pass the image folder (--frames)")
        c = cams[cid]
        cam = check_camera(Camera.from_lists(c.K, R, t, c.width, c.height), where)
        cam = fit_to_image(cam, image_size(img), where, img)
        if c.distortion and cid not in undistorted:
            text, undistorted[cid] = distortion_warning(cam_file, cid, c, cam, undistort)
            warnings.append(text)
        dist = c.distortion if undistorted.get(cid) else None
        views.append(View(name=name, image_path=img, camera=cam, distortion=dist))
    depth_range = None
    if pts_file.is_file():
        X = read_points(pts_file) if ext == "txt" else read_points_bin(pts_file)
        z = point_depths(X, [(e[1], e[2]) for e in entries]) if X is not None else None
        if z is not None and z.size >= 10:
            lo, hi = np.percentile(z, [1, 99])
            if hi > lo > 0:
                depth_range = (0.9 * float(lo), 1.1 * float(hi))
        if depth_range is None and (X is None or len(X)):  # a model of no points (known poses) is no fault
            warnings.append(f"point file {pts_file} gives no usable depths (unreadable, or fewer than 10 points "
                            "in front of the cameras): so the scene gives no depth range")
    return finish_scene(views, depth_range, model_dir, "colmap", warnings=warnings,
                        where=f"COLMAP model {model_dir}")


def model_image_count(model_dir: Path) -> int:
    """How many images a model folder holds (0 if it cannot be read)."""
    files = model_files(Path(model_dir))
    try:
        if files is None:
            return 0
        if files[0] == "bin":
            with open(files[2], "rb") as f:
                return int(struct.unpack("<Q", f.read(8))[0])
        return len(read_images(files[2]))
    except (OSError, struct.error, SceneError):
        return 0


def pick_model(folder: Path) -> tuple[Path | None, str | None]:
    """(the largest of the numbered models `folder/0`, `folder/1`, ... (most images, then the lowest
    number), a note naming it when there are several), or (None, None) when there is none."""
    folder = Path(folder)
    try:
        models = sorted((d for d in folder.iterdir() if d.is_dir() and d.name.isdigit() and is_colmap_model(d)),
                        key=lambda d: int(d.name))
    except OSError:
        return None, None
    if not models:
        return None, None
    if len(models) == 1:
        return models[0], None
    counts = {m: model_image_count(m) for m in models}
    best = max(models, key=lambda m: (counts[m], -int(m.name)))
    listed = ", ".join(f"{m.name} ({counts[m]} images)" for m in models)
    return best, (f"COLMAP folder {folder} holds {len(models)} models ({listed}): the largest, {best}, is used "
                  "(give another model's folder to use that one)")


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


def empty_colmap_cameras(folder: Path) -> Path | None:
    """The cameras.txt of a text model folder (one with images.txt) that holds no camera line at all
    (empty, or comments only), or None: such a model is COLMAP's, but unusable."""
    cam, img = Path(folder) / "cameras.txt", Path(folder) / "images.txt"
    if not (cam.is_file() and img.is_file()):
        return None
    try:
        return None if any(ln.strip() for _, ln in data_lines(cam)) else cam
    except (SceneError, OSError):
        return None


def is_colmap_model(folder: Path) -> bool:
    """Whether a folder holds a whole COLMAP model (text with a COLMAP cameras.txt, or binary)."""
    files = model_files(folder)
    if files is None:
        return False
    return files[0] == "bin" or is_colmap_cameras(files[1])
