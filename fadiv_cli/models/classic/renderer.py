"""`ClassicRenderer`: the classical renderer as a renderer of the interface (`fadiv_cli.models.renderer`).

`render` on the CPU builds no PSV and warps no plane at full resolution: each worker thread warps
a few planes at a time of the inputs shrunk `cost_scale` times into its own buffers
(`fadiv_cli.psv.PlaneWarper.warp_rgba`) and turns them into logits (`cost.cost_logits`); each
pixel's best plane (`cost.best_planes`) and the planes around it then give its colour, sampled
straight from the inputs at full resolution (`colour.window_blend`,
`fadiv_cli.psv.PixelPlaneSampler`). `forward` does the same on a PSV given whole (the path of any
other device), its costs on the volume shrunk, its colours gathered from it.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import torch

from fadiv_cli.models.classic import kernels, planning
from fadiv_cli.models.classic.bounds import needed_planes
from fadiv_cli.models.classic.colour import (Blend, colour_at, colour_at_sampled, enlarge, finish, view_weights,
                                             window_blend, window_jobs)
from fadiv_cli.models.classic.config import ClassicConfig
from fadiv_cli.models.classic.cost import CostScratch, PlaneSums, fold_chunk, shrink_bounds, window_share
from fadiv_cli.models.classic.planning import PlanePlacement
from fadiv_cli.models.classic.threads import (chunk_planes, in_background, plane_groups, run_groups, run_jobs,
                                              single_threaded_ops)
from fadiv_cli.models.renderer import PlaneSweepRenderer


_SETTINGS = frozenset(f.name for f in dataclasses.fields(ClassicConfig))


class ClassicRenderer(PlaneSweepRenderer):
    """Eq. (1) without learning: windowed colour agreement across the PSV, soft-argmin, blend.

    `ClassicRenderer(config)` with a `ClassicConfig`, or `ClassicRenderer(**settings)` with its
    fields (`ClassicRenderer(config, **settings)`: the config with those replaced).

    Attributes (the renderer interface):
        name: "classic".
        num_planes: planes it wants in the PSV.
        num_views: None, i.e. any number of input views >= 2.
        depth_range: None: it sweeps the scene's own range.
        has_masks: False.
        places_planes: True: `place_planes` gives the planes of a render and their per-pixel
            bounds (a `PlanePlacement`), which `render` takes.
        batchable: False: it renders frame by frame, a batch gains nothing.
        config: its `ClassicConfig`; each of its fields also reads (and sets) as an attribute.
    """

    name = "classic"
    num_views = None
    depth_range = None
    has_masks = False
    has_depth = True
    places_planes = True
    batchable = False
    weights_source = "none (classical renderer)"
    activation_bytes_per_pixel = 0

    def __init__(self, config: ClassicConfig | None = None, **settings):
        super().__init__()
        if config is None:
            config = ClassicConfig(**settings)
        elif not isinstance(config, ClassicConfig):
            raise TypeError(f"config must be a ClassicConfig, got {type(config).__name__}")
        elif settings:
            config = dataclasses.replace(config, **settings)
        super().__setattr__("config", config)
        self.__dict__["num_planes"] = config.num_planes

    def __getattr__(self, name: str):
        """A setting reads as an attribute: `model.window` is `model.config.window`."""
        if name in _SETTINGS and "config" in self.__dict__:
            return getattr(self.__dict__["config"], name)
        return super().__getattr__(name)

    def __setattr__(self, name: str, value) -> None:
        """Setting a setting replaces the config with one that has it (validated as on construction)."""
        if name in _SETTINGS and "config" in self.__dict__:
            config = dataclasses.replace(self.__dict__["config"], **{name: value})
            super().__setattr__("config", config)
            if name == "num_planes":
                self.__dict__["num_planes"] = config.num_planes
            return
        super().__setattr__(name, value)

    def frame_bytes(self, width: int, height: int, num_views: int) -> int:
        """Rough peak memory of one frame of `render` on the CPU, which builds no PSV and warps no
        plane at full resolution: the logits of every plane and each worker's warps of `chunk`
        planes at the cost's resolution, and at full resolution the window's planes, inverse depths
        and logits, the views' sampling terms, the bands' colours and validity (K x V x 4 floats a
        pixel of the bands in work at once, one a worker: `band_rows`), the bounds and the outputs
        (float32 maps of the frame's size)."""
        cfg = self.config
        workers = max(1, cfg.threads or torch.get_num_threads())
        K, V, s2 = 2 * cfg.colour_reach + 1, num_views, cfg.cost_scale ** 2
        h, w = -(-height // cfg.cost_scale), -(-width // cfg.cost_scale)
        small = (cfg.num_planes + workers * (chunk_planes(cfg.chunk, h, w) * (4 * V + 12) + 12)) / s2
        full = 3 * K + 4 * V + 4 * K * V * min(1.0, workers * band_rows(height, width, workers) / height) + 30
        return int(width * height * 4 * (small + full))

    def extra_repr(self) -> str:
        c = self.config
        return (
            f"num_planes={c.num_planes}, window={c.window}, shift={c.shift}, "
            f"temperature={c.temperature}, normalised={c.normalised}, "
            f"brightness_floor={c.brightness_floor}, view_power={c.view_power}, mode={c.mode}, "
            f"texture={c.texture}, texture_scale={c.texture_scale}, plan={c.plan}, "
            f"plan_share={c.plan_share}, fill={c.fill}, cost_scale={c.cost_scale}"
        )

    # -----------------------------------------------------------------------------------------
    # plane placement and rendering

    def place_planes(self, images: torch.Tensor, sources: list, targets: list, depths: torch.Tensor) -> PlanePlacement:
        """The planes where the scene is, for rendering `targets` from `images` (V, 3, H, W) seen by
        `sources`, given the planes `depths` (D,) over the range (`planning.plan_planes`). Called
        once per render, so every frame of a video gets the same planes; the result goes to each
        `render` call."""
        return planning.plan_planes(self.config, images, sources, targets, depths)

    def render(self, images, sources, targets, depths, placement: PlanePlacement | None = None) -> dict:
        """Render `targets` at the planes `depths` (D,); with the `placement` they come from
        (`place_planes`), each target pixel's planes are limited to the depths of the scene points
        found near it (`PlanePlacement.bounds`); without one, every plane is open to every pixel.

        On the CPU the PSV is never built whole and no plane is warped at full resolution
        (`_render_fused`). Images on another device (a GPU), or that need a gradient, go through a
        whole PSV (`render_psv`); both give nearly the same frames (tested on the CPU, the PSV built
        by torch as on a GPU: the costs of one are warps of the shrunk views, of the other the
        shrunk warps).
        """
        if images.device.type != "cpu" or images.requires_grad:
            return self.render_psv(images, sources, targets, depths, placement)
        from fadiv_cli.psv import SourceLayouts

        s = self.config.cost_scale  # the bounds are read at the cost's resolution only
        size = (-(-targets[0].height // s), -(-targets[0].width // s))
        # the bounds made beside the first warps' set-up
        bounds = None if placement is None else in_background(self._bounds, targets, depths, placement, size)
        workers = max(1, self.config.threads or torch.get_num_threads())
        layouts = SourceLayouts(images, sources) if placement is None else placement.source_layouts(images, sources)
        # the workers are the parallelism: this thread's own ops stay on one thread, or the OpenMP
        # threads they wake spin after each (libgomp's default wait) on the cores the workers need
        with torch.inference_mode(), single_threaded_ops(workers > 1):
            outs = [self._render_fused(images, sources, cam, depths.cpu(), workers, bounds, b, layouts)
                    for b, cam in enumerate(targets)]
        return {"rgb": torch.stack([o[0] for o in outs]), "masks": None,
                "plane_index": torch.stack([o[1] for o in outs])}

    def render_psv(self, images, sources, targets, depths, placement: PlanePlacement | None = None,
                   backend: str = "auto") -> dict:
        """`render` through a whole PSV (`fadiv_cli.psv.plane_sweep`, on the images' device; its
        `backend`: "auto" is torch off the CPU) and `forward`: the path of images on a GPU.
        Outputs on the images' device."""
        from fadiv_cli.psv import plane_sweep, shrink_views

        rng = self._bounds(targets, depths, placement)
        # the homographies in float64 on the CPU, as for the other path; the warps on the images' device
        psv = plane_sweep(images, sources, targets, depths.cpu(), backend=backend)
        cost = None
        s = self.config.cost_scale
        if s > 1:  # the costs' PSV: of the views shrunk, as the CPU path warps them
            small, cams = shrink_views(images, sources, s)
            small_targets = [c.scaled(-(-c.width // s), -(-c.height // s)) for c in targets]
            cost = plane_sweep(small.to(images.device), cams, small_targets, depths.cpu(), backend=backend)
            cost = (cost.volume, cost.valid)
        with torch.inference_mode():
            return self(psv.volume, psv.valid, plane_range=rng, cost_volume=cost)

    def _bounds(self, targets, depths, placement: PlanePlacement | None, size=None) -> torch.Tensor | None:
        """The placement's per-pixel plane bounds (B, 2, H, W) of `targets` (int16 for at most
        `kernels.MAX_PLANES` planes: cheaper per-plane tests, and what the fold's kernel takes), or
        None without a placement or points; with `size` (h, w), on that grid; with `prior_soft`,
        (B, 4, ...): also the planes free of its cost (`PlanePlacement.bounds`)."""
        if placement is None:
            return None
        placement.check(depths)
        rng = placement.bounds(targets, size, core=self.config.prior_soft > 0)
        if rng is None:
            return None
        return rng.to(torch.int16 if depths.shape[0] <= kernels.MAX_PLANES else torch.int32)

    @torch.no_grad()
    def forward(self, volume: torch.Tensor, valid: torch.Tensor, plane_range: torch.Tensor | None = None,
                cost_volume: tuple | None = None) -> dict:
        """Render the target views.

        Args:
            volume: (B, V, D, 3, H, W) warped inputs in [0, 1], zero where invalid.
            valid: (B, V, D, 1, H, W) validity masks.
            plane_range: None or (B, 2, H, W) the allowed [first, last] planes of each pixel, or
                (B, 4, H, W): rows 2 and 3 the [first, last] planes free of the `prior_soft`
                cost (`PlanePlacement.bounds`).
            cost_volume: None, or the PSV at the cost's resolution (volume (B, V, D, 3, h, w), valid
                (B, V, D, 1, h, w)) to compute the costs on (e.g. of the views shrunk); None: the
                volume shrunk by `cost_scale`.
        Returns:
            dict(rgb=(B, 3, H, W) float32 in [0, 1], masks=None, plane_index=(B, H, W) float32: the
            soft-argmin plane index of each pixel, NaN where no view sees it).
        """
        if volume.ndim != 6 or volume.shape[3] != 3:
            raise ValueError(f"volume must be (B, V, D, 3, H, W), got {tuple(volume.shape)}")
        if valid.shape[:3] != volume.shape[:3] or valid.shape[3] != 1 or valid.shape[4:] != volume.shape[4:]:
            raise ValueError(f"valid must be (B, V, D, 1, H, W) matching {tuple(volume.shape)}, got {tuple(valid.shape)}")
        if plane_range is not None and (plane_range.ndim != 4 or plane_range.shape[1] not in (2, 4)
                                        or plane_range.shape[0] != volume.shape[0]
                                        or plane_range.shape[2:] != volume.shape[4:]):
            raise ValueError(f"plane_range must be (B, 2 or 4, H, W) for a volume of {tuple(volume.shape)}, got "
                             f"{tuple(plane_range.shape)}")
        device = volume.device
        outs = [self._render_one(volume[b].float().cpu(), valid[b].float().cpu(),
                                 None if plane_range is None else plane_range[b].cpu(),
                                 None if cost_volume is None else [x[b].float().cpu() for x in cost_volume])
                for b in range(volume.shape[0])]
        rgb = torch.stack([o[0] for o in outs])
        index = torch.stack([o[1] for o in outs])
        return {"rgb": rgb.to(device), "masks": None, "plane_index": index.to(device)}

    def _render_one(self, vol: torch.Tensor, val: torch.Tensor, rng=None, cost_psv=None) -> tuple[torch.Tensor, torch.Tensor]:
        """vol (V, D, 3, H, W), val (V, D, 1, H, W), rng None or (2 or 4, H, W) allowed planes per
        pixel -> rgb (3, H, W), plane index (H, W): `_render_fused` on a PSV given whole, its costs on the
        volume shrunk by `cost_scale` (area averages), its colours gathered from the volume."""
        cfg = self.config
        V, D, _, H, W = vol.shape
        h, w = cost_psv[0].shape[-2:] if cost_psv is not None else (-(-H // cfg.cost_scale), -(-W // cfg.cost_scale))
        n = chunk_planes(cfg.chunk, h, w)
        groups = plane_groups(D, n, cfg.threads)
        logits = torch.empty(D, h, w)
        view_w = view_weights(cfg.view_power, *((vol, val) if cost_psv is None else cost_psv))
        rng_s = None if rng is None else shrink_bounds(rng, h, w)

        def cost(chunks):
            sc, sums = CostScratch(n, h, w), PlaneSums(h, w)
            for d0, d1 in chunks:
                if cost_psv is None:
                    small = _shrunk_rgba(vol[:, d0:d1], val[:, d0:d1], h, w)
                else:
                    small = torch.cat([cost_psv[0][:, d0:d1], cost_psv[1][:, d0:d1]], dim=2)
                fold_chunk(cfg, small, logits[d0:d1], d0, rng_s, view_w, sums, sc)
            return sums

        def sample(v, planes, inv_depth, rows, out, valid):
            p = planes.long()
            out[:] = vol[v, :, :, rows].gather(0, p[None, None].expand(1, 3, *p.shape))[0].numpy()
            valid[:] = val[v, :, 0, rows].gather(0, p[None])[0].numpy()

        with single_threaded_ops(len(groups) > 1):
            sums = PlaneSums.total(run_groups(cost, groups))
        return _blend_and_finish(cfg, logits, sums, sample, view_w, rng_s, len(groups), H, W, torch.arange(1.0, D + 1),
                                 lambda index, where: colour_at(vol, val, index, where))

    def _render_fused(self, images, sources, cam, depths, workers: int, bounds, b: int,
                      layouts) -> tuple[torch.Tensor, torch.Tensor]:
        """rgb (3, H, W) and plane index (H, W) of target `cam` from `images` seen by `sources` on
        the planes `depths` (D,), without the PSV (module docstring), on up to `workers` worker
        threads; bounds: None, or a future (`threads.in_background`) of None or the targets' plane
        bounds (B, 2 or 4, h, w) at the cost's resolution, this target's being [b]; layouts: the inputs'
        `fadiv_cli.psv.SourceLayouts`."""
        from fadiv_cli.psv import PixelPlaneSampler, plane_warper

        cfg = self.config
        V, D = len(sources), int(depths.shape[0])
        sampler_job = in_background(PixelPlaneSampler, images, sources, cam, layouts)  # needed after the costs
        warper = plane_warper(images, sources, cam, depths, scale=cfg.cost_scale, layouts=layouts)
        warper.rgba_layout()  # made once, before the worker threads warp
        h, w = warper.H, warper.W
        # the view weights made while the bounds are (on this thread alone then: the cores are busy)
        view_w = _end_view_weights(cfg.view_power, warper, V, D, 1 if bounds is not None else workers)
        rng = None if bounds is None else bounds.result()
        rng_s = None if rng is None else rng[b]
        if rng_s is not None and tuple(rng_s.shape[-2:]) != (h, w):
            raise ValueError(f"plane bounds of {tuple(rng_s.shape[-2:])} for costs of {(h, w)}")
        n = chunk_planes(cfg.chunk, h, w)
        # only the planes some pixel may weigh or its colour window may read get costs (the same frame)
        needed = None if rng_s is None else needed_planes(rng_s, D, cfg.colour_reach)
        groups = plane_groups(D, n, workers, needed)
        logits = torch.empty(D, h, w)
        if needed is not None and not bool(needed.all()):
            logits[~needed] = -1e4  # never read (as a plane with too little support)

        def cost(chunks):
            sc, sums, buf = CostScratch(n, h, w), PlaneSums(h, w), np.empty((V, n, 4, h, w), np.float32)
            for d0, d1 in chunks:
                # colours left unzeroed where invalid: the cost and the sums weigh them by the validity
                warper.warp_rgba(d0, d1, buf, zero_invalid=False)
                fold_chunk(cfg, torch.from_numpy(buf)[:, : d1 - d0], logits[d0:d1], d0, rng_s, view_w, sums, sc)
            return sums

        with single_threaded_ops(len(groups) > 1):
            sums = PlaneSums.total(run_groups(cost, groups), len(groups))
        sampler = sampler_job.result()
        inv_depth = (1.0 / depths).float()

        def sample(v, planes, u, rows, out, valid):
            sampler.sample(v, u, rows, out, valid)

        return _blend_and_finish(cfg, logits, sums, sample, view_w, rng_s, len(groups), cam.height, cam.width, inv_depth,
                                 lambda index, where: colour_at_sampled(sampler, inv_depth, index, where))


BAND_PIXELS = 1 << 17  # pixels of a colour band at most: its colours and validity 20 MB (K 5, V 2)


def band_rows(H: int, W: int, workers: int) -> int:
    """Rows of each band of the window's colours (`_blend_and_finish`): two bands a worker, of at
    most `BAND_PIXELS` pixels, at least 8 rows. Each band's fixed work (its K x V samplings'
    set-up, the kernel's call) weighs less in fewer bands (fern: 4 bands a worker 20 ms, 2 a
    worker 16), but a band's colours beyond the caches cost more than that (1080p: 2 bands a
    worker 136-199 ms, 16 bands of 69 rows 116-146; 1 a worker 300)."""
    return max(8, min(-(-H // (2 * workers)), -(-BAND_PIXELS // W)))


def _blend_and_finish(cfg, logits, sums, sample, view_w, rng_s, workers: int, H: int, W: int, inv_depth, colour_at_):
    """rgb (3, H, W) and plane index (H, W) from the cost's logits (D, h, w) and their sums over all
    planes `sums` (`cost.PlaneSums`): the soft-argmin over the planes around each pixel's best one
    at full resolution (`colour.window_blend`, bands of image rows taken by whichever worker is
    free, the all-plane part made beside the window's planes), whose
    coarse part is moved towards the soft-argmin over all planes at the cost's resolution by the
    share of the weight outside those planes (`cost.window_share`: a pixel whose planes agree keeps
    its sharp colour, one whose weight is spread over many takes the blend of all planes, with the
    window's detail), then `colour.finish`.
    `sample(v, plane numbers (r, W) float, inverse depths (r, W), rows, out (3, r, W), valid (r, W))`
    writes view v's colours and validity there (`colour.window_colours`); `colour_at_` is
    `finish`'s; inv_depth (D,) the planes'; rng_s None or the pixels' plane bounds (2 or 4, h, w) at the
    cost's resolution."""
    D, h, w = logits.shape
    (planes, u, lg), window_planes = window_jobs(logits, sums.arg, rng_s, cfg.colour_reach, H, W,
                                                 inv_depth, cfg.compiled)
    step = band_rows(H, W, workers)
    bands = [slice(y, min(H, y + step)) for y in range(0, H, step)]

    def coarse():  # the all-plane part, enlarged: beside the window's planes
        share = window_share(logits, sums, rng_s, cfg.colour_reach, cfg.compiled)
        seen = sums.cnt > 1e-6 * sums.sum
        all_rgb = torch.where(seen, 1.0, 0.0) * sums.rgb / sums.cnt.clamp(min=1e-12)
        share = torch.where(seen, share, torch.ones_like(share))
        weight = enlarge(share[None], H, W)[0].neg_().add_(1.0)  # 1 - share, as the tail weighs the coarse part
        return weight, enlarge(all_rgb, H, W), max(1, round(H / h))

    blend = Blend(H, W)

    def band(rows):
        blend.put(rows, window_blend(cfg, planes, u, lg, rows, sample, view_w))

    with single_threaded_ops(workers > 1):  # each job on the next free worker, its result the same on any
        tail = run_jobs([coarse] + window_planes, workers)[0]
        run_jobs([functools.partial(band, rows) for rows in bands], workers)
    return finish(cfg, colour_at_, D, blend, tail, workers)


def _shrunk_rgba(vol: torch.Tensor, val: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """vol (V, n, 3, H, W) and val (V, n, 1, H, W) shrunk to (h, w) by area averages, as
    (V, n, 4, h, w) (`cost.cost_logits`'s layout): the validity the share of each small pixel
    seen, the colour the mean of its seen part."""
    import cv2

    both = torch.cat([vol, val], dim=2)  # (V, n, 4, H, W)
    if both.shape[-2:] == (h, w):
        return both
    a = both.numpy()
    out = np.empty(a.shape[:3] + (h, w), np.float32)
    for idx in np.ndindex(*a.shape[:3]):
        cv2.resize(a[idx], (w, h), dst=out[idx], interpolation=cv2.INTER_AREA)
    t = torch.from_numpy(out)
    t[:, :, :3].div_(t[:, :, 3:].clamp(min=1e-6))  # the mean colour of the valid part, as the warps of shrunk views
    return t


def _end_view_weights(power: float, warper, V: int, D: int, workers: int = 1) -> list[float]:
    """`colour.view_weights` from the nearest and farthest planes of `warper`, the only ones it
    reads (the two warped on up to `workers` threads)."""
    if power == 0 or D < 2:
        return [1.0] * V
    buf = np.empty((V, 2, 4, warper.H, warper.W), np.float32)

    def warp(ends):
        for i, d in ends:
            warper.warp_rgba(d, d + 1, buf[:, i:], zero_invalid=False)  # view_weights masks by the validity

    ends = [(0, 0), (1, D - 1)]
    with single_threaded_ops(workers > 1):
        run_groups(warp, [ends[i::workers] for i in range(min(workers, 2))])
    ends_v, ends_m = torch.from_numpy(buf[:, :, :3]), torch.from_numpy(buf[:, :, 3:])
    return view_weights(power, ends_v, ends_m)


def build(device: str = "cpu") -> ClassicRenderer:
    """The registry's factory: the renderer with its defaults, on `device`."""
    return ClassicRenderer().to(device).eval()
