"""The renderer interface: what every renderer offers to the render, eval, batch and bench code.

A renderer turns posed input images and target cameras into target frames. Every one of them (the
paper's FaDIV-Syn variants, the plane-selection network, the classical renderer, the nearest-input
baseline, and the stand-in of the tests) has the attributes and methods of `Renderer`, so that no
caller asks a renderer's name to know what it can do.

Most renderers work on a plane sweep volume (PSV): they derive from `PlaneSweepRenderer`, which
builds the PSV for a batch of targets and calls `forward(volume, valid)`; they only declare their
facts and implement `forward`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from torch import nn

from fadiv_cli.errors import BadOptionError
from fadiv_cli.geometry import Camera
from fadiv_cli.psv import plane_sweep

PSV_BYTES_PER_SAMPLE = (3 + 1 + 2) * 4  # volume rgb, validity and sampling grid, float32


@runtime_checkable
class Renderer(Protocol):
    """What a renderer is (structural: any object with these members is one).

    Attributes:
        name: what users type (`--model NAME`); for a checkpoint, the variant stored in it.
        num_views: input views it takes, or None for any number >= 2.
        num_planes: PSV planes it wants; 0 when it works without a plane sweep (no depth plan).
        depth_range: fixed (near, far) of its planes, or None to sweep each scene's own range.
        has_masks: it returns per-plane soft masks (`fadiv render --masks`).
        has_depth: its `render` output carries `plane_index` (`fadiv render --depth`); the class
            declares it, and the registry's declaration of each renderer agrees (a test checks).
        places_planes: it places its own planes where the scene is: a render first calls
            `place_planes(images, sources, targets, depths)` once, which returns a plane placement
            (`fadiv_cli.models.classic.PlanePlacement`: the plane depths `.depths` (D,), the
            checked scene points, and each target pixel's allowed planes `.bounds(targets)`), and
            then renders every batch at `placement.depths` with
            `render(images, sources, targets, placement.depths, placement)`. Declared by the class
            and in the registry (a test checks they agree). Nothing is kept from one render to
            the next.
        supports_mixed_scale: it can compute its masks at half resolution (`--mixed-scale`).
        mixed_scale: that mode is on.
        batchable: several target poses in one pass can be faster than one at a time (when False,
            the render never measures batch sizes and renders frame by frame).
        weights_source: one line for summaries: bundled file, checkpoint, untrained, or none.
        precision: what it computes in: "fp32", "bf16" or "fp16" (the inference wrapper's choice for
            a network; fp32 for the others).
    """

    name: str
    num_views: int | None
    num_planes: int
    depth_range: tuple[float, float] | None
    has_masks: bool
    has_depth: bool
    places_planes: bool
    supports_mixed_scale: bool
    mixed_scale: bool
    batchable: bool
    weights_source: str
    precision: str

    def frame_bytes(self, width: int, height: int, num_views: int) -> int:
        """Rough peak memory (bytes) that one target frame of this size costs, PSV included."""
        ...

    def render(self, images: torch.Tensor, sources: list[Camera], targets: list[Camera],
               depths: torch.Tensor | None) -> dict:
        """Render a batch of target cameras (all of one size).

        Args:
            images: (V, 3, H_in, W_in) float32 input images in [0, 1], on the renderer's device.
            sources: the V input cameras.
            targets: the B target cameras.
            depths: (D,) plane depths (D = num_planes), or None when num_planes is 0.
        Returns:
            dict(rgb=(B, 3, H, W), masks=(B, D, H, W) or None); a renderer that copies one input
            per target also gives sources=[input index] * B; a renderer that knows which plane each
            pixel comes from also gives plane_index=(B, H, W) float32, the expected (fractional)
            plane index in 0..D-1 (the soft-argmin over `depths`; NaN where no plane is known), the
            source of `fadiv render --depth`. A renderer that `places_planes` also takes the
            placement its planes come from, as a fifth argument `placement` (None: no bounds).
        """
        ...


MEMBERS = ("name", "num_views", "num_planes", "depth_range", "has_masks", "has_depth", "places_planes",
           "supports_mixed_scale", "mixed_scale",
           "batchable", "weights_source", "precision", "frame_bytes", "render")


def missing_members(obj) -> list[str]:
    """The members of `Renderer` that `obj` lacks (empty for a renderer)."""
    return [m for m in MEMBERS if not hasattr(obj, m)]


def _off(self) -> bool:
    return False


def _refuse(self, value: bool) -> None:
    if value:
        raise mixed_scale_error(self.name, self.has_masks)


WITHOUT_MIXED_SCALE = property(_off, _refuse, doc="Always False; setting it True is refused (BadOptionError).")


class PlaneSweepRenderer(nn.Module):
    """Base of the renderers that read a PSV: subclasses set the facts and implement
    forward(volume (B, V, D, 3, H, W), valid (B, V, D, 1, H, W)) -> dict(rgb, masks).

    Memory per frame (`frame_bytes`): the PSV, plus `activation_bytes_per_pixel` per output pixel
    (a network's activations) and `plane_work_bytes_per_pixel` per plane and pixel (per-plane
    buffers of a classical cost volume).
    """

    name = "renderer"
    num_views: int | None = None
    num_planes = 0
    depth_range: tuple[float, float] | None = None
    has_masks = False
    has_depth = False
    places_planes = False
    supports_mixed_scale = False
    batchable = True
    weights_source = "none"
    precision = "fp32"
    activation_bytes_per_pixel = 2048
    plane_work_bytes_per_pixel = 0
    supports_bf16_weights = False  # a network that runs with bf16 weights (see models.inference)

    mixed_scale = WITHOUT_MIXED_SCALE  # a subclass with the mode overrides it

    def frame_bytes(self, width: int, height: int, num_views: int) -> int:
        pixels = width * height
        psv = num_views * self.num_planes * pixels * PSV_BYTES_PER_SAMPLE
        work = pixels * (self.activation_bytes_per_pixel + self.num_planes * self.plane_work_bytes_per_pixel)
        return int(psv + work)

    def render(self, images, sources, targets, depths) -> dict:
        psv = plane_sweep(images, sources, targets, depths)
        with torch.inference_mode():
            return self(psv.volume, psv.valid)


def mixed_scale_error(name: str, has_masks: bool = False) -> BadOptionError:
    """The refusal of --mixed-scale for a renderer that cannot do it."""
    if has_masks:
        return BadOptionError(f"{name} does not support --mixed-scale: drop it")
    return BadOptionError(
        f"--mixed-scale computes the soft masks at half resolution, and {name} has no soft masks: "
        "drop --mixed-scale or pick a soft-mask variant (e.g. fadiv-19, with --checkpoint PATH)"
    )
