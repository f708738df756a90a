"""Estimate a scene's depth range from its posed input views, for scenes that give none.

SIFT features are matched between every pair of input views (Lowe's ratio test), matches far from
the epipolar line of the known cameras are dropped, the rest are triangulated with the known
cameras, and points in front of both cameras with a small reprojection error and enough parallax
are kept. Robust percentiles of their depths in the input cameras, widened in disparity by a
margin (targets beyond the inputs see the scene nearer or farther), give (near, far). The cameras are trusted: this never changes a pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera


@dataclass
class DepthRangeInfo:
    """How a depth range was estimated.

    Attributes:
        num_points: triangulated points that passed every check.
        pairs: (name_a, name_b, points kept) for each pair of views matched.
        depth_percentiles: (low, high) percentile depths before the margin.
        percentiles: the percentile levels used.
        margin: (margin, far_margin) as passed to `estimate_depth_range`.
    """

    num_points: int
    pairs: list[tuple[str, str, int]] = field(default_factory=list)
    depth_percentiles: tuple[float, float] = (math.nan, math.nan)
    percentiles: tuple[float, float] = (1.0, 99.0)
    margin: tuple[float, float] = (0.25, 0.5)

    def __str__(self) -> str:
        lo, hi = self.depth_percentiles
        names = ", ".join(f"{a}-{b}" for a, b, _ in self.pairs)
        return (
            f"from {self.num_points} triangulated feature matches ({names}); depth p{self.percentiles[0]:g} "
            f"{lo:.4g}, p{self.percentiles[1]:g} {hi:.4g}"
        )


def _gray_u8(image: torch.Tensor, max_side: int) -> tuple[np.ndarray, float]:
    """(H', W') uint8 luminance of a (3, H, W) [0, 1] image, shrunk so its long side <= max_side."""
    import cv2

    arr = image.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy()
    gray = (arr @ np.array([0.299, 0.587, 0.114], np.float32) * 255.0 + 0.5).astype(np.uint8)
    h, w = gray.shape
    s = min(1.0, max_side / max(h, w))
    if s < 1.0:
        gray = cv2.resize(gray, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return gray, s


def _projection(cam: Camera) -> np.ndarray:
    """3x4 projection matrix K [R | t], float64."""
    return (cam.K @ torch.cat([cam.R, cam.t[:, None]], 1)).numpy()


def _fundamental(a: Camera, b: Camera) -> np.ndarray:
    """F with x_b^T F x_a = 0 for pixels of cameras a and b."""
    R = (b.R @ a.R.T).numpy()
    t = (b.t - b.R @ a.R.T @ a.t).numpy()
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    return np.linalg.inv(b.K.numpy()).T @ tx @ R @ np.linalg.inv(a.K.numpy())


def _features(gray: np.ndarray, max_features: int):
    import cv2

    sift = cv2.SIFT_create(nfeatures=max_features)
    kps, desc = sift.detectAndCompute(gray, None)
    pts = np.array([k.pt for k in kps], np.float64).reshape(-1, 2)
    return pts, desc


def _match(desc_a, desc_b, ratio: float) -> np.ndarray:
    """(M, 2) index pairs passing Lowe's ratio test, mutual best matches only."""
    import cv2

    if desc_a is None or desc_b is None or len(desc_a) < 2 or len(desc_b) < 2:
        return np.zeros((0, 2), np.int64)
    bf = cv2.BFMatcher(cv2.NORM_L2)
    ab = bf.knnMatch(desc_a, desc_b, k=2)
    ba = {m.queryIdx: m.trainIdx for m in bf.match(desc_b, desc_a)}
    out = []
    for pair in ab:
        if len(pair) < 2:
            continue
        m, n = pair
        if m.distance < ratio * n.distance and ba.get(m.trainIdx) == m.queryIdx:
            out.append((m.queryIdx, m.trainIdx))
    return np.array(out, np.int64).reshape(-1, 2)


def triangulate_pair(
    a: Camera, b: Camera, pa: np.ndarray, pb: np.ndarray, max_error_px: float, min_parallax_deg: float
) -> np.ndarray:
    """Triangulate matched pixels pa, pb (N, 2) of cameras a, b; (M, 3) world points that pass.

    A point passes when its epipolar distance and its reprojection error in both views are below
    `max_error_px`, it lies in front of both cameras, and its rays meet at `min_parallax_deg` or more.
    """
    import cv2

    if len(pa) == 0:
        return np.zeros((0, 3))
    Fm = _fundamental(a, b)
    ha = np.concatenate([pa, np.ones((len(pa), 1))], 1)
    hb = np.concatenate([pb, np.ones((len(pb), 1))], 1)
    lines = ha @ Fm.T  # epipolar lines in b, (N, 3)
    epi = np.abs(np.sum(lines * hb, 1)) / np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)
    keep = epi < max_error_px
    pa, pb = pa[keep], pb[keep]
    if len(pa) == 0:
        return np.zeros((0, 3))
    Xh = cv2.triangulatePoints(_projection(a), _projection(b), pa.T, pb.T)  # (4, N)
    w = Xh[3]
    ok = np.abs(w) > 1e-12
    X = (Xh[:3, ok] / w[ok]).T  # (M, 3)
    pa, pb = pa[ok], pb[ok]
    good = np.ones(len(X), bool)
    for cam, p in ((a, pa), (b, pb)):
        R, t, K = cam.R.numpy(), cam.t.numpy(), cam.K.numpy()
        Xc = X @ R.T + t
        z = Xc[:, 2]
        good &= z > 1e-12
        proj = Xc @ K.T
        err = np.hypot(proj[:, 0] / np.where(good, z, 1) - p[:, 0], proj[:, 1] / np.where(good, z, 1) - p[:, 1])
        good &= err < max_error_px
    ca, cb = a.center.numpy(), b.center.numpy()
    ra, rb = X - ca, X - cb
    cosang = np.sum(ra * rb, 1) / np.maximum(np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1), 1e-300)
    good &= cosang < math.cos(math.radians(min_parallax_deg))
    return X[good]


def estimate_depth_range(
    views: list,
    *,
    percentiles: tuple[float, float] = (1.0, 99.0),
    margin: float = 0.25,
    far_margin: float = 0.5,
    min_points: int = 12,
    ratio: float = 0.8,
    max_side: int = 1024,
    max_features: int = 4000,
    max_error_px: float = 2.0,
    min_parallax_deg: float = 0.05,
) -> tuple[float, float, DepthRangeInfo]:
    """(near, far, info): the depth range of the scene seen by the posed `views`.

    Args:
        views: 2 or more objects with `.name`, `.camera` (Camera) and `.image()` ((3, H, W) [0, 1]),
            i.e. `fadiv_cli.scenes.View`.
        percentiles: robust low/high percentiles of the point depths (in every input camera).
        margin: the disparity range [1 / p_high, 1 / p_low] is widened by this fraction of its span
            at both ends.
        far_margin: the far disparity stays at least this fraction of 1 / p_high (so far is at
            most p_high / far_margin).
        min_points: fewer surviving points than this is a failure.
        ratio: Lowe's ratio for descriptor matches.
        max_side: images are shrunk to this long side for matching (K scaled with them).
        max_error_px: epipolar and reprojection tolerance, in pixels of the full-size image.
        min_parallax_deg: points whose two rays meet at a smaller angle are too uncertain to keep.
    Returns:
        near, far (floats, 0 < near < far) and a DepthRangeInfo.
    Raises:
        SceneError when too few points survive (textureless views, wrong poses, no baseline).
    """
    if len(views) < 2:
        raise SceneError("estimating a depth range needs at least 2 input views: pass --near and --far")
    feats = []
    cams = []
    for v in views:
        gray, s = _gray_u8(v.image(), max_side)
        cam = v.camera
        small = cam.scaled(gray.shape[1], gray.shape[0]) if s < 1.0 else cam
        pts, desc = _features(gray, max_features)
        feats.append((pts, desc, s))
        cams.append(small)
    points = []
    pairs = []
    for i in range(len(views)):
        for j in range(i + 1, len(views)):
            idx = _match(feats[i][1], feats[j][1], ratio)
            s = min(feats[i][2], feats[j][2])
            X = triangulate_pair(
                cams[i], cams[j], feats[i][0][idx[:, 0]], feats[j][0][idx[:, 1]], max_error_px * s, min_parallax_deg
            )
            pairs.append((views[i].name, views[j].name, len(X)))
            points.append(X)
    X = np.concatenate(points, 0) if points else np.zeros((0, 3))
    names = " and ".join(str(v.name) for v in views)
    if len(X) < min_points:
        raise SceneError(
            f"could not estimate the depth range from the input views {names}: only {len(X)} feature matches "
            f"survived triangulation (need {min_points}; the views may be textureless, too far apart, or their "
            "poses may not fit the images): pass --near and --far in scene units"
        )
    depths = []
    for v in views:
        Xc = X @ v.camera.R.numpy().T + v.camera.t.numpy()
        z = Xc[:, 2]
        depths.append(z[z > 0])
    z = np.concatenate(depths)
    lo, hi = (float(np.percentile(z, p)) for p in percentiles)
    if not (lo > 0 and hi >= lo and math.isfinite(hi)):
        raise SceneError(f"could not estimate the depth range from the input views {names}: pass --near and --far")
    # widen in disparity (where the planes are spaced evenly) by `margin` of the span at both ends;
    # the far end never goes beyond p_high / far_margin
    span = 1.0 / lo - 1.0 / hi
    near = 1.0 / (1.0 / lo + margin * span)
    far = 1.0 / max(1.0 / hi - margin * span, far_margin / hi)
    info = DepthRangeInfo(
        num_points=len(X), pairs=pairs, depth_percentiles=(lo, hi), percentiles=tuple(percentiles),
        margin=(margin, far_margin),
    )
    return near, far, info
