"""The plan's coarse depth maps (`matching.plan_depth_map`: warps into reused buffers, one box
filter over every plane, the decisions in parts) against the straightforward torch code they
replace (a PSV, whole-volume ops): the same depth maps bit for bit, on small scenes of 2 and 3
views and several settings."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fadiv_cli.geometry import Camera
from fadiv_cli.models.classic import ClassicConfig
from fadiv_cli.models.classic.matching import plan_depth_map, PlanScratch
from fadiv_cli.psv import plane_depths, plane_sweep

f64 = torch.float64


def reference_depth_map(cfg: ClassicConfig, small, cams, i, cdep, k):
    """(checked, loose) depth maps (h, w) float64 of camera i: the torch code of the plan before
    its kernels (a PSV, whole-volume ops)."""
    import cv2

    from fadiv_cli.models.classic.cost import box

    V, Dc = small.shape[0], cdep.shape[0]
    others = [j for j in range(V) if j != i]
    psv = plane_sweep(small[others], [cams[j] for j in others], [cams[i]], cdep)
    vol, val = psv.volume[0], psv.valid[0]
    ref = small[i]
    ref_sum = ref.sum(0)
    cost = den = None
    for j in range(V - 1):
        m = val[j, :, 0]
        e = (vol[j] - ref).abs_().sum(1)
        e.div_((vol[j].sum(1) + ref_sum).mul_(0.5).add_(3 * cfg.brightness_floor))
        num_j, den_j = box(e.mul_(m), k), box(m, k)
        c_j = num_j.div_(den_j.clamp(min=1e-6)).masked_fill_(den_j < 0.5 * k * k, torch.inf)
        cost, den = (c_j, den_j) if cost is None else (torch.minimum(cost, c_j), torch.maximum(den, den_j))
    seen = den >= 0.5 * k * k
    n_seen = seen.sum(0)
    mean = cost.masked_fill(~seen, 0.0).sum(0) / n_seen.clamp(min=1)
    best, idx = cost.masked_fill_(~seen, torch.inf).min(dim=0)
    gray = small[i].mean(0).numpy()
    mu = cv2.blur(gray, (k, k))
    var = torch.from_numpy(np.maximum(cv2.blur(gray * gray, (k, k)) - mu * mu, 0))
    ok = (n_seen > Dc // 4) & (best < cfg.plan_ratio * mean) & (idx > 0) & (idx < Dc - 1) & (var > cfg.plan_var)
    unique, ratio = ok, torch.zeros_like(best)
    if cfg.plan_unique < 1:
        away = cost.clone()
        for o in range(-2, 3):
            near = (idx + o).clamp(0, Dc - 1)[None]
            away.scatter_(0, near, torch.full_like(near, torch.inf, dtype=away.dtype))
        second = away.min(dim=0).values
        unique, ratio = ok & (best < cfg.plan_unique * second), best / second
    lo_i, hi_i = (idx - 1).clamp(min=0), (idx + 1).clamp(max=Dc - 1)
    c_lo, c_hi = cost.gather(0, lo_i[None])[0], cost.gather(0, hi_i[None])[0]
    curv = c_lo + c_hi - 2 * best
    off = torch.where(ok & (curv > 1e-9) & torch.isfinite(c_lo + c_hi), 0.5 * (c_lo - c_hi) / curv.clamp(min=1e-9),
                      torch.zeros_like(best))
    disp = 1.0 / cdep
    z = torch.where(ok, 1.0 / (disp[idx] + off.clamp(-0.5, 0.5).double() * (disp[1] - disp[0])), float("nan"))
    nan = torch.full_like(z, float("nan"))
    return torch.where(unique, z, nan), torch.where(ratio < cfg.prior_ambiguous, z, nan)


def scene(V: int, W: int = 47, H: int = 35, seed: int = 0):
    """Small views (V, 3, H, W) float32 of a textured slanted surface, and their cameras (a
    baseline along x and a little along y, so the warps are not pure shifts)."""
    import cv2

    rng = np.random.default_rng(seed)
    tex = cv2.resize(rng.random((3, 24, 24), dtype=np.float32).transpose(1, 2, 0), (4 * W, 4 * H),
                     interpolation=cv2.INTER_CUBIC).transpose(2, 0, 1)
    f = 0.9 * W
    K = torch.tensor([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]], dtype=f64)
    cams, imgs = [], []
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    for v in range(V):
        c = (0.12 * v, 0.03 * v)
        cams.append(Camera(K=K, R=torch.eye(3, dtype=f64), t=torch.tensor([-c[0], -c[1], 0.0], dtype=f64), width=W, height=H))
        z = 3.0 + 0.02 * xs  # the surface's depth at each pixel (approximately)
        mx = (xs + f * c[0] / z) * 2 + W
        my = (ys + f * c[1] / z) * 2 + H
        imgs.append(np.stack([cv2.remap(np.ascontiguousarray(t), mx, my, cv2.INTER_LINEAR) for t in tex]))
    return torch.from_numpy(np.clip(np.stack(imgs), 0, 1).astype(np.float32)), cams


def assert_same(a: torch.Tensor, b: torch.Tensor) -> None:
    assert a.shape == b.shape and a.dtype == b.dtype
    assert torch.equal(torch.isnan(a), torch.isnan(b))
    assert torch.equal(a[~torch.isnan(a)], b[~torch.isnan(b)])


@pytest.mark.parametrize("V, settings", [
    (2, {}),
    (3, {}),
    (2, {"plan_unique": 1.0}),
    (3, {"plan_coarse_planes": 21, "plan_ratio": 0.6, "brightness_floor": 0.1, "plan_var": 1e-4}),
    (2, {"plan_coarse_planes": 70}),
    (2, {"brightness_floor": 0.0}),  # black pixels: 0 / 0 errors (NaN) go through as the torch code's
])
def test_plan_depth_map_is_the_torch_code_bit_for_bit(V, settings):
    cfg = ClassicConfig(**settings)
    small, cams = scene(V)
    cdep = plane_depths(1.5, 30.0, cfg.plan_coarse_planes)
    scratch = PlanScratch()  # reused across the cameras, as a plan does
    found = 0
    for i in range(V):
        checked, loose = plan_depth_map(cfg, small, cams, i, cdep, 5, scratch)
        ref_checked, ref_loose = reference_depth_map(cfg, small, cams, i, cdep, 5)
        assert_same(checked, ref_checked)
        assert_same(loose, ref_loose)
        found += int(torch.isfinite(checked).sum())
    assert found > 0.02 * V * small.shape[-1] * small.shape[-2]  # the maps are not empty
