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


def _box(x: torch.Tensor, k: int) -> torch.Tensor:
    """Unnormalised k x k box sum of every plane of x (D, H, W) float32, zero outside; O(1) in k."""
    import cv2

    arr = x.contiguous().numpy()
    out = np.empty_like(arr)
    for d in range(arr.shape[0]):
        cv2.boxFilter(arr[d], -1, (k, k), dst=out[d], normalize=False, borderType=cv2.BORDER_CONSTANT)
    return torch.from_numpy(out)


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
        chunk: int = 8,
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

        Planes are processed in chunks with a streaming softmax, so the whole cost volume never
        exists at once (a few MB per chunk instead of several (D, H, W) tensors).
        """
        V, D, _, H, W = vol.shape
        k = self.window
        min_den = self.min_support * k * k
        inv_t = 1.0 / self.temperature
        run_max = torch.full((H, W), -torch.inf)
        run_sum = torch.zeros(H, W)
        run_idx = torch.zeros(H, W)
        run_rgb = torch.zeros(3, H, W)
        run_cnt = torch.zeros(H, W)
        pairs_all = list(combinations(range(V), 2))
        for d0 in range(0, D, self.chunk):
            d1 = min(D, d0 + self.chunk)
            sl = slice(d0, d1)
            # 1. pairwise matching error and pair validity, (Dc, H, W)
            err = torch.zeros(d1 - d0, H, W)
            pairs = torch.zeros(d1 - d0, H, W)
            for i, j in pairs_all:
                m = val[i, sl, 0] * val[j, sl, 0]  # (Dc, H, W)
                e = (vol[i, sl] - vol[j, sl]).abs_().mean(dim=1)  # (Dc, H, W)
                if self.normalised:
                    bright = (vol[i, sl] + vol[j, sl]).mean(dim=1).mul_(0.5).add_(self.brightness_floor)
                    e.div_(bright)
                err.addcmul_(e, m)
                pairs.add_(m)
            # 2. windowed cost by normalised box filtering
            num = _box(err, k)
            den = _box(pairs, k)
            logit = num.div_(den.clamp(min=1e-6)).mul_(-inv_t)  # (Dc, H, W)
            logit.masked_fill_(den < min_den, -torch.inf)
            # 3. streaming softmax over planes
            # weights below e^-40 of the best are set to 0: they do not matter and would otherwise
            # end up as denormal floats, which are many times slower to compute with
            new_max = torch.maximum(run_max, logit.max(dim=0).values)  # (H, W)
            safe_max = torch.where(torch.isfinite(new_max), new_max, torch.zeros_like(new_max))
            rel = run_max - safe_max  # (H, W), <= 0 or -inf
            scale = torch.exp(rel).masked_fill_(rel < -40, 0.0)
            logit.sub_(safe_max)
            w = torch.exp(logit).masked_fill_(logit < -40, 0.0)  # (Dc, H, W), 0 for unsupported planes
            idx = torch.arange(d0, d1, dtype=torch.float32)[:, None, None]
            run_sum.mul_(scale).add_(w.sum(dim=0))
            run_idx.mul_(scale).add_((w * idx).sum(dim=0))
            run_rgb.mul_(scale)
            run_cnt.mul_(scale)
            for v in range(V):
                wv = w * val[v, sl, 0]  # (Dc, H, W)
                run_rgb.add_(torch.einsum("dhw,dchw->chw", wv, vol[v, sl]))
                run_cnt.add_(wv.sum(dim=0))
            run_max = new_max
        supported = torch.isfinite(run_max)  # (H, W): some plane had enough support
        if self.mode == "soft":
            rgb = run_rgb / run_cnt.clamp(min=1e-12)
            filled = supported & (run_cnt > 1e-6 * run_sum.clamp(min=1e-30))
        else:  # colour at the soft-argmin plane
            index = run_idx / run_sum.clamp(min=1e-30)
            rgb, filled = _colour_at(vol, val, index)
            filled &= supported
        if not bool(supported.all()):
            index = run_idx / run_sum.clamp(min=1e-30)
            index = _fill_index(index, supported, D)
            fb, fb_ok = _colour_at(vol, val, index)
            use = ~supported
            rgb[:, use] = fb[:, use]
            filled = filled | (use & fb_ok)
        holes = ~filled
        if bool(holes.any()):
            rgb = _inpaint(rgb, holes)
        return rgb.clamp(0, 1)


def _colour_at(vol: torch.Tensor, val: torch.Tensor, index: torch.Tensor):
    """Colour (3, H, W) at a fractional plane index (H, W), mean of the views that see it there.

    Returns (rgb, seen): seen (H, W) is False where no view is valid at that plane.
    """
    V, D, _, H, W = vol.shape
    lo = index.floor().clamp(0, D - 1)
    frac = (index - lo).clamp(0, 1)
    lo = lo.long()
    hi = (lo + 1).clamp(max=D - 1)
    acc = torch.zeros(3, H, W)
    cnt = torch.zeros(H, W)
    for v in range(V):
        for ix, wt in ((lo, 1 - frac), (hi, frac)):
            c = vol[v].gather(0, ix[None, None].expand(1, 3, H, W))[0]  # (3, H, W)
            m = val[v, :, 0].gather(0, ix[None])[0] * wt  # (H, W)
            acc += c * m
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
