"""nerfstudio / instant-ngp / NeRF-synthetic `transforms.json`.

Source format: intrinsics `fl_x`, `fl_y`, `cx`, `cy`, `w`, `h` (and distortion `k1..k4`, `p1`,
`p2`, `camera_model`) at the top level or in each frame (per-frame values win); or, as in the NeRF
synthetic scenes, `camera_angle_x` (horizontal field of view, radians) with the principal point at
the image centre. `frames` is a list of {"file_path", "transform_matrix"}, the matrix a 4x4 (or
3x4) camera-to-world in the OpenGL camera convention (x right, y up, z backwards). File paths are
relative to the file; a path without a suffix gets .png (NeRF synthetic).
`applied_transform` (3x4) and `applied_scale` record what ns-process-data did to the source world
(COLMAP's, for colmap data); the frames are already in the transformed world, which is the scene's.
When the key is missing and `colmap/sparse/0` is beside the file, nerfstudio assumes the fixed
transform of its older colmap conversion (`NS_DEFAULT_APPLIED`); `applied_transform` gives both.

Conversion: OpenCV camera-to-world = OpenGL camera-to-world @ diag(1, -1, -1) (flip y and z);
R = its rotation transposed, t = -R C. nerfstudio puts the centre of the top-left pixel at
(0.5, 0.5): cx_ours = cx - 0.5, cy_ours = cy - 0.5 (cx defaults to w / 2). K is for w x h and is
rescaled to the images found when the aspect ratio matches. Lens distortion (OpenCV's k1, k2, p1,
p2, k3) is handled as COLMAP's (`fadiv_cli.scenes.colmap`): undistorted on reading when it moves
the image corners by more than `UNDISTORT_ABOVE_PX` (unless `undistort=False`), else ignored; a
warning gives the size. The depth range comes from the point cloud `ply_file_path` names (or
`sparse_pc.ply` beside the file), in the frames' world, as COLMAP's points3D.
A camera-to-world rotation part that is a rotation times one uniform scale (some exporters write
them; nerfstudio accepts them) is used after dividing the scale out, with a warning.

Blender (the NeRF synthetic scenes): a folder with `transforms_train.json` (and `_val`, `_test`),
each a transforms file as above; the views of every split are loaded (train first) and named by
file stem, or `split/stem` where stems repeat across splits. Its RGBA images are meant to be seen
over white (`load_scene` composites them so unless told another background).

nerfstudio's viewer and camera paths work in the dataparser's frame: viewer = scale * (T @ world)
with T (3, 4) and scale from the run's `dataparser_transforms.json`; `find_dataparser_transforms`
looks for that file where nerfstudio puts it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.scene_json import read_json
from fadiv_cli.scenes.validate import check_camera, finish_scene, fit_to_image, is_image_file, unique_names
from fadiv_cli.textio import clip, shorten

INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y", "camera_model")
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
SUPPORTED_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")
BLENDER_SPLITS = ("train", "val", "test")
SCALE_TOLERANCE = 1e-3  # relative spread of the singular values accepted as one uniform scale
# nerfstudio's applied_transform when transforms.json has none and colmap/sparse/0 is beside it
NS_DEFAULT_APPLIED = ((0.0, 1.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, -1.0, 0.0))

GL_TO_CV = np.diag([1.0, -1.0, -1.0])  # OpenGL camera axes (x right, y up, z back) -> OpenCV (x right, y down, z forward)


def opengl_c2w_to_opencv(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A camera-to-world matrix (3, 4) in OpenGL camera axes -> (R (3, 3), t (3,)) world-to-camera, OpenCV axes."""
    R_c2w = c2w[:3, :3] @ GL_TO_CV
    R = R_c2w.T
    return R, -R @ c2w[:3, 3]


def read_c2w(value, where: str, error=SceneError) -> np.ndarray:
    """A 4x4 or 3x4 matrix (nested or flat row-major list) -> (3, 4) float64, finite."""
    try:
        M = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError, RecursionError):
        M = None
    if M is None or M.size not in (12, 16):
        raise error(f"{where}: the camera-to-world matrix must be 4x4 (or 3x4) numbers, got {shorten(value)}")
    c2w = M.reshape(-1, 4)[:3]  # (3, 4) camera-to-world, OpenGL axes
    if not np.isfinite(c2w).all():
        raise error(f"{where}: the camera-to-world matrix contains NaN or inf: fix the pose or remove the frame")
    return c2w


def remove_scale(c2w: np.ndarray, where: str, error=SceneError) -> tuple[np.ndarray, float]:
    """(c2w (3, 4) with a rotation part, the uniform scale divided out of it).

    Raises `error` naming `where` when the 3x3 part is not a rotation times one positive scale
    (unequal singular values: shear or non-uniform scale; or a reflection).
    """
    M = c2w[:, :3]
    sv = np.linalg.svd(M, compute_uv=False)
    s = float(sv.mean())
    if s <= 0 or float(np.abs(sv - s).max()) > SCALE_TOLERANCE * s:
        raise error(f"{where}: the 3x3 part of the camera-to-world matrix is not a rotation (its singular values "
                    f"are {', '.join(f'{v:.4g}' for v in sv)}; a rotation has 1, 1, 1, or one uniform scale): give "
                    "a camera-to-world matrix [R | C] with R a rotation (times at most one scale factor)")
    if float(np.linalg.det(M)) < 0:
        raise error(f"{where}: the 3x3 part of the camera-to-world matrix is a reflection (det < 0), not a rotation: "
                    "the camera axes must be right-handed (OpenGL: x right, y up, z backwards)")
    out = c2w.copy()
    out[:, :3] = M / s
    return out, s


def is_nerfstudio(data) -> bool:
    return isinstance(data, dict) and isinstance(data.get("frames"), list) and "views" not in data


def find_frame_image(folder: Path, file_path: str, where: str = "the pose file") -> Path | None:
    p = folder / file_path
    fix = "fix the frame's file_path"
    if is_image_file(p, file_path, where, fix):
        return p
    if not p.suffix:
        for suf in (".png", ".jpg", ".jpeg"):
            if is_image_file(p.with_suffix(suf), file_path, where, fix):
                return p.with_suffix(suf)
    return None


def _intrinsics(p: dict, iw: int, ih: int, where: str) -> tuple[int, int, float, float, float, float, dict]:
    """(W, H, fx, fy, cx, cy, {distortion key: value}) of a frame from its intrinsic keys `p` (frame
    values over the file's); (iw, ih) is the image's own size, the default for w and h."""
    model = p["camera_model"] or "OPENCV"
    if model not in SUPPORTED_MODELS:
        raise SceneError(f"{where}: camera_model {model} is not a pinhole model fadiv can use "
                         f"(supported: {', '.join(SUPPORTED_MODELS)}): undistort the images first")
    try:
        W = int(p["w"]) if p["w"] is not None else iw
        H = int(p["h"]) if p["h"] is not None else ih
        if p["fl_x"] is not None:
            fx = float(p["fl_x"])
        elif p["camera_angle_x"] is not None:
            fx = 0.5 * W / math.tan(0.5 * float(p["camera_angle_x"]))
        else:
            raise SceneError(f"{where}: no focal length: give fl_x (pixels) or camera_angle_x (radians)")
        if p["fl_y"] is not None:
            fy = float(p["fl_y"])
        elif p["camera_angle_y"] is not None:
            fy = 0.5 * H / math.tan(0.5 * float(p["camera_angle_y"]))
        else:
            fy = fx
        cx = float(p["cx"]) if p["cx"] is not None else W / 2
        cy = float(p["cy"]) if p["cy"] is not None else H / 2
        dist = {k: float(p[k]) for k in DISTORTION_KEYS if p[k] is not None}
    except (TypeError, ValueError, OverflowError, ZeroDivisionError):
        raise SceneError(f"{where}: an intrinsic (fl_x, fl_y, cx, cy, w, h, camera_angle_x/y) is not a usable "
                         "number") from None
    return W, H, fx, fy, cx, cy, dist


def load_nerfstudio(path: Path, data=None, undistort: bool = True) -> Scene:
    """Load a `transforms.json` (already parsed JSON may be passed as `data`); `undistort`: as
    `fadiv_cli.scenes.colmap.load_colmap`."""
    path = Path(path)
    if data is None:
        data = read_json(path)
    if not is_nerfstudio(data):
        raise SceneError(f"pose file {path} has no \"frames\" list: not a nerfstudio transforms.json")
    frames = data["frames"]
    if not frames:
        raise SceneError(f"pose file {path}: \"frames\" is empty: add at least two frames")
    warnings: list[str] = []
    paths = []
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or "file_path" not in fr or "transform_matrix" not in fr:
            raise SceneError(f"pose file {path}, frame {i}: each frame needs file_path and transform_matrix")
        if not isinstance(fr["file_path"], str) or not fr["file_path"]:
            raise SceneError(f"pose file {path}, frame {i}: file_path must be an image path (a string), got "
                             f"{shorten(fr['file_path'], 60)}")
        paths.append(fr["file_path"])
    names = unique_names(paths)
    views = []
    warned = scaled = False
    for i, (fr, name) in enumerate(zip(frames, names)):
        where = f"pose file {path}, frame {i} ({clip(fr['file_path'], 100)})"
        img = find_frame_image(path.parent, str(fr["file_path"]), where)
        if img is None:
            raise SceneError(f"{where}: image {clip(str(path.parent / fr['file_path']), 200)} does not exist: fix file_path "
                             f"(relative to {path.name})")
        iw, ih = image_size(img)
        W, H, fx, fy, cx, cy, dist = _intrinsics({k: fr.get(k, data.get(k)) for k in INTRINSIC_KEYS + DISTORTION_KEYS},
                                                 iw, ih, where)
        c2w, s = remove_scale(read_c2w(fr["transform_matrix"], where), where)
        if abs(s - 1.0) > SCALE_TOLERANCE and not scaled:
            warnings.append(f"pose file {path}: camera-to-world matrices carry a uniform scale ({s:.4g} in frame {i}): "
                            "their rotation is used with the scale divided out")
            scaled = True
        R, t = opengl_c2w_to_opencv(c2w)
        K = [[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]]
        cam = fit_to_image(check_camera(Camera.from_lists(K, R, t, W, H), where), (iw, ih), where, img)
        use = None
        if any(d != 0 for d in dist.values()):
            coeffs = opencv_distortion(dist)
            text, undistorted = _distortion_warning(path, coeffs, cam, undistort)
            if not warned:
                warnings.append(text)
                warned = True
            use = coeffs if undistorted else None
        views.append(View(name=name, image_path=img, camera=cam, distortion=use))
    depth_range = _ply_depth_range(path, data, views, warnings)
    return finish_scene(views, depth_range, path, "nerfstudio", warnings=warnings)


def opencv_distortion(dist: dict) -> tuple[float, ...]:
    """nerfstudio's k1..k4, p1, p2 -> OpenCV's (k1, k2, p1, p2[, k3]) (k4 belongs to fisheye models)."""
    k = [float(dist.get(n) or 0.0) for n in ("k1", "k2", "p1", "p2", "k3")]
    return tuple(k if k[4] else k[:4])


def _distortion_warning(path: Path, coeffs, cam: Camera, undistort: bool) -> tuple[str, bool]:
    """(warning, whether to undistort) for a transforms.json camera with lens distortion."""
    from fadiv_cli.scenes.distortion import distortion_warning

    head = f"pose file {path}: lens distortion ({', '.join(f'{c:.3g}' for c in coeffs if c != 0)})"
    return distortion_warning(head, cam.K.numpy(), coeffs, cam.width, cam.height, undistort)


def _ply_depth_range(path: Path, data: dict, views: list[View], warnings: list[str]):
    """The depth range of the point cloud `ply_file_path` (or sparse_pc.ply beside the file), or None."""
    from fadiv_cli.scenes.colmap import point_depths

    name = data.get("ply_file_path")
    ply = path.parent / name if isinstance(name, str) and name else path.parent / "sparse_pc.ply"
    try:
        found = ply.is_file()
    except OSError:  # a name the system cannot look up (longer than the file system allows): as missing
        found = False
    if not found:
        if isinstance(name, str) and name:
            warnings.append(f"pose file {path}: ply_file_path {clip(name, 100)} does not exist: so the scene gives no depth "
                            "range")
        return None
    X = read_ply_points(ply)
    poses = [(v.camera.R.numpy(), v.camera.t.numpy()) for v in views]
    z = point_depths(X, poses) if X is not None else None
    if z is None or z.size < 10:
        warnings.append(f"point cloud {ply} gives no usable depths (not a PLY point cloud, or fewer than 10 points "
                        "in front of the cameras): so the scene gives no depth range")
        return None
    lo, hi = np.percentile(z, [1, 99])
    return (0.9 * float(lo), 1.1 * float(hi)) if hi > lo > 0 else None


def applied_transform(transforms: Path, data=None) -> tuple[np.ndarray | None, float]:
    """(A (3, 4) or None, applied_scale) of a transforms.json as nerfstudio's dataparser reads them:
    its `applied_transform`, else `NS_DEFAULT_APPLIED` when colmap/sparse/0 is beside it, else None;
    `applied_scale` (default 1)."""
    transforms = Path(transforms)
    if data is None:
        data = read_json(transforms)
    where = f"pose file {transforms}"
    A = data.get("applied_transform") if isinstance(data, dict) else None
    if A is not None:
        try:
            A = np.asarray(A, dtype=np.float64).reshape(-1, 4)[:3]
        except (TypeError, ValueError):
            A = None
        if A is None or A.shape != (3, 4) or not np.isfinite(A).all():
            raise SceneError(f"{where}: applied_transform must be 3x4 numbers, got {shorten(data.get('applied_transform'))}")
    elif (transforms.parent / "colmap" / "sparse" / "0").is_dir():
        A = np.asarray(NS_DEFAULT_APPLIED)
    s = data.get("applied_scale", 1.0) if isinstance(data, dict) else 1.0
    try:
        s = float(s)
    except (TypeError, ValueError):
        s = float("nan")
    if not (np.isfinite(s) and s > 0):
        raise SceneError(f"{where}: applied_scale must be a positive number, got {shorten(data.get('applied_scale'))}")
    return A, s


def load_blender(folder: Path) -> Scene:
    """Load a Blender (NeRF synthetic) folder: the views of transforms_train/val/test.json, train first."""
    folder = Path(folder)
    parts = []
    for split in BLENDER_SPLITS:
        f = folder / f"transforms_{split}.json"
        if f.is_file():
            parts.append((split, load_nerfstudio(f)))
    if not parts:
        raise SceneError(f"folder {folder} has no transforms_train.json, transforms_val.json or transforms_test.json")
    views, warnings, paths = [], [], []
    for split, sc in parts:
        views += sc.views
        warnings += sc.warnings
        paths += [f"{split}/{v.image_path.stem}" for v in sc.views]
    stems = [Path(p).name for p in paths]
    names = stems if len(set(stems)) == len(stems) else paths
    for v, n in zip(views, names):
        v.name = n
    return finish_scene(views, None, folder, "blender", warnings=warnings, where=f"Blender scene {folder}")


# ----------------------------------------------------------------------------- the viewer's frame

def read_dataparser_transforms(path: Path, error=SceneError) -> tuple[np.ndarray, float]:
    """(T (3, 4), scale) of a nerfstudio dataparser_transforms.json."""
    try:
        d = read_json(path)
        T = np.asarray(d["transform"], dtype=np.float64).reshape(-1, 4)[:3]
        scale = float(d.get("scale", 1.0))
        if T.shape != (3, 4) or not np.isfinite(T).all() or not (np.isfinite(scale) and scale > 0):
            raise ValueError
    except (ValueError, KeyError, TypeError, AttributeError, SceneError):
        raise error(f"{path} is not a nerfstudio dataparser_transforms.json (\"transform\": 3x4 numbers, "
                    "\"scale\": a positive number): give the file ns-train wrote beside its config.yml") from None
    return T, scale


def dataparser_candidates(camera_path: Path, scene_source: Path | None) -> list[list[Path]]:
    """Where nerfstudio puts a run's dataparser_transforms.json, as tiers searched in order.

    1. beside the camera path;
    2. beside the scene's transforms.json;
    3. the outputs of ns-train, `outputs/<experiment>/<method>/<timestamp>/`: under the scene folder, and
       `outputs/<scene folder name>/*/*/` in the folders above it and in the working directory
       (the experiment is named after the data folder). A path saved by the viewer lives in
       `<data>/camera_paths/`, so its data folder is searched the same way.
    """
    tiers = [[camera_path.parent / "dataparser_transforms.json"]]
    datas = []
    if scene_source is not None:
        s = Path(scene_source)
        datas.append(s.parent if s.suffix else s)
    if camera_path.parent.name == "camera_paths":
        datas.append(camera_path.parent.parent)
    tiers.append([d / "dataparser_transforms.json" for d in datas])
    outs = []
    for d in datas:
        outs += sorted(d.glob("outputs/*/*/*/dataparser_transforms.json"))
        for base in (d.parent, d.parent.parent, Path.cwd()):
            outs += sorted(base.glob(f"outputs/{d.name}/*/*/dataparser_transforms.json"))
    tiers.append(outs)
    return tiers


def find_dataparser_transforms(camera_path: Path, scene_source: Path | None = None,
                               error=SceneError) -> Path | None:
    """The dataparser_transforms.json that belongs to a nerfstudio camera path, or None.

    The first tier of `dataparser_candidates` that has any file wins; several files there that
    disagree are an error asking for the file by name.
    """
    for tier in dataparser_candidates(Path(camera_path), scene_source):
        found = []
        for f in tier:
            if f.is_file() and f.resolve() not in [g.resolve() for g in found]:
                found.append(f)
        if not found:
            continue
        first = read_dataparser_transforms(found[0], error)
        for f in found[1:]:
            other = read_dataparser_transforms(f, error)
            if not (np.allclose(first[0], other[0]) and np.isclose(first[1], other[1])):
                raise error(f"camera path {camera_path}: {len(found)} nerfstudio runs with different "
                            f"dataparser_transforms.json were found ({', '.join(str(g) for g in found[:3])}"
                            f"{', ...' if len(found) > 3 else ''}): pass the one of the run the path was made in "
                            "with --dataparser-transforms FILE")
        return found[0]
    return None


# ----------------------------------------------------------------------------- point clouds (ply_file_path)

PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
             "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
             "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def read_ply_points(path: Path) -> np.ndarray | None:
    """The vertices (P, 3) of a PLY point cloud (ascii or binary, x y z among the vertex properties),
    or None when the file is not one this reads."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        return None
    header = data[:end].decode("ascii", errors="replace").splitlines()
    body = data[data.index(b"\n", end) + 1:]
    fmt, count, props, in_vertex = None, 0, [], False
    for line in header:
        tok = line.split()
        if tok[:1] == ["format"] and len(tok) > 1:
            fmt = tok[1]
        elif tok[:1] == ["element"] and len(tok) == 3:
            in_vertex = tok[1] == "vertex"
            if in_vertex:
                count = int(tok[2]) if tok[2].isdigit() else 0
            elif not props:
                return None  # another element before the vertices: not a plain point cloud
        elif tok[:1] == ["property"] and in_vertex:
            if len(tok) != 3 or tok[1] not in PLY_TYPES:
                return None  # a list property in the vertices
            props.append((tok[2], PLY_TYPES[tok[1]]))
    names = [n for n, _ in props]
    if not count or not all(k in names for k in "xyz"):
        return None
    try:
        if fmt == "ascii":
            rows = np.loadtxt(body.decode("ascii").splitlines()[:count], ndmin=2)
            pts = rows[:, [names.index(k) for k in "xyz"]]
        elif fmt in ("binary_little_endian", "binary_big_endian"):
            order = "<" if fmt == "binary_little_endian" else ">"
            dtype = np.dtype([(n, order + t) for n, t in props])
            v = np.frombuffer(body, dtype=dtype, count=count)
            pts = np.stack([v[k].astype(np.float64) for k in "xyz"], axis=1)
        else:
            return None
    except (ValueError, IndexError):
        return None
    pts = pts[np.isfinite(pts).all(axis=1)]
    return pts if len(pts) else None
