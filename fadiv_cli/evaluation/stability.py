"""Temporal stability of a rendered trajectory: how much each frame changes against what the
camera's motion alone would change.

Per frame i >= 1 (frames as rendered, RGB on [0, 1], figures in grey levels of 0-255):
- `change`: mean |f_i - f_{i-1}| over pixels and channels.
- `motion_px`: the camera step's image motion, in pixels: the mean displacement of a grid of
  pixels of frame i-1, placed on the fronto-parallel plane at the scene's middle depth (harmonic
  mean of near and far: the middle plane in disparity) and projected into frame i.
- `second_diff` (frames 1 .. n-2): mean |f_{i+1} - 2 f_i + f_{i-1}|: large where a frame jumps and
  comes back (flicker); near 0 for a steady change, but on a textured scene that moves a pixel or
  more per frame steady motion raises it too, so it is read against its neighbours.
- `shift_change`: mean |g - f_{i-1}|, g the frame f_{i-1} itself moved 1 px along the camera
  step's image motion (its direction at each pixel, on the middle plane; bilinear): what a 1-px
  motion changes in a frame this sharp. A sharper render changes more per pixel of motion for the
  same steadiness, so `relative` (change per px / shift change) compares renders of unlike
  sharpness: 1 for a frame that moves as a rigid image would, more where it flickers.
Each frame is an interpolation or an extrapolation frame (`cameras.classify` against the inputs);
a segment is a run of frames of one kind. Where the render follows the camera, `change_per_px`
(mean change / mean motion) is the same in every segment; flicker where the path leaves the span
of the inputs shows as a larger figure in the extrapolation segments and peaks of `second_diff`
at the crossings.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from fadiv_cli.depth_range import DepthRange
from fadiv_cli.evaluation.cameras import classify
from fadiv_cli.geometry import Camera
from fadiv_cli.render import render_views
from fadiv_cli.scenes.base import Scene, View

GREY = 255.0


@dataclass
class FrameFigures:
    index: int
    kind: str
    change: float | None  # None for the first frame
    motion_px: float | None
    second_diff: float | None  # None for the first and last frame
    shift_change: float | None = None  # None for the first frame, or where nothing moves


@dataclass
class Segment:
    """A run of frames of one kind, and the means of their figures."""

    kind: str
    first: int
    last: int
    change: float
    motion_px: float
    change_per_px: float | None  # None when the camera does not move
    second_diff: float | None
    max_second_diff: float | None
    shift_change: float | None = None
    relative: float | None = None  # change_per_px / shift_change


@dataclass
class StabilityResult:
    model: str
    frames: list[FrameFigures]
    segments: list[Segment]
    depth: str | None
    middle_depth: float

    def kind_summary(self) -> dict[str, dict]:
        """Per kind, over all its frames: mean change, motion, change per px, second difference."""
        return {kind: _means([f for f in self.frames if f.kind == kind])
                for kind in dict.fromkeys(f.kind for f in self.frames)}

    def to_dict(self) -> dict:
        return {"model": self.model, "depth": self.depth, "middle_depth": self.middle_depth,
                "by_kind": self.kind_summary(), "segments": [asdict(s) for s in self.segments],
                "frames": [asdict(f) for f in self.frames]}


def displacements(a: Camera, b: Camera, depth: float, xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
    """(ny, nx, 2) float64: the image displacement (px) of the pixels (xs (nx,), ys (ny,)) of camera
    `a`, lifted to depth `depth` along a's optical axis and projected into camera `b`."""
    yy, xx = torch.meshgrid(ys.double(), xs.double(), indexing="ij")
    pix = torch.stack([xx.flatten(), yy.flatten(), torch.ones(xx.numel(), dtype=torch.float64)])  # (3, N)
    rays = torch.linalg.solve(a.K.double(), pix)  # (3, N), z = 1
    X_cam = rays * depth  # (3, N) in a's camera frame
    X_world = a.R.double().T @ (X_cam - a.t.double()[:, None])  # (3, N)
    uv = b.project(X_world.T)  # (N, 2)
    return (uv - pix[:2].T).view(*xx.shape, 2)


def camera_motion_px(a: Camera, b: Camera, depth: float, grid: int = 16) -> float:
    """Mean image displacement (px) of a grid x grid set of pixels of camera `a`, lifted to depth
    `depth` along a's optical axis and projected into camera `b` (same image size)."""
    xs = torch.linspace(0, a.width - 1, grid, dtype=torch.float64)
    ys = torch.linspace(0, a.height - 1, grid, dtype=torch.float64)
    return float(displacements(a, b, depth, xs, ys).norm(dim=-1).mean())


def shift_change(frame: torch.Tensor, a: Camera, b: Camera, depth: float) -> float | None:
    """Mean |g - f| in grey levels over the pixels and channels of f = frame (3, H, W) (RGB in
    [0, 1], seen by camera `a`), g the frame moved 1 px along the image motion of the camera step
    a -> b at each pixel (on the plane at `depth`): g(p) = f(p - u(p)), u the unit direction of the
    motion, bilinear, over the pixels whose source is inside the frame. None where nothing moves."""
    H, W = frame.shape[-2:]
    xs, ys = torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64)
    d = displacements(a, b, depth, xs, ys)  # (H, W, 2)
    n = d.norm(dim=-1)
    moving = n > 1e-9
    if W < 2 or H < 2 or not bool(moving.any()):
        return None
    u = d / n.clamp(min=1e-12)[..., None]
    sx, sy = xs[None, :] - u[..., 0], ys[:, None] - u[..., 1]
    inside = moving & (sx >= 0) & (sx <= W - 1) & (sy >= 0) & (sy <= H - 1)
    if not bool(inside.any()):
        return None
    grid = torch.stack([2 * sx / (W - 1) - 1, 2 * sy / (H - 1) - 1], dim=-1).float()[None]  # (1, H, W, 2)
    f = frame.float()[None]
    g = torch.nn.functional.grid_sample(f, grid, mode="bilinear", align_corners=True)
    return float((g - f)[0].abs().mean(dim=0)[inside].double().mean() * GREY)


class _FrameStats:
    """Streaming frame figures: keeps only the last two frames. With the trajectory's `cameras`
    and, once known, the middle plane's `depth`, also each step's `shift_change`."""

    def __init__(self, cameras: list[Camera] | None = None):
        self.prev: list[torch.Tensor] = []
        self.change: dict[int, float] = {}
        self.second: dict[int, float] = {}
        self.shift: dict[int, float] = {}
        self.cameras, self.depth = cameras, None

    def add(self, i: int, rgb: torch.Tensor) -> None:
        f = rgb.double() * GREY  # (3, H, W)
        if self.prev:
            self.change[i] = float((f - self.prev[-1]).abs().mean())
            if self.cameras is not None and self.depth is not None:
                s = shift_change(self.prev[-1] / GREY, self.cameras[i - 1], self.cameras[i], self.depth)
                if s is not None:
                    self.shift[i] = s
        if len(self.prev) == 2:
            self.second[i - 1] = float((f - 2 * self.prev[-1] + self.prev[-2]).abs().mean())
        self.prev = (self.prev + [f])[-2:]


def measure_stability(views: list[View], cameras: list[Camera], model, *, depth_range: DepthRange | None = None,
                      scene_range: tuple[float, float] | None = None, units: str | None = None,
                      batch_size: int = 1, device: str = "cpu") -> StabilityResult:
    """Render `cameras` (the trajectory, in frame order) from `views` with `model` and return the
    figures of the module doc per frame and per segment. Frames are not kept.

    `depth_range` is the planes' range given as --near/--far (else the scene's, or estimated)."""
    near, far = depth_range if depth_range is not None else (None, None)
    inputs = [v.camera for v in views]
    kinds = [classify(inputs, c) for c in cameras]
    stats = _FrameStats(cameras)

    def planes(plan, depths) -> None:  # before the first frame: the middle plane of the shift figure
        stats.depth = _middle(plan)

    info = render_views(views, cameras, model, near=near, far=far, scene_range=scene_range, units=units,
                        batch_size=batch_size, on_frame=lambda i, rgb, masks: stats.add(i, rgb), device=device,
                        on_planes=planes)
    d = info.depth
    middle = _middle(d)
    frames = []
    for i, cam in enumerate(cameras):
        motion = camera_motion_px(cameras[i - 1], cam, middle) if i else None
        frames.append(FrameFigures(i, kinds[i], stats.change.get(i), motion, stats.second.get(i), stats.shift.get(i)))
    return StabilityResult(model=model.name, frames=frames,
                           segments=segments(frames), depth=d.describe(), middle_depth=middle)


def _middle(plan) -> float:
    """The middle plane in disparity of a depth plan's scene range (harmonic mean of near and far)."""
    return 2.0 / (1.0 / plan.scene_near + 1.0 / plan.scene_far)


def segments(frames: list[FrameFigures]) -> list[Segment]:
    """Maximal runs of frames of one kind with the means of their figures (a frame's change is
    the step that arrives at it)."""
    out: list[Segment] = []
    start = 0
    for i in range(1, len(frames) + 1):
        if i == len(frames) or frames[i].kind != frames[start].kind:
            run = frames[start:i]
            m = _means(run)
            second = [f.second_diff for f in run if f.second_diff is not None]
            out.append(Segment(run[0].kind, run[0].index, run[-1].index, m["change"], m["motion_px"],
                               m["change_per_px"], m["second_diff"], max(second) if second else None,
                               m["shift_change"], m["relative"]))
            start = i
    return out


def _means(frames: list[FrameFigures]) -> dict:
    def mean(vals):
        vals = [v for v in vals if v is not None]
        return sum(vals) / len(vals) if vals else None

    change = mean(f.change for f in frames)
    motion = mean(f.motion_px for f in frames)
    ratio = change / motion if change is not None and motion else None
    shift = mean(f.shift_change for f in frames)
    relative = ratio / shift if ratio is not None and shift else None
    return {"frames": len(frames), "change": change, "motion_px": motion, "change_per_px": ratio,
            "second_diff": mean(f.second_diff for f in frames), "shift_change": shift, "relative": relative}


@dataclass
class StabilityJob:
    """A checked `fadiv bench stability`: the scene, its input views and the trajectory's cameras."""

    scene: Scene
    views: list[View]
    cameras: list[Camera]
    depth_range: DepthRange | None = None


def prepare_stability_job(scene: str, trajectory: str, views: str | None = None, *, num_frames: int | None = None,
                          view_count: int | None = None, depth_range: DepthRange | None = None) -> StabilityJob:
    """The scene, the input views (`scenes.input_views`, as a render takes them) and the trajectory,
    checked before a model loads: at least 3 frames."""
    from pathlib import Path

    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.scenes import input_views, load_scene
    from fadiv_cli.trajectories import load_trajectory

    sc = load_scene(scene if str(scene).startswith("skimage:") else Path(scene))

    def trajectory_for(chosen):
        return load_trajectory(trajectory, chosen, frames=num_frames, depth_range=sc.depth_range)

    chosen = input_views(sc, views, view_count, trajectory_for).views
    traj = trajectory_for(chosen)
    if len(traj.cameras) < 3:
        raise BadOptionError(f"trajectory {trajectory} has {len(traj.cameras)} frames: stability needs at least 3")
    return StabilityJob(scene=sc, views=chosen, cameras=traj.cameras, depth_range=depth_range)


def run_stability_job(job: StabilityJob, model, *, batch_size: int = 1, device: str = "cpu") -> StabilityResult:
    """`measure_stability` of the job's trajectory."""
    return measure_stability(job.views, job.cameras, model, depth_range=job.depth_range,
                             scene_range=job.scene.depth_range, units=job.scene.units, batch_size=batch_size,
                             device=device)
