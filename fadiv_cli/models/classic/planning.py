"""Plane placement of the classical renderer: the D planes where the scene is, once per render.

A coarse sweep between the input views finds where the scene is (its checked matches:
`matching.scene_points`), and the D planes are spread over the given range with a density that
follows it, so that a loose range (a guess, LLFF bounds) does not leave the scene with a few coarse
planes. Where the range the first sweep found is narrower than the sweep, a second coarse sweep
over it refines it, so a loose range ends with the sweep a tight one makes (a tight range keeps its
one sweep); a range so loose that the coarse planes would step over the
scene is first narrowed to the inputs' triangulated feature matches (`sweep_range`). The checked
points, kept with the planes, also bound every pixel's planes (`bounds.depth_prior`).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
import torch

from fadiv_cli.models.classic.bounds import depth_prior
from fadiv_cli.models.classic.config import ClassicConfig
from fadiv_cli.models.classic.matching import scene_points
from fadiv_cli.models.classic.threads import single_threaded_ops


class _KeptLayouts:
    """The inputs' layouts a placement keeps for its frames: not part of its value (a copy, a
    pickle or `dataclasses.replace` of the placement starts without them)."""

    def __init__(self):
        self.layouts, self.lock = None, threading.Lock()

    def __deepcopy__(self, memo):
        return _KeptLayouts()

    def __reduce__(self):
        return (_KeptLayouts, ())


@dataclass(frozen=True, eq=False)
class PlanePlacement:
    """The planes of one render, placed where the scene is (`plan_planes`), and what bounds each
    pixel's planes: computed once per render and passed to every `render` call of it (its value
    is the fields below; what it keeps for its frames is no part of it).

    Attributes:
        depths: (D,) float64 plane depths, near first (the given ones when nothing was placed).
        points: (N, 4) float64 world points the planes were placed by, the fourth column 1 for
            an ambiguous match and 0 for a checked one (`bounds.depth_prior`); None: no plan.
        config: the settings the plan was made with; its `prior*` ones bound the pixels' planes.

    It also keeps the inputs' layouts for the warps of its frames (`source_layouts`).
    """

    depths: torch.Tensor
    points: torch.Tensor | None
    config: ClassicConfig
    _kept: _KeptLayouts = field(default_factory=_KeptLayouts, init=False, repr=False, compare=False)

    def source_layouts(self, images: torch.Tensor, sources: list):
        """The `fadiv_cli.psv.SourceLayouts` of `images` (V, 3, H, W) on the CPU seen by `sources`:
        made on the first call of a render and kept with the placement for its later frames (the
        same frames as made anew: the layouts depend on the inputs alone, and are made again for
        other inputs or cameras, or when the images were written since: `SourceLayouts.matches`)."""
        from fadiv_cli.psv import SourceLayouts

        kept = self._kept
        with kept.lock:
            if kept.layouts is None or not kept.layouts.matches(images, sources):
                kept.layouts = SourceLayouts(images, sources)
            return kept.layouts

    def bounds(self, targets: list, size: tuple[int, int] | None = None, core: bool = False) -> torch.Tensor | None:
        """Allowed planes per pixel (B, 2, H, W) int64 [first, last] of the B `targets` (all of one
        size), from the points around each pixel (`bounds.depth_prior`); None: no points, or
        `prior` off (every plane). With `size` (h, w): on that grid, (B, 2, h, w), each of its
        pixels with the bounds of its nearest target pixel (as `cost.shrink_bounds` of the
        full bounds, for the costs at a lower resolution). With `core`: (B, 4, ...), rows 2 and 3
        the planes free of the `prior_soft` cost (`bounds.core_prior`)."""
        if self.points is None or not self.config.prior:
            return None
        d = self.depths.double().cpu()
        W, H = targets[0].width, targets[0].height
        return torch.stack([depth_prior(self.config, self.points, cam, d, H, W, size, core) for cam in targets])

    def check(self, depths: torch.Tensor) -> None:
        """ValueError unless `depths` (D,) are this placement's planes (a render's depths must be)."""
        d = depths.double().cpu()
        if d.shape != self.depths.shape or not torch.allclose(d, self.depths.double().cpu()):
            raise ValueError("the depths are not those of the plane placement: render with placement.depths")


def plan_planes(cfg: ClassicConfig, images: torch.Tensor, sources: list, targets: list,
                depths: torch.Tensor) -> PlanePlacement:
    """Plane depths where the scene is, for rendering `targets` from `images` seen by `sources`,
    and the scene points they were placed by (`PlanePlacement`).

    The coarse sweeps' checked points (`plan_scene_points`) are projected into a few targets
    spread over the list; the D planes are spread in disparity over the range their depths span
    (`plan_quantile` to 1 - `plan_quantile`, widened by `plan_margin` of it on each side, within
    the given range), a `plan_share` of them with a density that follows the histogram of the
    depths and the rest evenly (`spread_planes`).

    Args:
        images: (V, 3, H, W) input images in [0, 1] (on any device: the plan runs on the CPU);
            sources: their V cameras;
        targets: the target cameras; depths: (D,) the planes over the given range, near first.
    Returns:
        The placement: depths (D,) float64, near first, within [depths[0], depths[-1]], with the
        points; `depths` itself and no points when `plan` is off or too few confident matches
        are found.
    """
    planned, points = _placed(cfg, images.detach().cpu(), sources, targets, depths.cpu())
    return PlanePlacement(planned, points, cfg)


def _placed(cfg: ClassicConfig, images, sources, targets, depths) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(depths, points) of `plan_planes`: the given depths and None when nothing is placed."""
    D = int(depths.shape[0])
    if not cfg.plan or D < 4 or len(sources) < 2:
        return depths, None
    near, far = float(depths[0]), float(depths[-1])
    workers = max(1, cfg.threads or torch.get_num_threads())
    with single_threaded_ops(True):  # small arrays: threads within an op only contend
        sweep_near, sweep_far = sweep_range(cfg, images, sources, near, far)
        P, A, step_u = plan_scene_points(cfg, images, sources, sweep_near, sweep_far, workers)
    if P is None:
        return depths, None
    u = target_disparities(P, targets)
    if u.numel() < 50:
        return depths, None
    lo, hi = (float(q) for q in torch.quantile(u.float(), torch.tensor([cfg.plan_quantile, 1 - cfg.plan_quantile])))
    pad = cfg.plan_margin * (hi - lo) + step_u
    lo, hi = max(1.0 / far, lo - pad), min(1.0 / near, hi + pad)
    if hi <= lo:
        return depths, None
    planned = spread_planes(cfg, u, lo, hi, D, sources)
    if A is not None:  # the ambiguous matches travel with the checked points, flagged
        P = torch.cat([torch.cat([P, torch.zeros(len(P), 1, dtype=P.dtype)], 1),
                       torch.cat([A, torch.ones(len(A), 1, dtype=A.dtype)], 1)])
    return planned, P


def target_disparities(P: torch.Tensor, targets: list) -> torch.Tensor:
    """Disparities (M,) of the points P (N, 3) world in view of a few targets spread over the list
    (about 8, and the last)."""
    step = max(1, len(targets) // 8)
    disp = []
    for cam in list(targets)[::step] + [targets[-1]]:
        Xc = cam.R @ P.T + cam.t[:, None]  # (3, N)
        zc = Xc[2]
        front = zc > 1e-9
        uv = (cam.K @ Xc[:, front]) / zc[front]
        inside = (uv[0] > -0.5) & (uv[0] < cam.width - 0.5) & (uv[1] > -0.5) & (uv[1] < cam.height - 0.5)
        disp.append(1.0 / zc[front][inside])
    return torch.cat(disp)


class PlanView:
    """An input view as `fadiv_cli.depth_range.estimate_depth_range` reads it: name, camera, image()."""

    def __init__(self, name: str, camera, image: torch.Tensor):
        self.name, self.camera, self._image = name, camera, image

    def image(self) -> torch.Tensor:
        return self._image


def _widest(sources: list) -> tuple[float, float]:
    """(mean focal length in pixels, largest baseline between two of the cameras)."""
    f = sum(float(c.K[0, 0]) for c in sources) / len(sources)
    return f, max(float((a.center - b.center).norm()) for a, b in combinations(sources, 2))


def sweep_range(cfg: ClassicConfig, images: torch.Tensor, sources: list, near: float, far: float) -> tuple[float, float]:
    """(near, far) of the first coarse sweep: the given range, unless its `plan_coarse_planes`
    planes would step more than `plan_max_step` px between the widest pair of inputs at the
    sweep's resolution (a loose range, e.g. [0.1, 100], where the coarse planes step over the
    scene: which matches get checked then varies with the range, and so does the render); then
    the disparities of the inputs' triangulated feature matches
    (`fadiv_cli.depth_range.estimate_depth_range`, with its margins), widened evenly to what the
    coarse planes cover at that step, within the given range. The given range when the features
    give none."""
    from fadiv_cli.depth_range import estimate_depth_range
    from fadiv_cli.errors import SceneError

    if cfg.plan_max_step <= 0:
        return near, far
    H, W = images.shape[-2:]
    s = min(1.0, cfg.plan_size / max(H, W))
    f = s * sum(float(c.K[0, 0]) for c in sources) / len(sources)
    base = _widest(sources)[1]
    span = cfg.plan_max_step * max(cfg.plan_coarse_planes - 1, 1) / max(f * base, 1e-12)  # disparity
    u_near, u_far = 1.0 / near, 1.0 / far
    if u_near - u_far <= span:
        return near, far
    views = [PlanView(f"input {i}", cam, img) for i, (cam, img) in enumerate(zip(sources, images))]
    try:
        near_f, far_f, _ = estimate_depth_range(views)
    except SceneError:
        return near, far
    # the features' disparities, widened evenly to the span the coarse planes cover at the
    # largest step, kept inside the given range
    hi, lo = min(u_near, 1.0 / near_f), max(u_far, 1.0 / far_f)
    if hi <= lo:
        return near, far
    grow = max(0.0, span - (hi - lo)) / 2
    hi, lo = hi + grow, lo - grow
    if hi > u_near:
        hi, lo = u_near, lo - (hi - u_near)
    if lo < u_far:
        hi, lo = min(u_near, hi + (u_far - lo)), u_far
    return 1.0 / hi, 1.0 / lo


def plan_scene_points(cfg: ClassicConfig, images, sources, near: float, far: float, workers: int = 1):
    """(checked world points (N, 3) or None, ambiguous ones (M, 3) or None, disparity step of
    the last coarse sweep) for `plan_planes` (`matching.scene_points`, of the last sweep).

    The images (V, 3, H, W) are shrunk to `plan_size` px on their long side. The first sweep spans
    [near, far]; each further one (up to `plan_passes`) the range the points of the previous one
    span (its quantiles, widened), so that a loose range ends with the sweep a tight one would have
    made; where that range is not narrower in disparity than the previous sweep's (a tight range),
    the previous sweep stands.
    """
    small, cams = _shrunk(cfg, images, sources)
    Dc = cfg.plan_coarse_planes
    P, A = scene_points(cfg, small, cams, near, far, workers, ambiguous=True)
    step_u = (1.0 / near - 1.0 / far) / (Dc - 1)
    for _ in range(cfg.plan_passes - 1):
        if P is None or P.shape[0] < 50:
            break
        uz = torch.cat([1.0 / (c.R @ P.T + c.t[:, None])[2] for c in cams])
        uz = uz[torch.isfinite(uz) & (uz > 0)].float()
        lo, hi = (float(q) for q in torch.quantile(uz, torch.tensor([cfg.plan_quantile, 1 - cfg.plan_quantile])))
        # not bounded by the given range: a surface at its very end is then inside the sweep,
        # matched and checked like the rest (the planes themselves stay within the range)
        pad = cfg.plan_refine_margin * (hi - lo) + step_u
        lo, hi = max(0.5 / far, lo - pad), min(2.0 / near, hi + pad)
        if hi <= lo or hi - lo >= 1.0 / near - 1.0 / far:
            break  # not narrower than the sweep made: it would only be a coarser one (a tight range)
        P2, A2 = scene_points(cfg, small, cams, 1.0 / hi, 1.0 / lo, workers, ambiguous=True)
        if P2 is None or P2.shape[0] < 50:
            break
        P, A, step_u = P2, A2, (hi - lo) / (Dc - 1)
    return P, A, step_u


def _shrunk(cfg: ClassicConfig, images, sources) -> tuple[torch.Tensor, list]:
    """The images (V, 3, H, W) area-shrunk to `plan_size` px on their long side, (V, 3, h, w), and
    their cameras at that size."""
    import cv2

    _, _, H, W = images.shape
    s = min(1.0, cfg.plan_size / max(H, W))
    w, h = max(8, round(W * s)), max(8, round(H * s))
    # each image as (H, W, 3) float32 (cv2.merge: far faster than a transposing copy) shrunk in one call
    small = torch.from_numpy(np.stack([
        cv2.resize(cv2.merge([np.ascontiguousarray(c) for c in im.float().cpu().numpy()]), (w, h),
                   interpolation=cv2.INTER_AREA)
        for im in images
    ])).permute(0, 3, 1, 2).contiguous()  # (V, 3, h, w)
    return small, [c.scaled(w, h) for c in sources]


def spread_planes(cfg: ClassicConfig, u: torch.Tensor, lo: float, hi: float, D: int, sources: list) -> torch.Tensor:
    """D depths (near first) over the disparities [lo, hi], denser where the disparities u (N,) are.

    Density over disparity bins: the matches' histogram (smoothed) and a uniform share. The
    histogram's share grows with the image shift between the widest pair of inputs from one
    plane to the next (uniform over [lo, hi]): below half a pixel the planes are dense enough
    everywhere, and taking them from sparse depths would only coarsen those.
    """
    f, base = _widest(sources)
    step_px = f * base * (hi - lo) / max(D - 1, 1)
    share = cfg.plan_share * min(1.0, max(0.0, step_px - 0.5))
    bins = 256
    edges = torch.linspace(lo, hi, bins + 1, dtype=torch.float64)
    hist = torch.histc(u.clamp(lo, hi), bins=bins, min=lo, max=hi).double()
    kern = torch.tensor([1, 4, 6, 4, 1], dtype=torch.float64) / 16
    hist = torch.nn.functional.conv1d(hist[None, None], kern[None, None], padding=2)[0, 0]
    dens = share * hist / hist.sum() + (1 - share) / bins
    cdf = torch.cat([torch.zeros(1, dtype=torch.float64), dens.cumsum(0)])
    cdf = cdf / cdf[-1]
    q = torch.linspace(0, 1, D, dtype=torch.float64)
    u_planes = torch.from_numpy(np.interp(q.numpy(), cdf.numpy(), edges.numpy()))
    return 1.0 / u_planes.flip(0)  # near (largest disparity) first
