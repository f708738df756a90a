"""Matching cost of the classical renderer and each pixel's best plane.

Per target pixel and plane, for a chunk of n planes of the warped views vol (V, n, 4, h, w) (colour
and validity, as `fadiv_cli.psv.PlaneWarper.warp_rgba` gives them), on the views shrunk `cost_scale`
times:

1. matching error: the mean absolute colour difference of every pair of views that both see the
   pixel, divided by the pair's mean brightness plus a floor (a normalised cost: black matches
   black perfectly in absolute terms, and dark regions would be matched for free);
2. windowed cost: a window's weighted sums of the error and of the pair-validity mask (three
   box filters in a row, `window_sums`: near-Gaussian weights as wide as a k x k box, so that a
   depth edge does not follow the square outline of a box; running sums, cost independent of k),
   their ratio (a normalised convolution, so partially seen windows and image borders are
   handled), plus a texture term (a window of flat colour agrees on many planes, so
   its agreement counts little: black background seen through a gap agrees with itself on every
   plane in front of the scene), then the best of the windows that contain the pixel (a max filter
   of the logits: shiftable windows, which keep wide windows from fattening foreground edges);
   stored as softmax logits -cost / temperature (`cost_logits`);
3. each pixel's best plane within its bounds (`best_planes`), around which `colour.window_blend`
   takes the soft-argmin at full resolution.

On the CPU steps 1, 2 (its window sums too; only the shift's max filter stays cv2's) and the fold
into the running sums (`fold_chunk`) run in the compiled kernels when they were built (`kernels`:
one pass over a chunk each); the torch and cv2 code here is the reference they follow, and the
path of other devices and of `ClassicConfig.compiled` False.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch

from fadiv_cli.models.classic import kernels
from fadiv_cli.models.classic.bounds import taps
from fadiv_cli.models.classic.config import ClassicConfig


def box(x: torch.Tensor, k: int, out: torch.Tensor | None = None) -> torch.Tensor:
    """Unnormalised k x k box sum of every plane of x (D, H, W) float32, zero outside; O(1) in k.

    `out` (D, H, W), contiguous, receives the result when given.
    """
    import cv2

    arr = x.contiguous().numpy()
    out = torch.empty_like(x) if out is None else out
    dst = out.numpy()
    for d in range(arr.shape[0]):
        cv2.boxFilter(arr[d], -1, (k, k), dst=dst[d], normalize=False, borderType=cv2.BORDER_CONSTANT)
    return out


def max_filter(x: torch.Tensor, k: int) -> None:
    """In-place k x k maximum filter of every plane of x (D, H, W) float32 (edges replicated)."""
    import cv2

    arr = x.numpy()
    kernel = np.ones((k, k), np.uint8)
    for d in range(arr.shape[0]):
        cv2.dilate(arr[d], kernel, dst=arr[d], borderType=cv2.BORDER_REPLICATE)


_CUT = math.exp(-40.0) * (1 - 1e-6)  # just under float32 exp(-40)
_NEG_INF = torch.tensor(-math.inf)


def exp_cut(x: torch.Tensor) -> torch.Tensor:
    """exp(x) of x (...) float32 >= -41, 0 where x < -40 (a weight below e^-40 of the best is nil,
    and denormal floats are slow): the same floats as `x.exp().masked_fill_(x < -40, 0)` (checked
    on every float32 in [-41, -39]; NaN stays NaN; not so in float64), in one pass less."""
    return torch.nn.functional.threshold(x.exp(), _CUT, 0.0, inplace=True)


def channel_sum(x: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    """x (..., 3, h, w) summed over its colour axis into out (..., h, w): two additions."""
    return torch.add(x[..., 0, :, :], x[..., 1, :, :], out=out).add_(x[..., 2, :, :])


class CostScratch:
    """One worker thread's buffers for `cost_logits` (chunks of up to n planes of (h, w))."""

    def __init__(self, n: int, h: int, w: int):
        self.diff = torch.empty(n, 3, h, w)
        self.stats, self.boxed = torch.empty(4, n, h, w), torch.empty(4, n, h, w)
        self.e, self.bright, self.m, self.t = (torch.empty(n, h, w) for _ in range(4))


def pair_errors(cfg: ClassicConfig, vol: torch.Tensor, sc: CostScratch) -> None:
    """Step 1 into sc.stats (4, n, h, w): the pairs' summed matching error (3 x the mean absolute
    difference, normalised), their validity, the pairs' mean brightness and its square
    (validity-weighted), of the planes vol (V, n, 4, h, w) (colour and validity)."""
    V, n = vol.shape[:2]
    if cfg.compiled and kernels.usable(vol) and V > 1:
        return kernels.pair_stats(vol, sc.stats[:, :n], cfg.brightness_floor, cfg.normalised)
    diff, e, bright, m = sc.diff[:n], sc.e[:n], sc.bright[:n], sc.m[:n]
    err, pairs, g, g2 = sc.stats[:, :n]
    if V > 2:
        sc.stats[:, :n].zero_()
    for i in range(V):
        for j in range(i + 1, V):
            torch.mul(vol[i, :, 3], vol[j, :, 3], out=pairs if V == 2 else m)
            mm = pairs if V == 2 else m
            channel_sum(torch.sub(vol[i, :, :3], vol[j, :, :3], out=diff).abs_(), e)
            channel_sum(torch.add(vol[i, :, :3], vol[j, :, :3], out=diff), bright).mul_(1.0 / 6.0)
            if cfg.normalised:
                e.div_(bright + cfg.brightness_floor)
            if V == 2:
                torch.mul(e, mm, out=err)
                torch.mul(bright, mm, out=g)
                torch.mul(g, bright, out=g2)
            else:
                pairs.add_(mm)
                err.addcmul_(e, mm)
                g.addcmul_(bright, mm)
                g2.addcmul_(bright * bright, mm)


def cost_logits(cfg: ClassicConfig, vol: torch.Tensor, out: torch.Tensor, sc: CostScratch) -> None:
    """Logits -cost / temperature (n, h, w) into `out` of the planes vol (V, n, 4, h, w) (colour and
    validity, the validity possibly fractional) at the cost's resolution (window and shift shrunk by
    `cost_scale`); -1e4 where the window has too little support (so that the logits can be
    enlarged bilinearly)."""
    import cv2

    n, s = vol.shape[1], cfg.cost_scale
    k = cfg.window if s == 1 else max(3, (cfg.window // s) | 1)
    shift = cfg.shift if s == 1 or cfg.shift <= 1 else (cfg.shift // s) | 1
    inv_t = 1.0 / cfg.temperature
    m = window_side(k, cfg.window_passes)
    pair_errors(cfg, vol, sc)
    channels = 4 if cfg.texture > 0 else 2
    fused = cfg.compiled and kernels.usable(vol, out)
    if fused and m <= kernels.MAX_SIDE and cfg.window_passes <= kernels.MAX_PASSES:
        kernels.window_sums(sc.stats[:channels, :n], sc.boxed[:channels, :n], m, cfg.window_passes)
    else:
        sa, sb = sc.stats.numpy(), sc.boxed.numpy()
        for c in range(channels):
            for d in range(n):
                window_sums(sa[c, d], sb[c, d], m, cfg.window_passes)
    # the support test: the weights total m^2 (a window seen whole sums to it, to the rounding of
    # the passes' means: hence the tolerance, which keeps `min_support` 1 meaning "seen whole")
    threshold = cfg.min_support * m * m * (1 - 1e-5)
    if fused:
        kernels.logits(sc.boxed[:, :n], out, -inv_t / 3.0, cfg.texture, cfg.texture_scale, inv_t, threshold)
    else:
        _box_logits(cfg, sc.boxed[:, :n], out, inv_t, threshold)
    if shift > 1:  # shiftable windows: the best window that contains the pixel
        max_filter(out, shift)


def window_side(k: int, passes: int) -> int:
    """Side (odd) of each of `passes` box filters in a row that spread as far as one k x k box: the
    same variance, (k^2 - 1) / 12 per axis (each pass adds (m^2 - 1) / 12), rounded and an even
    side made odd upwards (never the 1 x 1 "box" of no window for k >= 3); k itself for one pass."""
    if passes <= 1:
        return k
    return max(1, round(math.sqrt((k * k - 1) / passes + 1))) | 1


def window_sums(src: np.ndarray, dst: np.ndarray, m: int, passes: int) -> None:
    """The matching window's weighted sums of src (h, w) float32 into dst (h, w): an m x m box sum
    (zero outside), then `passes` - 1 m x m box means of it; the weights, a near-Gaussian for three
    passes, total m^2 like the one box's. src is written over when passes > 1."""
    import cv2

    cv2.boxFilter(src, -1, (m, m), dst=dst, normalize=False, borderType=cv2.BORDER_CONSTANT)
    a, b = dst, src
    for _ in range(passes - 1):
        cv2.boxFilter(a, -1, (m, m), dst=b, normalize=True, borderType=cv2.BORDER_CONSTANT)
        a, b = b, a
    if a is not dst:
        np.copyto(dst, a)


def _box_logits(cfg: ClassicConfig, boxed: torch.Tensor, out: torch.Tensor, inv_t: float, threshold: float) -> None:
    """The logits (n, h, w) into out from the box sums boxed (4, n, h, w) of `pair_errors`' four maps
    (written over), -1e4 where the validity sum is below `threshold` (the torch path of
    `kernels.logits`)."""
    num, den, bg, bg2 = boxed
    den.clamp_(min=1e-6)
    torch.div(num, den, out=out).mul_(-inv_t / 3.0)
    if cfg.texture > 0:
        # texture term: a window of flat colour (variance << texture_scale) matches on many
        # planes, so its agreement counts little: cost + texture * exp(-variance / texture_scale)
        # (the exponent clamped: below e^-80 the term is nil, and denormal floats are slow)
        mg = bg.div_(den)
        var = bg2.div_(den).addcmul_(mg, mg, value=-1.0)
        out.add_(var.mul_(-1.0 / cfg.texture_scale).clamp_(min=-80.0).exp_(), alpha=-cfg.texture * inv_t)
    out.masked_fill_(den < threshold, -1e4)


def shrink_bounds(rng: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Per-pixel plane bounds (2 or 4, H, W) at (h, w), each small pixel taking its nearest pixel's (the
    bounds are constant over cells of `prior_cell` pixels, so this is exact when the cell is a
    multiple of the shrink factor)."""
    H, W = rng.shape[-2:]
    return rng[:, taps(H, h)][:, :, taps(W, w)].contiguous()


class PlaneSums:
    """Running sums over the planes at the cost's resolution (h, w), folded chunk by chunk (`add`):
    each pixel's best plane within its bounds (`best`, `arg`: the first of equal ones), and an online
    soft-argmin over all its planes (a new best rescales the sums): sum w, sum w * view count, sum
    w * colour (3, h, w), w = exp(logit - ref) relative to the best logit so far, `ref` (NONE
    where no plane counted yet). Colours are the views' validity- and view_w-weighted sums."""

    NONE = -1e30

    def __init__(self, h: int, w: int):
        self.best, self.arg = torch.full((h, w), -torch.inf), torch.zeros(h, w, dtype=torch.long)
        self.ref, self.sum, self.cnt = torch.full((h, w), self.NONE), torch.zeros(h, w), torch.zeros(h, w)
        self.rgb = torch.zeros(3, h, w)

    def rebase(self, best: torch.Tensor, rows: slice = slice(None)) -> None:
        """Raise the reference of the image rows `rows` to max(ref, best) (best: those rows),
        rescaling their sums."""
        new = torch.maximum(self.ref[rows], best)
        f = exp_cut((self.ref[rows] - new).clamp_(min=-41.0))  # weights below e^-40 of the best are cut
        for t in (self.sum, self.cnt):
            t[rows].mul_(f)
        self.rgb[:, rows].mul_(f)
        self.ref[rows] = new

    def add(self, lg: torch.Tensor, d0: int, vol: torch.Tensor, view_w: list) -> None:
        """Fold in the planes d0..d0+n-1: their logits lg (n, h, w) (-inf: not allowed), warped views
        vol (V, n, 4, h, w) (colour and validity; the colour is weighed by the validity, so it
        need not be zeroed where invalid)."""
        one = lg.shape[0] == 1  # (the planes of a 1080p frame's costs come one at a time)
        if one:  # the same sums without the max over one plane and the sums over it (copies)
            val = lg[0]
            better = val > self.best
            self.best = torch.where(better, val, self.best)
            self.arg.masked_fill_(better, d0)
        else:
            val, idx = lg.max(dim=0)
            better = val > self.best
            self.best, self.arg = torch.where(better, val, self.best), torch.where(better, idx + d0, self.arg)
        self.rebase(val)
        w = exp_cut((lg - self.ref).clamp_(min=-41.0))  # (n, h, w)
        count = vol[0, :, 3] * view_w[0]  # (n, h, w)
        csum = vol[0, :, :3] * count[:, None]  # (n, 3, h, w)
        for v in range(1, vol.shape[0]):
            m = vol[v, :, 3] * view_w[v]
            count.add_(m)
            csum.addcmul_(vol[v, :, :3], m[:, None])
        if one:
            self.sum.add_(w[0])
            self.cnt.add_(count[0].mul_(w[0]))
            self.rgb.add_(csum[0].mul_(w))
        else:
            self.sum.add_(w.sum(0))
            self.cnt.add_(count.mul_(w).sum(0))  # in place: no (n, 3, h, w) temporary
            self.rgb.add_(csum.mul_(w[:, None]).sum(0))

    @staticmethod
    def total(parts: list, workers: int = 1) -> "PlaneSums":
        """The sums of several workers' parts, on a common reference (best planes merged), into the
        first part; bands of rows are jobs for up to `workers` threads (`threads.run_jobs`)."""
        from fadiv_cli.models.classic.threads import run_jobs

        acc = parts[0]
        if len(parts) > 1:
            h = acc.best.shape[0]
            step = max(8, -(-h // (2 * workers)))
            run_jobs([functools.partial(_merge_rows, parts, slice(y, min(h, y + step))) for y in range(0, h, step)],
                     workers)
        return acc


def _merge_rows(parts: list, rows: slice) -> None:
    """`PlaneSums.total` of the image rows `rows`, in place in parts[0]: each later part's best
    planes merged (the greater logit; the first plane of equal ones), both parts rescaled to the
    greater reference, the sums added."""
    acc = parts[0]
    for p in parts[1:]:
        ab, aa, pb, pa = acc.best[rows], acc.arg[rows], p.best[rows], p.arg[rows]
        better = (pb > ab) | ((pb == ab) & (pa < aa))
        ab.copy_(torch.where(better, pb, ab))
        aa.copy_(torch.where(better, pa, aa))
        acc.rebase(p.ref[rows], rows)
        p.rebase(acc.ref[rows], rows)
        for a in ("sum", "cnt"):
            getattr(acc, a)[rows].add_(getattr(p, a)[rows])
        acc.rgb[:, rows].add_(p.rgb[:, rows])


def fold_chunk(cfg: ClassicConfig, vol: torch.Tensor, out: torch.Tensor, d0: int, rng, view_w, sums: PlaneSums,
               sc: CostScratch) -> None:
    """`cost_logits` of the planes d0..d0+n-1 (vol (V, n, 4, h, w)) into out (n, h, w), then folded into
    `sums` within each pixel's bounds rng (2, h, w) at the cost's resolution (None: all planes).
    With rng (4, h, w) (`PlanePlacement.bounds` with `core`), a supported plane beyond a pixel's
    rows 2-3 first costs `prior_soft` logits per plane past them, in out too (the colour reads
    them; `prior_soft` is at most 50, so such a logit stays over -0.5e4, supported)."""
    cost_logits(cfg, vol, out, sc)
    if (cfg.compiled and kernels.usable(vol, out) and kernels.integer_bounds(rng)
            and out.shape[0] <= kernels.MAX_CHUNK and vol.shape[0] <= kernels.MAX_VIEWS
            and (rng is None or d0 + out.shape[0] <= kernels.MAX_PLANES)):
        return kernels.fold(out, d0, rng, vol, view_w, sums, cfg.prior_soft)
    off = out <= -0.5e4  # too little support, and (with bounds) the planes outside each pixel's
    if rng is not None:
        j = torch.arange(d0, d0 + out.shape[0], dtype=rng.dtype)[:, None, None]
        if rng.shape[0] == 4:
            past = (rng[2] - j).clamp_(min=0) + (j - rng[3]).clamp_(min=0)
            out.sub_(torch.where(off, 0.0, past * cfg.prior_soft))
        off |= (j < rng[0]) | (j > rng[1])
    sums.add(torch.where(off, _NEG_INF, out), d0, vol, view_w)


def window_share(logits: torch.Tensor, sums: PlaneSums, rng, reach: int, compiled: bool = False) -> torch.Tensor:
    """Share (h, w) of each pixel's soft-argmin weight (`sums`, at the cost's resolution) on the
    planes within `reach` of its best one; 1 where it has none. `compiled`: in the compiled kernel
    where it can take them (`kernels.window_share`: the same but for exp, within float rounding)."""
    if (compiled and kernels.usable(logits, sums.ref, sums.sum) and sums.arg.dtype == torch.int64
            and (rng is None or rng.dtype == torch.int16)):
        return kernels.window_share(logits.contiguous(), sums.arg.contiguous(), None if rng is None else rng.contiguous(),
                                    reach, sums.ref.contiguous(), sums.sum.contiguous())
    D = logits.shape[0]
    p = sums.arg[None] + torch.arange(-reach, reach + 1).view(-1, 1, 1)  # (2 reach + 1, h, w): all at once
    ok = (p >= 0) & (p < D)
    if rng is not None:
        ok &= (p >= rng[0]) & (p <= rng[1])
    lg = logits.gather(0, p.clamp_(0, D - 1))
    inside_w = exp_cut((lg - sums.ref).clamp_(min=-41.0)).masked_fill_(~ok | (lg <= -0.5e4), 0.0).sum(0)
    share = inside_w / sums.sum.clamp(min=1e-30)
    return torch.where(sums.sum > 0, share.clamp_(0.0, 1.0), torch.ones_like(share))


