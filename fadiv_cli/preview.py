"""A quick look at a render before it runs: where the cameras are, and a strip of small frames.

`build_preview` places the input cameras and the trajectory in the frame of the mean input pose
(x right, y down, z forward, origin at the mean input centre), decides the depth range as a render
would (`fadiv_cli.render.plan_depth`), and renders a few evenly spaced frames at low resolution
with the classic renderer. `draw_preview` turns that into a matplotlib figure: a top-down plot
(x, z: seen from above), a side plot (z, -y: seen from the right), and the strip; `write_preview`
saves it (PNG, JPEG, SVG or PDF by extension) under a temporary name and renames it.

matplotlib (the `plot` extra) is imported only when a figure is drawn, with the Agg backend and no
pyplot state. Nothing here prints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from fadiv_cli.errors import BadOptionError, OutputError, ResourceError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import View

STRIP_FRAMES = 6
BOX_ASPECT = 0.75  # height / width of the two plots
BAND_FACE, BAND_EDGE = "#ffdd88", "#cc9900"
STRIP_LONG_SIDE = 192
FIGURE_FORMATS = (".png", ".jpg", ".jpeg", ".svg", ".pdf")
MATPLOTLIB_ADVICE = "pip install 'fadiv-cli[plot]' (or pip install matplotlib)"


@dataclass
class Preview:
    """What a preview shows, in the frame of the mean input pose.

    Attributes:
        input_names: names of the input views.
        inputs: their cameras, moved into the preview frame.
        targets: the trajectory's cameras, moved into the preview frame.
        near, far: the depth range the render would sweep, in scene units.
        depth_source: where that range comes from ("scene file", "--near/--far", "estimated: ...").
        strip: (frame index, image (h, w, 3) uint8) of the low-resolution frames.
        seconds: time spent building it (depth plan and strip).
    """

    input_names: list[str]
    inputs: list[Camera]
    targets: list[Camera]
    near: float
    far: float
    depth_source: str
    strip: list[tuple[int, np.ndarray]] = field(default_factory=list)
    seconds: float = 0.0


def require_matplotlib():
    """The matplotlib module, or ResourceError saying how to install it."""
    try:
        import matplotlib
    except ImportError:
        raise ResourceError(f"previews and report figures need matplotlib, which is not installed: "
                            f"{MATPLOTLIB_ADVICE}") from None
    return matplotlib


def strip_indices(n: int, k: int = STRIP_FRAMES) -> list[int]:
    """k frame indices evenly spaced over 0..n-1, first and last included (all of them when n <= k)."""
    if n <= 0:
        return []
    if n <= k:
        return list(range(n))
    return sorted({round(i * (n - 1) / (k - 1)) for i in range(k)})


def preview_frame(cameras: list[Camera]) -> tuple[torch.Tensor, torch.Tensor]:
    """(R (3, 3), c (3,)): the mean pose of `cameras`; p_preview = R (p_world - c)."""
    from fadiv_cli.geometry.rotations import mean_rotation

    R = mean_rotation([c.R for c in cameras])
    c = torch.stack([cam.center for cam in cameras]).mean(0)
    return R, c


def to_frame(cam: Camera, R0: torch.Tensor, c0: torch.Tensor) -> Camera:
    """The camera in the frame p' = R0 (p - c0): world-to-camera R R0^T, t = t + R c0."""
    R = cam.R @ R0.T
    return cam.with_pose(R, cam.t + cam.R @ c0)


def _small(cam: Camera, long_side: int) -> Camera:
    s = min(1.0, long_side / max(cam.width, cam.height))
    return cam if s == 1.0 else cam.scaled(max(2, round(cam.width * s)), max(2, round(cam.height * s)))


def build_preview(views: list[View], targets: list[Camera], *, near: float | None = None, far: float | None = None,
                  scene_range: tuple[float, float] | None = None, units: str | None = None,
                  frames: int = STRIP_FRAMES,
                  long_side: int = STRIP_LONG_SIDE, device: str = "cpu") -> Preview:
    """Camera layout, depth range and a strip of `frames` low-resolution classic renders.

    Args:
        views: the input views of the render (2 or 3).
        targets: the trajectory's cameras.
        near, far: explicit depth range (as `--near/--far`), else `scene_range`, else estimated.
        units: the scene's `Scene.units` (a dataset's units: its range, as a render would sweep).
        frames: strip length (0: no strip, no render).
        long_side: the strip frames' longer side in pixels.
    Raises:
        BadOptionError for an empty trajectory; the depth-range and view errors of a render.
    """
    import time

    from fadiv_cli.models import get_model
    from fadiv_cli.render import plan_depth, render_views

    if not targets:
        raise BadOptionError("the trajectory has no frames: give it at least 1")
    t0 = time.perf_counter()
    plan = plan_depth(views, None, near, far, scene_range, units)  # no model: the scene's own range, unscaled
    R0, c0 = preview_frame([v.camera for v in views])
    out = Preview(
        input_names=[str(v.name) for v in views],
        inputs=[to_frame(v.camera, R0, c0) for v in views],
        targets=[to_frame(c, R0, c0) for c in targets],
        near=plan.scene_near, far=plan.scene_far, depth_source=plan.source,
    )
    idx = strip_indices(len(targets), frames)
    if idx:
        small_views = []
        for v in views:
            cam = _small(v.camera, long_side)
            img = v.image()
            if (cam.width, cam.height) != (img.shape[2], img.shape[1]):
                img = torch.nn.functional.interpolate(img[None], size=(cam.height, cam.width), mode="bilinear",
                                                      antialias=True, align_corners=False)[0].clamp(0, 1)
            small_views.append(View(name=v.name, image_path=v.image_path, camera=cam, _image=img))
        # the strip is rendered at one size: the first target's, shrunk
        first = _small(targets[0], long_side)
        cams = [targets[i].scaled(first.width, first.height) for i in idx]
        images: dict[int, np.ndarray] = {}

        def keep(k, rgb, masks):
            images[idx[k]] = (rgb.permute(1, 2, 0).clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)

        render_views(small_views, cams, get_model("classic"), near=plan.scene_near, far=plan.scene_far,
                     on_frame=keep, device=device)
        out.strip = [(i, images[i]) for i in idx]
    out.seconds = time.perf_counter() - t0
    return out


def strip_from_files(files: list[tuple[int, Path]], long_side: int = STRIP_LONG_SIDE) -> list[tuple[int, np.ndarray]]:
    """A strip from frames already rendered: (frame index, image file) -> (index, (h, w, 3) uint8) shrunk;
    missing files are left out."""
    import cv2

    out = []
    for i, path in files:
        try:  # read by Python, decoded from memory: any file name works
            img = cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_COLOR)
        except (OSError, ValueError):
            img = None
        if img is None:
            continue
        h, w = img.shape[:2]
        s = min(1.0, long_side / max(h, w))
        if s < 1.0:
            img = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
        out.append((i, np.ascontiguousarray(img[..., ::-1])))
    return out


# ----------------------------------------------------------------------------- drawing

def _frustum(cam: Camera, depth: float) -> np.ndarray:
    """(5, 3): the camera centre and its image corners unprojected to `depth`, in world coordinates."""
    w, h = cam.width, cam.height
    px = torch.tensor([[-0.5, -0.5, 1.0], [w - 0.5, -0.5, 1.0], [w - 0.5, h - 0.5, 1.0], [-0.5, h - 0.5, 1.0]],
                      dtype=torch.float64)
    rays = (torch.linalg.inv(cam.K) @ px.T).T * depth  # (4, 3) camera coordinates at z = depth
    corners = (cam.R.T @ (rays - cam.t).T).T
    return torch.cat([cam.center[None], corners]).numpy()


# plot axes: (horizontal, vertical) = (index into p', sign)
_VIEWS = {"top": ((0, 1.0), (2, 1.0)), "side": ((2, 1.0), (1, -1.0))}


def _xy(points: np.ndarray, view: str) -> tuple[np.ndarray, np.ndarray]:
    (a, sa), (b, sb) = _VIEWS[view]
    return sa * points[..., a], sb * points[..., b]


IN_COLORS = ["#d62728", "#1f77b4", "#2ca02c", "#9467bd"]  # input cameras, in order


def draw_preview(p: Preview, title: str = ""):
    """The preview as a matplotlib Figure (Agg canvas): top-down and side plots over the strip."""
    require_matplotlib()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    centres_in = np.stack([c.center.numpy() for c in p.inputs])
    centres_t = np.stack([c.center.numpy() for c in p.targets])
    every = np.concatenate([centres_in, centres_t])
    span = float(np.max(every.max(0) - every.min(0)))
    base = float(np.linalg.norm(centres_in[1] - centres_in[0])) if len(centres_in) > 1 else 0.0
    scale = max(span, base, 1e-6)
    fdepth = 0.25 * scale  # frustum length in the plots

    fig = Figure(figsize=(13, 7.4), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(2, 1, height_ratios=[3.0, 1.25])
    # the whole depth range gets its own small plot when it reaches far beyond the cameras
    overview = p.far > float(every[:, 2].max()) + fdepth + 3 * scale
    top = gs[0].subgridspec(1, 3, width_ratios=[1.0, 1.0, 0.55]) if overview else gs[0].subgridspec(1, 2)
    axes = {"top": fig.add_subplot(top[0]), "side": fig.add_subplot(top[1])}
    if title:
        fig.suptitle(title, fontsize=12)
    cmap = _colormap()
    # the mean input camera's field of view, for the depth-range band
    ref = p.inputs[0]
    half = {"top": (ref.width / 2) / float(ref.K[0, 0]), "side": (ref.height / 2) / float(ref.K[1, 1])}
    for name, ax in axes.items():
        _draw_cameras(ax, p, name, half[name], centres_t, scale, fdepth, cmap)
    if overview:
        _depth_overview(fig.add_subplot(top[2]), p, half["top"], centres_in, centres_t, IN_COLORS, cmap)
    axes["top"].set_title("top-down (seen from above)", fontsize=10)
    axes["top"].set_xlabel("x: right of the mean input view (scene units)")
    axes["top"].set_ylabel("z: forward (scene units)")
    axes["side"].set_title("side (seen from the right)", fontsize=10)
    axes["side"].set_xlabel("z: forward (scene units)")
    axes["side"].set_ylabel("up (scene units)")
    _legend(fig, p, cmap)
    _draw_strip(fig, gs[1], p, cmap)
    return fig


def _draw_cameras(ax, p: Preview, name: str, a: float, centres_t: np.ndarray, scale: float, fdepth: float,
                  cmap) -> None:
    """One plot ("top" or "side"): depth band, trajectory, the strip's frusta, the input cameras.

    `a` is the tangent of the half field of view of the mean input camera in that plot's plane;
    centres_t (N, 3) are the trajectory's camera centres.
    """
    n = len(p.targets)
    strip = {i for i, _ in p.strip}
    _depth_band(ax, p, name, a, far_limit=p.near + 50 * scale + 10 * p.near)
    # trajectory: a line through the centres, coloured by frame index
    x, y = _xy(centres_t, name)
    ax.plot(x, y, "-", color="0.6", lw=1, zorder=1)
    ax.scatter(x, y, c=np.arange(n), cmap=cmap, s=14, zorder=3, vmin=0, vmax=max(n - 1, 1))
    _number_frames(ax, x, y, scale)
    for i in strip:  # the strip's frames: their frusta and a marker
        fr = _frustum(p.targets[i], 0.6 * fdepth)
        _draw_frustum(ax, fr, name, color=cmap(i / max(n - 1, 1)), lw=1.0)
        ax.plot(x[i], y[i], "o", ms=9, mfc="none", mec="#ff7f0e", mew=1.6, zorder=4)
    # input cameras: frusta, centres, names
    for k, cam in enumerate(p.inputs):
        color = IN_COLORS[k % len(IN_COLORS)]
        _draw_frustum(ax, _frustum(cam, fdepth), name, color=color, lw=2.0)
        cx, cy = _xy(cam.center.numpy(), name)
        ax.plot(cx, cy, "s", color=color, ms=8, zorder=5)
    # limits: the cameras and their frusta, and the depth range when it is not far beyond them
    pts = [_xy(_frustum(c, fdepth), name) for c in p.inputs] + [(x, y)]
    pts += [_xy(_frustum(p.targets[i], 0.6 * fdepth), name) for i in strip]
    xs = np.concatenate([np.ravel(q[0]) for q in pts])
    ys = np.concatenate([np.ravel(q[1]) for q in pts])
    reach = (ys if name == "top" else xs).max() + 3 * scale
    shown = [d for d in (p.near, p.far) if d <= reach]
    if shown:
        extra = np.array(shown)
        if name == "top":
            ys = np.concatenate([ys, extra])
            xs = np.concatenate([xs, a * extra, -a * extra])
        else:
            xs = np.concatenate([xs, extra])
            ys = np.concatenate([ys, a * extra, -a * extra])
    _set_equal_limits(ax, xs, ys, BOX_ASPECT)
    _name_inputs(ax, p, name, IN_COLORS)
    ax.grid(True, color="0.9", lw=0.6)
    ax.set_axisbelow(True)


def _legend(fig, p: Preview, cmap) -> None:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    n = len(p.targets)
    legend = [
        Line2D([], [], marker="s", color=IN_COLORS[0], lw=2, label="input cameras (frusta)"),
        Line2D([], [], marker="o", color="0.6", mfc=cmap(0.5), mec=cmap(0.5), lw=1,
               label=f"trajectory: frames 0 to {n - 1}, colour = frame"),
        Line2D([], [], marker="o", ls="none", mfc="none", mec="#ff7f0e", mew=1.6, ms=9, label="frames shown in the strip"),
        Patch(facecolor=BAND_FACE, edgecolor=BAND_EDGE, alpha=0.5,
              label=f"depth range [{p.near:.3g}, {p.far:.3g}] ({_short_source(p.depth_source)})"),
    ]
    fig.legend(handles=legend, loc="outside lower center", ncols=len(legend), fontsize=9, frameon=False)


def _draw_strip(fig, spec, p: Preview, cmap) -> None:
    """The strip of low-resolution frames in the grid cell `spec`, framed in their trajectory colour."""
    if not p.strip:
        return
    n = len(p.targets)
    bottom = spec.subgridspec(1, len(p.strip))
    for k, (i, img) in enumerate(p.strip):
        ax = fig.add_subplot(bottom[k])
        ax.imshow(img, interpolation="bilinear")
        ax.set_title(f"frame {i}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        for sp in ax.spines.values():
            sp.set_edgecolor(cmap(i / max(n - 1, 1)))
            sp.set_linewidth(2.5)


def _short_source(source: str) -> str:
    return "estimated" if source.startswith("estimated") else source


def _colormap():
    from matplotlib import colormaps

    return colormaps["viridis"]


def _draw_frustum(ax, fr: np.ndarray, view: str, color, lw: float) -> None:
    x, y = _xy(fr, view)
    for j in range(1, 5):
        ax.plot([x[0], x[j]], [y[0], y[j]], color=color, lw=lw * 0.7, alpha=0.9, zorder=2)
    ring = [1, 2, 3, 4, 1]
    ax.plot(x[ring], y[ring], color=color, lw=lw, zorder=2)


def _set_equal_limits(ax, xs: np.ndarray, ys: np.ndarray, box_aspect: float) -> None:
    """Limits around the points, padded, with one unit the same length on both axes of a box of
    height / width = box_aspect (so no later aspect adjustment moves them)."""
    ax.set_box_aspect(box_aspect)
    x0, x1, y0, y1 = float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())
    wx, wy = max(x1 - x0, 1e-6), max(y1 - y0, 1e-6)
    pad = 0.08 * max(wx, wy)
    wx, wy = wx + 2 * pad, wy + 2 * pad
    if wy / wx < box_aspect:
        wy = wx * box_aspect
    else:
        wx = wy / box_aspect
    mx, my = (x0 + x1) / 2, (y0 + y1) / 2
    ax.set_xlim(mx - wx / 2, mx + wx / 2)
    ax.set_ylim(my - wy / 2, my + wy / 2)


def _depth_band(ax, p: Preview, view: str, a: float, far_limit: float, zorder: float = 0) -> None:
    """The band [near, far] in front of the mean input pose, over view A's field of view (half-width a z)."""
    from matplotlib.patches import Polygon

    far = min(p.far, far_limit)
    band = np.array([[-a * p.near, p.near], [a * p.near, p.near], [a * far, far], [-a * far, far]])
    poly = band if view == "top" else band[:, ::-1] * np.array([1.0, -1.0])  # side: (z, -y), y within +-a z
    ax.add_patch(Polygon(poly, closed=True, facecolor=BAND_FACE, edgecolor=BAND_EDGE, alpha=0.35, lw=1, zorder=zorder))


def _depth_overview(ax, p: Preview, a: float, centres_in, centres_t, in_colors, cmap) -> None:
    """Top-down at the scale of the depth range: the band [near, far] and the cameras (equal axes)."""
    _depth_band(ax, p, "top", a, far_limit=p.far)
    x, y = _xy(centres_t, "top")
    ax.plot(x, y, "-", color=cmap(0.5), lw=2)
    for k, c in enumerate(centres_in):
        cx, cy = _xy(c, "top")
        ax.plot(cx, cy, "s", color=in_colors[k % len(in_colors)], ms=5)
    xs = np.concatenate([[-a * p.far, a * p.far, 0.0], x])
    ys = np.concatenate([[p.far, p.far, 0.0], y])
    _set_equal_limits(ax, xs, ys, 1.45)
    ax.annotate(f"near {p.near:.3g}", (0, p.near), textcoords="offset points", xytext=(0, -3), ha="center",
                va="top", fontsize=8, color="#996600")
    ax.annotate(f"far {p.far:.3g}", (0, p.far), textcoords="offset points", xytext=(0, 3), ha="center",
                va="bottom", fontsize=8, color="#996600")
    ax.set_title("whole depth range (top-down)", fontsize=10)
    ax.set_xlabel("x (scene units)")
    ax.set_ylabel("z: forward (scene units)")
    ax.grid(True, color="0.9", lw=0.6)
    ax.set_axisbelow(True)


def _name_inputs(ax, p: Preview, view: str, colors) -> None:
    """Each input camera's name centred below its marker, moved further down while it would overlap
    a name already placed (boxes estimated in axes fractions: about 0.012 per character, 0.045 high)."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    boxes: list[tuple[float, float, float, float]] = []
    for k, cam in enumerate(p.inputs):
        cx, cy = _xy(cam.center.numpy(), view)
        fx, fy = (cx - x0) / (x1 - x0), (cy - y0) / (y1 - y0)
        half_w, h = 0.006 * len(p.input_names[k]) + 0.01, 0.045
        # candidate offsets in axes fractions: below the marker, further below, then above
        options = [-0.05 - 0.045 * d for d in range(4)] + [0.05 + 0.045 * d for d in range(4)]
        free = [o for o in options if 0.02 < fy + o < 0.98
                and not any(abs(fx - bx) < half_w + bw and abs(fy + o - by) < h for bx, by, bw, _ in boxes)]
        off = free[0] if free else options[0]
        boxes.append((fx, fy + off, half_w, h))
        points = off / 0.045 * 13 + (-3.5 if off < 0 else 3.5)  # 13 points per step, about 0.045 of the axes
        ax.annotate(p.input_names[k], (cx, cy), textcoords="offset points", xytext=(0, points), fontsize=9,
                    color=colors[k % len(colors)], fontweight="bold", ha="center", va="center", zorder=6,
                    bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))


def _number_frames(ax, x: np.ndarray, y: np.ndarray, scale: float) -> None:
    """Frame numbers (about a dozen), each on the left of the direction of motion, so that a path
    that comes back (swing) has its outward numbers on one side and the return's on the other."""
    n = len(x)
    every = max(1, int(math.ceil(n / 12)))
    placed: list[tuple[float, float, float, float]] = []
    for i in range(n):
        if i % every and i != n - 1:
            continue
        j0, j1 = max(i - 1, 0), min(i + 1, n - 1)
        dx, dy = x[j1] - x[j0], y[j1] - y[j0]
        norm = math.hypot(dx, dy)
        ox, oy = (-dy / norm, dx / norm) if norm > 1e-9 * scale else (0.7, 0.7)
        # a frame at the place (and on the side) of one already numbered is left out: it would overprint it
        if any(math.hypot(x[i] - px, y[i] - py) < 0.02 * scale and ox * qx + oy * qy > 0 for px, py, qx, qy in placed):
            continue
        placed.append((x[i], y[i], ox, oy))
        ax.annotate(str(i), (x[i], y[i]), textcoords="offset points", xytext=(9 * ox, 9 * oy), fontsize=7,
                    color="0.2", ha="center", va="center", zorder=6)


def write_preview(path: Path, preview: Preview, title: str = "") -> Path:
    """Draw the preview and save it to `path` (.png, .jpg, .svg or .pdf) via a temporary name."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in FIGURE_FORMATS:
        raise OutputError(f"preview {path} has unsupported extension {ext or '(none)'!r}: use .png "
                          "(or .jpg, .svg, .pdf)")
    if not path.parent.is_dir():
        raise OutputError(f"output folder {path.parent} does not exist: create it first")
    fig = draw_preview(preview, title)
    from fadiv_cli.atomic import atomic_write

    with atomic_write(path, what="preview") as tmp:
        fig.savefig(tmp, format=ext.lstrip(".").replace("jpg", "jpeg"))
    return path


def matplotlib_ok() -> bool:
    """Whether matplotlib can be imported (an optional figure is left out without it)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def preview_title(scene, trajectory, traj, views) -> str:
    """The figure's title: scene, trajectory (kind, frames, fps) and the input views."""
    return (f"{scene}  |  trajectory {trajectory} ({traj.kind}, {len(traj.cameras)} frames at {traj.fps:g} fps)  |  "
            f"views {', '.join(str(v.name) for v in views)}")


def preview_path(out, kind: str) -> Path:
    """Where `render --preview` puts the figure: OUT_preview.png beside a video, DIR_preview.png beside a folder."""
    out = Path(out)
    return out.with_name(f"{out.stem}_preview.png") if kind == "video" else out.parent / f"{out.name}_preview.png"


def write_job_preview(job, path, *, strip_files=None, strip_frames: int = STRIP_FRAMES) -> Preview:
    """The preview of a render job (`fadiv_cli.render_job.RenderJob`) written to `path`; returns the Preview.

    With `strip_files` ((frame index, file) of frames already rendered) the strip shows those frames
    and nothing is rendered; otherwise `strip_frames` frames are rendered small with the classic renderer.
    """
    near, far = job.depth_range if job.depth_range is not None else (None, None)
    pv = build_preview(job.views, job.targets, near=near, far=far, scene_range=job.scene.depth_range,
                       units=job.scene.units, frames=0 if strip_files is not None else strip_frames)
    if strip_files is not None:
        pv.strip = strip_from_files(strip_files)
    write_preview(Path(path), pv, title=preview_title(job.scene_arg, job.trajectory_arg, job.trajectory, job.views))
    return pv
