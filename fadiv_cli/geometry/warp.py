"""Plane-induced warps and the one sampling helper (convention: see `fadiv_cli.geometry`)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def relative_pose(R_src: torch.Tensor, t_src: torch.Tensor, R_tgt: torch.Tensor, t_tgt: torch.Tensor):
    """Pose of the source camera relative to the target: X_src = R X_tgt + t.

    Args:
        R_src, R_tgt: (..., 3, 3) world-to-camera rotations.
        t_src, t_tgt: (..., 3) world-to-camera translations.
    Returns:
        (R (..., 3, 3), t (..., 3)) with `src_from_tgt`.
    """
    R = R_src @ R_tgt.transpose(-1, -2)
    t = t_src - (R @ t_tgt.unsqueeze(-1)).squeeze(-1)
    return R, t


def plane_homography_terms(K_src, R_src, t_src, K_tgt, R_tgt, t_tgt):
    """Terms of the homography induced by the fronto-parallel target plane z = d.

    A target pixel x (homogeneous) on that plane maps to the source pixel
    x_src ~ H x + (1 / d) b with H = K_src R_rel K_tgt^-1 and b = K_src t_rel: affine in inverse depth.

    Convention: H maps target pixels to source pixels (`src_homo_tgt`); pixel centres at integers.

    Args:
        K_*, R_*: (..., 3, 3); t_*: (..., 3), float64.
    Returns:
        (H (..., 3, 3), b (..., 3)).
    """
    R, t = relative_pose(R_src, t_src, R_tgt, t_tgt)
    H = K_src @ R @ torch.linalg.inv(K_tgt)
    b = (K_src @ t.unsqueeze(-1)).squeeze(-1)
    return H, b


def pixel_grid(width: int, height: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Homogeneous pixel coordinates (3, H*W): x in 0..W-1, y in 0..H-1, row-major."""
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(height * width, dtype=dtype, device=device)])


def sample_pixels(images: torch.Tensor, xy: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Sample `images` at pixel coordinates: the only place pixels become grid_sample coordinates.

    Convention: pixel (0, 0) is the centre of the top-left pixel, so with align_corners=True
    x_norm = 2 x / (W - 1) - 1. Samples outside the image are zero.

    Args:
        images: (N, C, H_in, W_in).
        xy: (N, H_out, W_out, 2) source pixel coordinates (x, y), any float dtype.
    Returns:
        (N, C, H_out, W_out).
    """
    h, w = images.shape[-2:]
    scale = xy.new_tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)])
    # normalise in the precision of xy (pass float64 pixels for sub-1e-5 px accuracy), then match images
    grid = (xy * scale - 1.0).to(images.dtype)
    return F.grid_sample(images, grid, mode=mode, padding_mode="zeros", align_corners=True)
