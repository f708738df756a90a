"""Writers for every pose format the loaders read, from cameras in the fadiv convention.

Each writer applies the source format's own rule as its documentation states it (written here
independently of the loaders, e.g. quaternions via cv2.Rodrigues), so loading the files back and
comparing with the known cameras tests the loaders' conversions, pixel origins included.
A known camera is a tuple (K (3, 3), R (3, 3), t (3,), width, height) of numpy arrays.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np


def known_cameras(n: int = 3, width: int = 40, height: int = 30, centred: bool = False, seed: int = 0):
    """n cameras looking roughly along +z, small random rotations, centres spread in x and y.

    With `centred`, fx = fy and the principal point is the image centre ((W - 1) / 2, (H - 1) / 2);
    otherwise fx != fy and the principal point is off-centre.
    """
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        if centred:
            K = np.array([[52.0, 0, (width - 1) / 2], [0, 52.0, (height - 1) / 2], [0, 0, 1]])
        else:
            K = np.array([[52.0 + i, 0, 19.3 + 0.1 * i], [0, 50.0 - i, 14.1 - 0.2 * i], [0, 0, 1]])
        rvec = rng.normal(scale=0.08, size=3)
        R, _ = cv2.Rodrigues(rvec)
        C = np.array([0.3 * i, 0.05 * i * i, 0.1 * rng.normal()])
        cams.append((K, R, -R @ C, width, height))
    return cams


def known_points(n: int = 50, seed: int = 1) -> np.ndarray:
    """World points (n, 3) in front of every `known_cameras` camera."""
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(-1, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(3, 6, n)], axis=1)


def project(K, R, t, X) -> np.ndarray:
    x = (K @ (R @ X.T + t[:, None])).T
    return x[:, :2] / x[:, 2:3]


def write_image(path: Path, width: int, height: int, seed: int = 0, channels: int = 3, dtype=np.uint8) -> Path:
    """A random-texture image; channels 1 (gray), 3 (colour) or 4 (RGBA); uint8 or uint16."""
    rng = np.random.default_rng(seed)
    top = 65535 if dtype == np.uint16 else 255
    shape = (height, width) if channels == 1 else (height, width, channels)
    arr = rng.integers(0, top + 1, size=shape).astype(dtype)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), arr):
        raise RuntimeError(f"could not write {path}")
    return path


def rotation_to_quaternion_wxyz(R: np.ndarray) -> list[float]:
    """COLMAP's QW QX QY QZ for a rotation, via its axis-angle (cv2.Rodrigues)."""
    rvec, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64))
    theta = float(np.linalg.norm(rvec))
    axis = rvec.ravel() / theta if theta > 0 else np.zeros(3)
    return [math.cos(theta / 2)] + list(math.sin(theta / 2) * axis)


def write_scene_json(folder: Path, cams, names=None, depth_range=None, inputs=None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    views = []
    for i, (K, R, t, w, h) in enumerate(cams):
        name = names[i] if names else f"v{i}"
        write_image(folder / f"{name}.png", w, h, seed=i)
        views.append({"name": name, "image": f"{name}.png", "K": K.tolist(), "R": R.tolist(), "t": t.tolist()})
    data = {"views": views}
    if depth_range is not None:
        data["depth_range"] = list(depth_range)
    if inputs is not None:
        data["inputs"] = inputs
    (folder / "scene.json").write_text(json.dumps(data))
    return folder / "scene.json"


def write_middlebury(folder: Path, cams, file_name="cameras.txt") -> Path:
    """Middlebury multi-view: count line, `name K(9) R(9) t(3)`, our convention exactly."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = [str(len(cams))]
    for i, (K, R, t, w, h) in enumerate(cams):
        write_image(folder / f"view{i}.png", w, h, seed=i)
        nums = list(K.ravel()) + list(R.ravel()) + list(t.ravel())
        lines.append(f"view{i}.png " + " ".join(repr(float(x)) for x in nums))
    (folder / file_name).write_text("\n".join(lines) + "\n")
    return folder / file_name


COLMAP_MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4, "FULL_OPENCV": 6}


def write_colmap_bin(model_dir: Path, cameras, images, points=None) -> Path:
    """COLMAP binary model files, packed as COLMAP's read_write_model.py reads them (little-endian).

    cameras: [(id, model name, width, height, params)]; images: [(id, (qw, qx, qy, qz), (tx, ty, tz),
    camera id, name)], each written with two 2D points; points: (P, 3) array or None (no file).
    """
    import struct

    model_dir.mkdir(parents=True, exist_ok=True)
    b = struct.pack("<Q", len(cameras))
    for cid, model, w, h, params in cameras:
        b += struct.pack("<iiQQ", cid, COLMAP_MODEL_IDS[model], w, h) + struct.pack(f"<{len(params)}d", *params)
    (model_dir / "cameras.bin").write_bytes(b)
    b = struct.pack("<Q", len(images))
    for iid, q, t, cid, name in images:
        b += struct.pack("<i", iid) + struct.pack("<7d", *q, *t) + struct.pack("<i", cid) + name.encode() + b"\0"
        b += struct.pack("<Q", 2) + struct.pack("<ddq", 10.5, 12.5, -1) + struct.pack("<ddq", 3.0, 4.0, 0)
    (model_dir / "images.bin").write_bytes(b)
    if points is not None:
        b = struct.pack("<Q", len(points))
        for i, X in enumerate(points):
            b += struct.pack("<Q3d3BdQ", i + 1, *map(float, X), 128, 128, 128, 0.5, 2)
            b += struct.pack("<ii", 1, 0) + struct.pack("<ii", 2, 1)
        (model_dir / "points3D.bin").write_bytes(b)
    return model_dir


def write_colmap(folder: Path, cams, model="PINHOLE", stated_size=None, distortion=(), points=None,
                 binary=False) -> Path:
    """COLMAP text model (or, with `binary`, the binary one) in folder/sparse/0 with images in folder/images.

    COLMAP's pixel origin is the image corner (centre of the top-left pixel at (0.5, 0.5)), so the
    principal point written is ours + 0.5. `stated_size` writes WIDTH HEIGHT different from the
    images (K scaled to it as COLMAP would have it). One camera per image.
    """
    model_dir = folder / "sparse" / "0"
    model_dir.mkdir(parents=True, exist_ok=True)
    cam_lines, img_lines = ["# Camera list with one line of data per camera:"], ["# Image list with two lines of data per image:"]
    bin_cams, bin_imgs = [], []
    for i, (K, R, t, w, h) in enumerate(cams):
        write_image(folder / "images" / f"img{i:02d}.jpg", w, h, seed=i)
        W, H = stated_size or (w, h)
        sx, sy = W / w, H / h
        # corner-origin coordinates scale exactly: u_corner' = s u_corner, with u_corner = u_ours + 0.5
        fx, fy = K[0, 0] * sx, K[1, 1] * sy
        cx, cy = (K[0, 2] + 0.5) * sx, (K[1, 2] + 0.5) * sy
        if model == "PINHOLE":
            params = [fx, fy, cx, cy]
        elif model == "SIMPLE_PINHOLE":
            params = [fx, cx, cy]
        elif model == "SIMPLE_RADIAL":
            params = [fx, cx, cy] + list(distortion or [0.0])
        elif model == "RADIAL":
            params = [fx, cx, cy] + list(distortion or [0.0, 0.0])
        elif model == "OPENCV":
            params = [fx, fy, cx, cy] + list(distortion or [0.0] * 4)
        elif model == "FULL_OPENCV":
            params = [fx, fy, cx, cy] + list(distortion or [0.0] * 8)
        else:
            raise ValueError(model)
        cam_lines.append(f"{i + 1} {model} {W} {H} " + " ".join(repr(float(p)) for p in params))
        q = rotation_to_quaternion_wxyz(R)
        bin_cams.append((i + 1, model, W, H, [float(p) for p in params]))
        bin_imgs.append((i + 1, q, list(t), i + 1, f"img{i:02d}.jpg"))
        img_lines.append(f"{i + 1} " + " ".join(repr(float(v)) for v in list(q) + list(t)) + f" {i + 1} img{i:02d}.jpg")
        img_lines.append("" if i % 2 == 0 else "10.5 12.5 -1 3.0 4.0 7")  # 2D points line (empty or not)
    if binary:
        return write_colmap_bin(model_dir, bin_cams, bin_imgs, points)
    (model_dir / "cameras.txt").write_text("\n".join(cam_lines) + "\n")
    (model_dir / "images.txt").write_text("\n".join(img_lines) + "\n")
    if points is not None:
        pts = [f"{i + 1} {float(X[0])!r} {float(X[1])!r} {float(X[2])!r} 128 128 128 0.5" for i, X in enumerate(points)]
        (model_dir / "points3D.txt").write_text("\n".join(pts) + "\n")
    return model_dir


def write_llff(folder: Path, cams, factor: int = 4, bounds=(2.0, 10.0)) -> Path:
    """LLFF poses_bounds.npy with hwf at `factor` x the image size, images in images_<factor>/.

    LLFF rows: 3x5 camera-to-world, rotation columns [down, right, backwards], then centre, then
    [H, W, focal]; then near, far. Cameras must be `centred` (LLFF has one focal, centred principal point).
    """
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, (K, R, t, w, h) in enumerate(cams):
        write_image(folder / f"images_{factor}" / f"IMG_{i:04d}.png", w, h, seed=i)
        c2w = R.T  # columns: camera x (right), y (down), z (forward) in world coordinates
        C = -R.T @ t
        right, down, forward = c2w[:, 0], c2w[:, 1], c2w[:, 2]
        M = np.stack([down, right, -forward, C, [h * factor, w * factor, K[0, 0] * factor]], axis=1)  # (3, 5)
        rows.append(np.concatenate([M.ravel(), [bounds[0] + i * 0.1, bounds[1] - i * 0.1]]))
    np.save(folder / "poses_bounds.npy", np.stack(rows))
    return folder / "poses_bounds.npy"


def write_realestate(folder: Path, seq: str, cams, timestamps) -> Path:
    """RealEstate10k `<seq>.txt` + `<seq>/<timestamp>.png`.

    Intrinsics normalised by the image size with the origin at the image corner: fx / W, fy / H,
    (cx + 0.5) / W, (cy + 0.5) / H; then two zeros, then the world-to-camera [R | t] row-major.
    """
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["https://www.youtube.com/watch?v=example"]
    for (K, R, t, w, h), ts in zip(cams, timestamps):
        write_image(folder / seq / f"{ts}.png", w, h, seed=int(ts) % 1000)
        intr = [K[0, 0] / w, K[1, 1] / h, (K[0, 2] + 0.5) / w, (K[1, 2] + 0.5) / h, 0.0, 0.0]
        P = np.concatenate([R, t[:, None]], axis=1)
        lines.append(f"{ts} " + " ".join(repr(float(v)) for v in intr + list(P.ravel())))
    (folder / f"{seq}.txt").write_text("\n".join(lines) + "\n")
    return folder / f"{seq}.txt"


def opengl_c2w(R, t) -> np.ndarray:
    """4x4 camera-to-world with OpenGL camera axes (x right, y up, z backwards)."""
    T = np.eye(4)
    T[:3, :3] = R.T @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = -R.T @ t
    return T


def write_nerfstudio(folder: Path, cams, per_frame: bool = False, stated_size=None) -> Path:
    """transforms.json: OpenGL camera-to-world, fl_x, fl_y, cx, cy with the centre of the top-left pixel
    at (0.5, 0.5), i.e. ours + 0.5. Global intrinsics from camera 0 unless `per_frame`."""
    folder.mkdir(parents=True, exist_ok=True)
    frames = []

    def intr(K, w, h):
        W, H = stated_size or (w, h)
        sx, sy = W / w, H / h
        return {"fl_x": K[0, 0] * sx, "fl_y": K[1, 1] * sy, "cx": (K[0, 2] + 0.5) * sx,
                "cy": (K[1, 2] + 0.5) * sy, "w": W, "h": H}

    for i, (K, R, t, w, h) in enumerate(cams):
        write_image(folder / "images" / f"frame_{i:05d}.png", w, h, seed=i)
        fr = {"file_path": f"images/frame_{i:05d}.png", "transform_matrix": opengl_c2w(R, t).tolist()}
        if per_frame:
            fr.update(intr(K, w, h))
        frames.append(fr)
    data = {"camera_model": "OPENCV", "frames": frames}
    if not per_frame:
        K, _, _, w, h = cams[0]
        data.update(intr(K, w, h))
    (folder / "transforms.json").write_text(json.dumps(data))
    return folder / "transforms.json"


def write_blender(folder: Path, cams, splits=("train", "test")) -> Path:
    """A Blender (NeRF synthetic) folder: transforms_<split>.json with camera_angle_x (horizontal field of
    view, principal point at the centre) and OpenGL camera-to-world, RGBA images `<split>/r_<i>.png`
    (file_path without suffix, as in that data) whose left half is transparent. Cameras must be
    `centred`; they are dealt to the splits in turn."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, split in enumerate(splits):
        frames = []
        for i, (K, R, t, w, h) in enumerate(cams):
            if i % len(splits) != k:
                continue
            p = write_image(folder / split / f"r_{i}.png", w, h, seed=i, channels=4)
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            img[:, : w // 2, 3] = 0
            img[:, w // 2:, 3] = 255
            cv2.imwrite(str(p), img)
            frames.append({"file_path": f"./{split}/r_{i}", "rotation": 0.1, "transform_matrix": opengl_c2w(R, t).tolist()})
        K, _, _, w, h = cams[0]
        angle = 2 * math.atan(w / 2 / K[0, 0])
        (folder / f"transforms_{split}.json").write_text(json.dumps({"camera_angle_x": angle, "frames": frames}))
    return folder
