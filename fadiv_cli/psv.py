"""Plane depths and plane sweep volumes (PSV).

Planes are fronto-parallel in the target camera, spaced linearly in disparity over [near, far];
plane 0 is the nearest. Every input view is warped into every target camera on every plane.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from fadiv_cli.geometry import Camera, stack_cameras
from fadiv_cli.geometry.warp import pixel_grid, plane_homography_terms, sample_pixels


def plane_depths(near: float, far: float, num_planes: int) -> torch.Tensor:
    """Depths (D,) float64, linear in disparity from near (index 0) to far (index D-1)."""
    if not (near > 0 and far > near):
        raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
    if num_planes == 1:
        return torch.tensor([2.0 / (1.0 / near + 1.0 / far)], dtype=torch.float64)
    disp = torch.linspace(1.0 / near, 1.0 / far, num_planes, dtype=torch.float64)
    return 1.0 / disp


@dataclass
class PlaneSweepVolume:
    """Warped inputs.

    Attributes:
        volume: (B, V, D, 3, H, W) float32 RGB in [0, 1]; zero where invalid.
        valid: (B, V, D, 1, H, W) float32, 1 where the input view sees the target pixel.
        depths: (D,) float64 plane depths.
    """

    volume: torch.Tensor
    valid: torch.Tensor
    depths: torch.Tensor


def plane_sweep(
    images: torch.Tensor, sources: list[Camera], targets: list[Camera], depths: torch.Tensor
) -> PlaneSweepVolume:
    """Build the PSV of `images` seen from `sources`, for every target camera.

    Args:
        images: (V, 3, H_in, W_in) float32 RGB in [0, 1], one per source camera.
        sources: V cameras (their K for H_in x W_in).
        targets: B cameras, all of the same size (W, H).
        depths: (D,) plane depths in the target camera.
    Returns:
        PlaneSweepVolume with volume (B, V, D, 3, H, W).
    """
    V = images.shape[0]
    B, D = len(targets), depths.shape[0]
    W, H = targets[0].width, targets[0].height
    Ks, Rs, ts = stack_cameras(sources)  # (V, 3, 3), (V, 3, 3), (V, 3)
    Kt, Rt, tt = stack_cameras(targets)  # (B, 3, 3), ...
    Hm, b = plane_homography_terms(
        Ks[None], Rs[None], ts[None], Kt[:, None], Rt[:, None], tt[:, None]
    )  # (B, V, 3, 3), (B, V, 3)
    pix = pixel_grid(W, H, dtype=torch.float64)  # (3, H*W)
    base = Hm @ pix  # (B, V, 3, H*W)
    inv_d = (1.0 / depths).to(torch.float64)
    p = base[:, :, None] + inv_d[None, None, :, None, None] * b[:, :, None, :, None]  # (B, V, D, 3, H*W)
    z = p[:, :, :, 2]
    xy = p[:, :, :, :2] / z.unsqueeze(3).clamp(min=1e-12)
    xy = xy.to(torch.float32)
    h_in, w_in = images.shape[-2:]
    x, y = xy[:, :, :, 0], xy[:, :, :, 1]  # (B, V, D, H*W)
    valid = (z > 1e-9) & (x >= -0.5) & (x <= w_in - 0.5) & (y >= -0.5) & (y <= h_in - 0.5)
    grid = xy.permute(1, 0, 2, 4, 3).reshape(V, B * D * H * W, 1, 2)  # (V, B*D*H*W, 1, 2)
    # border pixels within half a pixel of the edge are clamped to the edge instead of fading to zero
    grid = torch.stack([grid[..., 0].clamp(0, w_in - 1), grid[..., 1].clamp(0, h_in - 1)], dim=-1)
    warped = sample_pixels(images, grid)  # (V, 3, B*D*H*W, 1)
    warped = warped.reshape(V, 3, B, D, H, W).permute(2, 0, 3, 1, 4, 5)  # (B, V, D, 3, H, W)
    valid = valid.reshape(B, V, D, 1, H, W).to(torch.float32)
    return PlaneSweepVolume(volume=(warped * valid).contiguous(), valid=valid, depths=depths)
