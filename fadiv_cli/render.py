"""Batched target poses -> plane sweep volume -> model -> frames.

The library side of `fadiv render`, `fadiv eval` and `fadiv batch`. Nothing here prints: progress is
reported through the `on_frame` callback and the result through `RenderInfo`.

Depth range and scene scale:
    The planes of a learned model sit at fixed depths (its training range, e.g. [1, 100]). A scene in
    other units is rescaled (all camera translations multiplied by `scale`) so that the scene's near
    maps to the model's near. The classic renderer has no fixed range and sweeps the scene's own range.
    Explicit `near`/`far` place the planes at exactly those scene depths for every model (no rescale).
    A scene in a dataset's own units (`Scene.units`, e.g. RealEstate10k) is swept as training sweeps
    that dataset (`dataset_plan`, shared with `fadiv_cli.train.psv_batch`): the model's planes at its
    own range, or the dataset's range for a model without one, and no rescale.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import torch

from fadiv_cli.depth_range import DepthRange, estimate_depth_range
from fadiv_cli.errors import BadOptionError, ModelError, ResourceError
from fadiv_cli.geometry import Camera
from fadiv_cli.psv import plane_depths, plane_sweep
from fadiv_cli.scenes.base import DATASET_RANGES, View
from fadiv_cli.scenes.validate import check_baseline

FrameCallback = Callable[[int, torch.Tensor, "torch.Tensor | None"], None]


@dataclass
class DepthPlan:
    """Where the planes go for one render.

    Attributes:
        scene_near, scene_far: depth range in scene units.
        source: where that range came from ("--near/--far", "scene file", "estimated from N matches").
        scale: factor applied to every camera translation before sweeping (1 = none).
        plane_near, plane_far: plane range in the (rescaled) sweep units.
    """

    scene_near: float
    scene_far: float
    source: str
    scale: float
    plane_near: float
    plane_far: float

    def describe(self) -> str:
        txt = f"depth range [{self.scene_near:.4g}, {self.scene_far:.4g}] ({self.source})"
        if self.scale != 1.0:
            txt += (
                f"; world rescaled by {self.scale:.4g} so the scene's near maps to the model's near "
                f"(planes over [{self.plane_near:.4g}, {self.plane_far:.4g}])"
            )
        return txt

    def depths(self, num_planes: int) -> torch.Tensor:
        """(num_planes,) plane depths in the sweep units, near to far (`fadiv_cli.psv.plane_depths`)."""
        return plane_depths(self.plane_near, self.plane_far, int(num_planes))


def dataset_plan(model_range: tuple[float, float] | None, data_range: tuple[float, float], source: str) -> DepthPlan:
    """The planes for data in the units a model is trained in (training samples, and scenes that
    declare a dataset's units): the model's fixed range if it has one, else the data's; no rescale."""
    near, far = DepthRange(*(model_range if model_range is not None else data_range), source)
    return DepthPlan(near, far, source, 1.0, near, far)


@dataclass
class RenderInfo:
    """What a render did: frames rendered, skipped, time, and the depth plan."""

    rendered: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    seconds: float = 0.0
    depth: DepthPlan | None = None
    batch_size: int = 1
    num_planes: int = 0


def plan_depth(
    views: list[View],
    model,
    near: float | None = None,
    far: float | None = None,
    scene_range: tuple[float, float] | None = None,
    units: str | None = None,
) -> DepthPlan:
    """Decide the plane range and scene scale (see the module docstring); `units` is the scene's
    `Scene.units` (a dataset's name, or None)."""
    given = DepthRange.from_options(near, far)
    if given is not None:
        return DepthPlan(given.near, given.far, given.where, 1.0, given.near, given.far)
    if units is not None:
        return dataset_plan(getattr(model, "depth_range", None), scene_range or DATASET_RANGES[units],
                            f"{units} units, as in training: no rescale")
    if scene_range is not None:
        s_near, s_far = DepthRange(*scene_range, "the scene's depth_range")
        source = "scene file"
    else:
        s_near, s_far, info = estimate_depth_range(views)
        source = f"estimated: {info}"
    model_range = getattr(model, "depth_range", None)
    if model_range is None:
        return DepthPlan(s_near, s_far, source, 1.0, s_near, s_far)
    m_near, m_far = model_range
    scale = m_near / s_near
    return DepthPlan(s_near, s_far, source, scale, m_near, m_far)


def rescale_camera(cam: Camera, scale: float) -> Camera:
    """The camera in a world scaled by `scale` (translations scale, rotations and K stay)."""
    if scale == 1.0:
        return cam
    return cam.with_pose(cam.R, cam.t * scale)


def check_views(views: list[View], model) -> None:
    """Refuse view counts the model cannot take, and inputs at one position (`check_baseline`)."""
    need = getattr(model, "num_views", 0)
    if need and len(views) != need:
        raise ModelError(
            f"model {getattr(model, 'name', '?')} takes exactly {need} input views, got {len(views)}: "
            f"pass --views with {need} names"
        )
    if len(views) < 2:
        raise BadOptionError(f"need at least 2 input views, got {len(views)}")
    check_baseline(views)


def estimate_memory_bytes(num_views: int, num_planes: int, width: int, height: int, batch: int, model) -> int:
    """Rough peak memory of one batch: PSV (volume + validity + sampling grid) and network activations."""
    pixels = width * height
    psv = batch * num_views * num_planes * pixels * (3 + 1 + 2) * 4
    per_pixel = getattr(model, "activation_bytes_per_pixel", None)
    if per_pixel is None:
        per_pixel = 0 if getattr(model, "name", "") == "classic" else 2048
    classic_work = batch * num_planes * pixels * 4 * 6 if getattr(model, "name", "") == "classic" else 0
    return int(psv + batch * pixels * per_pixel + classic_work)


def render_views(
    views: list[View],
    targets: list[Camera],
    model,
    *,
    near: float | None = None,
    far: float | None = None,
    scene_range: tuple[float, float] | None = None,
    units: str | None = None,
    batch_size: int = 1,
    skip: set[int] | None = None,
    on_frame: FrameCallback | None = None,
    device: str = "cpu",
) -> RenderInfo:
    """Render every target camera from the input views.

    Args:
        views: 2 or 3 posed input views (images read lazily).
        targets: target cameras, all of one size (W, H).
        model: a renderer with `num_planes`, `depth_range`, `num_views` and
            forward(volume (B, V, D, 3, H, W), valid (B, V, D, 1, H, W)) -> {"rgb": (B, 3, H, W), "masks": ...}.
        near, far: explicit plane range in scene units (overrides everything).
        scene_range: the scene file's depth range, if it has one.
        units: the scene's `Scene.units` (a dataset whose units it is in), or None.
        batch_size: target poses per forward pass.
        skip: frame indices not to render (already complete on disk).
        on_frame: called as on_frame(i, rgb (3, H, W) float32 [0, 1], masks (D, H, W) or None) in frame order.
    Returns:
        RenderInfo.
    """
    if not targets:
        raise BadOptionError("the trajectory has no frames: give it at least 1")
    sizes = {(c.width, c.height) for c in targets}
    if len(sizes) != 1:
        raise BadOptionError(f"all target cameras must share one image size, got {sorted(sizes)}")
    check_views(views, model)
    skip = skip or set()
    plan = plan_depth(views, model, near, far, scene_range, units)
    depths = plan.depths(model.num_planes)
    sources = [rescale_camera(v.camera, plan.scale) for v in views]
    images = torch.stack([v.image() for v in views]).to(device)  # (V, 3, H_in, W_in)
    info = RenderInfo(depth=plan, batch_size=max(1, int(batch_size)), num_planes=int(model.num_planes))
    todo = [i for i in range(len(targets)) if i not in skip]
    info.skipped = [i for i in range(len(targets)) if i in skip]
    t0 = time.perf_counter()
    for start in range(0, len(todo), info.batch_size):
        idx = todo[start : start + info.batch_size]
        cams = [rescale_camera(targets[i], plan.scale) for i in idx]
        psv = plane_sweep(images, sources, cams, depths.to(device))
        with torch.inference_mode():
            out = model(psv.volume, psv.valid)
        rgb = out["rgb"].float().clamp(0, 1).cpu()  # (B, 3, H, W)
        masks = out.get("masks")
        masks = masks.float().cpu() if masks is not None else None  # (B, D, H, W)
        for k, i in enumerate(idx):
            if on_frame is not None:
                on_frame(i, rgb[k], masks[k] if masks is not None else None)
            info.rendered.append(i)
    info.seconds = time.perf_counter() - t0
    return info


def available_memory_bytes() -> int | None:
    """MemAvailable from /proc/meminfo (Linux), else None."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def format_bytes(n: float) -> str:
    """1536 -> '1.5 KiB', 3 * 2**30 -> '3.0 GiB'."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} GiB"


def choose_batch_size(
    num_views: int, num_planes: int, width: int, height: int, model, requested: int | None, limit_bytes: int | None
) -> int:
    """The largest batch (up to `requested`, default 1 on CPU) whose estimate fits in `limit_bytes`.

    Raises ResourceError with the numbers when even batch 1 does not fit, naming a --scale that would.
    """
    want = max(1, requested or 1)
    if limit_bytes is None:
        return want
    need1 = estimate_memory_bytes(num_views, num_planes, width, height, 1, model)
    if need1 > limit_bytes:
        s = math.sqrt(limit_bytes / need1) * 0.9
        s = math.floor(s * 100) / 100
        raise ResourceError(
            f"rendering {width}x{height} with {num_planes} planes needs about {format_bytes(need1)} per frame, "
            f"but only {format_bytes(limit_bytes)} is available: pass --scale {max(s, 0.01):.2f} (or smaller)"
        )
    b = want
    while b > 1 and estimate_memory_bytes(num_views, num_planes, width, height, b, model) > limit_bytes:
        b -= 1
    return b
