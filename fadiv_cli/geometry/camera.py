"""The pinhole camera of fadiv (convention: see `fadiv_cli.geometry`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Camera:
    """A pinhole camera in the fadiv convention.

    Attributes:
        K: intrinsics, shape (3, 3), float64, in pixels; pixel (0, 0) = centre of the top-left pixel.
        R: rotation world -> camera, shape (3, 3), float64, det +1.
        t: translation world -> camera, shape (3,), float64.
        width, height: image size in pixels that K refers to.
    """

    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    width: int
    height: int

    @property
    def center(self) -> torch.Tensor:
        """Camera centre in world coordinates, C = -R^T t, shape (3,)."""
        return -self.R.T @ self.t

    def project(self, X: torch.Tensor) -> torch.Tensor:
        """Project world points X (N, 3) to pixels (N, 2)."""
        x = (self.K @ (self.R @ X.T + self.t[:, None])).T
        return x[:, :2] / x[:, 2:3]

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera for an image resized to (width, height): K scaled about the pixel grid.

        With pixel centres at integer coordinates, resizing by s maps x -> s (x + 0.5) - 0.5.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.clone()
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
        K[1, 1] *= sy
        K[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
        return Camera(K=K, R=self.R, t=self.t, width=width, height=height)

    def with_pose(self, R: torch.Tensor, t: torch.Tensor) -> "Camera":
        """The same intrinsics at another pose (R, t world -> camera)."""
        return Camera(K=self.K, R=R.to(torch.float64), t=t.to(torch.float64), width=self.width, height=self.height)

    @staticmethod
    def from_lists(K, R, t, width: int, height: int) -> "Camera":
        """Build from nested lists / arrays (K 3x3, R 3x3, t 3)."""
        f64 = torch.float64
        return Camera(
            K=torch.as_tensor(K, dtype=f64).reshape(3, 3).clone(),
            R=torch.as_tensor(R, dtype=f64).reshape(3, 3).clone(),
            t=torch.as_tensor(t, dtype=f64).reshape(3).clone(),
            width=int(width),
            height=int(height),
        )


def stack_cameras(cams: list[Camera]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Stack cameras into batched (K (N, 3, 3), R (N, 3, 3), t (N, 3)), float64."""
    return (
        torch.stack([c.K for c in cams]),
        torch.stack([c.R for c in cams]),
        torch.stack([c.t for c in cams]),
    )
