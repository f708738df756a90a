"""Render held-out target views at their own cameras and score them against their photos.

A target view is rendered from the input views (`fadiv_cli.render.render_views`) and compared
with its real image (`fadiv_cli.metrics`). The `nearest` baseline instead returns the input view
closest to the target (`fadiv_cli.models.nearest`), unwarped, resized to the target's size.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch

from fadiv_cli import metrics
from fadiv_cli.errors import BadOptionError, OutputError
from fadiv_cli.render import render_views
from fadiv_cli.scenes import resolve_view
from fadiv_cli.scenes.base import Scene, View
from fadiv_cli.writers import atomic_write_image, to_uint8

NEAREST = "nearest"

PredictionCallback = Callable[[int, View, torch.Tensor], None]


@dataclass
class TargetResult:
    """Metrics of one rendered target view."""

    target: str
    psnr: float
    ssim: float
    lpips: float | None = None
    source: str | None = None  # the input view used (nearest baseline only)

    def to_dict(self) -> dict:
        d = {
            "target": self.target,
            "psnr": metrics.json_number(self.psnr),
            "psnr_infinite": math.isinf(self.psnr),
            "ssim": self.ssim,
        }
        if self.lpips is not None:
            d["lpips"] = self.lpips
        if self.source is not None:
            d["source"] = self.source
        return d


@dataclass
class EvalResult:
    """Metrics of every target of one evaluation, and how it was made."""

    model: str
    inputs: list[str]
    targets: list[TargetResult]
    crop: int = 0
    seconds: float = 0.0
    depth: str | None = None  # how the planes were placed (render's DepthPlan.describe())
    planes: int | None = None

    @property
    def mean_psnr(self) -> float:
        return metrics.mean([t.psnr for t in self.targets])

    @property
    def mean_ssim(self) -> float:
        return metrics.mean([t.ssim for t in self.targets])

    @property
    def mean_lpips(self) -> float | None:
        vals = [t.lpips for t in self.targets if t.lpips is not None]
        return metrics.mean(vals) if vals and len(vals) == len(self.targets) else None

    def to_dict(self) -> dict:
        d = {
            "model": self.model,
            "inputs": self.inputs,
            "crop": self.crop,
            "planes": self.planes,
            "depth": self.depth,
            "seconds": round(self.seconds, 3),
            "targets": [t.to_dict() for t in self.targets],
            "mean": {
                "psnr": metrics.json_number(self.mean_psnr),
                "psnr_infinite": math.isinf(self.mean_psnr),
                "ssim": self.mean_ssim,
            },
        }
        if self.mean_lpips is not None:
            d["mean"]["lpips"] = self.mean_lpips
        return d


# ---------------------------------------------------------------------------------------------
# Views by name


def find_views(scene: Scene, specs: list[str], what: str) -> list[View]:
    """Views by the rule of `fadiv_cli.scenes.resolve_view` (name, image file, name without its image
    extension, 0-based index); `what` ("input", "target") starts the messages.

    Raises SceneError naming the scene file and listing its views for an unknown name, and
    BadOptionError for a view named twice.
    """
    out: list[View] = []
    for spec in specs:
        v = resolve_view(scene, spec, what)
        if any(o is v for o in out):
            raise BadOptionError(f"{what} view {v.name!r} is named twice: name each view once")
        out.append(v)
    return out


# ---------------------------------------------------------------------------------------------
# Predictions


def check_held_out(inputs: list[View], targets: list[View]) -> None:
    """Refuse an empty target list and a target that is also an input (BadOptionError)."""
    if not targets:
        raise BadOptionError("no target views given: name at least one with --targets")
    in_names = {v.name for v in inputs}
    for t in targets:
        if t.name in in_names:
            raise BadOptionError(
                f"view {t.name!r} is both an input and a target: a target must be held out, pick another"
            )


def comparison_image(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """prediction | ground truth | error (|difference| x 4, gray) side by side, (3, H, 3 W)."""
    return torch.cat([pred.clamp(0, 1), gt, metrics.error_image(pred, gt)], dim=2)  # (3, H, 3 W)


class ComparisonSaver:
    """An `on_prediction` callback that writes <folder>/<target name>.png: `comparison_image` of the
    prediction and the photo, each file written whole or not at all. `saved` lists the paths."""

    def __init__(self, folder: Path, scene=None, targets: list[View] | None = None):
        """With `scene` and `targets`: refuse (OutputError, before any work) a folder where a comparison
        would replace one of the scene's images (--save into the scene's own folder)."""
        self.folder = Path(folder)
        self.saved: list[str] = []
        if scene is not None and targets:
            images = {os.path.realpath(v.image_path) for v in scene.views}
            for t in targets:
                p = self.folder / f"{t.name}.png"
                if os.path.realpath(p) in images:
                    raise OutputError(f"--save {folder}: the comparison {p.name} would replace the scene's image "
                                      f"{p}: give --save a folder of its own")

    def __call__(self, i: int, view: View, pred: torch.Tensor) -> None:
        path = self.folder / f"{view.name}.png"
        self.folder.mkdir(exist_ok=True)  # made at the first image: a failure before leaves nothing
        try:
            atomic_write_image(path, to_uint8(comparison_image(pred, view.image())))
        except OSError as e:
            raise OutputError(f"could not write {path}: {e}") from None
        self.saved.append(str(path))


def evaluate_views(
    inputs: list[View],
    targets: list[View],
    model,
    *,
    near: float | None = None,
    far: float | None = None,
    scene_range: tuple[float, float] | None = None,
    units: str | None = None,
    crop: int = 0,
    lpips: metrics.LpipsVGG | None = None,
    batch_size: int = 1,
    device: str = "cpu",
    on_prediction: PredictionCallback | None = None,
) -> EvalResult:
    """Render every target view at its own camera and compare it with its image.

    Args:
        inputs: the input views (2 or 3, as the model takes).
        targets: held-out views; their cameras are rendered, their images are the ground truth.
        model: a renderer (`fadiv_cli.models.renderer.Renderer`; the `nearest` baseline is one), or
            a registered renderer's name.
        near, far: explicit plane range (scene units), as `fadiv render --near/--far`.
        scene_range: the scene's depth range (a scene file's, or the benchmark's), or None.
        units: the scene's `Scene.units` (a dataset whose units it is in: no rescale), or None.
        crop: border (px) excluded from the metrics.
        lpips: an LPIPS-VGG metric to add, or None.
        on_prediction: called as on_prediction(i, target_view, pred (3, H, W)) for each target.
    Returns:
        EvalResult in target order.
    """
    check_held_out(inputs, targets)
    results: dict[int, TargetResult] = {}

    def score(i: int, pred: torch.Tensor, source: str | None = None) -> None:
        gt = targets[i].image()
        lp = lpips(pred, gt, crop)[0] if lpips is not None else None
        results[i] = TargetResult(targets[i].name, metrics.psnr(pred, gt, crop)[0], metrics.ssim(pred, gt, crop)[0],
                                  lp, source)
        if on_prediction is not None:
            on_prediction(i, targets[i], pred)

    if isinstance(model, str):
        from fadiv_cli.models import get_model

        model = get_model(model, device=device)
    t0 = time.perf_counter()
    depth = _score_rendered(inputs, targets, model, score, near=near, far=far, scene_range=scene_range,
                            units=units, batch_size=batch_size, device=device)
    name, planes = model.name, int(model.num_planes) or None
    seconds = time.perf_counter() - t0
    missing = [targets[i].name for i in range(len(targets)) if i not in results]
    if missing:
        raise RuntimeError(f"render returned no frame for targets {missing}")
    return EvalResult(model=name, inputs=[v.name for v in inputs], targets=[results[i] for i in range(len(targets))],
                      crop=crop, seconds=seconds, depth=depth, planes=planes)


def _score_rendered(inputs: list[View], targets: list[View], model, score, **render) -> str | None:
    """Render the targets grouped by image size (render_views takes one size per call), in their
    order within each group; returns the depth plan's description. A renderer that copies an
    input (nearest) has its input's name recorded as the target's source."""
    depth = None
    for size in sorted({(t.camera.width, t.camera.height) for t in targets}):
        idx = [i for i, t in enumerate(targets) if (t.camera.width, t.camera.height) == size]
        picks: dict[int, torch.Tensor] = {}
        info = render_views(inputs, [targets[i].camera for i in idx], model,
                            on_frame=lambda k, rgb, masks: picks.__setitem__(k, rgb), **render)
        for k, rgb in sorted(picks.items()):
            score(idx[k], rgb, inputs[info.sources[k]].name if k in info.sources else None)
        if info.depth is not None:
            depth = info.depth.describe()
    return depth
