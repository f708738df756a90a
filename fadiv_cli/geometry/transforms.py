"""Rigid transforms as 4x4 matrices (convention: see `fadiv_cli.geometry`).

Matrices are named by the frames they map between: `b_from_a` maps points in frame a to frame b,
so `compose(c_from_b, b_from_a) = c_from_a`. All functions work on float64 tensors.
"""

from __future__ import annotations

import torch


def make_pose(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """4x4 matrix (4, 4) from a rotation R (3, 3) and a translation t (3,)."""
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def compose(*transforms: torch.Tensor) -> torch.Tensor:
    """Product of 4x4 transforms, left to right: compose(c_from_b, b_from_a) = c_from_a."""
    out = torch.eye(4, dtype=torch.float64)
    for T in transforms:
        out = out @ T
    return out


def invert(T: torch.Tensor) -> torch.Tensor:
    """Inverse of a rigid 4x4 transform (4, 4): a_from_b from b_from_a, exact for rotations."""
    R, t = T[:3, :3], T[:3, 3]
    return make_pose(R.T, -R.T @ t)


def rotation_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternion (4,) as (w, x, y, z) with w >= 0 for a rotation matrix R (3, 3)."""
    m = R.to(torch.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    # pick the numerically largest of the four candidates (Shepperd's method)
    cands = torch.stack([tr, m[0, 0], m[1, 1], m[2, 2]])
    i = int(torch.argmax(cands))
    if i == 0:
        s = torch.sqrt(tr + 1.0) * 2
        q = torch.stack([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif i == 1:
        s = torch.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = torch.stack([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif i == 2:
        s = torch.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = torch.stack([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = torch.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = torch.stack([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = q / torch.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quaternion_to_rotation(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrix (3, 3) of a quaternion (4,) (w, x, y, z); q need not be normalised."""
    w, x, y, z = (q / torch.linalg.norm(q)).to(torch.float64)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def slerp(R0: torch.Tensor, R1: torch.Tensor, s: float) -> torch.Tensor:
    """Spherical linear interpolation of rotations (3, 3): s = 0 gives R0, s = 1 gives R1.

    Takes the shorter arc; s outside [0, 1] extrapolates along the same geodesic.
    """
    q0, q1 = rotation_to_quaternion(R0), rotation_to_quaternion(R1)
    dot = float(q0 @ q1)
    if dot < 0:
        q1, dot = -q1, -dot
    dot = min(dot, 1.0)
    theta = torch.arccos(torch.tensor(dot, dtype=torch.float64))
    if float(theta) < 1e-9:
        return R0.to(torch.float64).clone()
    q = (torch.sin((1 - s) * theta) * q0 + torch.sin(s * theta) * q1) / torch.sin(theta)
    return quaternion_to_rotation(q)


def look_at(eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """World-to-camera (R (3, 3), t (3,)) of a camera at `eye` looking at `target` (OpenCV axes).

    `up` is the world direction that should appear up in the image (default -y, which is up for
    OpenCV-style worlds where y points down). The camera's z axis points from eye to target.
    """
    eye = eye.to(torch.float64)
    target = target.to(torch.float64)
    up = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64) if up is None else up.to(torch.float64)
    z = target - eye
    if float(torch.linalg.norm(z)) < 1e-12:
        raise ValueError("look_at: eye and target coincide")
    z = z / torch.linalg.norm(z)
    x = torch.linalg.cross(-up, z)  # image x (right) = down x forward
    if float(torch.linalg.norm(x)) < 1e-9:
        raise ValueError("look_at: the viewing direction is parallel to `up`; give another up vector")
    x = x / torch.linalg.norm(x)
    y = torch.linalg.cross(z, x)  # image y points down
    R = torch.stack([x, y, z])  # rows: camera axes in world coordinates
    return R, -R @ eye
