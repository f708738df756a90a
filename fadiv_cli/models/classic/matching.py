"""Coarse matches of the input views among themselves: the checked scene points of the plan.

A coarse sweep into each input camera matches the other inputs. Only checked matches count: a
textured window, a cost minimum well below the mean over planes and unique (no second minimum
nearly as good: repeated structure matches at several depths), confirmed by another view's own
match (a left-right check); against several views the cost is the best view's (occlusion).
"""

from __future__ import annotations

import numpy as np
import torch

from fadiv_cli.models.classic import kernels
from fadiv_cli.models.classic.config import ClassicConfig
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
    loose = ambiguous and cfg.prior and cfg.prior_ambiguous > cfg.plan_unique
    small = small.detach().to(torch.float32).contiguous()

    def depth_maps(g):
        torch.set_num_threads(1)  # OpenMP keeps the thread count per thread
        scratch = PlanScratch()  # one worker's buffers, reused by its cameras
        return [plan_depth_map(cfg, small, cams, i, cdep, 5, scratch) for i in g]

    # one input camera per worker thread (independent sweeps; the ops release the GIL)
    groups = [list(range(V))[w::workers] for w in range(min(V, workers))]
    maps = {}
    for g, zs in zip(groups, run_groups(depth_maps, groups)):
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


class PlanScratch:
    """A worker's buffers for `plan_depth_map`, kept while the shape stays (the cameras of a sweep,
    and the sweeps of a plan, share it)."""

    def __init__(self):
        self.key = None

    def buffers(self, Vo: int, Dc: int, h: int, w: int, pad: int):
        """(warped colours (Vo, Dc, 3, h, w), the stack of errors and validities
        (Vo, 2, Dc, h + 2 pad, w), zero in its pad rows (the warps write the validity straight
        into [:, 1]), and its box sums), float32."""
        if self.key != (Vo, Dc, h, w, pad):
            self.key = (Vo, Dc, h, w, pad)
            self.vol = np.empty((Vo, Dc, 3, h, w), np.float32)
            self.stack = np.zeros((Vo, 2, Dc, h + 2 * pad, w), np.float32)
            self.boxed = np.empty_like(self.stack)
        return self.vol, self.stack, self.boxed


def coarse_warps(small: torch.Tensor, cams: list, i: int, cdep: torch.Tensor, vol: np.ndarray, val: np.ndarray) -> None:
    """The other views of small (V, 3, h, w) float32 warped into camera i on the planes cdep (Dc,):
    colours into vol (V-1, Dc, 3, h, w) and validity into val (V-1, Dc, h, w), float32: the cv2
    warps of `fadiv_cli.psv.plane_sweep` (the colours not zeroed where invalid)."""
    from fadiv_cli.psv import PlaneWarper, plane_homographies

    V, _, h, w = small.shape
    others = [j for j in range(V) if j != i]  # the reference needs no warp into itself
    warper = PlaneWarper(small[others], plane_homographies([cams[j] for j in others], [cams[i]], cdep), w, h)
    for v in range(V - 1):
        for d in range(cdep.shape[0]):
            warper.warp_mask(0, v, d, val[v, d])
            for c in range(3):
                warper.warp_channel(0, v, d, c, vol[v, d, c])


def box_planes(stack: np.ndarray, k: int, out: np.ndarray) -> np.ndarray:
    """k x k box sums (unnormalised, zero outside) of every plane of stack (..., h + k - 1, w)
    float32, whose planes have k // 2 zero rows above and below: one cv2 call, into out."""
    import cv2

    w = stack.shape[-1]
    cv2.boxFilter(stack.reshape(-1, w), -1, (k, k), dst=out.reshape(-1, w), normalize=False,
                  borderType=cv2.BORDER_CONSTANT)
    return out


def plan_depth_map(cfg: ClassicConfig, small, cams, i, cdep, k, scratch: PlanScratch | None = None):
    """(checked, loose) depth maps (h, w) float64 in input camera i of its coarse matches against
    the other views over the planes cdep (Dc,) (NaN elsewhere), of small (V, 3, h, w) float32.

    A match is confident where some view sees half the k x k window on over a quarter of the
    planes, the best view's windowed cost (per plane: a view in which the surface is hidden does
    not spoil its match) has its minimum inside the planes and below `plan_ratio` of its mean
    over the seen planes, and the window is textured (brightness variance over `plan_var`); the
    checked ones also pass the uniqueness test (the minimum below `plan_unique` of the best more
    than two planes away), the loose ones the `prior_ambiguous` one. The depth is refined by a
    parabola through the minimum and its two neighbours (planes even in disparity).
    """
    _, _, h, w = small.shape
    Dc, pad, Vo = cdep.shape[0], k // 2, small.shape[0] - 1
    vol, stack, boxed = (scratch or PlanScratch()).buffers(Vo, Dc, h, w, pad)
    coarse_warps(small, cams, i, cdep, vol, stack[:, 1, :, pad:pad + h])
    fused = cfg.compiled and kernels.usable(small)
    if fused:
        kernels.plan_errors(torch.from_numpy(vol), small[i].contiguous(), torch.from_numpy(stack), cfg.brightness_floor)
    else:
        plane_errors(cfg, torch.from_numpy(vol), small[i], torch.from_numpy(stack), pad)
    box_planes(stack, k, boxed)
    if fused:
        cost, seen = kernels.plan_best_view(torch.from_numpy(boxed), h, 0.5 * k * k)
    else:
        cost, seen = best_view_costs(torch.from_numpy(boxed)[..., pad:pad + h, :], 0.5 * k * k)
    return depth_decisions(cfg, cost, seen, window_variance(small[i], k), cdep)


def plane_errors(cfg: ClassicConfig, vol, ref, stack, pad: int) -> None:
    """Matching error of each warped plane of vol (Vo, Dc, 3, h, w) against ref (3, h, w): 3 x the
    mean absolute difference over the mean brightness plus 3 `brightness_floor`, where the
    validity in stack[:, 1] (Vo, 2, Dc, h + 2 pad, w) is 1 (0 elsewhere), into stack[:, 0],
    below their `pad` zero rows."""
    h = ref.shape[-2]
    ref_sum = ref.sum(0)  # (h, w)
    for j in range(vol.shape[0]):
        e = (vol[j] - ref).abs_().sum(1)  # (Dc, h, w)
        e.div_((vol[j].sum(1) + ref_sum).mul_(0.5).add_(3 * cfg.brightness_floor))
        torch.mul(e, stack[j, 1, :, pad:pad + h], out=stack[j, 0, :, pad:pad + h])


def best_view_costs(boxed: torch.Tensor, half: float) -> tuple[torch.Tensor, torch.Tensor]:
    """From the box sums boxed (Vo, 2, Dc, h, w) of each view's error ([:, 0]) and validity
    ([:, 1]): the best view's windowed cost per plane (Dc, h, w) (+inf where no view sees `half`
    of the window) and where some view does (Dc, h, w) bool."""
    cost = den = None
    for j in range(boxed.shape[0]):
        num_j, den_j = boxed[j, 0], boxed[j, 1]
        c_j = num_j.div(den_j.clamp(min=1e-6)).masked_fill_(den_j < half, torch.inf)
        cost, den = (c_j, den_j) if cost is None else (torch.minimum(cost, c_j), torch.maximum(den, den_j))
    return cost, den >= half


def window_variance(img: torch.Tensor, k: int) -> torch.Tensor:
    """Brightness variance (h, w) float32 of img (3, h, w) over each k x k window."""
    import cv2

    gray = img.mean(0).numpy()
    mu = cv2.blur(gray, (k, k))
    return torch.from_numpy(np.maximum(cv2.blur(gray * gray, (k, k)) - mu * mu, 0))


def depth_decisions(cfg: ClassicConfig, cost, seen, var, cdep) -> tuple[torch.Tensor, torch.Tensor]:
    """(checked, loose) depth maps (h, w) float64 (NaN: no such match) from the best view's
    windowed costs cost (Dc, h, w) over the planes cdep (Dc,) (+inf: unseen), where some view sees
    the window seen (Dc, h, w) bool, and the window's brightness variance var (h, w) (see
    `plan_depth_map`)."""
    Dc = cdep.shape[0]
    n_seen = seen.sum(0)
    mean = cost.masked_fill(~seen, 0.0).sum(0) / n_seen.clamp(min=1)
    # (the unseen planes' cost is +inf already, so the minimum needs no mask)
    best, idx = cost.min(dim=0)  # (h, w)
    ok = (n_seen > Dc // 4) & (best < cfg.plan_ratio * mean) & (idx > 0) & (idx < Dc - 1) & (var > cfg.plan_var)
    unique, ratio = ok, torch.zeros_like(best)
    if cfg.plan_unique < 1:  # uniqueness: no second minimum nearly as good away from the best
        away = cost.clone()  # the cost with the planes within 2 of the best set to +inf
        for o in range(-2, 3):
            near = (idx + o).clamp(0, Dc - 1)[None]
            away.scatter_(0, near, torch.full_like(near, torch.inf, dtype=away.dtype))
        second = away.amin(0)
        unique, ratio = ok & (best < cfg.plan_unique * second), best / second
    u = refined_disparity(cost, best, idx, ok, cdep)
    nan = torch.full_like(u, float("nan"))
    z = torch.where(ok, 1.0 / u, nan)
    return torch.where(unique, z, nan), torch.where(ratio < cfg.prior_ambiguous, z, nan)


def refined_disparity(cost, best, idx, ok, cdep) -> torch.Tensor:
    """Disparity (h, w) float64 of the cost minimum idx (h, w) over the planes cdep (Dc,) (even in
    disparity), refined by a parabola through it and its two neighbours where `ok` (h, w)."""
    Dc = cdep.shape[0]
    lo_i, hi_i = (idx - 1).clamp(min=0), (idx + 1).clamp(max=Dc - 1)
    c_lo, c_hi = cost.gather(0, lo_i[None])[0], cost.gather(0, hi_i[None])[0]
    curv = c_lo + c_hi - 2 * best
    off = torch.where(ok & (curv > 1e-9) & torch.isfinite(c_lo + c_hi), 0.5 * (c_lo - c_hi) / curv.clamp(min=1e-9),
                      torch.zeros_like(best))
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
