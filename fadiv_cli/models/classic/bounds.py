"""Per-pixel plane bounds of the classical renderer, from the plan's checked scene points.

A plane far in front of or behind every surface point around a pixel is not where that pixel's
surface is, however well the views agree there: black seen through a gap agrees with itself on
every plane in front of the scene; shifted copies of a repeated structure agree on planes where
there is nothing. The matches the uniqueness test drops but a looser one keeps widen the bounds
near them, so that a surface with no checked point (texture along the baseline, a slanted face)
is not excluded by the checked points of another one beside it.

A few points outside the placed planes decide a cell's bounds as much as many inside: a false
match nearer than the nearest plane opens the planes in front of the scene, where the views
see the background alike. Those points still open the bounds (a surface past the placed range,
seen through a gap, is one of them), but the planes past the bounds of the points within the
planes (the core, `core_prior`) cost `prior_soft` logits each per plane past them: a soft prior,
not a cut.
"""

from __future__ import annotations

import numpy as np
import torch

from fadiv_cli.models.classic.config import ClassicConfig


def depth_prior(cfg: ClassicConfig, points: torch.Tensor, cam, depths: torch.Tensor, H: int, W: int,
                size: tuple[int, int] | None = None, core: bool = False) -> torch.Tensor:
    """Allowed planes per pixel, (2, H, W) int64 [first, last], from scene points (N, 3) world,
    or (N, 4): a fourth column 1 marks an ambiguous match (see below), 0 a checked one. With
    `size` (h, w): the bounds on that grid instead, (2, h, w), each of its pixels taking those of
    its nearest pixel of the (H, W) image (`taps`: as shrinking the (2, H, W) bounds would, with
    no map of the image's size made). With `core`: (4, H, W) (or (4, h, w)), rows 2 and 3 the
    [first, last] planes of the bounds of the points within the planes alone (`core_prior`),
    within rows 0 and 1: the planes free of the `prior_soft` cost.

    The checked points are projected into `cam`; per cell of `prior_cell` px the nearest and
    farthest disparity among them, spread over `prior_reach` cells around, widened by
    `prior_pad` of the plane spacing; cells with no point nearby take the range of the points'
    disparities (`plan_quantile` quantiles). The ambiguous matches (textured, confirmed by another
    view, but with a second cost minimum nearly as good: `prior_ambiguous`) widen the bounds of
    the cells within `prior_ambiguous_reach` of them to their depths. Too few points (under 50
    checked ones in view): every plane.
    """
    c = cfg.prior_cell
    gh, gw = -(-H // c), -(-W // c)
    amb = points[:, 3] > 0.5 if points.shape[1] == 4 else torch.zeros(points.shape[0], dtype=torch.bool)
    cell, u, amb = cell_disparities(points[:, :3], cam, c, gh, gw, amb)
    span = cell_span(cfg, cell, u, amb, depths, gh, gw)
    if core:
        span = torch.cat([span, core_prior(cfg, cell, u, amb, depths, gh, gw, span)])
    if size is None:
        return span.repeat_interleave(c, 1).repeat_interleave(c, 2)[:, :H, :W].contiguous()
    h, w = size
    return span.index_select(1, taps(H, h) // c).index_select(2, taps(W, w) // c)


def core_prior(cfg: ClassicConfig, cell: torch.Tensor, u: torch.Tensor, amb: torch.Tensor, depths: torch.Tensor,
               gh: int, gw: int, span: torch.Tensor) -> torch.Tensor:
    """(2, gh, gw) int64 [first, last] per cell, within `span` (2, gh, gw) (`cell_span` of all the
    points): the bounds of the points (cell, disparity u, ambiguous flag amb: (M,) each) within
    the planes `depths` (D,) (widened by `prior_pad` spacings) alone. A point outside them
    (a match nearer than the nearest plane or beyond the farthest: a false match, or a surface
    past the placed range, seen through a gap) opens the planes towards it (`span`), but planes
    no point within the planes bounds cost `prior_soft` logits per plane beyond those bounds
    (`cost.fold_chunk`), so that a few such points do not hand those planes to every pixel near
    them that the views merely agree on there (black background)."""
    disp = (1.0 / depths.double()).float()
    pad = cfg.prior_pad * float((disp[0] - disp[-1]) / max(depths.shape[0] - 1, 1))
    inside = (u <= disp[0] + pad) & (u >= disp[-1] - pad)
    if bool(inside.all()):
        return span.clone()
    inner = cell_span(cfg, cell[inside], u[inside], amb[inside], depths, gh, gw)
    # within the span (a cell whose points near are all outside takes the inner points' overall
    # range, which may lie beyond its span): first and last clamped to it, last not before first
    first = torch.minimum(torch.maximum(inner[0], span[0]), span[1])
    return torch.stack([first, torch.minimum(torch.maximum(inner[1], first), span[1])])


def cell_span(cfg: ClassicConfig, cell: torch.Tensor, u: torch.Tensor, amb: torch.Tensor, depths: torch.Tensor,
              gh: int, gw: int) -> torch.Tensor:
    """(2, gh, gw) int64 [first, last] planes of `depths` (D,) per cell of the (gh, gw) grid, from
    the points (cell, disparity u, ambiguous flag amb: (M,) each) in it (`depth_prior`)."""
    D = depths.shape[0]
    checked = ~amb
    if int(checked.sum()) < 50:
        return torch.stack([torch.zeros(gh, gw, dtype=torch.long), torch.full((gh, gw), D - 1, dtype=torch.long)])
    uc = u[checked]
    umin, umax = spread(*cell_bounds(cell[checked], uc, gh, gw, cfg.prior_min_points), cfg.prior_reach)
    if bool(amb.any()):
        amin, amax = spread(*cell_bounds(cell[amb], u[amb], gh, gw, cfg.prior_min_points), cfg.prior_ambiguous_reach)
        has = torch.isfinite(umin)  # cells with no checked point near take the whole range anyway
        umin = torch.where(has, torch.minimum(umin, amin), umin)
        umax = torch.where(has, torch.maximum(umax, amax), umax)
    lo_q, hi_q = torch.quantile(uc, torch.tensor([cfg.plan_quantile, 1 - cfg.plan_quantile]))
    empty = ~torch.isfinite(umin)
    umin[empty], umax[empty] = lo_q, hi_q
    return plane_span(cfg, umin, umax, depths)


def taps(n_big: int, n_small: int) -> torch.Tensor:
    """Index (n_small,) long of the sample of n_big nearest to each of n_small (cv2's INTER_NEAREST)."""
    return (torch.arange(n_small) * n_big // n_small).clamp(max=n_big - 1)


def plane_span(cfg: ClassicConfig, umin: torch.Tensor, umax: torch.Tensor, depths: torch.Tensor) -> torch.Tensor:
    """(2, gh, gw) int64 [first, last] planes of `depths` (D,) within each cell's disparities
    [umin, umax] (gh, gw), widened by `prior_pad` plane spacings."""
    D = depths.shape[0]
    disp = (1.0 / depths).float()  # (D,) decreasing
    du = float((disp[0] - disp[-1]) / max(D - 1, 1))
    pad = cfg.prior_pad * du
    inc = disp.flip(0).contiguous()  # increasing
    # first plane (near first) with disparity <= umax; last with disparity >= umin, per cell
    first = D - torch.searchsorted(inc, umax.add_(pad).contiguous(), right=True)
    last = D - 1 - torch.searchsorted(inc, umin.sub_(pad).contiguous(), right=False)
    first = first.clamp(0, D - 1)
    last = torch.maximum(last.clamp(0, D - 1), first)
    return torch.stack([first, last])


def cell_disparities(points: torch.Tensor, cam, c: int, gh: int, gw: int, *per_point: torch.Tensor) -> tuple:
    """(flat cell index (M,) int64, disparity (M,) float32, then each of `per_point` (N,)
    tensors at those points) of the points (N, 3) world in front of `cam` that fall in its grid
    of (gh, gw) cells of c px."""
    Xc = cam.R @ points.T + cam.t[:, None]
    z = Xc[2]
    uv = (cam.K @ Xc) / z.clamp(min=1e-12)
    x, y = (uv[0] / c).floor().long(), (uv[1] / c).floor().long()
    ok = (z > 1e-9) & (x >= 0) & (x < gw) & (y >= 0) & (y < gh)
    return (y[ok] * gw + x[ok], (1.0 / z[ok]).float(), *(t[ok] for t in per_point))


def cell_bounds(cell: torch.Tensor, u: torch.Tensor, gh: int, gw: int, min_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Least and greatest disparity (gh, gw) of each cell's points; +inf / -inf in cells with
    fewer than `min_points`."""
    umin = torch.full((gh * gw,), float("inf")).scatter_reduce_(0, cell, u, "amin")
    umax = torch.full((gh * gw,), float("-inf")).scatter_reduce_(0, cell, u, "amax")
    if min_points > 1:
        few = torch.zeros(gh * gw).scatter_add_(0, cell, torch.ones_like(u)) < min_points
        umin[few], umax[few] = float("inf"), float("-inf")
    return umin.view(gh, gw), umax.view(gh, gw)


def spread(umin: torch.Tensor, umax: torch.Tensor, reach: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The least of umin and the greatest of umax (gh, gw) over the cells within `reach`."""
    import cv2

    kern = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
    lo = torch.from_numpy(cv2.erode(umin.contiguous().numpy(), kern, borderType=cv2.BORDER_REPLICATE))
    hi = torch.from_numpy(cv2.dilate(umax.contiguous().numpy(), kern, borderType=cv2.BORDER_REPLICATE))
    return lo, hi


def needed_planes(rng: torch.Tensor, D: int, reach: int) -> torch.Tensor:
    """(D,) bool: the planes within `reach` of some pixel's bounds rng (2 or 4, h, w) (rows 0-1:
    first and last allowed plane), and planes 0..reach: no other plane is ever weighed, nor read
    by the colour window around a pixel's best plane (`colour.window_jobs`, `cost.window_share`),
    so its cost need not be made."""
    # the (first, last) pairs that occur (at most D^2 of them, one pass over the pixels), then the
    # planes each opens; planes outside 0..D-1 count as the nearest end
    first, last = rng[0].long().clamp(0, D - 1), rng[1].long().clamp(0, D - 1)
    seen = torch.bincount((first * D + last).flatten(), minlength=D * D).view(D, D) > 0
    pairs = (seen & (torch.arange(D)[:, None] <= torch.arange(D)[None, :])).nonzero()  # a pixel with
    lo = (pairs[:, 0] - reach).clamp_(0, D)  # first > last opens no plane
    hi = (pairs[:, 1] + reach + 1).clamp_(0, D)
    steps = torch.bincount(lo, minlength=D + 1) - torch.bincount(hi, minlength=D + 1)
    needed = steps.cumsum(0)[:D] > 0
    # a pixel with no plane it may weigh (or none with support) keeps best plane 0, and the
    # bilinear enlargement of the window's logits reads its planes 0..reach for its neighbours
    needed[: reach + 1] = True
    return needed
