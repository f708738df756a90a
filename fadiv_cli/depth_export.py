"""The depth a render exports (`fadiv render --depth DIR`): from the plane index to scene depth, its
16-bit and colour encodings, and `depth.json`, the description written beside the files.

A renderer that knows which plane each pixel comes from returns `plane_index` (B, H, W): the expected
(fractional) plane index of its soft-argmin over the D planes, NaN where no input view sees the
pixel. The depth of a pixel is the plane depths interpolated at that index, linearly in disparity
between the two neighbouring planes (the planes are spread in disparity), converted to scene units
by dividing by the render's scene scale (`fadiv_cli.render.DepthPlan.scale`), as `masks.json`'s
`plane_depths_scene_units` are.

Files per frame i (NNNNNN = i with 6 digits):
- NNNNNN.npy: float32 (H, W), depth in scene units, NaN where no view sees the pixel.
- NNNNNN.png: 16-bit grey, depth = value * png16_scale (scene units); 0 = no depth.
- NNNNNN_color.png: 8-bit colour preview: inverse depth over the plane range with the turbo colour
  map (red near, blue far), the same mapping for every frame; black = no depth.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

PNG16_MAX = 65535
HOLE_COLOR = (0, 0, 0)

DEPTH_FILES = {
    "npy": "NNNNNN.npy: float32 (H, W), depth in scene units, NaN where no input view sees the pixel",
    "png16": "NNNNNN.png: 16-bit grey, depth = value * png16_scale in scene units; value 0: no depth",
    "color": "NNNNNN_color.png: 8-bit colour preview, inverse depth over the plane range (turbo: red near, "
             "blue far), the same colours for every frame; black: no depth",
}
DEPTH_MEANING = (
    "expected depth along the target camera's optical axis (z in camera coordinates, not the distance "
    "to the camera centre): the plane depths interpolated at the renderer's expected plane index of its "
    "soft-argmin over the planes, linearly in disparity between neighbouring planes"
)


def index_to_depth(plane_index: torch.Tensor, depths: torch.Tensor) -> torch.Tensor:
    """Depth at a fractional plane index.

    Args:
        plane_index: (..., H, W) float, in 0..D-1 (values outside are clamped), NaN where unknown.
        depths: (D,) plane depths, near first (the units of the result).
    Returns:
        (..., H, W) float32: between planes k and k+1 the depth whose disparity is the linear
        interpolation of theirs at the index; NaN where the index is NaN.
    """
    disp = 1.0 / depths.detach().double().cpu()  # (D,)
    idx = plane_index.detach().double().cpu()
    D = int(disp.shape[0])
    if D == 1:
        out = torch.full_like(idx, float(1.0 / disp[0]))
    else:
        f = idx.nan_to_num(0.0).clamp(0, D - 1)
        k = f.floor().clamp(max=D - 2).long()
        a = f - k
        out = 1.0 / ((1 - a) * disp[k] + a * disp[k + 1])
    return out.masked_fill(torch.isnan(idx), float("nan")).float()


def png16_scale(far: float) -> float:
    """Scene units per count of the 16-bit PNG: the far plane maps to 65535."""
    return float(far) / PNG16_MAX


def encode_png16(depth: np.ndarray, scale: float) -> np.ndarray:
    """(H, W) float depth -> (H, W) uint16 round(depth / scale), at least 1; 0 where NaN."""
    d = np.asarray(depth, dtype=np.float64)
    hole = ~np.isfinite(d)
    v = np.clip(np.round(np.where(hole, 0.0, d) / scale), 1, PNG16_MAX)
    return np.where(hole, 0, v).astype(np.uint16)


def colorize(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """(H, W) float depth -> (H, W, 3) uint8 RGB: inverse depth over [near, far] with the turbo
    colour map (red near, blue far); black where NaN."""
    import cv2

    d = np.asarray(depth, dtype=np.float64)
    hole = ~np.isfinite(d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (1.0 / np.where(hole, far, d) - 1.0 / far) / (1.0 / near - 1.0 / far)
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)
    grey = np.round(t * 255).astype(np.uint8)
    rgb = cv2.applyColorMap(grey, cv2.COLORMAP_TURBO)[..., ::-1]  # OpenCV gives BGR
    rgb = np.ascontiguousarray(rgb)
    rgb[hole] = HOLE_COLOR
    return rgb


def depth_color(depth: torch.Tensor, info: dict) -> np.ndarray:
    """(H, W) depth in scene units -> (H, W, 3) uint8 colour preview over the colour range of a
    `depth_info` dict (the same colours for every frame of a render)."""
    near, far = info["color_range_scene_units"]
    return colorize(depth.detach().float().cpu().numpy(), near, far)


def depth_info(model, plane_depths: list[float], scene_scale: float = 1.0,
               weights_source: str | None = None) -> dict[str, Any]:
    """The companion JSON of a depth folder (`depth.json`).

    Args:
        model: the renderer whose depth was written.
        plane_depths: (D,) depths of the planes as swept (the network's units), near to far.
        scene_scale: factor the scene was scaled by before the sweep (depth in scene units =
            swept depth / scene_scale).
        weights_source: where the weights came from (default: the model's `weights_source`).
    """
    scene = [float(d) / float(scene_scale) for d in plane_depths]
    near, far = scene[0], scene[-1]
    scale = png16_scale(far)
    return {
        "model": str(getattr(model, "name", "unknown")),
        "weights": weights_source if weights_source is not None else getattr(model, "weights_source", None),
        "meaning": DEPTH_MEANING,
        "units": "scene units (those of the scene's camera positions)",
        "files": DEPTH_FILES,
        "png16_scale": scale,
        "png16_decode": f"depth = value * {scale:.9g} (scene units); value 0: no depth",
        "depth_range_scene_units": [near, far],
        "color_range_scene_units": [near, far],
        "num_planes": len(plane_depths),
        "plane_depths_scene_units": scene,
        "plane_depths": [float(d) for d in plane_depths],
        "scene_scale": float(scene_scale),
    }
