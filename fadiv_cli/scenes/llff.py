"""LLFF `poses_bounds.npy` with its image folder (`images/`, `images_4/`, `images_8/`, ...).

Source format: an (N, 17) array; each row is a 3x5 matrix flattened row-major, then [near, far].
The 3x5 matrix is camera-to-world: columns 0-2 are the camera axes [down, right, backwards] in
world coordinates, column 3 the camera centre, column 4 [H, W, focal] at the resolution COLMAP saw
(the full-size photos). The images are matched to the rows in sorted file-name order, as LLFF does.

Conversion: the OpenCV camera-to-world rotation is [right, down, forward] = [col1, col0, -col2];
R = that^T, t = -R C. The principal point is the image centre (LLFF and NeRF state none): in our
convention, with pixel centres at integers, cx = (W - 1) / 2, cy = (H - 1) / 2. (NeRF's ray code
uses W / 2 on integer pixel indices, half a pixel off; COLMAP's SIMPLE_RADIAL fit of the same
photos has cx = W / 2 with its pixel origin at the corner, which is (W - 1) / 2 here.) K is given
for [H, W] and rescaled to the images found with `Camera.scaled`: images_8 of 4032x3024 photos is
504x378 and gets fx = focal / 8, cx = 251.5.

Depth range: 0.9 x the smallest near bound and 1.1 x the largest far bound.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.validate import check_camera, finish_scene, fit_to_image, unique_names

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def llff_image_dir(folder: Path) -> Path:
    """The image folder LLFF would use: the smallest-resolution `images_<N>` (largest N), else `images/`."""
    sub = []
    for d in folder.iterdir():
        if d.is_dir() and d.name.startswith("images_") and d.name[7:].isdigit():
            sub.append((int(d.name[7:]), d))
    if sub:
        return max(sub)[1]
    if (folder / "images").is_dir():
        return folder / "images"
    raise SceneError(f"LLFF scene {folder} has no image folder: put the photos in images/ (or images_8/ etc.) "
                     "beside poses_bounds.npy")


def list_images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def llff_to_opencv(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """An LLFF 3x4 camera-to-world [down, right, backwards | centre] -> (R, t) world-to-camera, OpenCV axes."""
    down, right, back, centre = pose[:, 0], pose[:, 1], pose[:, 2], pose[:, 3]
    c2w = np.stack([right, down, -back], axis=1)  # columns: x right, y down, z forward
    R = c2w.T
    return R, -R @ centre


def load_llff(path: Path, images: Path | None = None) -> Scene:
    """Load `poses_bounds.npy` (a file, or the folder that holds it) with its images.

    Args:
        path: poses_bounds.npy.
        images: the image folder to use; default: see `llff_image_dir`.
    """
    path = Path(path)
    try:
        arr = np.load(path, allow_pickle=False)
    except PermissionError:
        raise SceneError(f"pose file {path} cannot be read: permission denied: make it readable (chmod a+r)") from None
    except Exception as e:  # numpy's header parser raises ValueError, SyntaxError, tokenize errors, ...
        reason = " ".join(str(e).split())[:160] or type(e).__name__
        raise SceneError(f"pose file {path} cannot be read as a .npy array ({reason}): "
                         "it may be truncated; copy poses_bounds.npy again") from None
    if arr.ndim != 2 or arr.shape[1] not in (15, 17) or arr.shape[0] == 0:
        raise SceneError(f"pose file {path} has shape {tuple(arr.shape)}: LLFF poses_bounds.npy is (N, 17) "
                         "(a 3x5 pose per row, then near and far)")
    arr = arr.astype(np.float64)
    folder = Path(images) if images is not None else llff_image_dir(path.parent)
    if not folder.is_dir():
        raise SceneError(f"image folder {folder} does not exist: give the folder with the LLFF photos")
    files = list_images(folder)
    if len(files) != arr.shape[0]:
        raise SceneError(f"pose file {path} has {arr.shape[0]} poses but {folder} holds {len(files)} images: "
                         "LLFF pairs them in sorted order, so the counts must match")
    names = unique_names([f.name for f in files])
    views = []
    for i, (row, img, name) in enumerate(zip(arr, files, names)):
        where = f"pose file {path}, row {i} (view {name!r})"
        if not np.isfinite(row).all():
            raise SceneError(f"{where}: the pose contains NaN or inf: fix the pose or remove the view")
        pose = row[:15].reshape(3, 5)  # (3, 5) row-major
        H, W, focal = pose[:, 4]
        if not (H >= 1 and W >= 1):
            raise SceneError(f"{where}: the stated image size {W:g}x{H:g} is not positive: fix column 4 (hwf)")
        R, t = llff_to_opencv(pose[:, :4])
        K = [[focal, 0.0, (W - 1) / 2], [0.0, focal, (H - 1) / 2], [0.0, 0.0, 1.0]]
        cam = check_camera(Camera.from_lists(K, R, t, round(W), round(H)), where)
        cam = fit_to_image(cam, image_size(img), where, img)
        views.append(View(name=name, image_path=img, camera=cam))
    depth_range = None
    if arr.shape[1] == 17:
        bounds = arr[:, 15:17]
        depth_range = (0.9 * float(bounds[:, 0].min()), 1.1 * float(bounds[:, 1].max()))
    return finish_scene(views, depth_range, path, "llff")
