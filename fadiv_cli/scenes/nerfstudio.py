"""nerfstudio / instant-ngp / NeRF-synthetic `transforms.json`.

Source format: intrinsics `fl_x`, `fl_y`, `cx`, `cy`, `w`, `h` (and distortion `k1..k4`, `p1`,
`p2`, `camera_model`) at the top level or in each frame (per-frame values win); or, as in the NeRF
synthetic scenes, `camera_angle_x` (horizontal field of view, radians) with the principal point at
the image centre. `frames` is a list of {"file_path", "transform_matrix"}, the matrix a 4x4 (or
3x4) camera-to-world in the OpenGL camera convention (x right, y up, z backwards). File paths are
relative to the file; a path without a suffix gets .png (NeRF synthetic).

Conversion: OpenCV camera-to-world = OpenGL camera-to-world @ diag(1, -1, -1) (flip y and z);
R = its rotation transposed, t = -R C. nerfstudio puts the centre of the top-left pixel at
(0.5, 0.5): cx_ours = cx - 0.5, cy_ours = cy - 0.5 (cx defaults to w / 2). K is for w x h and is
rescaled to the images found when the aspect ratio matches. Distortion is ignored with a warning.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.scene_json import read_json
from fadiv_cli.scenes.validate import check_camera, finish_scene, fit_to_image, unique_names

INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y", "camera_model")
DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
SUPPORTED_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")

GL_TO_CV = np.diag([1.0, -1.0, -1.0])  # OpenGL camera axes (x right, y up, z back) -> OpenCV (x right, y down, z forward)


def opengl_c2w_to_opencv(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A camera-to-world matrix (3, 4) in OpenGL camera axes -> (R (3, 3), t (3,)) world-to-camera, OpenCV axes."""
    R_c2w = c2w[:3, :3] @ GL_TO_CV
    R = R_c2w.T
    return R, -R @ c2w[:3, 3]


def opencv_to_opengl_c2w(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Inverse of `opengl_c2w_to_opencv`: (R, t) world-to-camera -> 4x4 OpenGL camera-to-world."""
    T = np.eye(4)
    T[:3, :3] = R.T @ GL_TO_CV
    T[:3, 3] = -R.T @ t
    return T


def read_c2w(value, where: str, error=SceneError) -> np.ndarray:
    """A 4x4 or 3x4 matrix (nested or flat row-major list) -> (3, 4) float64, finite."""
    try:
        M = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        M = None
    if M is None or M.size not in (12, 16):
        raise error(f"{where}: the camera-to-world matrix must be 4x4 (or 3x4) numbers, got {value!r:.80}")
    c2w = M.reshape(-1, 4)[:3]  # (3, 4) camera-to-world, OpenGL axes
    if not np.isfinite(c2w).all():
        raise error(f"{where}: the camera-to-world matrix contains NaN or inf: fix the pose or remove the frame")
    return c2w


def is_nerfstudio(data) -> bool:
    return isinstance(data, dict) and isinstance(data.get("frames"), list) and "views" not in data


def find_frame_image(folder: Path, file_path: str) -> Path | None:
    p = folder / file_path
    if p.is_file():
        return p
    if not p.suffix:
        for suf in (".png", ".jpg", ".jpeg"):
            if p.with_suffix(suf).is_file():
                return p.with_suffix(suf)
    return None


def load_nerfstudio(path: Path, data=None) -> Scene:
    """Load a `transforms.json` (already parsed JSON may be passed as `data`)."""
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
        paths.append(str(fr["file_path"]))
    names = unique_names(paths)
    views = []
    warned = False
    for i, (fr, name) in enumerate(zip(frames, names)):
        where = f"pose file {path}, frame {i} ({fr['file_path']})"
        img = find_frame_image(path.parent, str(fr["file_path"]))
        if img is None:
            raise SceneError(f"{where}: image {path.parent / fr['file_path']} does not exist: fix file_path "
                             f"(relative to {path.name})")
        iw, ih = image_size(img)
        p = {k: fr.get(k, data.get(k)) for k in INTRINSIC_KEYS + DISTORTION_KEYS}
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
            dist = [float(p[k]) for k in DISTORTION_KEYS if p[k] is not None]
        except (TypeError, ValueError):
            raise SceneError(f"{where}: an intrinsic (fl_x, fl_y, cx, cy, w, h) is not a number") from None
        if any(d != 0 for d in dist) and not warned:
            warnings.append(f"pose file {path}: lens distortion ({', '.join(f'{d:.3g}' for d in dist)}) is ignored: "
                            "expect errors of a few pixels near the image borders (undistort the images for exact geometry)")
            warned = True
        c2w = read_c2w(fr["transform_matrix"], where)
        R, t = opengl_c2w_to_opencv(c2w)
        K = [[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]]
        cam = check_camera(Camera.from_lists(K, R, t, W, H), where)
        views.append(View(name=name, image_path=img, camera=fit_to_image(cam, (iw, ih), where, img)))
    return finish_scene(views, None, path, "nerfstudio", warnings=warnings)
