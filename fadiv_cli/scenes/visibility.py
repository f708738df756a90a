"""Do the target cameras of a trajectory see what the input views saw? Checked before rendering.

A target pixel has content when its ray, somewhere between the near and far depth (sampled
evenly in disparity, as the planes are), falls inside an input image in front of that input
camera: exactly when the plane sweep gives it a valid sample. The coverage of a target is the
fraction of a grid of its pixels that has content. A target below `MIN_COVERAGE` renders black
(or nearly): if no target reaches it the trajectory is refused, else the count is a warning.
The usual cause is a path in another frame (a nerfstudio camera path without the run's
dataparser_transforms.json) or in other units.
"""

from __future__ import annotations

import torch

from fadiv_cli.errors import TrajectoryError
from fadiv_cli.geometry import Camera

MIN_COVERAGE = 0.01  # a target with less of its image covered by the inputs does not "see" them


def target_coverage(inputs: list[Camera], targets: list[Camera], depth_range: tuple[float, float],
                    grid: tuple[int, int] = (12, 8), planes: int = 6, chunk: int = 256) -> torch.Tensor:
    """Fraction of each target's image that sees input content, shape (N,), in [0, 1].

    Args:
        inputs: the input cameras. targets: the N target cameras.
        depth_range: (near, far) in scene units.
        grid: (columns, rows) of target pixels tested. planes: depths tested per pixel.
    """
    near, far = float(depth_range[0]), float(depth_range[1])
    depths = 1.0 / torch.linspace(1.0 / near, 1.0 / far, planes, dtype=torch.float64)  # (D,)
    out = []
    for start in range(0, len(targets), chunk):
        tg = targets[start:start + chunk]
        W = torch.tensor([c.width for c in tg], dtype=torch.float64)
        H = torch.tensor([c.height for c in tg], dtype=torch.float64)
        gu = (torch.arange(grid[0], dtype=torch.float64) + 0.5) / grid[0]
        gv = (torch.arange(grid[1], dtype=torch.float64) + 0.5) / grid[1]
        vv, uu = torch.meshgrid(gv, gu, indexing="ij")
        u = uu.ravel()[None] * W[:, None] - 0.5  # (N, G)
        v = vv.ravel()[None] * H[:, None] - 0.5
        pix = torch.stack([u, v, torch.ones_like(u)], dim=1)  # (N, 3, G)
        Kinv = torch.linalg.inv(torch.stack([c.K for c in tg]))  # (N, 3, 3)
        Rt = torch.stack([c.R for c in tg]).transpose(1, 2)  # (N, 3, 3) camera -> world rotation
        C = torch.stack([c.center for c in tg])  # (N, 3)
        rays = Rt @ (Kinv @ pix)  # (N, 3, G) world directions with camera z = 1
        Xw = C[:, None, :, None] + depths[None, :, None, None] * rays[:, None]  # (N, D, 3, G)
        seen = torch.zeros(Xw.shape[0], Xw.shape[3], dtype=torch.bool)
        for s in inputs:
            P = s.K @ s.R
            x = torch.einsum("ij,ndjg->ndig", P, Xw) + (s.K @ s.t)[None, None, :, None]  # (N, D, 3, G)
            z = x[:, :, 2]
            ok = z > 1e-12
            zs = torch.where(ok, z, torch.ones_like(z))
            px, py = x[:, :, 0] / zs, x[:, :, 1] / zs
            ok &= (px >= -0.5) & (px <= s.width - 0.5) & (py >= -0.5) & (py <= s.height - 0.5)
            seen |= ok.any(dim=1)
        out.append(seen.double().mean(dim=1))
    return torch.cat(out) if out else torch.zeros(0, dtype=torch.float64)


def check_targets_see_inputs(inputs: list[Camera], targets: list[Camera], depth_range: tuple[float, float],
                             what: str) -> list[str]:
    """Refuse a trajectory none of whose targets sees the inputs; warnings for the targets that do not.

    Args:
        inputs, targets, depth_range: as `target_coverage`.
        what: the trajectory as the user named it, for the messages.
    Returns:
        [] or one warning giving how many targets (and which frames) see nothing of the inputs.
    Raises:
        TrajectoryError when no target covers `MIN_COVERAGE` of its image.
    """
    cov = target_coverage(inputs, targets, depth_range)
    blind = [i for i, c in enumerate(cov.tolist()) if c < MIN_COVERAGE]
    near, far = depth_range
    if targets and len(blind) == len(targets):
        raise TrajectoryError(
            f"trajectory {what}: none of its {len(targets)} cameras sees what the input views saw (between depth "
            f"{near:.4g} and {far:.4g}), so every frame would be black: the path is in another frame or other units "
            "than the scene. For a nerfstudio camera path give the run's dataparser_transforms.json "
            "(--dataparser-transforms FILE); otherwise write the path in the scene's own coordinates, or check it "
            "against a built-in trajectory (-t interpolate)")
    if not blind:
        return []
    frames = ", ".join(str(i) for i in blind[:8]) + (", ..." if len(blind) > 8 else "")
    return [f"trajectory {what}: {len(blind)} of its {len(targets)} cameras see nothing of the input views "
            f"(frames {frames}): those frames will be black or nearly"]
