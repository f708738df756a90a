"""Lens distortion of posed photos: how large it is, and undistorting images with OpenCV.

Coefficients are OpenCV's (k1, k2, p1, p2[, k3[, k4, k5, k6]]) acting on normalised image
coordinates, so they hold for any image size once K is scaled to it. K is in the fadiv pixel
convention (centre of the top-left pixel at (0, 0)), which is OpenCV's.
"""

from __future__ import annotations

import numpy as np
import torch

UNDISTORT_ABOVE_PX = 1.0  # distortion moving the image corners by more than this is undistorted by default


def corner_displacement(K, distortion, width: int, height: int) -> float:
    """The largest distance (pixels) between where the pinhole model and the distorted lens put a
    point seen at one of the four image corners.

    Args:
        K: (3, 3) intrinsics for width x height.
        distortion: OpenCV coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
    """
    import cv2

    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(distortion, dtype=np.float64)
    if not dist.size or not np.any(dist):
        return 0.0
    corners = np.array([[0, 0], [width - 1, 0], [0, height - 1], [width - 1, height - 1]], dtype=np.float64)
    xn = (corners - K[:2, 2]) / np.diag(K)[:2]  # normalised pinhole coordinates (skew ignored)
    pts = np.concatenate([xn, np.ones((4, 1))], axis=1)
    moved, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    return float(np.linalg.norm(moved.reshape(-1, 2) - corners, axis=1).max())


def distortion_warning(head: str, K, distortion, width: int, height: int, undistort: bool,
                       ignored_hint: str = "") -> tuple[str, bool]:
    """(warning, whether to undistort) for a camera with lens distortion at width x height: undistorted
    when it moves the image corners by more than `UNDISTORT_ABOVE_PX` and `undistort` is set.

    Args:
        head: the start of the warning, naming the file and the coefficients; what the distortion does
            follows it after a space.
        K: (3, 3) intrinsics for width x height.
        distortion: OpenCV coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]).
        ignored_hint: said after the warning when the distortion is ignored.
    """
    d = corner_displacement(K, distortion, width, height)
    if d > UNDISTORT_ABOVE_PX and undistort:
        return (f"{head} moves the image corners by {d:.2g} px at {width}x{height}: the images are undistorted "
                "(OpenCV, same K) before use (--no-undistort uses them as they are)"), True
    why = " (--no-undistort)" if d > UNDISTORT_ABOVE_PX else ""
    return (f"{head} is ignored{why}: expect errors of up to {d:.2g} px near the image corners at "
            f"{width}x{height}{ignored_hint}"), False


def undistort_image(image: torch.Tensor, K, distortion) -> torch.Tensor:
    """The pinhole image with intrinsics K of a photo taken through the distorted lens.

    Args:
        image: (3, H, W) float32 photo.
        K: (3, 3) intrinsics of the photo (and of the result).
        distortion: OpenCV coefficients.
    Returns:
        (3, H, W) float32; pixels that fall outside the photo repeat its border.
    """
    import cv2

    _, h, w = image.shape
    K = np.asarray(K, dtype=np.float64)
    map1, map2 = cv2.initUndistortRectifyMap(K, np.asarray(distortion, dtype=np.float64), None, K, (w, h),
                                             cv2.CV_32FC1)
    arr = np.ascontiguousarray(image.permute(1, 2, 0).numpy())
    out = cv2.remap(arr, map1, map2, interpolation=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    out = np.clip(out, 0.0, 1.0)  # cubic overshoots at edges
    return torch.from_numpy(np.ascontiguousarray(out)).permute(2, 0, 1).contiguous()
