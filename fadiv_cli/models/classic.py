"""The classical (non-learned) renderer: eq. (1) of the FaDIV-Syn paper, made robust.

Per target pixel p and plane j the warped inputs P_v^(j) are compared; the planes where they agree
best give the colour. Concretely, for a batch element:

0. plane placement (once per render, `plan_planes`, called by `fadiv_cli.render.render_views`): a
   coarse sweep between the input views finds where the scene is, and the D planes are spread
   over the given range with a density that follows it, so that a loose range (a guess, LLFF
   bounds) does not leave the scene with a few coarse planes. Only checked matches count: a
   textured window, a cost minimum well below the mean and unique (no second minimum nearly as
   good: repeated structure matches at several depths), confirmed by another view's own match
   (a left-right check); the cost against several views is the best view's (occlusion). A second
   coarse sweep over the range the first found refines it, so a loose range ends with the sweep a
   tight one makes. The checked points, projected into each target, also bound every pixel's
   planes (`depth_prior`): a plane far in front of or behind every surface point around the
   pixel is not taken, however well the views agree there (black seen through a gap agrees with
   itself on every plane in front of the scene; shifted copies of a repeated structure agree on
   planes where there is nothing); the matches the uniqueness test drops but a looser one keeps
   widen the bounds near them, so that a surface with no checked point (texture along the
   baseline, a slanted face) is not excluded by the checked points of another one beside it;

1. matching error per plane: the mean absolute colour difference of every pair of views that
   both see the pixel, divided by the pair's mean brightness plus a floor (a normalised cost, so
   dark regions are not matched for free: black matches black perfectly in absolute terms);
2. windowed cost: a k x k box filter (running sums: cost independent of k) of the error and of the
   pair-validity mask, their ratio (a normalised convolution, so partially seen windows and image
   borders are handled), plus a texture term (a window of flat colour agrees on many planes, so
   its agreement counts little: black background seen through a gap agrees with itself on every
   plane in front of the scene, and without the term is painted over the foreground), then the
   best of the windows that contain the pixel (a max filter of the logits: "shiftable windows",
   which keeps wide windows from fattening foreground edges);
3. soft-argmin over planes: weights softmax(-cost / temperature) over planes with enough support;
4. colour: the validity-weighted mean of the views at each plane (views nearer the target weigh
   more, nearness read from the PSV itself), mixed with those weights; where only one view sees the
   pixel it is that view's colour; pixels no plane supports take the plane of their neighbourhood;
   holes no view sees (borders beyond the inputs' field of view) take the nearest rendered colour,
   lightly smoothed, which stays steady from frame to frame (inpainting is kept as an option).

Steps 1-2 run on the warped views shrunk 2x (`cost_scale`; window and shift halved, the logits
enlarged back bilinearly; colours and plane bounds at full resolution), and `render` builds no PSV
on the CPU: each worker warps a few planes at a time and folds them into an online soft-argmin.
Measured on every task of benchmarks/quality.yaml (classic_experiments.py, 2-view mean PSNR, tight
range; every group within 0.05 dB or better unless said): 64 planes, full-resolution cost 25.13;
cost on 2x shrunk views 25.17 (fern extrapolation +0.10); with 48 planes 25.15 (cones extrapolation
-0.04); full-resolution cost with 48 / 40 / 32 planes 25.10 / 25.09 / 25.07 (temple extrapolation
-0.04 / -0.12 / -0.17). A fern frame (504x378, 2 cores): 683 -> 392 ms (bench_classic_speed.py).
A range far looser than the scene (`_sweep_range`): temple 16+18 -> 17 (tight [0.48, 0.67]: 28.87
dB) with the range loosened x0.7/x2, x0.5/x4, x0.4/x10, x0.3/x30, x0.2/x150 gave 23.75, 28.31,
27.69, 27.28, 13.56 dB (the coarse planes step 2.7 to 12.6 px); sweeping first around the
triangulated features: 28.42 at every one. On the benchmark it moves only temple's loose figures
(2-view interpolation +0.09, 3-view -1.2 / -0.4: there the loose range had been the better one,
now it renders as the tight one); fern, cones and tsukuba step under 2 px even at x0.2/x150.

Defaults were chosen on held-out real views (benchmarks/bench_classic.py --quick, 8 tasks over the
four scenes): 64 planes matched 96 and 128 within 0.05 dB; a 31 px window beat 21 by 0.3 dB and 15
by 0.7 dB; the normalised cost beat plain absolute difference by 0.27 dB, the shiftable windows
added 0.14 dB, the soft mix beat the colour at the soft-argmin plane by 0.5 dB. The texture term,
the plane placement and the border fill were measured on every task of benchmarks/quality.yaml
with its ranges and with loosened ones (benchmarks/classic_experiments.py).
The checked scene points and the per-pixel plane bounds were measured there too (PSNR, dB, tight
range / near x0.7 far x2; temple 2-view interpolation, extrapolation; "was" = before them: 24.22 /
22.23, 25.81 / 20.73): the bounds from unchecked points gave 25.02 / 24.29, 26.93 / 22.60 (false
matches of repeated structure, consistent in both views, left ghosts); with the uniqueness test
26.38 / 25.27, 26.95 / 25.86; with the second sweep 26.34 / 26.20, 26.64 / 26.63. The
checks then dropped the far part of the temple in a 3-view task (its range ended at 0.57 instead
of 0.64): the best-view cost and a second sweep widened by its whole range (refine margin 1) fixed
the range; letting that sweep pass the given range's ends (tsukuba 2-view extrapolation, tight:
26.86 -> 27.62: a surface at the range's end had no checked match) and bounds 3 cells (24 px)
around the points: 25.72 / 26.03, 26.89 / 26.85 (6 cells: loose temple lost 0.84; 10 cells: 1.0).
Tried and dropped: a Moravec-NCC term in the matching cost (brightness-invariant, flat windows
count as uncorrelated): tight extrapolation +0.7, loose -2.4; soft bounds (a penalty instead of
excluding planes): tsukuba extrapolation -0.4; bounding only the near or only the far side.
In the 3-view temple interpolation the bounds then cost 2 dB at the tight range (24.72 / 25.68;
26.70 / 26.76 without them): the top of a beam, its texture along the baseline, and slanted faces
have no unique coarse match (two minima, 0.55 and 0.61), and the checked points of another surface
1-3 cells away (the beam's front edge, 0.54) bounded them. Matches that fail the uniqueness test
but pass a looser one (best below 0.9 of the second minimum), confirmed by another view, now widen
the bounds of the cells within 3 of them (`prior_ambiguous`): 26.57 / 26.67, every other group
within 0.1 (2-view temple 25.76 / 26.02, 26.90 / 26.85); with 48 planes and cost_scale 2: 24.65 /
25.66 -> 26.53 / 26.60 (26.65 / 26.56 without bounds), every other group within 0.1 (3-view
temple extrapolation 22.40 / 22.57 -> 22.30 / 22.47). The rest was measured with 64 planes and
cost_scale 1 (figures against 24.72 / 25.68 and the groups above). Tried and dropped: cells with fewer than
30-80 points within reach counted as empty (tight 26.56-26.84, loose 0.6-0.7 under it) or given a
wider reach (the beam's edge bounds it again: loose -0.8); bounds widened with the distance to the
points by 2-8 plane spacings a cell (2-view extrapolation -0.4 to -0.9, 3-view -1.5 to -2.7), on
the far side only (-0.5, -0.7); the ambiguous matches as ordinary points (extrapolation -0.3) or
leaving their cells unbounded (3-view extrapolation -0.2 to -1.0); the looser test at 1.0 or a
reach of 4 (2-view loose interpolation -0.37, -0.33); more coarse matches for every use
(plan_unique 0.8, plan_size 240 or 320: 3-view tight 25.3-26.3).
Not differentiable (cv2 box filters, inpainting); it has no parameters.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from itertools import combinations

import numpy as np
import torch

from fadiv_cli.models.renderer import PlaneSweepRenderer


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


class ClassicRenderer(PlaneSweepRenderer):
    """Eq. (1) without learning: windowed colour agreement across the PSV, soft-argmin, blend.

    Attributes (the renderer interface):
        name: "classic".
        num_planes: planes it wants in the PSV.
        num_views: None, i.e. any number of input views >= 2.
        depth_range: None: it sweeps the scene's own range.
        has_masks: False.
        batchable: False: it renders frame by frame, a batch gains nothing.
    """

    name = "classic"
    num_views = None
    depth_range = None
    has_masks = False
    has_depth = True
    batchable = False
    weights_source = "none (classical renderer)"
    activation_bytes_per_pixel = 0

    def __init__(
        self,
        num_planes: int = 48,
        window: int = 31,
        temperature: float = 0.01,
        normalised: bool = True,
        brightness_floor: float = 0.3,
        min_support: float = 0.25,
        mode: str = "soft",
        chunk: int = 2,
        view_power: float = 2.0,
        shift: int = 9,
        threads: int | None = None,
        texture: float = 0.2,
        texture_scale: float = 1e-3,
        plan: bool = True,
        plan_size: int = 160,
        plan_coarse_planes: int = 48,
        plan_share: float = 0.8,
        plan_margin: float = 0.15,
        plan_var: float = 2e-3,
        plan_ratio: float = 0.3,
        plan_quantile: float = 0.02,
        plan_check: float = 1.5,
        plan_unique: float = 0.6,
        plan_passes: int = 2,
        plan_refine_margin: float = 1.0,
        plan_max_step: float = 2.0,
        fill: str = "nearest",
        cost_scale: int = 2,
        prior: bool = True,
        prior_cell: int = 8,
        prior_reach: int = 3,
        prior_pad: float = 2.0,
        prior_min_points: int = 3,
        prior_ambiguous: float = 0.9,
        prior_ambiguous_reach: int = 3,
    ):
        """Every tuning knob of the renderer, checked and stored (a long function because the knobs are
        many: each one line, documented here, measured in the module docstring).

        Args:
            num_planes: planes asked of the PSV.
            window: side of the box window of the matching cost, in pixels (odd).
            temperature: softness of the soft-argmin, in units of the (normalised) cost.
            normalised: divide the colour difference by the local brightness (+ brightness_floor).
            brightness_floor: added to the brightness before dividing; larger = closer to plain SAD.
            min_support: fraction of the window both views must see for a plane to count.
            mode: "soft" mixes the colours of all planes with the soft-argmin weights; "hard" takes
                the colour at the soft-argmin plane.
            chunk: planes processed at a time (memory and cache locality only).
            view_power: views are weighted by 1 / parallax^view_power (0: equally).
            shift: side of the shiftable-window neighbourhood (0 or 1: off).
            threads: worker threads over plane chunks (default: torch.get_num_threads()).
            texture: weight of the texture term added to the windowed cost,
                texture * exp(-variance / texture_scale), the variance being that of the pairs' mean
                brightness over the window (0: off).
            texture_scale: variance at which a window counts as textured.
            plan: place the planes where the scene is (`plan_planes`); False keeps the given ones.
            plan_size: long side, in pixels, of the images of the coarse sweep.
            plan_coarse_planes: planes of the coarse sweep, over the given range.
            plan_share: share of the planes placed by the density of the coarse matches (the rest
                is spread evenly over the range they span).
            plan_margin: the found range is widened by this fraction of it on each side.
            plan_var: a coarse match counts where the window's brightness variance exceeds this,
            plan_ratio: ... and its cost is below this fraction of the pixel's mean over planes.
            plan_quantile: the found range spans these quantiles of the matches' disparity.
            plan_check: a coarse match of one input is kept where another input's own match
                agrees with it to this many coarse plane steps in disparity (0: no check).
            plan_unique: ... and where its cost is below this fraction of the best cost more than
                two coarse planes away (1: no uniqueness test).
            plan_passes: coarse sweeps; each after the first spans the range the previous found.
            plan_refine_margin: that range is widened by this fraction of it on each side.
            plan_max_step: when the first coarse sweep's planes would step more than this many
                pixels (at its resolution, between the widest pair of inputs) over the given range,
                it spans the range of the inputs' triangulated feature matches instead, within the
                given one (`_sweep_range`; 0: never).
            prior: bound each pixel's planes by the checked points around it (`depth_prior`).
            prior_cell: cell size, in target pixels, of the points' depth bounds.
            prior_reach: the bounds of a cell take the points of this many cells around.
            prior_pad: ... widened by this many plane spacings.
            prior_min_points: a cell with fewer points counts as empty.
            prior_ambiguous: matches that fail the uniqueness test but whose cost is below this
                fraction of the second minimum's (and that another view confirms) widen the bounds
                of the cells they fall in, and of those `prior_ambiguous_reach` cells around, to
                their depths (`plan_unique` or less: off).
            prior_ambiguous_reach: ... see prior_ambiguous.
            cost_scale: the windowed cost is computed on the warped views shrunk by this factor
                (area average; window and shift shrunk alike) and its logits enlarged back
                (bilinear); the colours and the per-pixel plane bounds stay at full resolution.
            fill: "nearest" fills pixels no view sees with the nearest rendered colour (smoothed);
                "telea" inpaints them (cv2).
        """
        super().__init__()
        if mode not in ("soft", "hard"):
            raise ValueError(f"mode must be 'soft' or 'hard', got {mode!r}")
        self.num_planes = int(num_planes)
        self.window = int(window) | 1
        self.temperature = float(temperature)
        self.normalised = bool(normalised)
        self.brightness_floor = float(brightness_floor)
        self.min_support = float(min_support)
        self.mode = mode
        self.chunk = int(chunk)
        self.view_power = float(view_power)
        self.shift = int(shift)
        self.threads = threads
        if int(cost_scale) < 1:
            raise ValueError(f"cost_scale must be a positive integer, got {cost_scale!r}")
        self.cost_scale = int(cost_scale)
        self.texture = float(texture)
        self.texture_scale = float(texture_scale)
        self.plan = bool(plan)
        self.plan_size = int(plan_size)
        self.plan_coarse_planes = int(plan_coarse_planes)
        self.plan_share = float(plan_share)
        self.plan_margin = float(plan_margin)
        if fill not in ("telea", "nearest"):
            raise ValueError(f"fill must be 'telea' or 'nearest', got {fill!r}")
        self.fill = fill
        self.plan_var = float(plan_var)
        self.plan_ratio = float(plan_ratio)
        self.plan_quantile = float(plan_quantile)
        self.plan_check = float(plan_check)
        self.plan_unique = float(plan_unique)
        self.plan_passes = int(plan_passes)
        self.plan_refine_margin = float(plan_refine_margin)
        self.plan_max_step = float(plan_max_step)
        self.prior = bool(prior)
        self.prior_cell = int(prior_cell)
        self.prior_reach = int(prior_reach)
        self.prior_pad = float(prior_pad)
        self.prior_min_points = int(prior_min_points)
        self.prior_ambiguous = float(prior_ambiguous)
        self.prior_ambiguous_reach = int(prior_ambiguous_reach)

    def frame_bytes(self, width: int, height: int, num_views: int) -> int:
        """Rough peak memory of one frame of `render` on the CPU, which builds no PSV: per worker
        thread the warps of `chunk` planes and their buffers, the running soft-argmin sums, the
        nearest and farthest planes (view weights), the per-pixel plane bounds and the outputs
        (float32 maps of the frame's size; 1920x1080, 2 views, 2 threads: 1139 MiB, 1088-1102 MiB measured)."""
        workers = max(1, self.threads or torch.get_num_threads())
        per_worker = self.chunk * (4 * num_views + 13) + 7
        if self.cost_scale > 1:
            per_worker += (self.chunk * (4 * num_views + 14)) / self.cost_scale ** 2
        return int(width * height * 4 * (workers * per_worker + 8 * num_views + 4 + 2 * 2))

    def extra_repr(self) -> str:
        return (
            f"num_planes={self.num_planes}, window={self.window}, shift={self.shift}, "
            f"temperature={self.temperature}, normalised={self.normalised}, "
            f"brightness_floor={self.brightness_floor}, view_power={self.view_power}, mode={self.mode}, "
            f"texture={self.texture}, texture_scale={self.texture_scale}, plan={self.plan}, "
            f"plan_share={self.plan_share}, fill={self.fill}, cost_scale={self.cost_scale}"
        )

    def render(self, images, sources, targets, depths) -> dict:
        """Render `targets`; with the planes of the last `plan_planes`, each target pixel's planes
        are limited to the depths of the scene points found near it (`depth_prior`).

        On the CPU the PSV is never built whole: each worker thread warps a few planes at a time
        into small buffers, turns them into costs and folds them into a running soft-argmin
        (`_render_fused`); the result is that of `forward` on `plane_sweep`'s volume.
        """
        from fadiv_cli.psv import plane_sweep, plane_warper

        rng = self.plane_bounds(targets, depths)
        if rng is not None:
            rng = rng.to(torch.int16 if depths.shape[0] < 2 ** 15 else torch.int32)  # cheaper per-plane tests
        if images.device.type == "cpu" and not images.requires_grad:
            with torch.inference_mode():
                outs = [self._render_fused(plane_warper(images, sources, cam, depths.cpu()),
                                           None if rng is None else rng[b]) for b, cam in enumerate(targets)]
            return {"rgb": torch.stack([o[0] for o in outs]), "masks": None,
                    "plane_index": torch.stack([o[1] for o in outs])}
        psv = plane_sweep(images, sources, targets, depths)
        with torch.inference_mode():
            return self(psv.volume, psv.valid, plane_range=rng)

    def plane_bounds(self, targets: list, depths: torch.Tensor) -> torch.Tensor | None:
        """Allowed planes per pixel (B, 2, H, W) int64 of `targets` from the last `plan_planes`
        (`depth_prior`), or None: `prior` off, no plan, or a plan for other depths."""
        state = getattr(self, "_plan_state", None)
        d = depths.double().cpu()
        if not self.prior or state is None or state[1].shape != d.shape or not torch.allclose(state[1], d):
            return None
        W, H = targets[0].width, targets[0].height
        return torch.stack([self.depth_prior(state[0], cam, d, H, W) for cam in targets])

    def depth_prior(self, points: torch.Tensor, cam, depths: torch.Tensor, H: int, W: int) -> torch.Tensor:
        """Allowed planes per pixel, (2, H, W) int64 [first, last], from scene points (N, 3) world,
        or (N, 4): a fourth column 1 marks an ambiguous match (see below), 0 a checked one.

        The checked points are projected into `cam`; per cell of `prior_cell` px the nearest and
        farthest disparity among them, spread over `prior_reach` cells around, widened by
        `prior_pad` of the plane spacing; cells with no point nearby take the range of the points'
        disparities (`plan_quantile` quantiles). A plane far in front of or behind every surface
        point near a pixel is not where that pixel's surface is, however well the views agree there.
        The ambiguous matches (textured, confirmed by another view, but with a second cost minimum
        nearly as good: `prior_ambiguous`) widen the bounds of the cells within
        `prior_ambiguous_reach` of them to their depths: their surface has no checked point (a
        beam along the baseline, a slanted top), and the checked points of another surface near
        it would otherwise exclude it.
        """
        D = depths.shape[0]
        amb = None
        if points.shape[1] == 4:
            flag = points[:, 3] > 0.5
            amb, points = points[flag, :3], points[~flag, :3]
        full = torch.stack([torch.zeros(H, W, dtype=torch.long), torch.full((H, W), D - 1, dtype=torch.long)])
        c = self.prior_cell
        gh, gw = -(-H // c), -(-W // c)
        cell, u = _cell_disparities(points, cam, c, gh, gw)
        if u.numel() < 50:
            return full
        umin, umax = _cell_bounds(cell, u, gh, gw, self.prior_min_points)
        umin, umax = _spread(umin, umax, self.prior_reach)
        if amb is not None and amb.shape[0] > 0:
            ca, ua = _cell_disparities(amb, cam, c, gh, gw)
            amin, amax = _spread(*_cell_bounds(ca, ua, gh, gw, self.prior_min_points), self.prior_ambiguous_reach)
            has = torch.isfinite(umin)  # cells with no checked point near take the whole range anyway
            umin = torch.where(has, torch.minimum(umin, amin), umin)
            umax = torch.where(has, torch.maximum(umax, amax), umax)
        lo_q, hi_q = torch.quantile(u, torch.tensor([self.plan_quantile, 1 - self.plan_quantile]))
        empty = ~torch.isfinite(umin)
        umin[empty], umax[empty] = lo_q, hi_q
        disp = (1.0 / depths).float()  # (D,) decreasing
        du = float((disp[0] - disp[-1]) / max(D - 1, 1))
        pad = self.prior_pad * du
        umin = umin.sub_(pad).repeat_interleave(c, 0).repeat_interleave(c, 1)[:H, :W]
        umax = umax.add_(pad).repeat_interleave(c, 0).repeat_interleave(c, 1)[:H, :W]
        inc = disp.flip(0).contiguous()  # increasing
        # first plane (near first) with disparity <= umax; last with disparity >= umin
        first = D - torch.searchsorted(inc, umax.contiguous(), right=True)
        last = D - 1 - torch.searchsorted(inc, umin.contiguous(), right=False)
        first = first.clamp(0, D - 1)
        last = torch.maximum(last.clamp(0, D - 1), first)
        return torch.stack([first, last])

    @torch.no_grad()
    def forward(self, volume: torch.Tensor, valid: torch.Tensor, plane_range: torch.Tensor | None = None) -> dict:
        """Render the target views.

        Args:
            volume: (B, V, D, 3, H, W) warped inputs in [0, 1], zero where invalid.
            valid: (B, V, D, 1, H, W) validity masks.
        Returns:
            dict(rgb=(B, 3, H, W) float32 in [0, 1], masks=None, plane_index=(B, H, W) float32: the
            soft-argmin plane index of each pixel, NaN where no view sees it).
        """
        if volume.ndim != 6 or volume.shape[3] != 3:
            raise ValueError(f"volume must be (B, V, D, 3, H, W), got {tuple(volume.shape)}")
        if valid.shape[:3] != volume.shape[:3] or valid.shape[3] != 1 or valid.shape[4:] != volume.shape[4:]:
            raise ValueError(f"valid must be (B, V, D, 1, H, W) matching {tuple(volume.shape)}, got {tuple(valid.shape)}")
        device = volume.device
        outs = [self._render_one(volume[b].float().cpu(), valid[b].float().cpu(),
                                 None if plane_range is None else plane_range[b].cpu())
                for b in range(volume.shape[0])]
        rgb = torch.stack([o[0] for o in outs])
        index = torch.stack([o[1] for o in outs])
        return {"rgb": rgb.to(device), "masks": None, "plane_index": index.to(device)}

    def _render_one(self, vol: torch.Tensor, val: torch.Tensor, rng=None) -> tuple[torch.Tensor, torch.Tensor]:
        """vol (V, D, 3, H, W), val (V, D, 1, H, W), rng None or (2, H, W) allowed planes per pixel
        -> rgb (3, H, W), plane index (H, W).

        Two passes over the planes in chunks: the first stores the windowed cost of every plane as
        softmax logits (D, H, W), the second mixes the colours with the normalised weights. The
        chunks are spread over worker threads, each running single-threaded torch ops on its own
        buffers: coarse tasks, instead of many small ops each split across threads, which measured
        up to 5x slower on a busy 2-core machine.
        """
        V, D, _, H, W = vol.shape
        groups = self._plane_groups(D)
        logits = torch.empty(D, H, W)
        view_w = self._view_weights(vol, val)

        def cost(chunks):
            scratch = _Scratch(V, self.chunk, H, W)
            for d0, d1 in chunks:
                self._logits(vol[:, d0:d1], val[:, d0:d1], logits[d0:d1], d0, rng, scratch)

        def mix(chunks):
            scratch, acc = _Scratch(V, self.chunk, H, W), _SoftArgmin(H, W)
            for d0, d1 in chunks:
                self._chunk_mix(vol[:, d0:d1], val[:, d0:d1], logits[d0:d1].sub_(best), d0, view_w, acc, scratch)
            return acc

        with _single_threaded_ops(len(groups) > 1):
            _run_groups(cost, groups)
            # 3. soft-argmin over planes, relative to each pixel's best plane
            best = logits.max(dim=0).values  # (H, W)
            supported = torch.isfinite(best)  # some plane had enough support
            best.masked_fill_(~supported, 0.0)
            acc = _SoftArgmin.total(_run_groups(mix, groups))
        return self._finish(lambda index, where: _colour_at(vol, val, index, where), D, supported, acc)

    def _render_fused(self, warper, rng=None) -> tuple[torch.Tensor, torch.Tensor]:
        """`_render_one` of the PSV of `warper` (a `fadiv_cli.psv.PlaneWarper` of one target)
        without the PSV: each worker warps its chunks of planes into its own buffers, computes
        their logits and folds them into a running soft-argmin (rescaled whenever a pixel's best
        logit rises, as an online softmax); the workers' sums are merged at the end."""
        V, D = warper.homs.shape[1:3]
        H, W = warper.H, warper.W
        groups = self._plane_groups(D)
        n = self.chunk

        def run(chunks):
            torch.set_num_threads(1)
            scratch, acc = _Scratch(V, n, H, W), _SoftArgmin(H, W)
            vol, val, lg = torch.empty(V, n, 3, H, W), torch.empty(V, n, 1, H, W), torch.empty(n, H, W)
            for d0, d1 in chunks:
                k = d1 - d0
                warper.warp(d0, d1, vol, val)
                self._logits(vol[:, :k], val[:, :k], lg[:k], d0, rng, scratch)
                acc.rebase(lg[:k].amax(dim=0))
                self._chunk_mix(vol[:, :k], val[:, :k], lg[:k].sub_(acc.ref), d0, view_w, acc, scratch)
            return acc

        with _single_threaded_ops(len(groups) > 1):
            if self.view_power != 0 and D >= 2:  # the view weights read the nearest and farthest planes
                ends_v, ends_m = torch.empty(V, 2, 3, H, W), torch.empty(V, 2, 1, H, W)
                for i, d in enumerate((0, D - 1)):
                    warper.warp(d, d + 1, ends_v[:, i:i + 1], ends_m[:, i:i + 1])
                view_w = self._view_weights(ends_v, ends_m)
            else:
                view_w = [1.0] * V
            acc = _SoftArgmin.total(_run_groups(run, groups))
        supported = acc.ref > _SoftArgmin.NONE
        return self._finish(lambda index, where: _colour_at_warped(warper, index, where), D, supported, acc)

    def _plane_groups(self, D: int) -> list:
        """Chunks of `chunk` planes, dealt round-robin to the worker threads: [[(d0, d1), ...], ...]."""
        C = min(self.chunk, D)
        chunks = [(d0, min(D, d0 + C)) for d0 in range(0, D, C)]
        workers = max(1, min(self.threads or torch.get_num_threads(), len(chunks)))
        return [chunks[i::workers] for i in range(workers)]

    def _finish(self, colour_at, D: int, supported, acc) -> tuple[torch.Tensor, torch.Tensor]:
        """Colour (3, H, W) and plane index (H, W) from the soft-argmin sums `acc` (`_SoftArgmin`):
        unsupported pixels take their neighbours' plane, unseen ones the border fill.
        `colour_at(index (H, W), where (H, W) bool)` gives the views' colour at a fractional plane."""
        H, W = supported.shape
        plane_index = acc.idx / acc.sum.clamp(min=1e-30)
        if self.mode == "soft":
            rgb = acc.rgb / acc.cnt.clamp(min=1e-12)
            filled = supported & (acc.cnt > 1e-6 * acc.sum.clamp(min=1e-30))
        else:  # colour at the soft-argmin plane
            rgb = torch.zeros(3, H, W)
            filled = torch.zeros(H, W, dtype=torch.bool)
            rgb[:, supported], filled[supported] = colour_at(plane_index, supported)
        if not bool(supported.all()):
            # no plane had enough support (views barely overlap here): the plane of the neighbours
            use = ~supported
            index = _fill_index(plane_index, supported, D)
            rgb[:, use], filled[use] = colour_at(index, use)
            plane_index = torch.where(use, index, plane_index)
        holes = ~filled
        plane_index = plane_index.masked_fill(holes, float("nan"))
        if bool(holes.any()):
            rgb = _inpaint(rgb, holes) if self.fill == "telea" else _fill_nearest(rgb, holes)
        return rgb.clamp(0, 1), plane_index

    def _logits(self, vol, val, out, d0: int, rng, scratch) -> None:
        """`_chunk_logits`, on the views shrunk by `cost_scale` when it is over 1."""
        s = self.cost_scale
        if s == 1:
            return self._chunk_logits(vol, val, out, d0, rng, scratch)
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
        k, shift = max(3, (self.window // s) | 1), (self.shift // s) | 1 if self.shift > 1 else self.shift
        self._chunk_logits(sv, sm, so, d0, None, small, window=k, shift=shift)
        so.masked_fill_(so < -1e4, -1e4)  # no -inf into the bilinear enlargement
        o = out.numpy()
        for i in range(n):
            cv2.resize(so[i].numpy(), (W, H), dst=o[i], interpolation=cv2.INTER_LINEAR)
        out.masked_fill_(out < -0.5e4, -torch.inf)  # a plane too little seen near the pixel
        if rng is not None:
            _outside_bounds(out, d0, rng)

    def _chunk_logits(self, vol, val, out, d0: int, rng, scratch, window: int | None = None, shift: int | None = None) -> None:
        """Logits -cost / temperature (n, H, W) into `out` of the planes d0..d0+n-1, from their
        warped views vol (V, n, 3, H, W) and masks val (V, n, 1, H, W); rng as `_render_one`'s;
        window and shift default to the renderer's."""
        V, n, _, H, W = vol.shape
        k = self.window if window is None else window
        shift = self.shift if shift is None else shift
        min_den = self.min_support * k * k
        inv_t = 1.0 / self.temperature
        tex = self.texture > 0
        diff, err, pairs, m, e, bright, den = (getattr(scratch, a)[:n] for a in ("diff", "err", "pairs", "m", "e", "bright", "den"))
        one_pair = V == 2
        # 1. pairwise matching error (mean absolute colour difference) and pair validity, (n, H, W);
        #    with the texture term also the pairs' mean brightness and its square, (n, H, W)
        if not one_pair:
            err.zero_()
            pairs.zero_()
        if tex:
            g, g2 = scratch.g[:n], scratch.g2[:n]
            if not one_pair:
                g.zero_()
                g2.zero_()
        for i, j in combinations(range(V), 2):
            torch.mul(val[i, :, 0], val[j, :, 0], out=pairs if one_pair else m)
            mm = pairs if one_pair else m
            torch.sub(vol[i], vol[j], out=diff).abs_()
            torch.sum(diff, dim=1, out=e)  # 3 x the mean
            if self.normalised or tex:
                torch.add(vol[i], vol[j], out=diff)  # (n, 3, H, W)
                torch.sum(diff, dim=1, out=bright).mul_(1.0 / 6.0)
                if tex:
                    if one_pair:
                        torch.mul(bright, mm, out=g)
                        torch.mul(g, bright, out=g2)  # the mask is 0 or 1
                    else:
                        g.addcmul_(bright, mm)
                        g2.addcmul_(bright, bright * mm)
                if self.normalised:
                    e.div_(bright.add_(self.brightness_floor))  # over the mean brightness
            if one_pair:
                torch.mul(e, mm, out=err)
            else:
                err.addcmul_(e, mm)
                pairs.add_(mm)
        # 2. windowed cost by normalised box filtering, stored as logits -cost / temperature
        num = _box(err, k, out=out)
        _box(pairs, k, out=den).clamp_(min=1e-6)
        num.div_(den).mul_(-inv_t / 3.0)
        if tex:
            # texture term: a window of flat colour (variance << texture_scale) matches on many
            # planes (black agrees with black on every plane in front of the scene), so its
            # agreement counts little: cost + texture * exp(-variance / texture_scale) (the
            # exponent clamped: below e^-80 the term is nil, and denormal floats are slow)
            mg = _box(g, k, out=scratch.bg[:n]).div_(den)
            var = _box(g2, k, out=scratch.bg2[:n]).div_(den).addcmul_(mg, mg, value=-1.0)
            num.add_(var.mul_(-1.0 / self.texture_scale).clamp_(min=-80.0).exp_(), alpha=-self.texture * inv_t)
        num.masked_fill_(den < min_den, -torch.inf)
        if shift > 1:  # shiftable windows: the best window that contains the pixel
            _max_filter(num, shift)
        if rng is not None:  # planes outside the pixel's prior range
            _outside_bounds(num, d0, rng)

    def _chunk_mix(self, vol, val, lg, d0: int, view_w, acc, scratch) -> None:
        """Fold the planes d0..d0+n-1 (vol (V, n, 3, H, W), val (V, n, 1, H, W)) into the
        soft-argmin sums `acc`, with their logits relative to `acc`'s reference, lg (n, H, W)
        (overwritten)."""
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

    def plan_planes(self, images: torch.Tensor, sources: list, targets: list, depths: torch.Tensor) -> torch.Tensor:
        """Plane depths where the scene is, for rendering `targets` from `images` seen by `sources`.

        A coarse sweep (images at most `plan_size` px on their long side, `plan_coarse_planes`
        planes over the given range) into every input camera matches the other inputs; confident
        matches (a textured window whose cost is well below the pixel's mean over planes and
        unique, not at the first or last plane, confirmed by another input: `_scene_points`) are
        lifted to 3-D; `plan_passes` - 1 more sweeps span the range they found. Their depths in
        the target cameras are collected, and the points kept for `render` (`depth_prior`). The D planes are then spread in disparity over the range those depths span
        (`plan_quantile` to 1 - `plan_quantile`, widened by `plan_margin` of it on each side, within
        the given range), a `plan_share` of them with a density that follows the histogram of the
        depths and the rest evenly; the histogram's share shrinks to 0 where even planes already
        step less than half a pixel between the inputs. A loose range thus spends its planes where
        the scene is. Called once per render, so every frame of a video gets the same planes.

        Args:
            images: (V, 3, H, W) input images in [0, 1]; sources: their V cameras;
            targets: the target cameras (a few, spread over the list, are used); depths: (D,) the
                planes over the given range, near first.
        Returns:
            (D,) float64 depths, near first, within [depths[0], depths[-1]]; `depths` itself when
            too few confident matches are found.
        """
        D = int(depths.shape[0])
        self._plan_state = None  # the scene points of this render's plan, for `depth_prior`
        if not self.plan or D < 4 or len(sources) < 2:
            return depths
        near, far = float(depths[0]), float(depths[-1])
        prev = torch.get_num_threads()
        workers = max(1, self.threads or prev)
        torch.set_num_threads(1)  # small tensors: threads within an op only contend
        try:
            sweep_near, sweep_far = self._sweep_range(images, sources, near, far)
            P, A, step_u = self._plan_scene_points(images, sources, sweep_near, sweep_far, workers)
        finally:
            torch.set_num_threads(prev)
        if P is None:
            return depths
        step = max(1, len(targets) // 8)
        disp = []
        for cam in list(targets)[::step] + [targets[-1]]:
            Xc = cam.R @ P.T + cam.t[:, None]  # (3, N)
            zc = Xc[2]
            front = zc > 1e-9
            uv = (cam.K @ Xc[:, front]) / zc[front]
            inside = (uv[0] > -0.5) & (uv[0] < cam.width - 0.5) & (uv[1] > -0.5) & (uv[1] < cam.height - 0.5)
            disp.append(1.0 / zc[front][inside])
        u = torch.cat(disp)
        if u.numel() < 50:
            return depths
        lo, hi = (float(q) for q in torch.quantile(u.float(), torch.tensor([self.plan_quantile, 1 - self.plan_quantile])))
        pad = self.plan_margin * (hi - lo) + step_u
        lo, hi = max(1.0 / far, lo - pad), min(1.0 / near, hi + pad)
        if hi <= lo:
            return depths
        planned = self._spread_planes(u, lo, hi, D, sources)
        if A is not None:  # the ambiguous matches travel with the checked points, flagged
            P = torch.cat([torch.cat([P, torch.zeros(len(P), 1, dtype=P.dtype)], 1),
                           torch.cat([A, torch.ones(len(A), 1, dtype=A.dtype)], 1)])
        self._plan_state = (P, planned.clone())
        return planned

    def _sweep_range(self, images: torch.Tensor, sources: list, near: float, far: float) -> tuple[float, float]:
        """(near, far) of the first coarse sweep: the given range, unless its `plan_coarse_planes`
        planes would step more than `plan_max_step` px between the widest pair of inputs at the
        sweep's resolution (a loose range, e.g. [0.1, 100], where the coarse planes step over the
        scene: which matches get checked then varies with the range, and so does the render);
        then the disparities of the inputs' triangulated feature matches (`fadiv_cli.depth_range.estimate_depth_range`, with its margins), widened
        evenly to what the coarse planes cover at that step, within the given range. The given
        range when the features give none."""
        from fadiv_cli.depth_range import estimate_depth_range
        from fadiv_cli.errors import SceneError

        if self.plan_max_step <= 0:
            return near, far
        H, W = images.shape[-2:]
        s = min(1.0, self.plan_size / max(H, W))
        f = s * sum(float(c.K[0, 0]) for c in sources) / len(sources)
        base = max(float((a.center - b.center).norm()) for a, b in combinations(sources, 2))
        span = self.plan_max_step * max(self.plan_coarse_planes - 1, 1) / max(f * base, 1e-12)  # disparity
        u_near, u_far = 1.0 / near, 1.0 / far
        if u_near - u_far <= span:
            return near, far
        views = [_PlanView(f"input {i}", cam, img) for i, (cam, img) in enumerate(zip(sources, images))]
        try:
            near_f, far_f, _ = estimate_depth_range(views)
        except SceneError:
            return near, far
        # the features' disparities, widened evenly to the span the coarse planes cover at the
        # largest step, kept inside the given range
        hi, lo = min(u_near, 1.0 / near_f), max(u_far, 1.0 / far_f)
        if hi <= lo:
            return near, far
        grow = max(0.0, span - (hi - lo)) / 2
        hi, lo = hi + grow, lo - grow
        if hi > u_near:
            hi, lo = u_near, lo - (hi - u_near)
        if lo < u_far:
            hi, lo = min(u_near, hi + (u_far - lo)), u_far
        return 1.0 / hi, 1.0 / lo

    def _plan_scene_points(self, images, sources, near: float, far: float, workers: int = 1):
        """(checked world points (N, 3) or None, ambiguous ones (M, 3) or None, disparity step of
        the last coarse sweep) for `plan_planes` (`_scene_points`, of the last sweep).

        The first sweep spans [near, far]; each further one (`plan_passes`) the range the points
        of the previous one span (its quantiles, widened), so that a loose range ends with the
        sweep a tight one would have made.
        """
        import cv2

        V, _, H, W = images.shape
        s = min(1.0, self.plan_size / max(H, W))
        w, h = max(8, round(W * s)), max(8, round(H * s))
        small = torch.from_numpy(np.stack([
            cv2.resize(np.ascontiguousarray(im.permute(1, 2, 0).float().cpu().numpy()), (w, h), interpolation=cv2.INTER_AREA)
            for im in images
        ])).permute(0, 3, 1, 2).contiguous()  # (V, 3, h, w)
        cams = [c.scaled(w, h) for c in sources]
        Dc = self.plan_coarse_planes
        P, A = self._scene_points(small, cams, near, far, workers, ambiguous=True)
        step_u = (1.0 / near - 1.0 / far) / (Dc - 1)
        for _ in range(self.plan_passes - 1):
            if P is None or P.shape[0] < 50:
                break
            uz = torch.cat([1.0 / (c.R @ P.T + c.t[:, None])[2] for c in cams])
            uz = uz[torch.isfinite(uz) & (uz > 0)].float()
            lo, hi = (float(q) for q in torch.quantile(uz, torch.tensor([self.plan_quantile, 1 - self.plan_quantile])))
            # not bounded by the given range: a surface at its very end is then inside the sweep,
            # matched and checked like the rest (the planes themselves stay within the range)
            pad = self.plan_refine_margin * (hi - lo) + step_u
            lo, hi = max(0.5 / far, lo - pad), min(2.0 / near, hi + pad)
            if hi <= lo:
                break
            P2, A2 = self._scene_points(small, cams, 1.0 / hi, 1.0 / lo, workers, ambiguous=True)
            if P2 is None or P2.shape[0] < 50:
                break
            P, A, step_u = P2, A2, (hi - lo) / (Dc - 1)
        return P, A, step_u

    def _spread_planes(self, u: torch.Tensor, lo: float, hi: float, D: int, sources: list) -> torch.Tensor:
        """D depths (near first) over the disparities [lo, hi], denser where the disparities u (N,) are.

        Density over disparity bins: the matches' histogram (smoothed) and a uniform share. The
        histogram's share grows with the image shift between the widest pair of inputs from one
        plane to the next (uniform over [lo, hi]): below half a pixel the planes are dense enough
        everywhere, and taking them from sparse depths would only coarsen those.
        """
        f = float(sum(float(c.K[0, 0]) for c in sources)) / len(sources)
        base = max(float((a.center - b.center).norm()) for a, b in combinations(sources, 2))
        step_px = f * base * (hi - lo) / max(D - 1, 1)
        share = self.plan_share * min(1.0, max(0.0, step_px - 0.5))
        bins = 256
        edges = torch.linspace(lo, hi, bins + 1, dtype=torch.float64)
        hist = torch.histc(u.clamp(lo, hi), bins=bins, min=lo, max=hi).double()
        kern = torch.tensor([1, 4, 6, 4, 1], dtype=torch.float64) / 16
        hist = torch.nn.functional.conv1d(hist[None, None], kern[None, None], padding=2)[0, 0]
        dens = share * hist / hist.sum() + (1 - share) / bins
        cdf = torch.cat([torch.zeros(1, dtype=torch.float64), dens.cumsum(0)])
        cdf = cdf / cdf[-1]
        q = torch.linspace(0, 1, D, dtype=torch.float64)
        u_planes = torch.from_numpy(np.interp(q.numpy(), cdf.numpy(), edges.numpy()))
        return 1.0 / u_planes.flip(0)  # near (largest disparity) first

    def _scene_points(self, small, cams, near: float, far: float, workers: int = 1, ambiguous: bool = False):
        """World points (N, 3) of the confident coarse matches over [near, far] that pass the
        uniqueness test (`plan_unique`) and the left-right check (`plan_check`), or None; the
        sweeps into the V cameras run on up to `workers` threads.

        With `ambiguous`, a pair (those points, the ambiguous ones (M, 3) or None): matches that
        fail the uniqueness test but pass the looser `prior_ambiguous` one, confirmed by another
        view's match (checked or ambiguous).
        """
        from fadiv_cli.psv import plane_depths

        Dc, V = self.plan_coarse_planes, len(cams)
        cdep = plane_depths(near, far, Dc)  # (Dc,)
        nan = float("nan")
        loose = ambiguous and self.prior and self.prior_ambiguous > self.plan_unique

        def depth_maps(i):
            torch.set_num_threads(1)  # OpenMP keeps the thread count per thread
            z, unique, ratio = self._plan_depth_map(small, cams, i, cdep, 5)
            checked = torch.where(unique, z, torch.full_like(z, nan))
            return checked, (torch.where(ratio < self.prior_ambiguous, z, torch.full_like(z, nan)) if loose else None)

        # one input camera per worker thread (independent sweeps; the ops release the GIL)
        groups = [list(range(V))[w::workers] for w in range(min(V, workers))]
        maps = {}
        for g, zs in zip(groups, _run_groups(lambda g: [depth_maps(i) for i in g], groups)):
            maps.update(zip(g, zs))
        zmaps = [maps[i][0] for i in range(V)]
        du = (1.0 / near - 1.0 / far) / (Dc - 1)
        tol = self.plan_check * du
        points = [_consistent_points(zmaps, cams, i, tol) if self.plan_check > 0
                  else _lift(zmaps[i], cams[i]) for i in range(V)]
        points = [p for p in points if p is not None]
        P = torch.cat(points) if points else None
        if not ambiguous:
            return P
        if not loose:
            return P, None
        amb = []
        for i in range(V):
            # camera i's ambiguous matches against the other views' checked or ambiguous ones
            only = torch.where(torch.isnan(zmaps[i]), maps[i][1], torch.full_like(zmaps[i], nan))
            looser = [only if j == i else maps[j][1] for j in range(V)]
            q = _consistent_points(looser, cams, i, tol) if self.plan_check > 0 else _lift(only, cams[i])
            if q is not None:
                amb.append(q)
        return P, (torch.cat(amb) if amb else None)

    def _plan_depth_map(self, small, cams, i, cdep, k) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Depth (h, w) float64 in input camera i of its confident coarse matches, NaN elsewhere,
        (h, w) bool: the matches that also pass the uniqueness test (`plan_unique`), and (h, w)
        float32: the ratio of the best cost to the best more than two coarse planes away (0 with
        no uniqueness test).

        The depth is refined between planes by a parabola through the cost minimum and its two
        neighbours (planes are even in disparity, so the refinement is in disparity).
        """
        import cv2

        from fadiv_cli.psv import plane_sweep

        V, _, h, w = small.shape
        Dc = cdep.shape[0]
        others = [j for j in range(V) if j != i]  # the reference needs no warp into itself
        psv = plane_sweep(small[others], [cams[j] for j in others], [cams[i]], cdep)
        vol, val = psv.volume[0], psv.valid[0]  # (V-1, Dc, 3, h, w), (V-1, Dc, 1, h, w)
        ref = small[i]  # (3, h, w)
        ref_sum = ref.sum(0)  # (h, w)
        cost = den = None
        for j in range(V - 1):
            # windowed cost against view j; with several views the best of them per plane, so
            # that a view in which the surface is hidden does not spoil its match
            m = val[j, :, 0]
            e = (vol[j] - ref).abs_().sum(1)  # 3 x mean abs difference
            e.div_((vol[j].sum(1) + ref_sum).mul_(0.5).add_(3 * self.brightness_floor))
            num_j, den_j = _box(e.mul_(m), k), _box(m, k)
            c_j = num_j.div_(den_j.clamp(min=1e-6)).masked_fill_(den_j < 0.5 * k * k, torch.inf)
            if cost is None:
                cost, den = c_j, den_j
            else:
                cost, den = torch.minimum(cost, c_j), torch.maximum(den, den_j)
        seen = den >= 0.5 * k * k  # (Dc, h, w)
        n_seen = seen.sum(0)
        mean = cost.masked_fill(~seen, 0.0).sum(0) / n_seen.clamp(min=1)
        best, idx = cost.masked_fill_(~seen, torch.inf).min(dim=0)  # (h, w)
        gray = ref.mean(0).numpy()
        mu = cv2.blur(gray, (k, k))
        var = torch.from_numpy(np.maximum(cv2.blur(gray * gray, (k, k)) - mu * mu, 0))
        ok = (n_seen > Dc // 4) & (best < self.plan_ratio * mean) & (idx > 0) & (idx < Dc - 1) & (var > self.plan_var)
        unique, ratio = ok, torch.zeros_like(best)
        if self.plan_unique < 1:  # uniqueness: no second minimum nearly as good away from the best
            j = torch.arange(Dc)[:, None, None]
            second = cost.masked_fill((j - idx[None]).abs() <= 2, torch.inf).min(dim=0).values
            unique = ok & (best < self.plan_unique * second)
            ratio = best / second
        lo_i, hi_i = (idx - 1).clamp(min=0), (idx + 1).clamp(max=Dc - 1)
        c_lo, c_hi = cost.gather(0, lo_i[None])[0], cost.gather(0, hi_i[None])[0]
        curv = c_lo + c_hi - 2 * best
        off = torch.where(ok & (curv > 1e-9) & torch.isfinite(c_lo + c_hi), 0.5 * (c_lo - c_hi) / curv.clamp(min=1e-9), torch.zeros_like(best))
        disp = 1.0 / cdep  # (Dc,) even steps
        u = disp[idx] + off.clamp(-0.5, 0.5).double() * (disp[1] - disp[0])
        return torch.where(ok, 1.0 / u, torch.full_like(u, float("nan"))), unique, ratio

    def _view_weights(self, vol: torch.Tensor, val: torch.Tensor) -> list[float]:
        """Blend weight per view: views nearer the target pose weigh more.

        The PSV tells how near a view is: its warp changes less between the nearest and the
        farthest plane the smaller its baseline to the target. Weight = 1 / parallax^power,
        normalised; power 0 weighs every view equally.
        """
        V, D = vol.shape[:2]
        if self.view_power == 0 or D < 2:
            return [1.0] * V
        par = []
        for v in range(V):
            m = val[v, 0, 0] * val[v, D - 1, 0]  # (H, W)
            diff = (vol[v, 0] - vol[v, D - 1]).abs().sum(dim=0)  # (H, W)
            par.append(float((diff * m).sum() / m.sum().clamp(min=1.0)) + 1e-3)
        w = [p ** -self.view_power for p in par]
        return [x * V / sum(w) for x in w]


class _PlanView:
    """An input view as `fadiv_cli.depth_range.estimate_depth_range` reads it: name, camera, image()."""

    def __init__(self, name: str, camera, image: torch.Tensor):
        self.name, self.camera, self._image = name, camera, image

    def image(self) -> torch.Tensor:
        return self._image


class _Scratch:
    """One worker thread's buffers for `_chunk_logits` and `_chunk_mix` (chunks of up to n planes)."""

    def __init__(self, V: int, n: int, H: int, W: int):
        self.diff = torch.empty(n, 3, H, W)
        for name in ("err", "pairs", "m", "e", "bright", "den", "g", "g2", "bg", "bg2"):
            setattr(self, name, torch.empty(n, H, W))
        self._small = None

    def small(self, V: int, n: int, h: int, w: int) -> "_Scratch":
        """Buffers of the shrunk views (`cost_scale`): vol (V, n, 3, h, w), val (V, n, 1, h, w),
        out (n, h, w), and their own scratch."""
        sm = self._small
        if sm is None or sm.vol.shape[0] != V or sm.vol.shape[1] < n or sm.vol.shape[-2:] != (h, w):
            sm = _Scratch(V, n, h, w)
            sm.vol, sm.val, sm.out = torch.empty(V, n, 3, h, w), torch.empty(V, n, 1, h, w), torch.empty(n, h, w)
            self._small = sm
        return sm


class _SoftArgmin:
    """Running soft-argmin sums over planes (H, W): sum w, sum w * plane, sum w * view count and
    sum w * colour (3, H, W), the weights w = exp(logit - ref) relative to each pixel's best logit
    so far, `ref` (NONE where no plane counted yet); a new best rescales the sums (an online
    softmax), which gives the weights relative to the final best, as `forward` computes them."""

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
    def total(parts: list) -> "_SoftArgmin":
        """The sums of several workers' parts, on a common reference."""
        acc = parts[0]
        for p in parts[1:]:
            acc.rebase(p.ref)
            p.rebase(acc.ref)
            for a in ("sum", "idx", "cnt", "rgb"):
                getattr(acc, a).add_(getattr(p, a))
        return acc


class _single_threaded_ops:
    """Within: torch ops single-threaded (the worker threads over plane chunks use the cores), and
    cv2's own pool off when there are several workers (nested pools only contend)."""

    def __init__(self, several_workers: bool):
        self.several = several_workers

    def __enter__(self):
        import cv2

        self.prev, self.prev_cv = torch.get_num_threads(), cv2.getNumThreads()
        torch.set_num_threads(1)
        if self.several:
            cv2.setNumThreads(1)
        return self

    def __exit__(self, *exc):
        import cv2

        torch.set_num_threads(self.prev)
        cv2.setNumThreads(self.prev_cv)
        return False


def _run_groups(fn, groups: list) -> list:
    """fn(group) for every group of plane chunks, on worker threads when there are several."""
    if len(groups) == 1:
        return [fn(groups[0])]
    inference = torch.is_inference_mode_enabled()

    def in_mode(g):
        # inference mode is per thread: workers must share the caller's, or in-place writes into
        # tensors made under it fail
        with torch.inference_mode(inference):
            return fn(g)

    with ThreadPoolExecutor(len(groups)) as pool:
        return list(pool.map(in_mode, groups))


def _cell_disparities(points: torch.Tensor, cam, c: int, gh: int, gw: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(flat cell index (M,) int64, disparity (M,) float32) of the points (N, 3) world in front of
    `cam` that fall in its grid of (gh, gw) cells of c px."""
    Xc = cam.R @ points.T + cam.t[:, None]
    z = Xc[2]
    uv = (cam.K @ Xc) / z.clamp(min=1e-12)
    x, y = (uv[0] / c).floor().long(), (uv[1] / c).floor().long()
    ok = (z > 1e-9) & (x >= 0) & (x < gw) & (y >= 0) & (y < gh)
    return y[ok] * gw + x[ok], (1.0 / z[ok]).float()


def _cell_bounds(cell: torch.Tensor, u: torch.Tensor, gh: int, gw: int, min_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Least and greatest disparity (gh, gw) of each cell's points; +inf / -inf in cells with
    fewer than `min_points`."""
    umin = torch.full((gh * gw,), float("inf")).scatter_reduce_(0, cell, u, "amin")
    umax = torch.full((gh * gw,), float("-inf")).scatter_reduce_(0, cell, u, "amax")
    if min_points > 1:
        few = torch.zeros(gh * gw).scatter_add_(0, cell, torch.ones_like(u)) < min_points
        umin[few], umax[few] = float("inf"), float("-inf")
    return umin.view(gh, gw), umax.view(gh, gw)


def _spread(umin: torch.Tensor, umax: torch.Tensor, reach: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The least of umin and the greatest of umax (gh, gw) over the cells within `reach`."""
    import cv2

    kern = np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)
    lo = torch.from_numpy(cv2.erode(umin.contiguous().numpy(), kern, borderType=cv2.BORDER_REPLICATE))
    hi = torch.from_numpy(cv2.dilate(umax.contiguous().numpy(), kern, borderType=cv2.BORDER_REPLICATE))
    return lo, hi


def _lift(z: torch.Tensor, cam, where: torch.Tensor | None = None) -> torch.Tensor | None:
    """World points (N, 3) of the pixels of depth map z (h, w) (NaN: none) in camera `cam`."""
    ok = torch.isfinite(z) if where is None else where
    ys, xs = ok.nonzero(as_tuple=True)
    if ys.numel() == 0:
        return None
    zz = z[ys, xs]
    pix = torch.stack([xs.double(), ys.double(), torch.ones_like(zz)])  # (3, N)
    X = torch.linalg.solve(cam.K, pix) * zz  # camera coordinates
    return (cam.R.T @ (X - cam.t[:, None])).T  # (N, 3) world


def _consistent_points(zmaps: list, cams: list, i: int, tol: float) -> torch.Tensor | None:
    """World points (N, 3) of camera i's depth map that another view's map confirms.

    A pixel of zmaps[i] (h, w) is lifted to 3-D and projected into every other camera j; it is kept
    where zmaps[j] at that pixel agrees with the point's depth in j to `tol` in disparity (a
    left-right check: a false match of one view is rarely repeated by the other).
    """
    P = _lift(zmaps[i], cams[i])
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
        keep |= (1.0 / zj - 1.0 / zc).abs() <= tol  # NaN compares False
    return P[keep] if bool(keep.any()) else None


def _outside_bounds(logits: torch.Tensor, d0: int, rng: torch.Tensor) -> None:
    """Set the logits (n, H, W) of planes d0..d0+n-1 to -inf outside each pixel's bounds rng (2, H, W)."""
    j = torch.arange(d0, d0 + logits.shape[0], dtype=rng.dtype)[:, None, None]
    logits.masked_fill_((j < rng[0]) | (j > rng[1]), -torch.inf)


def _max_filter(x: torch.Tensor, k: int) -> None:
    """In-place k x k maximum filter of every plane of x (D, H, W) float32 (edges replicated)."""
    import cv2

    arr = x.numpy()
    kernel = np.ones((k, k), np.uint8)
    for d in range(arr.shape[0]):
        cv2.dilate(arr[d], kernel, dst=arr[d], borderType=cv2.BORDER_REPLICATE)


def _colour_at(vol: torch.Tensor, val: torch.Tensor, index: torch.Tensor, where: torch.Tensor):
    """Colours at a fractional plane index, for the pixels `where` (H, W) bool.

    Args:
        vol: (V, D, 3, H, W); val: (V, D, 1, H, W); index: (H, W) float plane index.
    Returns:
        (rgb (3, N), seen (N,)) for the N selected pixels in row-major order: the mean of the views
        valid at that plane (linear between the two nearest planes); seen is False where none is.
    """
    def sample(v, ix, ys, xs):
        return vol[v, ix, :, ys, xs].T, val[v, ix, 0, ys, xs]  # (3, N), (N,)

    return _blend_planes(sample, vol.shape[0], vol.shape[1], index, where)


def _colour_at_warped(warper, index: torch.Tensor, where: torch.Tensor):
    """`_colour_at` without the PSV: the views' colours at a fractional plane index sampled from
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

    return _blend_planes(sample, *warper.homs.shape[1:3], index, where)


def _blend_planes(sample, V: int, D: int, index: torch.Tensor, where: torch.Tensor):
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


def _fill_nearest(rgb: torch.Tensor, holes: torch.Tensor) -> torch.Tensor:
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


def build(device: str = "cpu") -> ClassicRenderer:
    """The registry's factory: the renderer with its defaults, on `device`."""
    return ClassicRenderer().to(device).eval()
