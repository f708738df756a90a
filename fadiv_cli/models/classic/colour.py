"""Colour of the classical renderer: blending the views over the planes, filling what no view sees.

The colour of a pixel is the validity-weighted mean of the views at each plane (views nearer the
target weigh more, nearness read from the warps themselves: `view_weights`), mixed over the planes
with the soft-argmin weights; where only one view sees the pixel it is that view's colour. Pixels
no plane supports take the plane of their neighbourhood (`fill_index`) and the views' colour there;
holes no view sees (borders beyond the inputs' field of view) take the nearest rendered colour,
lightly smoothed, which stays steady from frame to frame (`fill_nearest`; inpainting is an option).
"""

from __future__ import annotations

import numpy as np
import torch

from fadiv_cli.models.classic.config import ClassicConfig


def view_weights(power: float, vol: torch.Tensor, val: torch.Tensor) -> list[float]:
    """Blend weight per view from vol (V, D, 3, H, W), val (V, D, 1, H, W): views nearer the target
    pose weigh more.

    The warps tell how near a view is: its warp changes less between the nearest and the farthest
    plane the smaller its baseline to the target. Weight = 1 / parallax^power, normalised to sum
    to V; power 0 weighs every view equally. Only planes 0 and D - 1 are read.
    """
    V, D = vol.shape[:2]
    if power == 0 or D < 2:
        return [1.0] * V
    par = []
    for v in range(V):
        m = val[v, 0, 0] * val[v, D - 1, 0]  # (H, W)
        diff = (vol[v, 0] - vol[v, D - 1]).abs().sum(dim=0)  # (H, W)
        par.append(float((diff * m).sum() / m.sum().clamp(min=1.0)) + 1e-3)
    w = [p ** -power for p in par]
    return [x * V / sum(w) for x in w]


def finish(cfg: ClassicConfig, colour_at, D: int, supported, acc) -> tuple[torch.Tensor, torch.Tensor]:
    """Colour (3, H, W) and plane index (H, W) from the soft-argmin sums `acc`
    (`cost.SoftArgmin`): unsupported pixels take their neighbours' plane, unseen ones the border
    fill. `colour_at(index (H, W), where (H, W) bool)` gives the views' colour at a fractional
    plane; `supported` (H, W) bool: some plane had enough support."""
    H, W = supported.shape
    plane_index = acc.idx / acc.sum.clamp(min=1e-30)
    if cfg.mode == "soft":
        rgb = acc.rgb / acc.cnt.clamp(min=1e-12)
        filled = supported & (acc.cnt > 1e-6 * acc.sum.clamp(min=1e-30))
    else:  # colour at the soft-argmin plane
        rgb = torch.zeros(3, H, W)
        filled = torch.zeros(H, W, dtype=torch.bool)
        rgb[:, supported], filled[supported] = colour_at(plane_index, supported)
    if not bool(supported.all()):
        # no plane had enough support (views barely overlap here): the plane of the neighbours
        use = ~supported
        index = fill_index(plane_index, supported, D)
        rgb[:, use], filled[use] = colour_at(index, use)
        plane_index = torch.where(use, index, plane_index)
    holes = ~filled
    plane_index = plane_index.masked_fill(holes, float("nan"))
    if bool(holes.any()):
        rgb = inpaint(rgb, holes) if cfg.fill == "telea" else fill_nearest(rgb, holes)
    return rgb.clamp(0, 1), plane_index


def colour_at(vol: torch.Tensor, val: torch.Tensor, index: torch.Tensor, where: torch.Tensor):
    """Colours at a fractional plane index, for the pixels `where` (H, W) bool.

    Args:
        vol: (V, D, 3, H, W); val: (V, D, 1, H, W); index: (H, W) float plane index.
    Returns:
        (rgb (3, N), seen (N,)) for the N selected pixels in row-major order: the mean of the views
        valid at that plane (linear between the two nearest planes); seen is False where none is.
    """
    def sample(v, ix, ys, xs):
        return vol[v, ix, :, ys, xs].T, val[v, ix, 0, ys, xs]  # (3, N), (N,)

    return blend_planes(sample, vol.shape[0], vol.shape[1], index, where)


def colour_at_warped(warper, index: torch.Tensor, where: torch.Tensor):
    """`colour_at` without the PSV: the views' colours at a fractional plane index sampled from
    the inputs of `warper` (a `fadiv_cli.psv.PlaneWarper`, target 0) for the pixels `where` (H, W).

    Bilinear, border pixels repeated within half a pixel, valid as in `fadiv_cli.psv` (the cv2
    warps agree with these samples to their 1/32 px coordinate rounding). Returns (rgb (3, N), seen (N,)).
    """
    from fadiv_cli.geometry.warp import sample_pixels

    src = torch.from_numpy(warper.padded[:, :, 1:-1, 1:-1])  # (V, 3, H_in, W_in)
    h_in, w_in = src.shape[-2:]

    def sample(v, ix, ys, xs):
        pix = torch.stack([xs.double(), ys.double(), torch.ones(xs.shape[0], dtype=torch.float64)], dim=1)  # (N, 3)
        p = (warper.homs[0, v, ix] @ pix[:, :, None])[:, :, 0]  # (N, 3)
        front = p[:, 2] > 1e-9
        xy = p[:, :2] / torch.where(front, p[:, 2], torch.ones_like(p[:, 2]))[:, None]
        inside = front & (xy[:, 0] >= -0.5) & (xy[:, 0] <= w_in - 0.5) & (xy[:, 1] >= -0.5) & (xy[:, 1] <= h_in - 0.5)
        xy = torch.stack([xy[:, 0].clamp(0, w_in - 1), xy[:, 1].clamp(0, h_in - 1)], dim=1)
        return sample_pixels(src[v:v + 1], xy[None, :, None])[0, :, :, 0], inside.float()  # (3, N), (N,)

    return blend_planes(sample, *warper.homs.shape[1:3], index, where)


def blend_planes(sample, V: int, D: int, index: torch.Tensor, where: torch.Tensor):
    """The views' mean colour at a fractional plane index (H, W) for the pixels `where` (H, W),
    linear between the two nearest planes: (rgb (3, N), seen (N,)). `sample(v, plane (N,) long,
    ys (N,), xs (N,))` gives view v's colours (3, N) and validity (N,) there."""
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
            c, ok = sample(v, ix, ys, xs)
            m = ok * wt
            acc += c * m
            cnt += m
    return acc / cnt.clamp(min=1e-8), cnt > 1e-6


def fill_index(index: torch.Tensor, known: torch.Tensor, D: int) -> torch.Tensor:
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


def fill_nearest(rgb: torch.Tensor, holes: torch.Tensor) -> torch.Tensor:
    """Fill hole pixels (H, W) of rgb (3, H, W) with the colour of the nearest seen pixel, then
    smooth the filled area a little (a 9 x 9 box over the filled pixels and their neighbours only).

    Beyond the inputs' field of view this extends the rendered edge outwards, as a replicated input
    border would appear at the plane chosen there: a frame-to-frame steadier fill than inpainting,
    whose result depends on the exact shape of each frame's hole.
    """
    import cv2

    if bool(holes.all()):
        return torch.zeros_like(rgb)
    mask = (~holes).numpy().astype(np.uint8)  # 1 = seen
    _, labels = cv2.distanceTransformWithLabels(1 - mask, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(mask)
    lut_y = np.zeros(labels.max() + 1, np.int64)
    lut_x = np.zeros(labels.max() + 1, np.int64)
    # labels of the seen pixels, in the order distanceTransformWithLabels numbers them (row-major)
    lab_seen = labels[ys, xs]
    lut_y[lab_seen], lut_x[lab_seen] = ys, xs
    hy, hx = np.nonzero(~mask.astype(bool))
    src = labels[hy, hx]
    out = rgb.clone()
    arr = out.numpy()
    arr[:, hy, hx] = arr[:, lut_y[src], lut_x[src]]
    blurred = np.stack([cv2.blur(arr[c], (9, 9), borderType=cv2.BORDER_REPLICATE) for c in range(3)])
    arr[:, hy, hx] = blurred[:, hy, hx]
    return out


def inpaint(rgb: torch.Tensor, holes: torch.Tensor) -> torch.Tensor:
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
