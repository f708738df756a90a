"""Which input views to use when the user names none, and the neighbour table `fadiv views` prints.

Scenes with up to `FEW_VIEWS` views keep their first views (or their `inputs`). For more:

- with a trajectory in world coordinates (explicit poses, nerfstudio or RealEstate10k paths) the
  pair (or triple) is the one nearest to the path: the smallest mean distance from the target
  centres to the nearest chosen view, among sets whose views look the same way (within
  `MAX_ANGLE_DEG`) and are not closer than half the median neighbour distance (enough baseline);
- with a trajectory built from the inputs (interpolate, extrapolate, swing, spiral) the set is
  the most central group of neighbours: the view nearest the middle of all camera centres with
  its nearest neighbour(s) that look the same way and are far enough (as above).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch

from fadiv_cli.errors import SceneError

FEW_VIEWS = 3
MAX_ANGLE_DEG = 30.0
WORLD_KINDS = ("poses", "nerfstudio", "realestate10k")


@dataclass
class ViewInfo:
    """One row of the neighbour table.

    Attributes:
        index: 0-based. name: the view's name. center: (3,) camera centre.
        neighbours: [(name, distance)] of the nearest views, nearest first.
    """

    index: int
    name: str
    center: list[float]
    neighbours: list[tuple[str, float]]

    def to_dict(self) -> dict:
        return {"index": self.index, "name": self.name, "center": self.center,
                "neighbours": [{"name": n, "baseline": d} for n, d in self.neighbours]}


def _centres(views) -> torch.Tensor:
    return torch.stack([v.camera.center for v in views]).to(torch.float64)  # (N, 3)


def _angle_deg(a, b) -> float:
    """Angle between two cameras' viewing directions (their z axes), degrees."""
    c = float(torch.clamp(a.camera.R[2] @ b.camera.R[2], -1.0, 1.0))
    return math.degrees(math.acos(c))


def neighbour_table(views, k: int = 3) -> list[ViewInfo]:
    """Per view: index, name, centre and its k nearest views with their baselines."""
    C = _centres(views)
    D = torch.cdist(C, C)
    rows = []
    for i, v in enumerate(views):
        order = [j for j in torch.argsort(D[i]).tolist() if j != i][:k]
        rows.append(ViewInfo(i, v.name, [round(float(x), 6) for x in C[i]],
                             [(views[j].name, round(float(D[i, j]), 6)) for j in order]))
    return rows


def median_neighbour_distance(views) -> float:
    C = _centres(views)
    D = torch.cdist(C, C)
    D.fill_diagonal_(float("inf"))
    return float(D.min(dim=1).values.median())


def _usable(views, idx, min_baseline: float) -> bool:
    for a, b in itertools.combinations(idx, 2):
        if float((views[a].camera.center - views[b].camera.center).norm()) < min_baseline:
            return False
        if _angle_deg(views[a], views[b]) > MAX_ANGLE_DEG:
            return False
    return True


def choose_views(views, count: int, targets=None) -> tuple[list[int], str]:
    """(indices of the chosen views, a sentence saying which and why). See the module docstring.

    Args:
        views: the scene's views (more than `count`).
        count: how many to choose (2 or 3).
        targets: target cameras of a trajectory in world coordinates, or None.
    Raises:
        SceneError when no set of views looks the same way with a baseline.
    """
    n = len(views)
    count = max(2, count)
    if n < count:
        raise SceneError(f"the scene has {n} views but {count} inputs are needed: add views to the scene")
    C = _centres(views)
    med = median_neighbour_distance(views)
    min_base = 0.5 * med
    D = torch.cdist(C, C)
    names = [v.name for v in views]
    if targets:
        T = torch.stack([c.center for c in targets]).to(torch.float64)  # (M, 3)
        dt = torch.cdist(T, C)  # (M, N)
        # candidate views: the few nearest to any target, so the search stays small
        near = sorted(set(torch.argsort(dt, dim=1)[:, : 2 * count].ravel().tolist()))
        if len(near) < count:
            near = list(range(n))
        best = None
        for idx in itertools.combinations(near[:40 if count == 2 else 16], count):
            if not _usable(views, idx, min_base):
                continue
            score = float(dt[:, list(idx)].min(dim=1).values.mean())
            if best is None or score < best[0] - 1e-12:
                best = (score, idx)
        if best is not None:
            score, idx = best
            return list(idx), (f"views {', '.join(names[i] for i in idx)} (indices {', '.join(map(str, idx))}) chosen "
                               f"of {n}: nearest to the trajectory (mean distance {score:.3g} from its cameras to the "
                               f"nearest of them), looking the same way, baseline at least half the median neighbour "
                               f"distance {med:.3g}; give --views to choose others")
    middle = C.mean(dim=0)
    for centre in torch.argsort((C - middle).norm(dim=1)).tolist():
        others = [j for j in torch.argsort(D[centre]).tolist() if j != centre]
        picked = [centre]
        for j in others:
            if _usable(views, picked + [j], min_base):
                picked.append(j)
            if len(picked) == count:
                break
        if len(picked) == count:
            base = ", ".join(f"{float(D[a, b]):.3g}" for a, b in itertools.combinations(picked, 2))
            idx = sorted(picked)
            return idx, (f"views {', '.join(names[i] for i in idx)} (indices {', '.join(map(str, idx))}) chosen of "
                         f"{n}: the view nearest the middle of the cameras and its nearest neighbour"
                         f"{'s' if count > 2 else ''} looking the same way (baseline {base}; median neighbour "
                         f"distance {med:.3g}); give --views to choose others")
    raise SceneError(f"no {count} views of the scene look the same way (within {MAX_ANGLE_DEG:g} degrees) with a "
                     "baseline: give --views")
