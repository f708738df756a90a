"""Coarse matches of the input views among themselves: the checked scene points of the plan.

A coarse sweep into each input camera matches the other inputs. Only checked matches count: a
textured window, a cost minimum well below the mean over planes and unique (no second minimum
nearly as good: repeated structure matches at several depths), confirmed by another view's own
match (a left-right check); against several views the cost is the best view's (occlusion).
"""

from __future__ import annotations

import numpy as np
import torch

from fadiv_cli.models.classic.config import ClassicConfig
from fadiv_cli.models.classic.cost import box
from fadiv_cli.models.classic.threads import run_groups


def scene_points(cfg: ClassicConfig, small, cams, near: float, far: float, workers: int = 1, ambiguous: bool = False):
    """World points (N, 3) of the confident coarse matches over [near, far] that pass the
    uniqueness test (`plan_unique`) and the left-right check (`plan_check`), or None; small
    (V, 3, h, w) the input images, cams their V cameras at that size; the sweeps into the V cameras
    run on up to `workers` threads.

    With `ambiguous`, a pair (those points, the ambiguous ones (M, 3) or None): matches that
    fail the uniqueness test but pass the looser `prior_ambiguous` one, confirmed by another
    view's match (checked or ambiguous).
    """
    from fadiv_cli.psv import plane_depths

    Dc, V = cfg.plan_coarse_planes, len(cams)
    cdep = plane_depths(near, far, Dc)  # (Dc,)
    nan = float("nan")
    loose = ambiguous and cfg.prior and cfg.prior_ambiguous > cfg.plan_unique

    def depth_maps(i):
        torch.set_num_threads(1)  # OpenMP keeps the thread count per thread
        z, unique, ratio = plan_depth_map(cfg, small, cams, i, cdep, 5)
        checked = torch.where(unique, z, torch.full_like(z, nan))
        return checked, (torch.where(ratio < cfg.prior_ambiguous, z, torch.full_like(z, nan)) if loose else None)

    # one input camera per worker thread (independent sweeps; the ops release the GIL)
    groups = [list(range(V))[w::workers] for w in range(min(V, workers))]
    maps = {}
    for g, zs in zip(groups, run_groups(lambda g: [depth_maps(i) for i in g], groups)):
        maps.update(zip(g, zs))
    zmaps = [maps[i][0] for i in range(V)]
    du = (1.0 / near - 1.0 / far) / (Dc - 1)
    tol = cfg.plan_check * du
    points = [consistent_points(zmaps, cams, i, tol) if cfg.plan_check > 0
              else lift(zmaps[i], cams[i]) for i in range(V)]
    points = [p for p in points if p is not None]
    P = torch.cat(points) if points else None
    if not ambiguous:
        return P
    if not loose:
        return P, None
    return P, ambiguous_points(cfg, zmaps, [maps[i][1] for i in range(V)], cams, tol)


def ambiguous_points(cfg: ClassicConfig, zmaps: list, loose: list, cams: list, tol: float) -> torch.Tensor | None:
    """World points (M, 3) of each camera's ambiguous matches (in its `loose` depth map (h, w) but
    not its checked one, `zmaps`) that another view's checked or ambiguous match confirms, or None."""
    amb, nan = [], float("nan")
    for i in range(len(cams)):
        only = torch.where(torch.isnan(zmaps[i]), loose[i], torch.full_like(zmaps[i], nan))
        looser = [only if j == i else loose[j] for j in range(len(cams))]
        q = consistent_points(looser, cams, i, tol) if cfg.plan_check > 0 else lift(only, cams[i])
        if q is not None:
            amb.append(q)
    return torch.cat(amb) if amb else None


def coarse_costs(cfg: ClassicConfig, small, cams, i: int, cdep, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Windowed cost (Dc, h, w) in input camera i of each coarse plane `cdep` (Dc,) against the
    other views (the best view's per plane, so that a view in which the surface is hidden does not
    spoil its match; +inf where under half of the k x k window is seen), and the support (Dc, h, w)."""
    from fadiv_cli.psv import plane_sweep

    V = small.shape[0]
    others = [j for j in range(V) if j != i]  # the reference needs no warp into itself
    psv = plane_sweep(small[others], [cams[j] for j in others], [cams[i]], cdep)
    vol, val = psv.volume[0], psv.valid[0]  # (V-1, Dc, 3, h, w), (V-1, Dc, 1, h, w)
    ref = small[i]  # (3, h, w)
    ref_sum = ref.sum(0)  # (h, w)
    cost = den = None
    for j in range(V - 1):
        m = val[j, :, 0]
        e = (vol[j] - ref).abs_().sum(1)  # 3 x mean abs difference
        e.div_((vol[j].sum(1) + ref_sum).mul_(0.5).add_(3 * cfg.brightness_floor))
        num_j, den_j = box(e.mul_(m), k), box(m, k)
        c_j = num_j.div_(den_j.clamp(min=1e-6)).masked_fill_(den_j < 0.5 * k * k, torch.inf)
        if cost is None:
            cost, den = c_j, den_j
        else:
            cost, den = torch.minimum(cost, c_j), torch.maximum(den, den_j)
    return cost, den


def plan_depth_map(cfg: ClassicConfig, small, cams, i, cdep, k) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Depth (h, w) float64 in input camera i of its confident coarse matches, NaN elsewhere,
    (h, w) bool: the matches that also pass the uniqueness test (`plan_unique`), and (h, w)
    float32: the ratio of the best cost to the best more than two coarse planes away (0 with
    no uniqueness test).

    The depth is refined between planes by a parabola through the cost minimum and its two
    neighbours (planes are even in disparity, so the refinement is in disparity).
    """
    import cv2

    Dc = cdep.shape[0]
    cost, den = coarse_costs(cfg, small, cams, i, cdep, k)
    seen = den >= 0.5 * k * k  # (Dc, h, w)
    n_seen = seen.sum(0)
    mean = cost.masked_fill(~seen, 0.0).sum(0) / n_seen.clamp(min=1)
    best, idx = cost.masked_fill_(~seen, torch.inf).min(dim=0)  # (h, w)
    gray = small[i].mean(0).numpy()
    mu = cv2.blur(gray, (k, k))
    var = torch.from_numpy(np.maximum(cv2.blur(gray * gray, (k, k)) - mu * mu, 0))
    ok = (n_seen > Dc // 4) & (best < cfg.plan_ratio * mean) & (idx > 0) & (idx < Dc - 1) & (var > cfg.plan_var)
    unique, ratio = ok, torch.zeros_like(best)
    if cfg.plan_unique < 1:  # uniqueness: no second minimum nearly as good away from the best
        away = cost.clone()  # the cost with the planes within 2 of the best set to +inf
        for o in range(-2, 3):
            near = (idx + o).clamp(0, Dc - 1)[None]
            away.scatter_(0, near, torch.full_like(near, torch.inf, dtype=away.dtype))
        second = away.min(dim=0).values
        unique = ok & (best < cfg.plan_unique * second)
        ratio = best / second
    u = refined_disparity(cost, best, idx, ok, cdep)
    return torch.where(ok, 1.0 / u, torch.full_like(u, float("nan"))), unique, ratio


def refined_disparity(cost, best, idx, ok, cdep) -> torch.Tensor:
    """Disparity (h, w) float64 of the cost minimum idx (h, w) over the planes cdep (Dc,) (even in
    disparity), refined by a parabola through it and its two neighbours where `ok` (h, w)."""
    Dc = cdep.shape[0]
    lo_i, hi_i = (idx - 1).clamp(min=0), (idx + 1).clamp(max=Dc - 1)
    c_lo, c_hi = cost.gather(0, lo_i[None])[0], cost.gather(0, hi_i[None])[0]
    curv = c_lo + c_hi - 2 * best
    off = torch.where(ok & (curv > 1e-9) & torch.isfinite(c_lo + c_hi), 0.5 * (c_lo - c_hi) / curv.clamp(min=1e-9), torch.zeros_like(best))
    disp = 1.0 / cdep  # (Dc,) even steps
    return disp[idx] + off.clamp(-0.5, 0.5).double() * (disp[1] - disp[0])


def lift(z: torch.Tensor, cam, where: torch.Tensor | None = None) -> torch.Tensor | None:
    """World points (N, 3) of the pixels of depth map z (h, w) (NaN: none) in camera `cam`."""
    ok = torch.isfinite(z) if where is None else where
    ys, xs = ok.nonzero(as_tuple=True)
    if ys.numel() == 0:
        return None
    zz = z[ys, xs]
    pix = torch.stack([xs.double(), ys.double(), torch.ones_like(zz)])  # (3, N)
    X = torch.linalg.solve(cam.K, pix) * zz  # camera coordinates
    return (cam.R.T @ (X - cam.t[:, None])).T  # (N, 3) world


def consistent_points(zmaps: list, cams: list, i: int, tol: float) -> torch.Tensor | None:
    """World points (N, 3) of camera i's depth map that another view's map confirms.

    A pixel of zmaps[i] (h, w) is lifted to 3-D and projected into every other camera j; it is kept
    where zmaps[j] at that pixel agrees with the point's depth in j to `tol` in disparity (a
    left-right check: a false match of one view is rarely repeated by the other).
    """
    P = lift(zmaps[i], cams[i])
    if P is None:
        return None
    keep = torch.zeros(P.shape[0], dtype=torch.bool)
    for j, cam in enumerate(cams):
        if j == i:
            continue
        h, w = zmaps[j].shape
        Xc = cam.R @ P.T + cam.t[:, None]  # (3, N)
        zc = Xc[2]
        uv = (cam.K @ Xc) / zc.clamp(min=1e-12)
        x, y = uv[0].round().long(), uv[1].round().long()
        inside = (zc > 1e-9) & (x >= 0) & (x < w) & (y >= 0) & (y < h)
        zj = torch.full_like(zc, float("nan"))
        zj[inside] = zmaps[j][y[inside], x[inside]]
        keep |= (1.0 / zj - 1.0 / zc).abs() <= tol
    return P[keep] if bool(keep.any()) else None
