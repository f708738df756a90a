"""The bundled default model `fadiv-default`: learned plane selection on top of a classical cost volume.

How it differs from the paper's FaDIV-Syn variants (which regress RGB with a gated U-Net):

- The output is not regressed. For every target pixel the net produces weights over the PSV planes
  (a softmax over D) and weights over the input views; the colour is the weighted blend of the warped
  input pixels themselves, plus a small learned residual. Sharp input texture stays sharp.
- The classical matching cost is an input: per plane, the colour disagreement of the views, box-filtered
  at several window sizes, and each view's validity.
- It is initialised to be a classical renderer: with the learned layers at zero the plane weights are a
  softmax of the negative aggregated cost (winner-takes-most plane selection) and the views are blended
  equally. Training learns corrections: occlusion edges, disocclusions, borders, textureless regions.
- Geometry uses many planes (32) while the learned part sees a compact summary of them.

The soft plane weights are returned as `masks` (B, D, H, W).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass(frozen=True)
class PlaneSelectConfig:
    """Configuration of the plane-selection network.

    Attributes:
        num_planes: PSV planes D the model expects.
        num_views: input views V (2 or 3).
        widths: channel widths of the U-Net levels (full resolution first).
        cost_windows: box-filter sizes at which the matching cost is aggregated.
        init_temperature: initial softness of the classical plane selection, in cost units.
        residual_scale: scale of the learned RGB residual (its last layer starts at zero).
    """

    num_planes: int = 32
    num_views: int = 2
    widths: tuple[int, ...] = (24, 32, 48, 64, 64)
    cost_windows: tuple[int, ...] = (1, 5, 11, 21)
    init_temperature: float = 0.004
    residual_scale: float = 0.1
    depth_range: tuple[float, float] | None = None
    architecture: str = "plane-select"

    def __post_init__(self):
        # lists from JSON become tuples, so that equality and repr are stable
        set_ = object.__setattr__
        set_(self, "widths", tuple(int(w) for w in self.widths))
        set_(self, "cost_windows", tuple(int(k) for k in self.cost_windows))
        if self.depth_range is not None:
            set_(self, "depth_range", tuple(float(x) for x in self.depth_range))
        if self.architecture != "plane-select":
            raise ValueError(f"architecture must be 'plane-select', got {self.architecture!r}")
        if self.num_planes < 2:
            raise ValueError(f"num_planes must be >= 2, got {self.num_planes}")
        if self.num_views < 2:
            raise ValueError(f"num_views must be >= 2, got {self.num_views}")
        if not self.widths or any(w < 1 for w in self.widths):
            raise ValueError(f"widths must be positive, got {self.widths}")
        if any(k < 1 or k % 2 == 0 for k in self.cost_windows):
            raise ValueError(f"cost_windows must be odd sizes >= 1, got {self.cost_windows}")
        if self.init_temperature <= 0:
            raise ValueError(f"init_temperature must be > 0, got {self.init_temperature}")


def _box_sum(x: torch.Tensor, k: int, dim: int) -> torch.Tensor:
    """Sum over a centred window of k samples along `dim` (zero outside), by a running sum."""
    p = k // 2
    n = x.shape[dim]
    pads = [0, 0] * (x.dim() - 1 - (dim % x.dim())) + [p + 1, p]
    c = torch.cumsum(F.pad(x, pads), dim)
    return c.narrow(dim, k, n) - c.narrow(dim, 0, n)


def box_filter(x: torch.Tensor, k: int) -> torch.Tensor:
    """k x k box mean of x (N, C, H, W), averaging only over the pixels inside the image."""
    if k == 1:
        return x
    H, W = x.shape[-2:]
    s = _box_sum(_box_sum(x, k, -1), k, -2)
    ones = x.new_ones(1, 1, H, W)
    cnt = _box_sum(_box_sum(ones, k, -1), k, -2)
    return s / cnt


def matching_cost(volume: torch.Tensor, valid: torch.Tensor, windows: tuple[int, ...]):
    """Classical per-plane matching cost and the consensus colour.

    Args:
        volume: (B, V, D, 3, H, W) warped inputs in [0, 1].
        valid: (B, V, D, 1, H, W).
        windows: box sizes for aggregating the cost.
    Returns:
        mean (B, D, 3, H, W) valid-weighted mean colour over views,
        costs (B, len(windows), D, H, W) aggregated colour disagreement (mean abs deviation from the mean),
        both (B, D, H, W) 1 where at least two views are valid.
    """
    n = valid.sum(1)  # (B, D, 1, H, W)
    mean = (volume * valid).sum(1) / n.clamp(min=1)  # (B, D, 3, H, W)
    dev = ((volume - mean[:, None]).abs() * valid).sum(1) / n.clamp(min=1)  # (B, D, 3, H, W)
    raw = dev.mean(2)  # (B, D, H, W)
    both = (n[:, :, 0] >= 2).to(volume.dtype)  # (B, D, H, W)
    costs = []
    for k in windows:
        if k == 1:
            costs.append(raw)
        else:
            num = box_filter(raw * both, k)
            den = box_filter(both, k)
            costs.append(num / den.clamp(min=1e-3))
    return mean, torch.stack(costs, 1), both


class _Block(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)

    def forward(self, x):
        x = F.leaky_relu(self.conv1(x), 0.1)
        return F.leaky_relu(self.conv2(x), 0.1)


class PlaneSelectNet(nn.Module):
    """Plane- and view-selection network over a PSV (see the module docstring).

    forward(volume (B, V, D, 3, H, W) in [0, 1], valid (B, V, D, 1, H, W)) ->
    dict(rgb (B, 3, H, W) in [0, 1], masks (B, D, H, W) plane weights).
    """

    has_masks = True

    def __init__(self, config: PlaneSelectConfig, name: str = "fadiv-default"):
        super().__init__()
        self.config = config
        self.name = name
        self.num_planes = config.num_planes
        self.num_views = config.num_views
        self.depth_range = config.depth_range
        D, V, S = config.num_planes, config.num_views, len(config.cost_windows)
        # inputs: S*D costs (normalised), D "both valid" flags, classical colour (3), and per view:
        # validity at the selected planes, deviation from the consensus there, parallax (3 V)
        cin = S * D + D + 3 + 3 * V
        w = config.widths
        self.enc = nn.ModuleList([_Block(cin, w[0])] + [_Block(w[i - 1], w[i], stride=2) for i in range(1, len(w))])
        self.dec = nn.ModuleList([_Block(w[i] + w[i - 1], w[i - 1]) for i in range(len(w) - 1, 0, -1)])
        self.head_plane = nn.Conv2d(w[0], D, 3, padding=1)
        self.head_view = nn.Conv2d(w[0], V, 3, padding=1)
        self.head_rgb = nn.Conv2d(w[0], 3, 3, padding=1)
        self.head_fill = nn.Conv2d(w[0], 3, 3, padding=1)
        for head in (self.head_plane, self.head_view, self.head_rgb, self.head_fill):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)
        # classical selection: logits = -cost_window / T; a learned temperature and window mix
        self.log_temp = nn.Parameter(torch.tensor(math.log(config.init_temperature)))
        mix = torch.full((S,), -4.0)
        mix[-1] = 4.0  # start from the largest window (measured best on real views)
        self.window_logits = nn.Parameter(mix)
        self.missing_cost = nn.Parameter(torch.tensor(0.25))

    def classical_logits(self, costs: torch.Tensor, both: torch.Tensor) -> torch.Tensor:
        """Plane logits (B, D, H, W) of the classical renderer from costs (B, S, D, H, W)."""
        mix = torch.softmax(self.window_logits, 0)
        cost = (costs * mix[None, :, None, None, None]).sum(1)  # (B, D, H, W)
        cost = torch.where(both > 0, cost, self.missing_cost.expand_as(cost))
        return -cost / self.log_temp.exp()

    def forward(self, volume: torch.Tensor, valid: torch.Tensor) -> dict:
        B, V, D, _, H, W = volume.shape
        if D != self.num_planes or V != self.num_views:
            from fadiv_cli.errors import ModelError

            raise ModelError(
                f"{self.name} expects {self.num_views} views and {self.num_planes} planes, got V={V}, D={D}: "
                "build the PSV with the model's num_planes and num_views"
            )
        volume = volume.float()
        valid = valid.float()
        mult = 2 ** (len(self.config.widths) - 1)
        ph, pw = (-H) % mult, (-W) % mult
        with torch.no_grad():  # the classical cost has no parameters
            mean, costs, both = matching_cost(volume, valid, self.config.cost_windows)
        base_logits = self.classical_logits(costs, both)  # (B, D, H, W)
        base_w = torch.softmax(base_logits, 1)
        base_rgb = (base_w[:, :, None] * mean).sum(1)  # (B, 3, H, W)
        view_valid = (valid[:, :, :, 0] * base_w[:, None]).sum(2)  # (B, V, H, W)
        view_dev = (base_w[:, None] * (volume - mean[:, None]).abs().mean(3) * valid[:, :, :, 0]).sum(2)
        # parallax: how much a view's warp changes from plane to plane (small for a view near the target)
        step = ((volume[:, :, 1:] - volume[:, :, :-1]).abs().mean(3) * valid[:, :, 1:, 0] * valid[:, :, :-1, 0])
        parallax = step.mean(2)  # (B, V, H, W)
        parallax = parallax / parallax.detach().flatten(1).mean(1).clamp(min=1e-3)[:, None, None, None]
        scale = costs.detach().flatten(1).mean(1).clamp(min=1e-3)[:, None, None, None, None]
        feats = torch.cat(
            [(costs / scale).flatten(1, 2), both, base_rgb, view_valid, view_dev * 10.0, parallax], 1
        )  # (B, S*D + D + 3 + 3V, H, W)
        x = F.pad(feats, (0, pw, 0, ph), mode="replicate")
        skips = []
        for i, blk in enumerate(self.enc):
            x = blk(x)
            if i < len(self.enc) - 1:
                skips.append(x)
        for blk in self.dec:
            s = skips.pop()
            x = F.interpolate(x, size=s.shape[-2:], mode="bilinear", align_corners=False)
            x = blk(torch.cat([x, s], 1))
        x = x[..., :H, :W]
        plane_w = torch.softmax(base_logits + self.head_plane(x), 1)  # (B, D, H, W)
        view_logits = self.head_view(x)  # (B, V, H, W)
        vw = torch.softmax(view_logits, 1)[:, :, None] * valid[:, :, :, 0]  # (B, V, D, H, W)
        vw_sum = vw.sum(1, keepdim=True)
        vw = torch.where(vw_sum > 0, vw / vw_sum.clamp(min=1e-8), vw)
        weights = plane_w[:, None] * vw  # (B, V, D, H, W)
        rgb = (weights[:, :, :, None] * volume).sum((1, 2))  # (B, 3, H, W)
        # where the selected planes are seen by no view, a learned fill colour (grey at the start)
        coverage = weights.sum((1, 2))[:, None]  # (B, 1, H, W)
        rgb = rgb + (1.0 - coverage) * torch.sigmoid(self.head_fill(x))
        rgb = rgb + self.config.residual_scale * torch.tanh(self.head_rgb(x))
        return {"rgb": rgb.clamp(0.0, 1.0), "masks": plane_w}


DEFAULT_CONFIG = PlaneSelectConfig()
TINY_CONFIG = PlaneSelectConfig(num_planes=8, widths=(8, 8, 8), cost_windows=(1, 5))

VARIANTS = {
    "fadiv-default": (
        "Bundled default (not in the paper): learned plane and view selection over the PSV, initialised as "
        "a classical cost-volume renderer, 32 planes, 2 views",
        DEFAULT_CONFIG,
    ),
    "fadiv-default-tiny": ("Tiny plane-selection net for tests (8 planes)", TINY_CONFIG),
}


def build(config: PlaneSelectConfig) -> PlaneSelectNet:
    """Build the network for a configuration (the registry's architecture builder)."""
    return PlaneSelectNet(config)


def _register() -> None:
    """Declare the architecture and the variants in the model registry."""
    from fadiv_cli.models import registry

    registry.register_architecture(registry.Architecture("plane-select", build, PlaneSelectConfig))
    for name, (description, config) in VARIANTS.items():
        registry.register_variant(registry.VariantSpec(name, description, config))


_register()
