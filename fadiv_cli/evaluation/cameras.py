"""How a target camera relates to the input cameras.

- `nearest_input`: the input closest to a target (the `nearest` baseline's choice): the smallest
  camera-centre distance, ties broken by the smallest angle between the optical axes, then by input
  order.
- `classify`: "interpolation" when the target's centre lies strictly between the inputs' along
  their main direction, else "extrapolation" (the benchmark's task kinds, the stability figure's
  trajectory segments).
"""

from __future__ import annotations

import torch

from fadiv_cli.geometry import Camera
from fadiv_cli.models.nearest import nearest_input, viewing_direction  # noqa: F401 (the baseline's choice)

KINDS = ("interpolation", "extrapolation")


def baseline_position(inputs: list[Camera], target: Camera) -> tuple[list[float], float]:
    """Positions of the input centres and the target centre along the inputs' main direction
    (first principal axis of the input centres, oriented from the first input to the last), in
    units of the input span: inputs run from 0 to 1 when the first and last are the extremes."""
    C = torch.stack([c.center for c in inputs])  # (V, 3)
    mean_c = C.mean(dim=0)
    _, _, vh = torch.linalg.svd(C - mean_c, full_matrices=False)
    u = vh[0]
    if float((C[-1] - C[0]) @ u) < 0:
        u = -u
    s = (C - C[0]) @ u  # (V,)
    span = float(s.max() - s.min()) or 1.0
    st = float((target.center - C[0]) @ u)
    return [float(x) / span for x in s], st / span


def classify(inputs: list[Camera], target: Camera) -> str:
    """'interpolation' if the target's centre projects strictly between the inputs' along their
    main direction, else 'extrapolation'."""
    s, st = baseline_position(inputs, target)
    eps = 1e-6
    return "interpolation" if min(s) + eps < st < max(s) - eps else "extrapolation"
