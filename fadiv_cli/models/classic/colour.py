"""Colour of the classical renderer: blending the views over the planes, filling what no view sees.

The colour of a pixel is the validity-weighted mean of the views at each plane (views nearer the
target weigh more, nearness read from the warps themselves: `view_weights`), mixed with the
soft-argmin weights over the planes within `colour_reach` of the pixel's best one (`window_blend`:
the weights of the planes farther away are nil or nearly so, and mixing them in only blurs), each
plane's weight sharpened by how well the views agree at the pixel itself (`sharpen`); where only
one view sees the pixel it is that view's colour. Pixels
no plane supports take the plane of their neighbourhood (`fill_index`) and the views' colour there;
holes no view sees (borders beyond the inputs' field of view) take the nearest rendered colour,
lightly smoothed, which stays steady from frame to frame (`fill_nearest`; inpainting is an option).
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from fadiv_cli.models.classic import kernels
from fadiv_cli.models.classic.config import ClassicConfig
from fadiv_cli.models.classic.cost import channel_sum, exp_cut


def pixels(mask: torch.Tensor) -> torch.Tensor:
    """Flat indices (N,) int64 of the True pixels of mask (H, W) bool, in row-major order (as
    `mask.view(-1).nonzero()`; through cv2.findNonZero, a tenth of its time on a frame)."""
    import cv2

    pts = cv2.findNonZero(mask.contiguous().numpy().view(np.uint8))
    if pts is None:
        return torch.zeros(0, dtype=torch.long)
    pts = torch.from_numpy(pts.reshape(-1, 2).astype(np.int64))  # (N, 2): x, y
    return pts[:, 1] * mask.shape[1] + pts[:, 0]


def count(mask: torch.Tensor) -> int:
    """The number of True pixels of mask (H, W) bool (cv2.countNonZero)."""
    import cv2

    return int(cv2.countNonZero(mask.contiguous().numpy().view(np.uint8)))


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


def finish(cfg: ClassicConfig, colour_at, D: int, blend: Blend, tail=None,
           workers: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Colour (3, H, W) and plane index (H, W) from the window's soft-argmin `blend` (`Blend`, its
    maps taken over): unsupported pixels take their neighbours' plane, unseen ones the border fill.
    `colour_at(index (H, W), where (H, W) bool)` gives the views' colour at a fractional plane.
    `tail`: None or (weight (H, W), colour (3, H, W), scale): the coarse part of the blend's colour
    is then moved towards that colour (enlarged from 1/scale resolution) by `weight`, 1 - the
    window's share (`_tail_jobs`). The unsupported pixels' colour and the tail's channels are jobs
    for up to `workers` threads (`threads.run_jobs`): the tail moves only pixels some plane
    supports, the others take their neighbours' plane, so the two are independent."""
    from fadiv_cli.models.classic.threads import run_jobs

    plane_index, supported, filled = blend.plane_index, blend.supported, blend.filled
    H, W = supported.shape
    jobs = []
    if cfg.mode == "soft":
        rgb = blend.rgb
        if tail is not None:
            unfilled = pixels(~filled)
            jobs, tailed = _tail_jobs(rgb, *tail, unfilled)
    else:  # colour at the soft-argmin plane
        rgb = torch.zeros(3, H, W)
        filled = torch.zeros(H, W, dtype=torch.bool)
        rgb[:, supported], filled[supported] = colour_at(plane_index, supported)
    use = None if count(supported) == H * W else ~supported

    def neighbours():  # no plane had enough support (views barely overlap here): the plane of the neighbours
        index = fill_index(plane_index, supported, D)
        at = pixels(use)  # (N,): those pixels, in row-major order (as colour_at's)
        return (at, index.view(-1)[at]) + tuple(colour_at(index, use))

    done = run_jobs(([neighbours] if use is not None else []) + jobs, workers)  # the longest first
    if jobs:
        rgb = tailed()
    if use is not None:  # written at those pixels alone
        at, index, colours, seen = done[0]
        rgb.view(3, -1)[:, at] = colours
        filled.view(-1)[at] = seen
        plane_index.view(-1)[at] = index
    holes = ~filled
    plane_index.masked_fill_(holes, float("nan"))
    if count(holes):
        rgb = inpaint(rgb, holes) if cfg.fill == "telea" else fill_nearest(rgb, holes)
    return rgb.clamp_(0, 1), plane_index


def _tail_jobs(rgb: torch.Tensor, weight: torch.Tensor, coarse: torch.Tensor, scale: int, unfilled: torch.Tensor):
    """rgb (3, H, W) with its coarse part moved towards `coarse` (3, H, W) (a colour enlarged from
    1/scale resolution) by weight (H, W): rgb + weight (coarse - low(rgb)), low(rgb) rgb (`coarse`
    at the pixels `unfilled`, flat indices (N,)) shrunk `scale` times and enlarged alike; the
    pixels `unfilled` keep rgb. As (jobs, result): a job per channel (in any order, on any
    thread), then `result()` the moved colour (3, H, W)."""
    import cv2

    H, W = weight.shape
    h, w = -(-H // scale), -(-W // scale)
    out = torch.empty_like(rgb)

    def channel(c: int) -> None:
        low = torch.empty(H, W)
        a = rgb[c]
        if unfilled.numel():
            a = a.clone()
            a.view(-1)[unfilled] = coarse[c].reshape(-1)[unfilled]
        small = cv2.resize(a.contiguous().numpy(), (w, h), interpolation=cv2.INTER_AREA)
        cv2.resize(small, (W, H), dst=low.numpy(), interpolation=cv2.INTER_LINEAR)
        torch.addcmul(rgb[c], weight, torch.sub(coarse[c], low, out=low), out=out[c])
        if unfilled.numel():
            out[c].view(-1)[unfilled] = rgb[c].reshape(-1)[unfilled]

    return [functools.partial(channel, c) for c in range(3)], lambda: out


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


def blend_planes(sample, V: int, D: int, index: torch.Tensor, where: torch.Tensor):
    """The views' mean colour at a fractional plane index (H, W) for the pixels `where` (H, W),
    linear between the two nearest planes: (rgb (3, N), seen (N,)). `sample(v, plane (N,) long,
    ys (N,), xs (N,))` gives view v's colours (3, N) and validity (N,) there."""
    at = pixels(where)  # (N,) in row-major order
    ys, xs = at // where.shape[1], at % where.shape[1]
    idx = index.reshape(-1)[at]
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
    inpainting on the index scaled to 8 bits, in crops around the unknown pixels: `inpaint_crops`;
    the far plane if nothing is known)."""
    if not count(known):
        return torch.full_like(index, float(D - 1))
    scale = 255.0 / max(D - 1, 1)
    out = index.clone()
    mask = (~known).numpy().view(np.uint8)  # bool as 0 / 1 bytes: no copy

    def crop(ys: slice, xs: slice) -> np.ndarray:
        return (index[ys, xs].clamp(0, D - 1) * scale + 0.5).to(torch.uint8).numpy()

    for (ys, xs), m, filled in inpaint_crops(crop, mask):
        out.numpy()[ys, xs][m] = filled[m].astype(np.float32) / scale
    return out


INPAINT_RADIUS = 5  # of the Telea inpaintings (cv2.inpaint's inpaintRadius)
_INPAINT_MARGIN = 13  # known pixels kept around a crop's unknown ones: over twice the radius


def inpaint_crops(image, mask: np.ndarray):
    """cv2's Telea inpainting of the pixels `mask` (H, W) uint8 (1: unknown) in crops around them:
    yields ((rows, cols) slices, the crop's mask (h, w) bool, the crop inpainted) per crop,
    `image(rows, cols)` giving that crop of the 8-bit image. cv2 works over the whole image
    it is given whatever the mask (2-3 ms at 504x378 for a few hundred pixels); the unknown
    pixels' values depend only on the pixels within a few radii of them, so crops of the mask's
    clusters (`mask_boxes`) with a margin of `_INPAINT_MARGIN` give the same values (checked bit
    for bit against the whole image on random masks)."""
    import cv2

    H, W = mask.shape
    M = _INPAINT_MARGIN
    for y0, y1, x0, x1 in mask_boxes(mask, 2 * M):
        ys, xs = slice(max(0, y0 - M), min(H, y1 + M)), slice(max(0, x0 - M), min(W, x1 + M))
        m = mask[ys, xs]
        yield (ys, xs), m.view(bool), cv2.inpaint(image(ys, xs), m, INPAINT_RADIUS, cv2.INPAINT_TELEA)


def mask_boxes(mask: np.ndarray, gap: int) -> list:
    """Boxes (y0, y1, x0, x1), ends exclusive, that cover the nonzero pixels of `mask` (H, W): its
    bounding box split where more than `gap` whole rows or columns of it are zero, then each part
    alike, until none splits."""
    boxes, todo = [], [(0, mask.shape[0], 0, mask.shape[1])]
    while todo:
        y0, y1, x0, x1 = todo.pop()
        sub = mask[y0:y1, x0:x1]
        rows, cols = np.flatnonzero(sub.any(axis=1)), np.flatnonzero(sub.any(axis=0))
        if rows.size == 0:
            continue
        y0, y1, x0, x1 = y0 + rows[0], y0 + rows[-1] + 1, x0 + cols[0], x0 + cols[-1] + 1
        parts = []
        for at, lo, axis in ((cols, x0, 1), (rows, y0, 0)):
            cut = np.flatnonzero(np.diff(at) > gap + 1)  # over `gap` zero lines between two nonzero ones
            if cut.size:
                starts = np.r_[at[0], at[cut + 1]] - at[0] + lo
                ends = np.r_[at[cut], at[-1]] - at[0] + lo + 1
                parts = [(y0, y1, int(a), int(b)) if axis else (int(a), int(b), x0, x1) for a, b in zip(starts, ends)]
                break
        if parts:
            todo.extend(parts)
        else:
            boxes.append((int(y0), int(y1), int(x0), int(x1)))
    return boxes


def fill_nearest(rgb: torch.Tensor, holes: torch.Tensor, box_at_holes: bool | None = None) -> torch.Tensor:
    """Fill hole pixels (H, W) of rgb (3, H, W) with the colour of the nearest seen pixel, then
    smooth the filled area a little (a 9 x 9 box over the filled pixels and their neighbours only).

    Beyond the inputs' field of view this extends the rendered edge outwards, as a replicated input
    border would appear at the plane chosen there: a frame-to-frame steadier fill than inpainting,
    whose result depends on the exact shape of each frame's hole.

    The box means are taken at the holes alone where they are few (`box_at_holes` None: when
    that reads fewer pixels than one box filter of the frame), else by a box filter of the whole
    frame (cv2.blur): the same means, up to the order of the float sums.
    """
    import cv2

    if bool(holes.all()):
        return torch.zeros_like(rgb)
    hole = holes.numpy().view(np.uint8)  # 1 = hole: the zero pixels of the transform are the seen ones
    _, labels = cv2.distanceTransformWithLabels(hole, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    at = pixels(holes).numpy()  # the holes, in row-major order (as np.nonzero gives them)
    if at.size == 0:
        return rgb.clone()
    H, W = hole.shape
    hy, hx = at // W, at % W
    src = _nearest_seen(labels, hole, labels[hy, hx])  # flat index of each hole's nearest seen pixel
    out = rgb.clone()
    arr = out.numpy()
    arr[:, hy, hx] = arr[:, src // W, src % W]
    if box_at_holes is None:
        box_at_holes = hy.size * _BOX * _BOX <= H * W
    if box_at_holes:
        arr[:, hy, hx] = _box_means(arr, hy, hx)
    else:
        blurred = np.stack([cv2.blur(arr[c], (_BOX, _BOX), borderType=cv2.BORDER_REPLICATE) for c in range(3)])
        arr[:, hy, hx] = blurred[:, hy, hx]
    return out


_BOX = 9  # the side of fill_nearest's box


def _box_means(arr: np.ndarray, ys: np.ndarray, xs: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """(C, N): the means of the _BOX x _BOX boxes of arr (C, H, W) centred on the pixels (ys, xs)
    (N,), the image's border replicated (cv2.blur's BORDER_REPLICATE), `chunk` pixels at a time."""
    C, H, W = arr.shape
    r = np.arange(_BOX) - _BOX // 2
    out = np.empty((C, ys.size), np.float32)
    for i in range(0, ys.size, chunk):
        by = np.clip(ys[i:i + chunk, None] + r, 0, H - 1)  # (n, _BOX)
        bx = np.clip(xs[i:i + chunk, None] + r, 0, W - 1)
        out[:, i:i + chunk] = arr[:, by[:, :, None], bx[:, None, :]].mean(axis=(2, 3), dtype=np.float32)
    return out


def _nearest_seen(labels: np.ndarray, hole: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Flat indices of the seen pixels (hole == 0) labelled `want` by cv2.distanceTransformWithLabels
    (DIST_LABEL_PIXEL), labels (H, W). cv2 numbers the seen pixels 1, 2, ... in row-major order:
    the k-th is the k-th zero of `hole`; checked on the labels wanted, else looked up in full."""
    seen = np.flatnonzero(hole.reshape(-1) == 0)
    if want.size and want.min() >= 1 and want.max() <= seen.size:
        src = seen[want - 1]
        if np.array_equal(labels.reshape(-1)[src], want):
            return src
    lut = np.zeros(int(labels.max()) + 1, np.int64)
    lut[labels.reshape(-1)[seen]] = seen
    return lut[want]


def inpaint(rgb: torch.Tensor, holes: torch.Tensor) -> torch.Tensor:
    """Fill hole pixels (H, W) of rgb (3, H, W) with cv2's Telea inpainting (in crops around
    them: `inpaint_crops`)."""
    if bool(holes.all()):
        return torch.zeros_like(rgb)
    out = rgb.clone()

    def crop(ys: slice, xs: slice) -> np.ndarray:
        return (rgb[:, ys, xs].clamp(0, 1).permute(1, 2, 0).numpy() * 255.0 + 0.5).astype(np.uint8)

    for (ys, xs), m, filled in inpaint_crops(crop, holes.numpy().view(np.uint8)):
        out[:, ys, xs][:, torch.from_numpy(m)] = torch.from_numpy(filled[m].astype(np.float32) / 255.0).T
    return out


class Blend:
    """The window's soft-argmin of a frame (H, W), from its sums (as `window_blend` gives them for a
    band of rows: sum w, sum w * plane, sum w * view count, sum w * colour, the best logit `ref`):
    plane_index (H, W) float32 (sum w * plane / sum w), rgb (3, H, W) (sum w * colour / sum w *
    view count), supported (H, W) bool (some plane had enough support: ref > -inf), filled (H, W)
    bool (supported, and some view saw the pixel). Bands of rows are put in by `put`, each on
    any thread (elementwise: the same floats as over the whole frame at once)."""

    def __init__(self, H: int, W: int):
        self.plane_index, self.rgb = torch.empty(H, W), torch.empty(3, H, W)
        self.supported = torch.empty(H, W, dtype=torch.bool)
        self.filled = torch.empty(H, W, dtype=torch.bool)

    def put(self, rows: slice, sums: list) -> None:
        """The image rows `rows` from their sums [sum, idx, cnt (r, W), rgb (3, r, W), ref (r, W)]."""
        sum_, idx, cnt, rgb, ref = sums
        total = sum_.clamp(min=1e-30)
        torch.div(idx, total, out=self.plane_index[rows])
        torch.div(rgb, cnt.clamp(min=1e-12), out=self.rgb[:, rows])
        supported = torch.gt(ref, -torch.inf, out=self.supported[rows])
        torch.logical_and(supported, cnt > total.mul_(1e-6), out=self.filled[rows])


def window_jobs(logits: torch.Tensor, arg: torch.Tensor, rng, reach: int, H: int, W: int, inv_depth: torch.Tensor,
                compiled: bool = False):
    """The planes within `reach` of each pixel's best plane, at full resolution (H, W): the buffers
    (planes (K, H, W) float32 (plane numbers), inverse depths (K, H, W), logits (K, H, W): -inf for
    a plane outside the range, the bounds rng (2 or 4, h, w): rows 0-1 (None: all planes), or with too little
    support (-0.5e4 or less)), K = 2 reach + 1, and K jobs, one per offset from the best plane, each
    filling its slice of the buffers when called (in any order, on any thread:
    `threads.run_jobs`), from the logits (D, h, w) and best planes arg (h, w) at the cost's
    resolution. A full-resolution pixel takes the best plane of its nearest small pixel; its logit
    at each of those planes is the enlargement (bilinear, `enlarge`) of the small pixels' logits at
    their own planes. `compiled`: the planes, inverse depths and tests in one pass of the compiled
    kernel where it can take them (`kernels.window_plane`: the same floats)."""
    K = 2 * reach + 1
    out = (torch.empty(K, H, W), torch.empty(K, H, W), torch.empty(K, H, W))
    fused = (compiled and kernels.usable(logits, inv_depth) and arg.dtype == torch.int64
             and (rng is None or rng.dtype == torch.int16))
    jobs = [functools.partial(_window_plane, logits, arg, rng, k - reach, inv_depth, *(t[k] for t in out), fused=fused)
            for k in range(K)]
    return out, jobs


def _window_plane(logits, arg, rng, o: int, inv_depth, planes, u, lg, fused: bool = False) -> None:
    """Offset o of `window_jobs`: into planes, u, lg (H, W) the plane arg + o, its inverse depth and its
    enlarged logit (-inf outside the range or the bounds, or with too little support); `fused`:
    all but the logit's enlargement in the compiled kernel."""
    import cv2

    D = logits.shape[0]
    H, W = planes.shape
    p = (arg + o).clamp_(0, D - 1)
    # into the buffers (cv2 copies at equal sizes), from float32 sources: cv2 writes no dst of
    # another type (it would return a new array). The logit enlarged bilinearly (as `enlarge`), the
    # planes and inverse depths of the nearest small pixel (as bounds.taps places them)
    cv2.resize(logits.gather(0, p[None])[0].float().numpy(), (W, H), dst=lg.numpy(), interpolation=cv2.INTER_LINEAR)
    if fused:
        kernels.window_plane(arg.contiguous(), None if rng is None else rng.contiguous(), o, inv_depth.contiguous(),
                             planes, u, lg)
        return
    p = arg + o
    inside = (p >= 0) & (p < D)
    if rng is not None:
        inside &= (p >= rng[0]) & (p <= rng[1])
    p = p.clamp_(0, D - 1)
    cv2.resize(p.float().numpy(), (W, H), dst=planes.numpy(), interpolation=cv2.INTER_NEAREST)
    cv2.resize(inv_depth[p].float().numpy(), (W, H), dst=u.numpy(), interpolation=cv2.INTER_NEAREST)
    # the nearest small pixel's test, enlarged as bytes (a bool is a 0 / 1 byte): a quarter of a float map
    outside = torch.from_numpy(cv2.resize(inside.numpy().view(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST))
    outside = outside.view(torch.bool).logical_not_()
    lg.masked_fill_(outside.logical_or_(lg <= -0.5e4), -torch.inf)


def enlarge(x: torch.Tensor, H: int, W: int) -> torch.Tensor:
    """Maps x (C, h, w) enlarged bilinearly (cv2.resize) to (C, H, W)."""
    import cv2

    if x.shape[-2:] == (H, W):
        return x.clone()
    a = x.contiguous().numpy()
    return torch.from_numpy(np.stack([cv2.resize(c, (W, H), interpolation=cv2.INTER_LINEAR) for c in a]))


def window_colours(planes, u, lg, rows: slice, sample, V: int):
    """The views' colours (K, V, 3, r, W) and validity (K, V, r, W) at the `window_jobs` planes (inverse
    depths u (K, H, W)) of the image rows `rows`, where some pixel has a logit lg (K, H, W);
    `sample(v, plane numbers (r, W), inverse depths (r, W), rows, out (3, r, W), valid (r, W))` writes
    view v's (numpy float32 arrays)."""
    K, _, W = u.shape
    r = rows.stop - rows.start
    cols = np.empty((K, V, 3, r, W), np.float32)  # zeroed only where not sampled
    valid = np.empty((K, V, r, W), np.float32)
    for k in range(K):
        if not bool(lg[k, rows].amax() > -torch.inf):  # no pixel has it (logits -inf or finite: no temporary)
            cols[k] = 0.0
            valid[k] = 0.0
            continue
        for v in range(V):
            sample(v, planes[k, rows], u[k, rows], rows, cols[k, v], valid[k, v])
    return torch.from_numpy(cols), torch.from_numpy(valid)


def pixel_errors(c: torch.Tensor, valid: torch.Tensor, brightness_floor: float) -> torch.Tensor:
    """The views' matching error at each pixel itself (K, r, W) (3 x the mean absolute difference over
    the pairs that see it, normalised as the cost's, 0 where none does) from their colours
    c (K, V, 3, r, W) and validity valid (K, V, r, W)."""
    K, V, r, W = valid.shape
    t, e, bright = torch.empty(K, 3, r, W), torch.empty(K, r, W), torch.empty(K, r, W)
    if V == 2:  # one pair, its validity 0 or 1 (at most 1): the same floats without the pair count
        channel_sum(torch.sub(c[:, 0], c[:, 1], out=t).abs_(), e)
        channel_sum(torch.add(c[:, 0], c[:, 1], out=t), bright).mul_(1.0 / 6.0).add_(brightness_floor)
        return e.div_(bright).mul_(valid[:, 0] * valid[:, 1])
    err, npair = torch.zeros(K, r, W), torch.zeros(K, r, W)
    for i in range(V):
        for j in range(i + 1, V):
            m = valid[:, i] * valid[:, j]
            channel_sum(torch.sub(c[:, i], c[:, j], out=t).abs_(), e)
            channel_sum(torch.add(c[:, i], c[:, j], out=t), bright).mul_(1.0 / 6.0).add_(brightness_floor)
            err.addcmul_(e.div_(bright), m)
            npair.add_(m)
    return err.div_(npair.clamp_(min=1.0))


def window_blend(cfg: ClassicConfig, planes, u, lg, rows: slice, sample, view_w) -> list:
    """Soft-argmin sums [sum, idx, cnt (r, W), rgb (3, r, W), ref (r, W)] (`Sums`) of the image rows
    `rows` over the `window_jobs` planes (planes, inverse depths u, logits lg (K, H, W)): weights
    exp(logit - ref), ref the greatest logit of the pixel's planes, times
    exp(-sharpen / temperature * e / 3), e the views' error at the pixel itself (`pixel_errors`:
    of a window's best plane and its neighbours, the one where the views agree at the pixel weighs
    most); a plane's colour is the views' view_w-weighted sum (`window_colours`)."""
    V = len(view_w)
    c, valid = window_colours(planes, u, lg, rows, sample, V)
    if cfg.compiled and kernels.usable(lg, planes) and lg.shape[0] <= kernels.MAX_WINDOW and V <= kernels.MAX_VIEWS:
        sharpen = cfg.sharpen / cfg.temperature / 3.0 if cfg.sharpen > 0 and V > 1 else 0.0
        return kernels.window(c, valid, lg[:, rows], planes[:, rows], view_w, sharpen, cfg.brightness_floor)
    lg = lg[:, rows].clone()
    ref = lg.amax(dim=0)  # (r, W)
    if cfg.sharpen > 0 and V > 1:
        lg.sub_(pixel_errors(c, valid, cfg.brightness_floor), alpha=cfg.sharpen / cfg.temperature / 3.0)
    lg.sub_(lg.amax(dim=0).masked_fill_(~torch.isfinite(ref), 0.0)).clamp_(min=-41.0)
    wgt = exp_cut(lg)  # (K, r, W); below e^-40: nil
    rgb, cnt = torch.zeros(c.shape[2:]), torch.zeros(ref.shape)
    for k in range(wgt.shape[0]):
        for v in range(V):
            m = valid[k, v].mul_(wgt[k]).mul_(view_w[v])
            cnt.add_(m)
            rgb.addcmul_(c[k, v], m)
    return [wgt.sum(0), (wgt * planes[:, rows]).sum(0), cnt, rgb, ref]


def colour_at_sampled(sampler, inv_depth: torch.Tensor, index: torch.Tensor, where: torch.Tensor):
    """`colour_at` from a `fadiv_cli.psv.PixelPlaneSampler`: the views' mean colour at the
    fractional plane index (H, W), linear between the two nearest planes of inverse depths
    inv_depth (D,), for the pixels `where` (H, W): (rgb (3, N), seen (N,)). Only those pixels are
    sampled (the sampler's terms at them, one cv2.remap of N samples per view and plane)."""
    import cv2

    D = inv_depth.shape[0]
    at = pixels(where)  # (N,) in row-major order
    N = at.numel()
    if N == 0:
        return torch.zeros(3, 0), torch.zeros(0, dtype=torch.bool)
    ys, xs = at // where.shape[1], at % where.shape[1]
    idx = index.reshape(-1)[at]
    lo = idx.floor().clamp(0, D - 1)
    frac = (idx - lo).clamp(0, 1)
    lo = lo.long()
    hi = (lo + 1).clamp(max=D - 1)
    acc, cnt = torch.zeros(3, N), torch.zeros(N)
    tmp = np.empty((1, N, 4), np.float32)
    for v in range(sampler.rgba.shape[0]):
        base = sampler.base[v][:, ys, xs]  # (3, N): as `sample` computes them, per pixel
        for ix, wt in ((lo, 1 - frac), (hi, frac)):
            q = torch.addcmul(base, sampler.b[v][:, None], inv_depth[ix][None])
            z = q[2]
            front = z > 1e-9
            z = torch.where(front, z, torch.ones_like(z))
            x, y = q[0].div_(z).add_(1.0), q[1].div_(z).add_(1.0)
            cv2.remap(sampler.rgba[v], x[None].contiguous().numpy(), y[None].contiguous().numpy(), cv2.INTER_LINEAR,
                      dst=tmp, borderMode=cv2.BORDER_CONSTANT)
            t = torch.from_numpy(tmp[0])  # (N, 4)
            m = ((t[:, 3] >= 0.5) & front).float().mul_(wt)
            acc.addcmul_(t[:, :3].T, m)
            cnt.add_(m)
    return acc / cnt.clamp(min=1e-8), cnt > 1e-6
