"""The classical (non-learned) renderer: eq. (1) of the FaDIV-Syn paper, made robust.

Per target pixel p and plane j the warped inputs P_v^(j) are compared; the plane where they agree
best gives the colour. Concretely, for a batch element:

1. matching error per plane: the mean absolute colour difference of every pair of views that
   both see the pixel, optionally divided by the pair's local brightness (a normalised cost, so
   dark regions are not matched for free);
2. windowed cost: a k x k box filter (running sums: cost independent of k) of the error and of the
   pair-validity mask, their ratio (a normalised convolution, so partially seen windows and image
   borders are handled);
3. soft-argmin over planes: weights softmax(-cost / temperature) over planes with enough support;
4. colour: the validity-weighted mean of the views at each plane, mixed with those weights; where
   only one view sees the pixel it is that view's colour; pixels no plane supports take the weights
   of their neighbourhood (a wider window); holes no view sees are inpainted.

Not differentiable (cv2 box filters, inpainting); it has no parameters.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import torch
from torch import nn


def _box(x: torch.Tensor, k: int, out: torch.Tensor | None = None) -> torch.Tensor:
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


class ClassicRenderer(nn.Module):
    """Eq. (1) without learning: windowed colour agreement across the PSV, soft-argmin, blend.

    Attributes (the renderer interface):
        name: "classic".
        num_planes: planes it wants in the PSV.
        num_views: 0, i.e. any number of input views >= 2.
        depth_range: None: it sweeps the scene's own range.
        has_masks: False.
    """

    name = "classic"
    num_views = 0
    depth_range = None
    has_masks = False

    def __init__(
        self,
        num_planes: int = 96,
        window: int = 21,
        temperature: float = 0.01,
        normalised: bool = True,
        brightness_floor: float = 0.1,
        min_support: float = 0.25,
        mode: str = "soft",
        chunk: int = 2,
    ):
        super().__init__()
        self.num_planes = int(num_planes)
        self.window = int(window) | 1
        self.temperature = float(temperature)
        self.normalised = bool(normalised)
        self.brightness_floor = float(brightness_floor)
        self.min_support = float(min_support)
        self.mode = mode
        self.chunk = int(chunk)

    def extra_repr(self) -> str:
        return (
            f"num_planes={self.num_planes}, window={self.window}, temperature={self.temperature}, "
            f"normalised={self.normalised}, mode={self.mode}"
        )

    @torch.no_grad()
    def forward(self, volume: torch.Tensor, valid: torch.Tensor) -> dict:
        """Render the target views.

        Args:
            volume: (B, V, D, 3, H, W) warped inputs in [0, 1], zero where invalid.
            valid: (B, V, D, 1, H, W) validity masks.
        Returns:
            dict(rgb=(B, 3, H, W) float32 in [0, 1], masks=None).
        """
        if volume.ndim != 6 or volume.shape[3] != 3:
            raise ValueError(f"volume must be (B, V, D, 3, H, W), got {tuple(volume.shape)}")
        if valid.shape[:3] != volume.shape[:3] or valid.shape[3] != 1 or valid.shape[4:] != volume.shape[4:]:
            raise ValueError(f"valid must be (B, V, D, 1, H, W) matching {tuple(volume.shape)}, got {tuple(valid.shape)}")
        device = volume.device
        rgb = torch.stack([self._render_one(volume[b].float().cpu(), valid[b].float().cpu()) for b in range(volume.shape[0])])
        return {"rgb": rgb.to(device), "masks": None}

    def _render_one(self, vol: torch.Tensor, val: torch.Tensor) -> torch.Tensor:
        """vol (V, D, 3, H, W), val (V, D, 1, H, W) -> rgb (3, H, W).

        Two passes over the planes in chunks: the first stores the windowed cost of every plane as
        softmax logits (D, H, W), the second mixes the colours with the normalised weights.
        """
        V, D, _, H, W = vol.shape
        k = self.window
        min_den = self.min_support * k * k
        inv_t = 1.0 / self.temperature
        pairs_all = list(combinations(range(V), 2))
        C = min(self.chunk, D)
        # buffers reused by every chunk (fresh large allocations cost page faults each time)
        csum_b = torch.empty(C, 3, H, W)
        diff_b = torch.empty(C, 3, H, W)
        count_b, err_b, pairs_b, m_b, e_b, br_b, den_b, w_b = (torch.empty(C, H, W) for _ in range(8))
        logits = torch.empty(D, H, W)

        def colour_sum(sl, n):
            """The views' colour sum (n, 3, H, W) (zero where invalid, so validity-weighted) and count."""
            csum, count = csum_b[:n], count_b[:n]
            torch.add(vol[0, sl], vol[1, sl], out=csum)
            torch.add(val[0, sl, 0], val[1, sl, 0], out=count)
            for v in range(2, V):
                csum.add_(vol[v, sl])
                count.add_(val[v, sl, 0])
            return csum, count

        for d0 in range(0, D, C):
            d1 = min(D, d0 + C)
            n, sl = d1 - d0, slice(d0, d1)
            csum, _ = colour_sum(sl, n)
            diff, err, pairs, m, e, bright = diff_b[:n], err_b[:n], pairs_b[:n], m_b[:n], e_b[:n], br_b[:n]
            # 1. pairwise matching error (mean absolute colour difference) and pair validity, (n, H, W)
            err.zero_()
            pairs.zero_()
            for i, j in pairs_all:
                torch.mul(val[i, sl, 0], val[j, sl, 0], out=m)
                torch.sub(vol[i, sl], vol[j, sl], out=diff).abs_()
                torch.add(diff[:, 0], diff[:, 1], out=e).add_(diff[:, 2])  # 3 x the mean
                if self.normalised:
                    pair_sum = csum if V == 2 else torch.add(vol[i, sl], vol[j, sl], out=diff)
                    torch.add(pair_sum[:, 0], pair_sum[:, 1], out=bright).add_(pair_sum[:, 2])  # 6 x mean
                    e.div_(bright.mul_(1.0 / 6.0).add_(self.brightness_floor))  # over the mean brightness
                err.addcmul_(e, m)
                pairs.add_(m)
            err.mul_(1.0 / 3.0)
            # 2. windowed cost by normalised box filtering, stored as logits -cost / temperature
            num = _box(err, k, out=logits[sl])
            den = _box(pairs, k, out=den_b[:n])
            num.div_(den.clamp(min=1e-6)).mul_(-inv_t)
            num.masked_fill_(den < min_den, -torch.inf)
        # 3. soft-argmin over planes: weights below e^-40 of the best are set to 0 (they do not
        #    matter, and as denormal floats they would be slow)
        best = logits.max(dim=0).values  # (H, W)
        supported = torch.isfinite(best)  # some plane had enough support
        best.masked_fill_(~supported, 0.0)
        run_sum = torch.zeros(H, W)
        run_idx = torch.zeros(H, W)
        run_rgb = torch.zeros(3, H, W)
        run_cnt = torch.zeros(H, W)
        for d0 in range(0, D, C):
            d1 = min(D, d0 + C)
            n, sl = d1 - d0, slice(d0, d1)
            csum, count = colour_sum(sl, n)
            lg = logits[sl].sub_(best)
            w = torch.exp(lg, out=w_b[:n]).masked_fill_(lg < -40, 0.0)  # (n, H, W)
            for d in range(n):
                run_sum.add_(w[d])
                run_idx.add_(w[d], alpha=float(d0 + d))
                run_cnt.addcmul_(w[d], count[d])
                run_rgb.addcmul_(csum[d], w[d])
        if self.mode == "soft":
            rgb = run_rgb / run_cnt.clamp(min=1e-12)
            filled = supported & (run_cnt > 1e-6 * run_sum.clamp(min=1e-30))
        else:  # colour at the soft-argmin plane
            index = run_idx / run_sum.clamp(min=1e-30)
            rgb = torch.zeros(3, H, W)
            filled = torch.zeros(H, W, dtype=torch.bool)
            rgb[:, supported], filled[supported] = _colour_at(vol, val, index, supported)
        if not bool(supported.all()):
            # no plane had enough support (views barely overlap here): the plane of the neighbours
            use = ~supported
            index = _fill_index(run_idx / run_sum.clamp(min=1e-30), supported, D)
            rgb[:, use], filled[use] = _colour_at(vol, val, index, use)
        holes = ~filled
        if bool(holes.any()):
            rgb = _inpaint(rgb, holes)
        return rgb.clamp(0, 1)


def _colour_at(vol: torch.Tensor, val: torch.Tensor, index: torch.Tensor, where: torch.Tensor):
    """Colours at a fractional plane index, for the pixels `where` (H, W) bool.

    Args:
        vol: (V, D, 3, H, W); val: (V, D, 1, H, W); index: (H, W) float plane index.
    Returns:
        (rgb (3, N), seen (N,)) for the N selected pixels in row-major order: the mean of the views
        valid at that plane (linear between the two nearest planes); seen is False where none is.
    """
    V, D = vol.shape[:2]
    ys, xs = where.nonzero(as_tuple=True)  # (N,), (N,)
    idx = index[ys, xs]
    lo = idx.floor().clamp(0, D - 1)
    frac = (idx - lo).clamp(0, 1)
    lo = lo.long()
    hi = (lo + 1).clamp(max=D - 1)
    acc = torch.zeros(3, ys.numel())
    cnt = torch.zeros(ys.numel())
    for v in range(V):
        for ix, wt in ((lo, 1 - frac), (hi, frac)):
            c = vol[v, ix, :, ys, xs]  # (N, 3)
            m = val[v, ix, 0, ys, xs] * wt  # (N,)
            acc += (c * m[:, None]).T
            cnt += m
    return acc / cnt.clamp(min=1e-8), cnt > 1e-6


def _fill_index(index: torch.Tensor, known: torch.Tensor, D: int) -> torch.Tensor:
    """Plane index map (H, W) with the unknown pixels filled from the known ones (cv2 Telea
    inpainting on the index scaled to 8 bits; the far plane if nothing is known)."""
    import cv2

    if not bool(known.any()):
        return torch.full_like(index, float(D - 1))
    scale = 255.0 / max(D - 1, 1)
    img = (index.clamp(0, D - 1) * scale + 0.5).to(torch.uint8).numpy()
    mask = (~known).numpy().astype(np.uint8)
    filled = cv2.inpaint(img, mask, 5, cv2.INPAINT_TELEA).astype(np.float32) / scale
    out = index.clone()
    out[~known] = torch.from_numpy(filled)[~known]
    return out


def _inpaint(rgb: torch.Tensor, holes: torch.Tensor) -> torch.Tensor:
    """Fill hole pixels (H, W) of rgb (3, H, W) with cv2's Telea inpainting."""
    import cv2

    if bool(holes.all()):
        return torch.zeros_like(rgb)
    img = (rgb.clamp(0, 1).permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)
    mask = holes.numpy().astype(np.uint8)
    filled = cv2.inpaint(img, mask, 5, cv2.INPAINT_TELEA).astype(np.float32) / 255.0
    out = rgb.clone()
    out[:, holes] = torch.from_numpy(filled).permute(2, 0, 1)[:, holes]
    return out
