"""`ClassicRenderer`: the classical renderer as a renderer of the interface (`fadiv_cli.models.renderer`).

`render` on the CPU builds no PSV: each worker thread warps a few planes at a time into its own
buffers (`fadiv_cli.psv.PlaneWarper`), turns them into logits (`cost.plane_logits`) and folds them
into a running soft-argmin (`cost.SoftArgmin`); the result is that of `forward` on
`plane_sweep`'s volume, the path of any other device.
"""

from __future__ import annotations

import dataclasses

import torch

from fadiv_cli.models.classic import planning
from fadiv_cli.models.classic.colour import colour_at, colour_at_warped, finish, view_weights
from fadiv_cli.models.classic.config import ClassicConfig
from fadiv_cli.models.classic.cost import Scratch, SoftArgmin, fold_planes, plane_logits
from fadiv_cli.models.classic.planning import PlanePlacement
from fadiv_cli.models.classic.threads import plane_groups, run_groups, single_threaded_ops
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
        """Rough peak memory of one frame of `render` on the CPU, which builds no PSV: per worker
        thread the warps of `chunk` planes and their buffers, the running soft-argmin sums, the
        nearest and farthest planes (view weights), the per-pixel plane bounds and the outputs
        (float32 maps of the frame's size; 1920x1080, 2 views, 2 threads: 1139 MiB, 1088-1102 MiB measured)."""
        cfg = self.config
        workers = max(1, cfg.threads or torch.get_num_threads())
        per_worker = cfg.chunk * (4 * num_views + 13) + 7
        if cfg.cost_scale > 1:
            per_worker += (cfg.chunk * (4 * num_views + 14)) / cfg.cost_scale ** 2
        return int(width * height * 4 * (workers * per_worker + 8 * num_views + 4 + 2 * 2))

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

        On the CPU the PSV is never built whole: each worker warps a few planes at a time
        (`_render_fused`). Images on another device (a GPU), or that need a gradient, go through a
        whole PSV (`render_psv`); both give the same frames (tested on the CPU, the PSV built by
        torch as on a GPU).
        """
        from fadiv_cli.psv import plane_warper

        if images.device.type != "cpu" or images.requires_grad:
            return self.render_psv(images, sources, targets, depths, placement)
        rng = self._bounds(targets, depths, placement)
        with torch.inference_mode():
            outs = [self._render_fused(plane_warper(images, sources, cam, depths.cpu()),
                                       None if rng is None else rng[b]) for b, cam in enumerate(targets)]
        return {"rgb": torch.stack([o[0] for o in outs]), "masks": None,
                "plane_index": torch.stack([o[1] for o in outs])}

    def render_psv(self, images, sources, targets, depths, placement: PlanePlacement | None = None,
                   backend: str = "auto") -> dict:
        """`render` through a whole PSV (`fadiv_cli.psv.plane_sweep`, on the images' device; its
        `backend`: "auto" is torch off the CPU) and `forward`: the path of images on a GPU.
        Outputs on the images' device."""
        from fadiv_cli.psv import plane_sweep

        rng = self._bounds(targets, depths, placement)
        # the homographies in float64 on the CPU, as for the other path; the warps on the images' device
        psv = plane_sweep(images, sources, targets, depths.cpu(), backend=backend)
        with torch.inference_mode():
            return self(psv.volume, psv.valid, plane_range=rng)

    def _bounds(self, targets, depths, placement: PlanePlacement | None) -> torch.Tensor | None:
        """The placement's per-pixel plane bounds (B, 2, H, W) of `targets` (int16 for fewer than
        2^15 planes: cheaper per-plane tests), or None without a placement or points."""
        if placement is None:
            return None
        placement.check(depths)
        rng = placement.bounds(targets)
        if rng is None:
            return None
        return rng.to(torch.int16 if depths.shape[0] < 2 ** 15 else torch.int32)

    @torch.no_grad()
    def forward(self, volume: torch.Tensor, valid: torch.Tensor, plane_range: torch.Tensor | None = None) -> dict:
        """Render the target views.

        Args:
            volume: (B, V, D, 3, H, W) warped inputs in [0, 1], zero where invalid.
            valid: (B, V, D, 1, H, W) validity masks.
            plane_range: None or (B, 2, H, W) the allowed [first, last] planes of each pixel.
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

        Two passes over the planes in chunks, spread over worker threads: the first stores the
        windowed cost of every plane as softmax logits (D, H, W), the second mixes the colours with
        the normalised weights.
        """
        cfg = self.config
        V, D, _, H, W = vol.shape
        groups = plane_groups(D, cfg.chunk, cfg.threads)
        logits = torch.empty(D, H, W)
        view_w = view_weights(cfg.view_power, vol, val)

        def cost(chunks):
            scratch = Scratch(V, cfg.chunk, H, W)
            for d0, d1 in chunks:
                plane_logits(cfg, vol[:, d0:d1], val[:, d0:d1], logits[d0:d1], d0, rng, scratch)

        def mix(chunks):
            scratch, acc = Scratch(V, cfg.chunk, H, W), SoftArgmin(H, W)
            for d0, d1 in chunks:
                fold_planes(vol[:, d0:d1], val[:, d0:d1], logits[d0:d1].sub_(best), d0, view_w, acc, scratch)
            return acc

        with single_threaded_ops(len(groups) > 1):
            run_groups(cost, groups)
            # 3. soft-argmin over planes, relative to each pixel's best plane
            best = logits.max(dim=0).values  # (H, W)
            supported = torch.isfinite(best)  # some plane had enough support
            best.masked_fill_(~supported, 0.0)
            acc = SoftArgmin.total(run_groups(mix, groups))
        return finish(cfg, lambda index, where: colour_at(vol, val, index, where), D, supported, acc)

    def _render_fused(self, warper, rng=None) -> tuple[torch.Tensor, torch.Tensor]:
        """`_render_one` of the PSV of `warper` (a `fadiv_cli.psv.PlaneWarper` of one target)
        without the PSV: each worker warps its chunks of planes into its own buffers, computes
        their logits and folds them into a running soft-argmin (rescaled whenever a pixel's best
        logit rises, as an online softmax); the workers' sums are merged at the end."""
        cfg = self.config
        V, D = warper.homs.shape[1:3]
        H, W = warper.H, warper.W
        groups = plane_groups(D, cfg.chunk, cfg.threads)
        n = cfg.chunk

        def run(chunks):
            torch.set_num_threads(1)
            scratch, acc = Scratch(V, n, H, W), SoftArgmin(H, W)
            vol, val, lg = torch.empty(V, n, 3, H, W), torch.empty(V, n, 1, H, W), torch.empty(n, H, W)
            for d0, d1 in chunks:
                k = d1 - d0
                warper.warp(d0, d1, vol, val)
                plane_logits(cfg, vol[:, :k], val[:, :k], lg[:k], d0, rng, scratch)
                acc.rebase(lg[:k].amax(dim=0))
                fold_planes(vol[:, :k], val[:, :k], lg[:k].sub_(acc.ref), d0, view_w, acc, scratch)
            return acc

        with single_threaded_ops(len(groups) > 1):
            view_w = _end_view_weights(cfg.view_power, warper, V, D, H, W)
            acc = SoftArgmin.total(run_groups(run, groups))
        supported = acc.ref > SoftArgmin.NONE
        return finish(cfg, lambda index, where: colour_at_warped(warper, index, where), D, supported, acc)


def _end_view_weights(power: float, warper, V: int, D: int, H: int, W: int) -> list[float]:
    """`colour.view_weights` from the nearest and farthest planes of `warper`, the only ones it reads."""
    if power == 0 or D < 2:
        return [1.0] * V
    ends_v, ends_m = torch.empty(V, 2, 3, H, W), torch.empty(V, 2, 1, H, W)
    for i, d in enumerate((0, D - 1)):
        warper.warp(d, d + 1, ends_v[:, i:i + 1], ends_m[:, i:i + 1])
    return view_weights(power, ends_v, ends_m)


def build(device: str = "cpu") -> ClassicRenderer:
    """The registry's factory: the renderer with its defaults, on `device`."""
    return ClassicRenderer().to(device).eval()
