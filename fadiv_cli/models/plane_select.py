"""The plane-selection model `plane-select` (formerly `fadiv-default`): learned plane selection on top of
a classical cost volume.

How it differs from the paper's FaDIV-Syn variants (which regress RGB with a gated U-Net):

- The output is not regressed. For every target pixel the net produces weights over the PSV planes
  (a softmax over D) and weights over the input views; the colour is the weighted blend of the warped
  input pixels themselves, plus a small learned residual. Sharp input texture stays sharp.
- The classical matching cost is an input: per plane, the brightness-normalised colour difference of
  every pair of views, box-filtered at several window sizes, with the fraction of each window that
  two views see.
- It is initialised to be the classical renderer (`fadiv_cli.models.classic`, eq. (1) of the paper
  made robust): with the learned layers at zero the plane weights are the soft-argmin of the windowed
  cost over supported planes (with shiftable windows), the views are weighted by their nearness to
  the target as read from the PSV, and holes no view sees are filled by a push-pull pyramid. Training learns corrections: occlusion edges, disocclusions, borders,
  textureless regions, which view to trust.
- Geometry uses many planes (64) while the learned part works on groups of them (32 groups of 2):
  its inputs are the group minima of the costs and its plane correction is shared by a group.

- Its planes and per-pixel plane bounds come from the classical renderer's plan (`place_planes`,
  a `PlanePlacement`: planes where the checked scene points are; `render` keeps each pixel to the
  planes near the points around it). Measured on benchmarks/quality.yaml (2 views, mean PSNR over scenes, bundled weights):
  without them 23.56 dB, 21.67 with the range loosened (near x0.7, far x2; temple -7.8 dB); with
  them 25.08, 25.13 loose (temple interpolation 22.58 -> 25.45, extrapolation 18.51 -> 26.97).

The plane weights (B, D, H, W) are returned as `masks`.
"""

from __future__ import annotations

import math
from itertools import combinations

import torch
import torch.nn as nn
import torch.nn.functional as F

from fadiv_cli.models.config import PlaneSelectConfig
from fadiv_cli.models.renderer import PlaneSweepRenderer

__all__ = ["PlaneSelectConfig", "PlaneSelectNet", "build"]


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


def matching_cost(volume: torch.Tensor, valid: torch.Tensor, windows: tuple[int, ...], floor: float):
    """Classical per-plane matching cost (as `fadiv_cli.models.classic`).

    Args:
        volume: (B, V, D, 3, H, W) warped inputs in [0, 1].
        valid: (B, V, D, 1, H, W).
        windows: box sizes for aggregating the cost.
        floor: brightness floor of the normalised error.
    Returns:
        costs (B, S, D, H, W): windowed mean of the normalised pairwise error (10 where no pair sees
            any pixel of the window), S = len(windows);
        support (B, S, D, H, W): fraction of each window that a pair of views sees.
    """
    B, V, D, _, H, W = volume.shape
    err = volume.new_zeros(B, D, H, W)
    pairs = volume.new_zeros(B, D, H, W)
    csum = volume.sum(3)  # (B, V, D, H, W) channel sums
    for i, j in combinations(range(V), 2):
        m = valid[:, i, :, 0] * valid[:, j, :, 0]  # (B, D, H, W)
        dif = (volume[:, i] - volume[:, j]).abs_().sum(2)  # (B, D, H, W)
        e = dif / ((csum[:, i] + csum[:, j]) * 0.5 + 3.0 * floor)  # = mean|a-b| / (mean (a+b)/2 + floor)
        err += e * m
        pairs += m
    err = err.reshape(B * D, 1, H, W)  # (B*D, 1, H, W)
    pairs = pairs.reshape(B * D, 1, H, W)
    costs, support = [], []
    for k in windows:
        num, den = box_filter(err, k), box_filter(pairs, k)  # window means
        c = torch.where(den > 1e-6, num / den.clamp(min=1e-6), torch.full_like(num, 10.0))
        costs.append(c.reshape(B, D, H, W))
        support.append(den.reshape(B, D, H, W))
    return torch.stack(costs, 1), torch.stack(support, 1)


def push_pull(rgb: torch.Tensor, known: torch.Tensor, levels: int = 12) -> torch.Tensor:
    """Fill unknown pixels from a pyramid of averages of the known ones.

    Args:
        rgb: (B, 3, H, W); known: (B, 1, H, W) in {0, 1}.
    Returns:
        (B, 3, H, W): rgb where known, else the colour of the finest pyramid level that has some.
    """
    H, W = rgb.shape[-2:]
    if levels == 0 or min(H, W) <= 1:
        total = (rgb * known).flatten(2).sum(2) / known.flatten(2).sum(2).clamp(min=1e-6)
        return known * rgb + (1 - known) * total[..., None, None]
    c = F.avg_pool2d(rgb * known, 2, ceil_mode=True)
    m = F.avg_pool2d(known, 2, ceil_mode=True)
    coarse = push_pull(c / m.clamp(min=1e-6), (m > 0).to(rgb.dtype), levels - 1)
    up = F.interpolate(coarse, size=(H, W), mode="bilinear", align_corners=False)
    return known * rgb + (1 - known) * up


def _blend(volume: torch.Tensor, plane_w: torch.Tensor, view_w: torch.Tensor):
    """Colour (B, 3, H, W) and coverage (B, 1, H, W) of the PSV (B, V, D, 3, H, W) mixed with plane
    weights (B, D, H, W) and view weights (B, V, D, H, W)."""
    wts = plane_w[:, None] * view_w  # (B, V, D, H, W)
    cov = wts.sum((1, 2))[:, None]  # (B, 1, H, W)
    col = torch.stack([(wts * volume[:, :, :, c]).sum((1, 2)) for c in range(3)], 1)  # (B, 3, H, W)
    return col / cov.clamp(min=1e-6), cov


class _Block(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)

    def forward(self, x):
        x = F.leaky_relu(self.conv1(x), 0.1)
        return F.leaky_relu(self.conv2(x), 0.1)


class PlaneSelectNet(PlaneSweepRenderer):
    """Plane- and view-selection network over a PSV (see the module docstring).

    forward(volume (B, V, D, 3, H, W) in [0, 1], valid (B, V, D, 1, H, W)) ->
    dict(rgb (B, 3, H, W) in [0, 1], masks (B, D, H, W) plane weights, plane_index (B, H, W) the
    weights' expected plane index, NaN in holes no view sees).
    """

    has_masks = True
    has_depth = True
    places_planes = True

    def __init__(self, config: PlaneSelectConfig, name: str = "plane-select"):
        super().__init__()
        self.config = config
        self.name = name
        self.num_planes = config.num_planes
        self.num_views = config.num_views
        self.depth_range = config.depth_range
        V, S = config.num_views, len(config.cost_windows)
        G = config.num_planes // config.plane_group
        # inputs per group: S costs (group minima, normalised) + support; then the classical colour (3),
        # hole mask (1), and per view: validity at the selected planes, deviation there, parallax (3 V)
        cin = S * G + G + 3 + 1 + 3 * V
        w = config.widths
        self.stem = nn.Conv2d(cin, w[0], 1)
        self.enc = nn.ModuleList([_Block(w[0], w[0])] + [_Block(w[i - 1], w[i], stride=2) for i in range(1, len(w))])
        self.dec = nn.ModuleList([_Block(w[i] + w[i - 1], w[i - 1]) for i in range(len(w) - 1, 0, -1)])
        self.head_plane = nn.Conv2d(w[0], G, 3, padding=1)
        self.head_view = nn.Conv2d(w[0], V, 3, padding=1)
        self.head_rgb = nn.Conv2d(w[0], 3, 3, padding=1)
        self.head_fill = nn.Conv2d(w[0], 3, 3, padding=1)
        for head in (self.head_plane, self.head_view, self.head_rgb, self.head_fill):
            nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)
        # classical selection: logits = -cost / T over supported planes, with a learned T and window mix
        self.log_temp = nn.Parameter(torch.tensor(math.log(config.init_temperature)))
        mix = torch.full((S,), -8.0)
        mix[-1] = 8.0  # start from the classical window
        self.window_logits = nn.Parameter(mix)

    def classical_logits(self, costs: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
        """Plane logits (B, D, H, W) of the classical renderer from costs and support (B, S, D, H, W)."""
        mix = torch.softmax(self.window_logits, 0)
        cost = (costs * mix[None, :, None, None, None]).sum(1)  # (B, D, H, W)
        unsupported = (support[:, -1] < self.config.min_support).to(cost.dtype)
        logits = -cost / self.log_temp.exp() - 1e3 * unsupported
        k = self.config.shift
        if k > 1:  # shiftable windows: the best window containing the pixel
            logits = F.max_pool2d(logits, k, stride=1, padding=k // 2)
        return logits

    def view_prior(self, volume: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Classical view weights (B, V), summing to V: 1 / parallax^view_power, where a view's
        parallax is how much its warp changes between the nearest and the farthest plane."""
        B, V, D = volume.shape[:3]
        p = self.config.view_power
        if p == 0 or D < 2:
            return volume.new_ones(B, V)
        m = valid[:, :, 0, 0] * valid[:, :, D - 1, 0]  # (B, V, H, W)
        diff = (volume[:, :, 0] - volume[:, :, D - 1]).abs().sum(2)  # (B, V, H, W)
        par = (diff * m).flatten(2).sum(2) / m.flatten(2).sum(2).clamp(min=1.0) + 1e-3  # (B, V)
        w = par.pow(-p)
        return w * V / w.sum(1, keepdim=True)

    def _features(self, volume, valid, costs, support, base_logits):
        """The learned part's input (B, S*G + G + 4 + 3V, H, W) and the classical view weights
        (B, V, D, H, W): group costs and support, the classical colour and its holes, and per view
        its validity and deviation at the selected planes and its parallax."""
        B, V, D, _, H, W = volume.shape
        g = self.config.plane_group
        G = D // g
        vmask = valid[:, :, :, 0]  # (B, V, D, H, W)
        prior = self.view_prior(volume, valid)  # (B, V)
        classic_views = prior[:, :, None, None, None] * vmask  # (B, V, D, H, W)
        base_w = torch.softmax(base_logits, 1)
        base_rgb, base_cov = _blend(volume, base_w, classic_views)
        base_hole = (base_cov < 1e-4).to(volume.dtype)
        base_rgb = push_pull(base_rgb * (1 - base_hole), 1 - base_hole)
        view_valid = (vmask * base_w[:, None]).sum(2)  # (B, V, H, W)
        dev = (volume - base_rgb[:, None, None]).abs_().sum(3)  # (B, V, D, H, W)
        view_dev = (base_w[:, None] * dev * vmask).sum(2) / 3.0  # (B, V, H, W)
        # parallax: how much a view's warp changes from plane to plane (small for a view near the target)
        step = (volume[:, :, 1:] - volume[:, :, :-1]).abs_().sum(3)  # (B, V, D-1, H, W)
        parallax = (step * (vmask[:, :, 1:] * vmask[:, :, :-1])).mean(2) / 3.0  # (B, V, H, W)
        parallax = parallax / parallax.flatten(1).mean(1).clamp(min=1e-3)[:, None, None, None]
        scale = costs.clamp(max=1.0).flatten(2).mean(2).clamp(min=1e-3)[:, :, None, None, None]
        gcost = (costs.clamp(max=1.0) / scale).reshape(B, -1, G, g, H, W).amin(3)  # (B, S, G, H, W)
        gsupp = support[:, -1].reshape(B, G, g, H, W).mean(2)  # (B, G, H, W)
        feats = torch.cat(
            [gcost.flatten(1, 2), gsupp, base_rgb, base_hole, view_valid, view_dev * 10.0, parallax], 1
        )  # (B, S*G + G + 4 + 3V, H, W)
        return feats, classic_views

    def place_planes(self, images: torch.Tensor, sources: list, targets: list, depths: torch.Tensor):
        """The classical renderer's plane placement for this net's planes
        (`fadiv_cli.models.classic.planning.plan_planes` at the classical defaults: planes where the
        checked scene points are), a `PlanePlacement`; `render` then bounds each pixel's planes by
        those points, as the classical renderer does, so that a loose depth range does not leave
        flat background winning on near planes."""
        from fadiv_cli.models.classic import ClassicConfig
        from fadiv_cli.models.classic.planning import plan_planes

        return plan_planes(ClassicConfig(num_planes=self.num_planes), images, sources, targets, depths)

    def render(self, images, sources, targets, depths, placement=None) -> dict:
        """PSV and forward, with the per-pixel plane bounds of `placement` (`place_planes`) when given."""
        from fadiv_cli.psv import plane_sweep

        if placement is not None:
            placement.check(depths)
        psv = plane_sweep(images, sources, targets, depths)
        rng = placement.bounds(targets) if placement is not None else None
        with torch.inference_mode():
            return self(psv.volume, psv.valid, plane_range=None if rng is None else rng.to(psv.volume.device))

    def forward(self, volume: torch.Tensor, valid: torch.Tensor, plane_range: torch.Tensor | None = None) -> dict:
        """See the class docstring; plane_range (B, 2, H, W) [first, last] allowed plane per pixel
        (None: all; (B, 4, H, W), `PlanePlacement.bounds` with `core`: rows 0-1): planes outside it
        get no weight."""
        B, V, D, _, H, W = volume.shape
        if D != self.num_planes or V != self.num_views:
            from fadiv_cli.errors import ModelError

            raise ModelError(
                f"{self.name} expects {self.num_views} views and {self.num_planes} planes, got V={V}, D={D}: "
                "build the PSV with the model's num_planes and num_views"
            )
        cfg = self.config
        volume = volume.float()
        valid = valid.float()
        with torch.no_grad():  # the classical cost has no parameters
            costs, support = matching_cost(volume, valid, cfg.cost_windows, cfg.brightness_floor)
        base_logits = self.classical_logits(costs, support)  # (B, D, H, W)
        outside = None
        if plane_range is not None:
            j = torch.arange(D, device=volume.device)[None, :, None, None]
            outside = (j < plane_range[:, 0:1]) | (j > plane_range[:, 1:2])  # (B, D, H, W); rows 0-1 of 2 or 4
            base_logits = base_logits.masked_fill(outside, -1e4)
        with torch.no_grad():
            feats, classic_views = self._features(volume, valid, costs, support, base_logits)
        mult = 2 ** (len(cfg.widths) - 1)
        x = F.pad(feats, (0, (-W) % mult, 0, (-H) % mult), mode="replicate")
        x = self.stem(x)
        skips = []
        for i, blk in enumerate(self.enc):
            x = blk(x)
            if i < len(self.enc) - 1:
                skips.append(x)
        for blk in self.dec:
            s = skips.pop()
            x = F.interpolate(x, size=s.shape[-2:], mode="bilinear", align_corners=False)
            x = blk(torch.cat([x, s], 1))
        x = x[..., :H, :W].float()
        corr = self.head_plane(x).repeat_interleave(cfg.plane_group, dim=1)  # (B, D, H, W), one value per group
        logits = base_logits + corr
        if outside is not None:
            logits = logits.masked_fill(outside, -1e4)
        plane_w = torch.softmax(logits, 1)  # (B, D, H, W)
        learned = V * torch.softmax(self.head_view(x), 1)  # (B, V, H, W), 1 at the start
        rgb, cov = _blend(volume, plane_w, classic_views * learned[:, :, None])
        hole = (cov < 1e-4).to(rgb.dtype)
        fill = push_pull(rgb.detach() * (1 - hole), 1 - hole) + 0.5 * torch.tanh(self.head_fill(x))
        rgb = hole * fill + (1 - hole) * rgb
        rgb = rgb + cfg.residual_scale * torch.tanh(self.head_rgb(x))
        planes = torch.arange(D, dtype=plane_w.dtype, device=plane_w.device)
        index = torch.einsum("bdhw,d->bhw", plane_w, planes).masked_fill(hole[:, 0] > 0, float("nan"))
        return {"rgb": rgb.clamp(0.0, 1.0), "masks": plane_w, "plane_index": index}


def build(config: PlaneSelectConfig) -> PlaneSelectNet:
    """Build the network for a configuration (the registry's architecture builder)."""
    return PlaneSelectNet(config)
