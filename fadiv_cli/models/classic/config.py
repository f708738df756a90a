"""The classical renderer's settings: one frozen dataclass, every knob once with its meaning and default.

Free of torch: the registry and the command line may read it without loading any renderer code.
What each default was chosen on, and what else was tried, is in docs/classic.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

_MODES = ("soft", "hard")
_FILLS = ("telea", "nearest")


@dataclass(frozen=True)
class ClassicConfig:
    """Every setting of `ClassicRenderer`, validated and normalised on construction.

    Matching cost and soft-argmin (per target pixel and plane):
        num_planes: planes asked of the PSV (48).
        window: side of the matching cost's window, in pixels; made odd (31).
        window_passes: the window's weights are this many box filters in a row, as wide in all as
            one `window` box (the same variance); 3 is near a Gaussian, whose smooth fall-off keeps
            depth edges from following the square outline of a box (3; 1: the box itself).
        temperature: softness of the soft-argmin, in units of the normalised cost (0.012).
        normalised: divide the colour difference by the local brightness plus `brightness_floor` (True).
        brightness_floor: added to the brightness before dividing; larger is closer to plain SAD (0.3).
        min_support: fraction of the window both views must see for a plane to count (0.25).
        shift: side of the shiftable-window neighbourhood, the best window containing the pixel
            (9; 0 or 1: off).
        texture: weight of the texture term added to the windowed cost,
            texture * exp(-variance / texture_scale), the variance being that of the pairs' mean
            brightness over the window (0.2; 0: off).
        texture_scale: variance at which a window counts as textured (1e-3).
        cost_scale: the windowed cost is computed on the warped views shrunk by this factor (area
            average; window and shift shrunk alike) and its logits enlarged back (bilinear); the
            colours and the per-pixel plane bounds stay at full resolution (2; a positive integer).

    Colour:
        mode: "soft" mixes the colours of all planes with the soft-argmin weights; "hard" takes the
            colour at the soft-argmin plane ("soft").
        view_power: views are weighted by 1 / parallax^view_power (2.0; 0: equally).
        colour_reach: the soft-argmin mixes the colours of the planes within this many of each
            pixel's best plane (at the cost's resolution, within the pixel's bounds) only (2).
        sharpen: each of those planes' weights is also multiplied by
            exp(-sharpen / temperature * e / 3), e the views' normalised colour difference at the
            pixel itself (a window's best plane and its neighbours told apart per pixel; 0.15; 0: off).
        fill: "nearest" fills pixels no view sees with the nearest rendered colour (smoothed);
            "telea" inpaints them with cv2 ("nearest").

    Work split (memory and speed; the frames differ by float rounding only, under 1e-6):
        chunk: planes processed at a time, at most (8; fewer for large frames: `threads.chunk_planes`).
        threads: worker threads over plane chunks (None: torch.get_num_threads()).
        compiled: the cost phase in the compiled kernels on the CPU when they were built
            (`kernels`; frames within float rounding of the torch path's); False: the torch path (True).

    Plane placement (`planning.plan_planes`, once per render):
        plan: place the planes where the scene is; False keeps the given ones (True).
        plan_size: long side, in pixels, of the images of the coarse sweep (160).
        plan_coarse_planes: planes of the coarse sweep, over the given range (48).
        plan_share: share of the planes placed by the density of the coarse matches; the rest is
            spread evenly over the range they span (0.8).
        plan_margin: the found range is widened by this fraction of it on each side (0.15).
        plan_var: a coarse match counts where the window's brightness variance exceeds this (2e-3),
        plan_ratio: ... and its cost is below this fraction of the pixel's mean over planes (0.3).
        plan_quantile: the found range spans these quantiles of the matches' disparity (0.02).
        plan_check: a coarse match of one input is kept where another input's own match agrees
            with it to this many coarse plane steps in disparity (1.5; 0: no check).
        plan_unique: ... and where its cost is below this fraction of the best cost more than two
            coarse planes away (0.6; 1: no uniqueness test).
        plan_passes: coarse sweeps at most; each after the first spans the range the previous found,
            made only where that is narrower than the previous sweep (2).
        plan_refine_margin: that range is widened by this fraction of it on each side (1.0).
        plan_max_step: when the first coarse sweep's planes would step more than this many pixels
            (at its resolution, between the widest pair of inputs) over the given range, it spans
            the range of the inputs' triangulated feature matches instead, within the given one
            (2.0; 0: never).

    Per-pixel plane bounds (`bounds.depth_prior`, from the plan's checked scene points):
        prior: bound each pixel's planes by the checked points around it (True).
        prior_cell: cell size, in target pixels, of the points' depth bounds (8).
        prior_reach: the bounds of a cell take the points of this many cells around (3).
        prior_pad: ... widened by this many plane spacings (2.0).
        prior_min_points: a cell with fewer points counts as empty (3).
        prior_ambiguous: matches that fail the uniqueness test but whose cost is below this
            fraction of the second minimum's (and that another view confirms) widen the bounds of
            the cells they fall in, and of those `prior_ambiguous_reach` around, to their depths
            (0.9; `plan_unique` or less: off).
        prior_ambiguous_reach: see prior_ambiguous (3).
        prior_soft: points outside the placed planes (by more than `prior_pad` spacings: a false
            match nearer than the nearest plane, a surface past the farthest seen through a gap)
            open the bounds towards them, but the planes past the bounds of the points within
            the planes cost this many logits each, per plane past them (`bounds.core_prior`;
            1.0; 0: those points bound the planes as the others do; at most 50).
    """

    num_planes: int = 48
    window: int = 31
    window_passes: int = 3
    temperature: float = 0.012
    normalised: bool = True
    brightness_floor: float = 0.3
    min_support: float = 0.25
    mode: str = "soft"
    chunk: int = 8
    view_power: float = 2.0
    shift: int = 9
    threads: int | None = None
    compiled: bool = True
    texture: float = 0.2
    texture_scale: float = 1e-3
    plan: bool = True
    plan_size: int = 160
    plan_coarse_planes: int = 48
    plan_share: float = 0.8
    plan_margin: float = 0.15
    plan_var: float = 2e-3
    plan_ratio: float = 0.3
    plan_quantile: float = 0.02
    plan_check: float = 1.5
    plan_unique: float = 0.6
    plan_passes: int = 2
    plan_refine_margin: float = 1.0
    plan_max_step: float = 2.0
    fill: str = "nearest"
    cost_scale: int = 2
    prior: bool = True
    prior_cell: int = 8
    prior_reach: int = 3
    prior_pad: float = 2.0
    prior_min_points: int = 3
    prior_ambiguous: float = 0.9
    prior_ambiguous_reach: int = 3
    colour_reach: int = 2
    sharpen: float = 0.15
    prior_soft: float = 1.0

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ValueError(f"mode must be 'soft' or 'hard', got {self.mode!r}")
        if int(self.window_passes) < 1:
            raise ValueError(f"window_passes must be a positive integer, got {self.window_passes!r}")
        if int(self.cost_scale) < 1:
            raise ValueError(f"cost_scale must be a positive integer, got {self.cost_scale!r}")
        if self.fill not in _FILLS:
            raise ValueError(f"fill must be 'telea' or 'nearest', got {self.fill!r}")
        if not 0 <= float(self.prior_soft) <= 50:  # (NaN and inf too) a supported logit stays over -0.5e4
            raise ValueError(f"prior_soft must be from 0 to 50 (logits per plane), got {self.prior_soft!r}")
        cast = {"int": int, "float": float, "bool": bool}
        for f in dataclasses.fields(self):
            if f.type in cast:  # numbers given as strings or numpy scalars become plain Python ones
                object.__setattr__(self, f.name, cast[f.type](getattr(self, f.name)))
        object.__setattr__(self, "window", self.window | 1)
