"""Depth ranges: the one checked (near, far) value, and its estimate from posed views for scenes that give none.

`DepthRange` is how every part of fadiv holds a plane range (scene files, --near/--far, the PSV):
one check, one error class (`DepthRangeError`), one "give both --near and --far" rule.

Estimation (`estimate_depth_range`): SIFT features are matched between every pair of input views (Lowe's ratio test), matches far from
the epipolar line of the known cameras are dropped, the rest are triangulated with the known
cameras, and points in front of both cameras with a small reprojection error and enough parallax
are kept. Robust percentiles of their depths in the input cameras, widened in disparity by a
margin (targets beyond the inputs see the scene nearer or farther), give (near, far). The cameras
are trusted: this never changes a pose.
"""

from __future__ import annotations

import math
from dataclasses import InitVar, dataclass, field

import numpy as np
import torch

from fadiv_cli.errors import BadOptionError, DepthRangeError, SceneError
from fadiv_cli.geometry import Camera

OPTIONS = "--near/--far"
DEPTH_LIMITS = (1e-12, 1e12)  # scene units: beyond them a range is a unit mistake, not a scene
MAX_DEPTH_RATIO = 1e6  # far / near: planes spread over more than this cannot sample any of it usefully


@dataclass(frozen=True)
class DepthRange:
    """A depth range in scene units, checked on construction: two finite numbers, 0 < near < far,
    within DEPTH_LIMITS and with far / near at most MAX_DEPTH_RATIO.

    Attributes:
        near, far: the nearest and farthest plane depths, floats.
        where: what gave the range (e.g. "--near/--far", "pose file x.json, depth_range"); every
            error message starts with it.
    `option=True` (not stored) marks a range given on the command line: its errors exit with 2.
    Unpacks as a pair: `near, far = DepthRange(2, 20)`.

    Raises:
        DepthRangeError naming `where`, what is wrong and the fix.
    """

    near: float
    far: float
    where: str = field(default="depth range", compare=False)
    option: InitVar[bool] = False

    def __post_init__(self, option: bool) -> None:
        def fail(problem: str):
            raise DepthRangeError(f"{self.where}: {problem}", exit_code=2 if option else 1)

        try:
            near, far = float(self.near), float(self.far)
        except (TypeError, ValueError):
            from fadiv_cli.textio import shorten

            fail(f"depth range must be two numbers [near, far], got {shorten(self.near, 40)}, {shorten(self.far, 40)}")
        if not (math.isfinite(near) and math.isfinite(far)):
            fail(f"depth range must be finite, got near={near:g}, far={far:g}: give 0 < near < far")
        if near <= 0:
            fail(f"near must be positive, got near={near:g}: give 0 < near < far")
        if near >= far:
            fail(f"near ({near:g}) must be less than far ({far:g}): give 0 < near < far")
        lo, hi = DEPTH_LIMITS
        if near < lo or far > hi:
            fail(f"depth range [{near:g}, {far:g}] is outside [{lo:g}, {hi:g}]: give the depths in the scene's units "
                 "(e.g. metres)")
        if far / near > MAX_DEPTH_RATIO:
            fail(f"far ({far:g}) is {far / near:.3g} times near ({near:g}): planes cannot cover such a range; give "
                 f"far/near of at most {MAX_DEPTH_RATIO:g}")
        object.__setattr__(self, "near", near)
        object.__setattr__(self, "far", far)

    @classmethod
    def from_options(cls, near: float | None, far: float | None) -> "DepthRange | None":
        """The range of --near/--far: None when neither is given, BadOptionError when only one is."""
        if (near is None) != (far is None):
            raise BadOptionError("give both --near and --far, or neither")
        return None if near is None else cls(near, far, OPTIONS, option=True)

    def __iter__(self):
        yield self.near
        yield self.far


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
    X, pairs = _triangulate_views(views, ratio=ratio, max_side=max_side, max_features=max_features,
                                  max_error_px=max_error_px, min_parallax_deg=min_parallax_deg)
    names = " and ".join(str(v.name) for v in views)
    if len(X) < min_points:
        raise SceneError(
            f"could not estimate the depth range from the input views {names}: only {len(X)} feature matches "
            f"survived triangulation (need {min_points}; the views may be textureless, too far apart, or their "
            "poses may not fit the images): pass --near and --far in scene units"
        )
    z = np.concatenate([_depths_in(v.camera, X) for v in views])
    lo, hi = (float(np.percentile(z, p)) for p in percentiles)
    if not (lo > 0 and hi >= lo and math.isfinite(hi)):
        raise SceneError(f"could not estimate the depth range from the input views {names}: pass --near and --far")
    near, far = _widen_in_disparity(lo, hi, margin, far_margin)
    info = DepthRangeInfo(
        num_points=len(X), pairs=pairs, depth_percentiles=(lo, hi), percentiles=tuple(percentiles),
        margin=(margin, far_margin),
    )
    return near, far, info


def _triangulate_views(views: list, *, ratio: float, max_side: int, max_features: int, max_error_px: float,
                       min_parallax_deg: float) -> tuple[np.ndarray, list[tuple[str, str, int]]]:
    """World points (N, 3) triangulated from every pair of `views`, and (name_a, name_b, kept) per pair.

    Features are found on images shrunk to `max_side` (K scaled with them); the pixel tolerance
    shrinks with the images of the pair.
    """
    feats, cams = [], []
    for v in views:
        gray, s = _gray_u8(v.image(), max_side)
        cams.append(v.camera.scaled(gray.shape[1], gray.shape[0]) if s < 1.0 else v.camera)
        feats.append((*_features(gray, max_features), s))
    points, pairs = [], []
    for i in range(len(views)):
        for j in range(i + 1, len(views)):
            (pts_i, desc_i, s_i), (pts_j, desc_j, s_j) = feats[i], feats[j]
            idx = _match(desc_i, desc_j, ratio)
            X = triangulate_pair(cams[i], cams[j], pts_i[idx[:, 0]], pts_j[idx[:, 1]], max_error_px * min(s_i, s_j),
                                 min_parallax_deg)
            pairs.append((views[i].name, views[j].name, len(X)))
            points.append(X)
    return (np.concatenate(points, 0) if points else np.zeros((0, 3))), pairs


def _depths_in(cam: Camera, X: np.ndarray) -> np.ndarray:
    """Depths (M,) of the world points X (N, 3) in front of `cam` (camera z > 0)."""
    z = (X @ cam.R.numpy().T + cam.t.numpy())[:, 2]
    return z[z > 0]


def _widen_in_disparity(lo: float, hi: float, margin: float, far_margin: float) -> tuple[float, float]:
    """(near, far): the disparity range [1 / hi, 1 / lo] widened by `margin` of its span at both ends
    (planes are spaced evenly in disparity), the far disparity kept at least `far_margin` / hi."""
    span = 1.0 / lo - 1.0 / hi
    near = 1.0 / (1.0 / lo + margin * span)
    far = 1.0 / max(1.0 / hi - margin * span, far_margin / hi)
    return near, far
