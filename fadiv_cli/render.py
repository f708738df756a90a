"""Batched target poses -> plane sweep volume -> model -> frames.

The library side of `fadiv render`, `fadiv eval` and `fadiv batch`. Nothing here prints: progress is
reported through the `on_frame` callback and the result through `RenderInfo`. The model is any
renderer (`fadiv_cli.models.renderer.Renderer`); what it can do is read from its attributes.

Depth range and scene scale:
    The planes of a learned model sit at fixed depths (its training range, e.g. [1, 100]). A scene in
    other units is rescaled (all camera translations multiplied by `scale`) so that the scene's near
    maps to the model's near. A renderer without a fixed range (classic) sweeps the scene's own range;
    one without planes (nearest) gets no depth plan at all.
    Explicit `near`/`far` place the planes at exactly those scene depths for every model (no rescale).
    A scene in a dataset's own units (`Scene.units`, e.g. RealEstate10k) is swept as training sweeps
    that dataset (`dataset_plan`, shared with `fadiv_cli.train.psv_batch`): the model's planes at its
    own range, or the dataset's range for a model without one, and no rescale.
"""

from __future__ import annotations

import math
import time
import weakref
from dataclasses import dataclass, field
from typing import Callable

import torch

from fadiv_cli.depth_export import index_to_depth
from fadiv_cli.depth_range import DepthRange, estimate_depth_range
from fadiv_cli.errors import BadOptionError, ModelError, ResourceError
from fadiv_cli.geometry import Camera
from fadiv_cli.models.renderer import Renderer
from fadiv_cli.psv import plane_depths
from fadiv_cli.scenes.base import DATASET_RANGES, View
from fadiv_cli.scenes.validate import check_baseline

FrameCallback = Callable[..., None]  # (i, rgb, masks) or, with depth=True, (i, rgb, masks, depth)
PlanesCallback = Callable[["DepthPlan", list], None]  # (plan, plane depths as swept, near first)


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
    """What a render did: frames rendered, skipped, time, and the depth plan (None for a renderer
    without planes). `sources` maps a frame to the input it copies, for renderers that copy one.
    `plane_depths`: the (D,) depths the planes were swept at (sweep units, near first; a renderer
    that places its own planes moves them from the plan's even spread), empty without planes."""

    rendered: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    seconds: float = 0.0
    depth: DepthPlan | None = None
    batch_size: int = 1
    num_planes: int = 0
    sources: dict[int, int] = field(default_factory=dict)
    plane_depths: list[float] = field(default_factory=list)


def plan_depth(
    views: list[View],
    model: Renderer | None,
    near: float | None = None,
    far: float | None = None,
    scene_range: tuple[float, float] | None = None,
    units: str | None = None,
) -> DepthPlan:
    """Decide the plane range and scene scale (see the module docstring); `units` is the scene's
    `Scene.units` (a dataset's name, or None); without a model, the scene's own range, unscaled."""
    given = DepthRange.from_options(near, far)
    if given is not None:
        return DepthPlan(given.near, given.far, given.where, 1.0, given.near, given.far)
    if units is not None:
        return dataset_plan(model.depth_range if model is not None else None, scene_range or DATASET_RANGES[units],
                            f"{units} units, as in training: no rescale")
    if scene_range is not None:
        s_near, s_far = DepthRange(*scene_range, "the scene's depth_range")
        source = "scene file"
    else:
        s_near, s_far, info = estimate_depth_range(views)
        source = f"estimated: {info}"
    model_range = model.depth_range if model is not None else None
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


def check_views(views: list[View], model: Renderer) -> None:
    """Refuse view counts the model cannot take, and inputs at one position (`check_baseline`)."""
    need = model.num_views
    if need is not None and len(views) != need:
        raise ModelError(
            f"model {model.name} takes exactly {need} input views, got {len(views)}: "
            f"pass --views with {need} names"
        )
    if len(views) < 2:
        raise BadOptionError(f"need at least 2 input views, got {len(views)}")
    check_baseline(views)


def render_views(
    views: list[View],
    targets: list[Camera],
    model: Renderer,
    *,
    near: float | None = None,
    far: float | None = None,
    scene_range: tuple[float, float] | None = None,
    units: str | None = None,
    batch_size: int = 1,
    skip: set[int] | None = None,
    on_frame: FrameCallback | None = None,
    device: str = "cpu",
    depth: bool = False,
    on_planes: PlanesCallback | None = None,
) -> RenderInfo:
    """Render every target camera from the input views (over 60 lines with its argument docs; the
    code is the loop over batches, the setup and outputs are `_sweep_setup` and `_frame_outputs`).

    Args:
        views: 2 or 3 posed input views (images read lazily).
        targets: target cameras, all of one size (W, H).
        model: a renderer (`fadiv_cli.models.renderer.Renderer`).
        near, far: explicit plane range in scene units (overrides everything).
        scene_range: the scene file's depth range, if it has one.
        units: the scene's `Scene.units` (a dataset whose units it is in), or None.
        batch_size: target poses per forward pass.
        skip: frame indices not to render (already complete on disk).
        on_frame: called as on_frame(i, rgb (3, H, W) float32 [0, 1], masks (D, H, W) or None) in frame order;
            with `depth`, as on_frame(i, rgb, masks, depth (H, W) float32 in scene units, NaN where
            no input view sees the pixel; `fadiv_cli.depth_export.index_to_depth`).
        depth: also compute each frame's depth from the renderer's `plane_index` (ModelError for a
            renderer without it).
        on_planes: called once before the first frame with (the depth plan, the plane depths as
            swept), for a renderer with planes.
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
    plan, images, sources, depths, placement = _sweep_setup(views, targets, model, near, far, scene_range, units, device)
    if depth and (depths is None or not model.has_depth):
        raise ModelError(f"model {model.name} gives no plane index, so it has no depth to export: drop --depth")
    scale = plan.scale if plan is not None else 1.0
    info = RenderInfo(depth=plan, batch_size=max(1, int(batch_size)), num_planes=int(model.num_planes),
                      plane_depths=[float(d) for d in depths.cpu()] if depths is not None else [])
    if on_planes is not None and plan is not None:
        on_planes(plan, info.plane_depths)
    todo = [i for i in range(len(targets)) if i not in skip]
    info.skipped = [i for i in range(len(targets)) if i in skip]
    t0 = time.perf_counter()
    for start in range(0, len(todo), info.batch_size):
        idx = todo[start : start + info.batch_size]
        cams = [rescale_camera(targets[i], scale) for i in idx]
        if placement is not None:  # a renderer that places its own planes renders at them
            out = model.render(images, sources, cams, depths, placement)
        else:
            out = model.render(images, sources, cams, depths)
        rgb, masks, frame_depth = _frame_outputs(out, model.name, depths, scale, depth)
        for k, i in enumerate(idx):
            if "sources" in out:
                info.sources[i] = int(out["sources"][k])
            if on_frame is not None:
                m = masks[k] if masks is not None else None
                if depth:
                    on_frame(i, rgb[k], m, frame_depth[k])
                else:
                    on_frame(i, rgb[k], m)
            info.rendered.append(i)
    info.seconds = time.perf_counter() - t0
    return info


def _sweep_setup(views, targets, model, near, far, scene_range, units, device):
    """(depth plan or None, images (V, 3, H_in, W_in), source cameras, plane depths (D,) or None,
    plane placement or None) of a render: the plan and the sources in the plan's scale; for a
    renderer that places its own planes (`places_planes`), its placement for these views and
    targets, whose depths replace the plan's even spread."""
    D = int(model.num_planes)
    plan = plan_depth(views, model, near, far, scene_range, units) if D else None
    scale = plan.scale if plan is not None else 1.0
    depths = plan.depths(D).to(device) if plan is not None else None
    sources = [rescale_camera(v.camera, scale) for v in views]
    images = torch.stack([v.image() for v in views]).to(device)  # (V, 3, H_in, W_in)
    placement = None
    if depths is not None and model.places_planes:
        placement = model.place_planes(images, sources, [rescale_camera(c, scale) for c in targets], depths.cpu())
        depths = placement.depths.to(device)
    return plan, images, sources, depths, placement


def _frame_outputs(out: dict, name: str, depths, scale: float, depth: bool):
    """A render's output dict as (rgb (B, 3, H, W), masks (B, D, H, W) or None, depth (B, H, W) in
    scene units or None), float32 on the CPU."""
    rgb = out["rgb"].float().clamp(0, 1).cpu()
    masks = out.get("masks")
    masks = masks.float().cpu() if masks is not None else None
    if not depth:
        return rgb, masks, None
    if out.get("plane_index") is None:
        raise ModelError(f"model {name} returned no plane index, so it has no depth to export: drop --depth")
    return rgb, masks, index_to_depth(out["plane_index"].float(), depths) / scale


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


def choose_batch_size(model: Renderer, width: int, height: int, num_views: int, requested: int | None,
                      limit_bytes: int | None) -> int:
    """The largest batch (up to `requested`, default 1) whose memory fits in `limit_bytes`.

    Raises ResourceError with the numbers when even batch 1 does not fit, naming a --scale that would.
    """
    want = max(1, requested or 1)
    if limit_bytes is None:
        return want
    need1 = model.frame_bytes(width, height, num_views)
    if need1 > limit_bytes:
        s = math.sqrt(limit_bytes / need1) * 0.9
        s = math.floor(s * 100) / 100
        if s < 0.01:
            raise ResourceError(
                f"rendering {width}x{height} with {model.num_planes} planes needs about {format_bytes(need1)} per frame, "
                f"but only {format_bytes(limit_bytes)} is available, too little even for --scale 0.01: "
                "free memory or raise FADIV_MEMORY_LIMIT"
            )
        raise ResourceError(
            f"rendering {width}x{height} with {model.num_planes} planes needs about {format_bytes(need1)} per frame, "
            f"but only {format_bytes(limit_bytes)} is available: pass --scale {max(s, 0.01):.2f} (or smaller)"
        )
    return max(1, min(want, limit_bytes // need1))


_BATCH_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def recommended_batch_size(
    model: Renderer,
    height: int,
    width: int,
    device: str | torch.device = "cpu",
    frames: int | None = None,
    candidates: tuple[int, ...] = (1, 2, 4),
    memory_limit: int | None = None,
) -> int:
    """Target poses per forward pass that render fastest per frame, found by measurement.

    Times one call of each candidate batch (after a warm-up call) on random input of the render
    size and returns the fastest per frame; a larger batch must be at least 5 % faster per frame
    to be chosen, so that batching is never slower than batch 1. Cached per (model, size,
    device) for the process. The measurement costs about 2 * sum(candidates) frames, so for
    renders of fewer than 8 * max(candidates) frames, and for renderers that are not
    `batchable`, it returns 1 without measuring.

    Args:
        model: a PSV renderer (called as model(volume, valid); num_views None: 2 are assumed).
        height, width: frame size.
        device: where the model runs.
        frames: frames the render will produce, or None if unknown.
        candidates: batch sizes to try, ascending.
        memory_limit: bytes; candidates whose PSV (B, V, D, 3, H, W) float32 plus a rough 4x
            working set exceed it are skipped.
    """
    if not model.batchable or (frames is not None and frames < 8 * max(candidates)):
        return 1
    key = (height, width, str(device), tuple(candidates))
    cache = _BATCH_CACHE.setdefault(model, {})
    if key not in cache:
        per_frame = _time_batches(model, height, width, device, candidates, memory_limit)
        best = candidates[0]
        for b in candidates[1:]:
            if b in per_frame and per_frame[b] < 0.95 * per_frame[best]:
                best = b
        cache[key] = best
    return cache[key]


def _time_batches(model, height, width, device, candidates, memory_limit) -> dict[int, float]:
    """Seconds per frame of one call (after a warm-up call) for each candidate batch that fits."""
    V = model.num_views or 2
    D = int(model.num_planes)
    per_frame: dict[int, float] = {}
    cuda = torch.device(device).type == "cuda"
    for b in candidates:
        psv_bytes = b * V * D * 4 * height * width * 4  # volume + valid, float32
        if memory_limit is not None and 4 * psv_bytes > memory_limit:
            break
        volume = torch.rand(b, V, D, 3, height, width, device=device)
        valid = torch.ones(b, V, D, 1, height, width, device=device)
        with torch.inference_mode():
            model(volume, valid)  # warm-up: kernel selection for this shape
            if cuda:
                torch.cuda.synchronize()
            t = time.perf_counter()
            model(volume, valid)
            if cuda:
                torch.cuda.synchronize()
            per_frame[b] = (time.perf_counter() - t) / b
    return per_frame
