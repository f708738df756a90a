"""Matching cost of the classical renderer and the online soft-argmin over planes.

Per target pixel and plane, for a chunk of n planes of the warped views vol (V, n, 3, H, W) with
masks val (V, n, 1, H, W):

1. matching error: the mean absolute colour difference of every pair of views that both see the
   pixel, divided by the pair's mean brightness plus a floor (a normalised cost: black matches
   black perfectly in absolute terms, and dark regions would be matched for free);
2. windowed cost: a k x k box filter (running sums: cost independent of k) of the error and of the
   pair-validity mask, their ratio (a normalised convolution, so partially seen windows and image
   borders are handled), plus a texture term (a window of flat colour agrees on many planes, so
   its agreement counts little: black background seen through a gap agrees with itself on every
   plane in front of the scene), then the best of the windows that contain the pixel (a max filter
   of the logits: shiftable windows, which keep wide windows from fattening foreground edges);
   computed on the views shrunk `cost_scale` times, the logits enlarged back;
3. soft-argmin: weights softmax(-cost / temperature) over the planes with enough support, folded
   plane chunk by plane chunk into running sums (`SoftArgmin`, an online softmax).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import torch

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


def outside_bounds(logits: torch.Tensor, d0: int, rng: torch.Tensor) -> None:
    """Set the logits (n, H, W) of planes d0..d0+n-1 to -inf outside each pixel's bounds rng (2, H, W)."""
    j = torch.arange(d0, d0 + logits.shape[0], dtype=rng.dtype)[:, None, None]
    logits.masked_fill_((j < rng[0]) | (j > rng[1]), -torch.inf)


class Scratch:
    """One worker thread's buffers for `chunk_logits` and `fold_planes` (chunks of up to n planes)."""

    def __init__(self, V: int, n: int, H: int, W: int):
        self.diff = torch.empty(n, 3, H, W)
        for name in ("err", "pairs", "m", "e", "bright", "den", "g", "g2", "bg", "bg2"):
            setattr(self, name, torch.empty(n, H, W))
        self._small = None

    def small(self, V: int, n: int, h: int, w: int) -> "Scratch":
        """Buffers of the shrunk views (`cost_scale`): vol (V, n, 3, h, w), val (V, n, 1, h, w),
        out (n, h, w), and their own scratch."""
        sm = self._small
        if sm is None or sm.vol.shape[0] != V or sm.vol.shape[1] < n or sm.vol.shape[-2:] != (h, w):
            sm = Scratch(V, n, h, w)
            sm.vol, sm.val, sm.out = torch.empty(V, n, 3, h, w), torch.empty(V, n, 1, h, w), torch.empty(n, h, w)
            self._small = sm
        return sm


def plane_logits(cfg: ClassicConfig, vol, val, out, d0: int, rng, scratch: Scratch) -> None:
    """`chunk_logits`, on the views shrunk by `cost_scale` when it is over 1: logits (n, H, W)
    into `out` of the planes d0..d0+n-1 from vol (V, n, 3, H, W), val (V, n, 1, H, W); rng None or
    (2, H, W) the allowed planes of each pixel."""
    s = cfg.cost_scale
    if s == 1:
        return chunk_logits(cfg, vol, val, out, d0, rng, scratch)
    import cv2

    V, n, _, H, W = vol.shape
    h, w = -(-H // s), -(-W // s)
    small = scratch.small(V, n, h, w)
    sv, sm, so = small.vol[:, :n], small.val[:, :n], small.out[:n]
    a, b = vol.numpy(), val.numpy()
    for v in range(V):
        for i in range(n):
            for c in range(3):
                cv2.resize(a[v, i, c], (w, h), dst=sv[v, i, c].numpy(), interpolation=cv2.INTER_AREA)
            cv2.resize(b[v, i, 0], (w, h), dst=sm[v, i, 0].numpy(), interpolation=cv2.INTER_AREA)
    k, shift = max(3, (cfg.window // s) | 1), (cfg.shift // s) | 1 if cfg.shift > 1 else cfg.shift
    chunk_logits(cfg, sv, sm, so, d0, None, small, window=k, shift=shift)
    so.masked_fill_(so < -1e4, -1e4)  # no -inf into the bilinear enlargement
    o = out.numpy()
    for i in range(n):
        cv2.resize(so[i].numpy(), (W, H), dst=o[i], interpolation=cv2.INTER_LINEAR)
    out.masked_fill_(out < -0.5e4, -torch.inf)  # a plane too little seen near the pixel
    if rng is not None:
        outside_bounds(out, d0, rng)


def pair_errors(cfg: ClassicConfig, vol, val, scratch: Scratch) -> None:
    """Step 1 into `scratch`: the pairs' summed matching error `err` (n, H, W) (3 x the mean
    absolute difference, normalised), their validity `pairs` (n, H, W), and with the texture term
    the pairs' mean brightness `g` and its square `g2` (n, H, W), validity-weighted."""
    V, n = vol.shape[:2]
    tex = cfg.texture > 0
    diff, err, pairs, m, e, bright = (getattr(scratch, a)[:n] for a in ("diff", "err", "pairs", "m", "e", "bright"))
    g, g2 = scratch.g[:n], scratch.g2[:n]
    one_pair = V == 2
    if not one_pair:
        err.zero_()
        pairs.zero_()
        if tex:
            g.zero_()
            g2.zero_()
    for i, j in combinations(range(V), 2):
        torch.mul(val[i, :, 0], val[j, :, 0], out=pairs if one_pair else m)
        mm = pairs if one_pair else m
        torch.sub(vol[i], vol[j], out=diff).abs_()
        torch.sum(diff, dim=1, out=e)  # 3 x the mean
        if cfg.normalised or tex:
            torch.add(vol[i], vol[j], out=diff)  # (n, 3, H, W)
            torch.sum(diff, dim=1, out=bright).mul_(1.0 / 6.0)
            if tex:
                if one_pair:
                    torch.mul(bright, mm, out=g)
                    torch.mul(g, bright, out=g2)  # the mask is 0 or 1
                else:
                    g.addcmul_(bright, mm)
                    g2.addcmul_(bright, bright * mm)
            if cfg.normalised:
                e.div_(bright.add_(cfg.brightness_floor))  # over the mean brightness
        if one_pair:
            torch.mul(e, mm, out=err)
        else:
            err.addcmul_(e, mm)
            pairs.add_(mm)


def chunk_logits(cfg: ClassicConfig, vol, val, out, d0: int, rng, scratch: Scratch,
                 window: int | None = None, shift: int | None = None) -> None:
    """Logits -cost / temperature (n, H, W) into `out` of the planes d0..d0+n-1, from their
    warped views vol (V, n, 3, H, W) and masks val (V, n, 1, H, W); rng as `plane_logits`'s;
    window and shift default to the config's."""
    n = vol.shape[1]
    k = cfg.window if window is None else window
    shift = cfg.shift if shift is None else shift
    min_den = cfg.min_support * k * k
    inv_t = 1.0 / cfg.temperature
    pair_errors(cfg, vol, val, scratch)
    # 2. windowed cost by normalised box filtering, stored as logits -cost / temperature
    den = scratch.den[:n]
    num = box(scratch.err[:n], k, out=out)
    box(scratch.pairs[:n], k, out=den).clamp_(min=1e-6)
    num.div_(den).mul_(-inv_t / 3.0)
    if cfg.texture > 0:
        # texture term: a window of flat colour (variance << texture_scale) matches on many
        # planes (black agrees with black on every plane in front of the scene), so its
        # agreement counts little: cost + texture * exp(-variance / texture_scale) (the
        # exponent clamped: below e^-80 the term is nil, and denormal floats are slow)
        mg = box(scratch.g[:n], k, out=scratch.bg[:n]).div_(den)
        var = box(scratch.g2[:n], k, out=scratch.bg2[:n]).div_(den).addcmul_(mg, mg, value=-1.0)
        num.add_(var.mul_(-1.0 / cfg.texture_scale).clamp_(min=-80.0).exp_(), alpha=-cfg.texture * inv_t)
    num.masked_fill_(den < min_den, -torch.inf)
    if shift > 1:  # shiftable windows: the best window that contains the pixel
        max_filter(num, shift)
    if rng is not None:  # planes outside the pixel's prior range
        outside_bounds(num, d0, rng)


class SoftArgmin:
    """Running soft-argmin sums over planes (H, W): sum w, sum w * plane, sum w * view count and
    sum w * colour (3, H, W), the weights w = exp(logit - ref) relative to each pixel's best logit
    so far, `ref` (NONE where no plane counted yet); a new best rescales the sums (an online
    softmax), which gives the weights relative to the final best, as a softmax over all planes."""

    NONE = -1e30

    def __init__(self, H: int, W: int):
        self.sum, self.idx, self.cnt = torch.zeros(H, W), torch.zeros(H, W), torch.zeros(H, W)
        self.rgb = torch.zeros(3, H, W)
        self.ref = torch.full((H, W), self.NONE)
        self.fresh = True

    def rebase(self, best: torch.Tensor) -> None:
        """Raise the reference to max(ref, best) (H, W), rescaling the sums."""
        if self.fresh:  # nothing summed yet: no rescale
            self.ref = torch.where(torch.isfinite(best), best, torch.full_like(best, self.NONE))
            self.fresh = False
            return
        new = torch.maximum(self.ref, best)
        f = self.ref.sub_(new).clamp_(min=-41.0)  # weights below e^-40 of the best are cut (denormals are slow)
        f = f.exp().masked_fill_(f < -40, 0.0)
        for t in (self.sum, self.idx, self.cnt):
            t.mul_(f)
        self.rgb.mul_(f)
        self.ref = new

    @staticmethod
    def total(parts: list) -> "SoftArgmin":
        """The sums of several workers' parts, on a common reference."""
        acc = parts[0]
        for p in parts[1:]:
            acc.rebase(p.ref)
            p.rebase(acc.ref)
            for a in ("sum", "idx", "cnt", "rgb"):
                getattr(acc, a).add_(getattr(p, a))
        return acc


def fold_planes(vol, val, lg, d0: int, view_w, acc: SoftArgmin, scratch: Scratch) -> None:
    """Fold the planes d0..d0+n-1 (vol (V, n, 3, H, W), val (V, n, 1, H, W)) into the
    soft-argmin sums `acc`, with their logits relative to `acc`'s reference, lg (n, H, W)
    (overwritten); view_w: the V views' blend weights."""
    V, n = vol.shape[:2]
    # the views' colour sum (zero where invalid, so validity-weighted) and count, weighted per view
    csum, count, w = scratch.diff[:n], scratch.m[:n], scratch.e[:n]
    torch.mul(vol[0], view_w[0], out=csum)  # (n, 3, H, W)
    torch.mul(val[0, :, 0], view_w[0], out=count)  # (n, H, W)
    for v in range(1, V):
        csum.add_(vol[v], alpha=view_w[v])
        count.add_(val[v, :, 0], alpha=view_w[v])
    # weights below e^-40 of the reference are set to 0 (they do not matter; exp(-inf) and
    # denormal floats are slow, so the exponent is clamped first)
    lg.clamp_(min=-41.0)
    torch.exp(lg, out=w).masked_fill_(lg < -40, 0.0)  # (n, H, W)
    for d in range(n):
        acc.sum.add_(w[d])
        acc.idx.add_(w[d], alpha=float(d0 + d))
        acc.cnt.addcmul_(w[d], count[d])
        acc.rgb.addcmul_(csum[d], w[d])
