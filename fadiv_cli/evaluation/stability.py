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
- `rigid_change`: mean |g - f_{i-1}|, g the frame f_{i-1} itself moved as the camera step moves
  the middle plane (each pixel by its displacement there; bilinear): what the step would change
  in a frame this sharp that moved as one rigid image. A sharper render changes more per pixel of
  motion for the same steadiness, so `relative` (change / rigid change) compares renders of
  unlike sharpness: near 1 for a frame that moves rigidly, at any step size; more where it
  flickers, and other than 1 where parallax moves parts of the scene off the middle plane's motion.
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
    rigid_change: float | None = None  # None for the first frame, where nothing moves, or without planes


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
    rigid_change: float | None = None
    relative: float | None = None  # change / rigid_change


@dataclass
class StabilityResult:
    model: str
    frames: list[FrameFigures]
    segments: list[Segment]
    depth: str | None
    middle_depth: float

    def kind_summary(self) -> dict[str, dict]:
        """Per kind, over all its frames: mean change, motion, change per px, second difference,
        rigid change and relative."""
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


def rigid_move(frame: torch.Tensor, a: Camera, b: Camera, depth: float) -> tuple[torch.Tensor, torch.Tensor] | None:
    """frame (3, H, W) (seen by camera `a`) moved as one image by the camera step a -> b: each pixel p
    by the displacement d(p) of its point on the plane at `depth`, g(p + d(p)) = frame(p), taken as
    g(p) = frame(p - d(p)) (bilinear): (g (3, H, W) float32, inside (H, W) bool: where the source
    is inside the frame), or None where nothing moves or no source is inside."""
    H, W = frame.shape[-2:]
    xs, ys = torch.arange(W, dtype=torch.float64), torch.arange(H, dtype=torch.float64)
    d = displacements(a, b, depth, xs, ys)  # (H, W, 2)
    if W < 2 or H < 2 or not bool((d.norm(dim=-1) > 1e-9).any()):
        return None
    sx, sy = xs[None, :] - d[..., 0], ys[:, None] - d[..., 1]
    inside = (sx >= 0) & (sx <= W - 1) & (sy >= 0) & (sy <= H - 1)
    if not bool(inside.any()):
        return None
    grid = torch.stack([2 * sx / (W - 1) - 1, 2 * sy / (H - 1) - 1], dim=-1).float()[None]  # (1, H, W, 2)
    g = torch.nn.functional.grid_sample(frame.float()[None], grid, mode="bilinear", align_corners=True)[0]
    return g, inside


def rigid_change(frame: torch.Tensor, a: Camera, b: Camera, depth: float) -> float | None:
    """Mean |g - frame| in grey levels over the pixels and channels where g, the frame (3, H, W), RGB
    in [0, 1], moved as one image by the step a -> b (`rigid_move`), has a source; None where it has
    none or nothing moves."""
    moved = rigid_move(frame, a, b, depth)
    if moved is None:
        return None
    g, inside = moved
    return float((g - frame.float()).abs().mean(dim=0)[inside].double().mean() * GREY)


class _FrameStats:
    """Streaming frame figures: keeps only the last two frames. With the trajectory's `cameras`
    and, once known, the middle plane's `depth`, also each step's `rigid_change`."""

    def __init__(self, cameras: list[Camera] | None = None):
        self.prev: list[torch.Tensor] = []
        self.change: dict[int, float] = {}
        self.second: dict[int, float] = {}
        self.rigid: dict[int, float] = {}
        self.cameras, self.depth = cameras, None

    def add(self, i: int, rgb: torch.Tensor) -> None:
        f = rgb.double() * GREY  # (3, H, W)
        if self.prev:
            self.change[i] = float((f - self.prev[-1]).abs().mean())
            if self.cameras is not None and self.depth is not None:
                r = rigid_change(self.prev[-1] / GREY, self.cameras[i - 1], self.cameras[i], self.depth)
                if r is not None:
                    self.rigid[i] = r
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

    def planes(plan, depths) -> None:  # before the first frame: the middle plane of the rigid change
        stats.depth = _middle(plan)

    info = render_views(views, cameras, model, near=near, far=far, scene_range=scene_range, units=units,
                        batch_size=batch_size, on_frame=lambda i, rgb, masks: stats.add(i, rgb), device=device,
                        on_planes=planes)
    d = info.depth
    middle = _middle(d)
    frames = []
    for i, cam in enumerate(cameras):
        motion = camera_motion_px(cameras[i - 1], cam, middle) if i else None
        frames.append(FrameFigures(i, kinds[i], stats.change.get(i), motion, stats.second.get(i), stats.rigid.get(i)))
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
                               m["rigid_change"], m["relative"]))
            start = i
    return out


def _means(frames: list[FrameFigures]) -> dict:
    def mean(vals):
        vals = [v for v in vals if v is not None]
        return sum(vals) / len(vals) if vals else None

    change = mean(f.change for f in frames)
    motion = mean(f.motion_px for f in frames)
    ratio = change / motion if change is not None and motion else None
    # relative: over the frames that have a rigid change (all but the first, where anything moves)
    paired = [f for f in frames if f.change is not None and f.rigid_change is not None]
    rigid = mean(f.rigid_change for f in paired)
    relative = mean(f.change for f in paired) / rigid if rigid else None
    return {"frames": len(frames), "change": change, "motion_px": motion, "change_per_px": ratio,
            "second_diff": mean(f.second_diff for f in frames), "rigid_change": rigid, "relative": relative}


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
