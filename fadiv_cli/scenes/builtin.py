"""Scenes that ship with the installed packages, named `skimage:<name>`.

`skimage:motorcycle`: the rectified Middlebury 2014 "Motorcycle" stereo pair shipped by
scikit-image (`skimage.data.stereo_motorcycle()`, files `motorcycle_left.png`,
`motorcycle_right.png`, `motorcycle_disp.npz` in skimage/data), 741x500. Calibration from its
docstring: focal 994.978 px, principal point (311.193, 254.877), principal point dx 31.086
(right camera cx = left cx + dx), baseline 193.001 mm. Those numbers are the full-resolution
calibration (2964x2000) divided by 4; with pixel centres at integers an exact 4x downsample maps
x to (x + 0.5) / 4 - 0.5, so the principal point here is the docstring's minus 0.375 px (in both
cameras; the disparity relation is unchanged). Poses in metres: R = I, left t = 0, right
t = (-0.193001, 0, 0). Depth Z = f b / (d + dx); the depth range spans the ground-truth depths
with a 10% margin (about 1.9 to 5.5 m).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.validate import check_camera, finish_scene

MOTORCYCLE = dict(focal=994.978, cx=311.193, cy=254.877, dx=31.086, baseline_mm=193.001, downsample=4)

BUILTIN = ("skimage:motorcycle",)


def skimage_data_dir() -> Path:
    try:
        import skimage
    except ImportError:
        raise SceneError("the built-in scene skimage:motorcycle needs scikit-image: pip install scikit-image") from None
    return Path(skimage.__file__).resolve().parent / "data"


def motorcycle_depths(disp_path: Path) -> np.ndarray:
    """Ground-truth depths in metres of the left view (finite pixels only), shape (N,)."""
    c = MOTORCYCLE
    disp = np.load(disp_path)["arr_0"].astype(np.float64)
    disp = disp[np.isfinite(disp)]
    return c["focal"] * c["baseline_mm"] / 1000.0 / (disp + c["dx"])


def load_builtin(name: str) -> Scene:
    """Load a built-in scene by name (`skimage:motorcycle`)."""
    if name != "skimage:motorcycle":
        raise SceneError(f"unknown built-in scene {name!r}: the built-in scenes are {', '.join(BUILTIN)}")
    folder = skimage_data_dir()
    c = MOTORCYCLE
    shift = 0.5 / c["downsample"] - 0.5  # x_quarter = (x_full + 0.5) / 4 - 0.5 = x_full / 4 + shift
    cx, cy = c["cx"] + shift, c["cy"] + shift
    b = c["baseline_mm"] / 1000.0
    views = []
    for side, cx_side, tx in (("left", cx, 0.0), ("right", cx + c["dx"], -b)):
        img = folder / f"motorcycle_{side}.png"
        if not img.is_file():
            raise SceneError(f"built-in scene {name}: {img} is missing: reinstall scikit-image")
        w, h = image_size(img)
        K = [[c["focal"], 0.0, cx_side], [0.0, c["focal"], cy], [0.0, 0.0, 1.0]]
        cam = check_camera(Camera.from_lists(K, torch.eye(3), [tx, 0.0, 0.0], w, h), f"built-in scene {name}")
        views.append(View(name=side, image_path=img, camera=cam))
    disp_path = folder / "motorcycle_disp.npz"
    depth_range = None
    if disp_path.is_file():
        z = motorcycle_depths(disp_path)
        depth_range = (0.9 * float(z.min()), 1.1 * float(z.max()))
    return finish_scene(views, depth_range, folder, "skimage", where=f"built-in scene {name}")
