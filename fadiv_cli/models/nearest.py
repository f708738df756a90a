"""The `nearest` baseline: each target gets the input view closest to it, unwarped.

Closest: the smallest camera-centre distance; ties (within 1e-9 of the largest distance) go to the
smallest angle between the optical axes, then to input order. The image is resized to the target
size when the sizes differ. No plane sweep, no depth range, no weights.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from fadiv_cli.geometry import Camera
from fadiv_cli.models.renderer import WITHOUT_MIXED_SCALE


def viewing_direction(cam: Camera) -> torch.Tensor:
    """Unit optical axis in world coordinates, (3,): the third row of R."""
    return cam.R[2] / cam.R[2].norm()


def nearest_input(inputs: list[Camera], target: Camera) -> int:
    """Index of the input camera closest to the target (see the module doc for ties)."""
    dists = [float((c.center - target.center).norm()) for c in inputs]
    tol = 1e-9 * max(max(dists), 1.0)
    best = min(dists)
    tied = [i for i, d in enumerate(dists) if d - best <= tol]
    z = viewing_direction(target)
    return min(tied, key=lambda i: (-float(viewing_direction(inputs[i]) @ z), i))


def resize_to(image: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """image (3, H, W) bilinearly resized to (3, height, width) (unchanged when it already is)."""
    if image.shape[-2:] == (height, width):
        return image
    return F.interpolate(image[None], size=(height, width), mode="bilinear", align_corners=False)[0]


class NearestRenderer:
    """The nearest-input baseline as a renderer (see `fadiv_cli.models.renderer.Renderer`)."""

    name = "nearest"
    num_views: int | None = None
    num_planes = 0
    depth_range = None
    has_masks = False
    has_depth = False
    places_planes = False
    supports_mixed_scale = False
    batchable = False
    weights_source = "none (copies the nearest input view)"
    precision = "fp32"
    mixed_scale = WITHOUT_MIXED_SCALE

    def frame_bytes(self, width: int, height: int, num_views: int) -> int:
        return 2 * 3 * 4 * width * height  # the resized copy and the output

    def render(self, images, sources, targets, depths=None) -> dict:
        picks = [nearest_input(sources, t) for t in targets]
        rgb = torch.stack([resize_to(images[k], t.width, t.height) for k, t in zip(picks, targets)])
        return {"rgb": rgb, "masks": None, "sources": picks}


def build(device: str = "cpu") -> NearestRenderer:
    """The registry's factory (the baseline has no device state)."""
    return NearestRenderer()
