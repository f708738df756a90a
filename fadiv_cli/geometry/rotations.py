"""Rotations (convention: see `fadiv_cli.geometry`), computed by `scipy.spatial.transform.Rotation`.

Every function takes and returns float64 torch tensors (3, 3) on the CPU: camera poses are few and
small, so the work is done in numpy by scipy and handed back as tensors.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation


def _rotation(R: torch.Tensor) -> Rotation:
    return Rotation.from_matrix(torch.as_tensor(R, dtype=torch.float64).detach().cpu().numpy())


def _matrix(r: Rotation) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(r.as_matrix(), dtype=np.float64))


def rotation_about(axis, angle: float) -> torch.Tensor:
    """Rotation (3, 3) by `angle` radians about `axis` (3,), right-handed; identity for a zero axis."""
    axis = np.asarray(axis, np.float64).reshape(3)
    n = float(np.linalg.norm(axis))
    if n < 1e-12:
        return torch.eye(3, dtype=torch.float64)
    return _matrix(Rotation.from_rotvec(axis * (float(angle) / n)))


def slerp(R0: torch.Tensor, R1: torch.Tensor, s: float) -> torch.Tensor:
    """Rotation (3, 3) at fraction s along the geodesic from R0 (s = 0) to R1 (s = 1).

    Takes the shorter arc at constant angular speed; s outside [0, 1] continues along the same
    geodesic. This is `scipy.spatial.transform.Slerp` on [0, 1], written as R(s) = exp(s log(R1 R0^T)) R0
    because `Slerp` refuses times outside its key times.
    """
    r0 = _rotation(R0)
    step = (_rotation(R1) * r0.inv()).as_rotvec()  # angle in [0, pi]: the shorter arc
    return _matrix(Rotation.from_rotvec(float(s) * step) * r0)


def mean_rotation(Rs: list[torch.Tensor]) -> torch.Tensor:
    """Chordal L2 mean (3, 3) of rotations: the rotation nearest (Frobenius) to their sum."""
    return _matrix(_rotation(torch.stack(list(Rs))).mean())


def look_at(eye: torch.Tensor, target: torch.Tensor, down: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """World-to-camera (R (3, 3), t (3,)) of a camera at `eye` (3,) looking at `target` (3,).

    OpenCV axes: z points from eye to target, y (image down) as close to `down` as possible (default
    world +y, so world -y appears up in the image), x = y cross z (image right).
    Raises ValueError when eye and target coincide or the view direction is parallel to `down`.
    """
    eye = torch.as_tensor(eye, dtype=torch.float64)
    target = torch.as_tensor(target, dtype=torch.float64)
    down = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64) if down is None else torch.as_tensor(down, dtype=torch.float64)
    z = target - eye
    if float(z.norm()) < 1e-12:
        raise ValueError("look-at target coincides with the camera centre")
    z = z / z.norm()
    x = torch.linalg.cross(down, z)
    if float(x.norm()) < 1e-9:
        raise ValueError("look-at direction is parallel to the down vector")
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z])  # rows: the camera axes in world coordinates
    return R, -R @ eye
