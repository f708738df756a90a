"""Camera trajectories: input views in, target cameras out (fadiv convention, `fadiv_cli.geometry`).

A trajectory is given by a built-in name or a file (`load_trajectory`):

- `interpolate`: from view A to view B (and on to C with three inputs), camera centres on straight
  lines, rotations by SLERP, K linear; the first frame is view A's camera exactly, the last the last
  view's. Frames are evenly spaced along the path.
- `extrapolate`: along the baseline A -> B for `range: [s0, s1]` in baseline units (0 = A,
  1 = B), evenly spaced; rotation along the same geodesic (SLERP extended beyond [0, 1]); K
  interpolated on [0, 1] and held beyond.
- `swing`: the same line, from s0 to s1 and back with a cosine ease; a seamless loop.
- `spiral`: around the mean input pose (mean centre, chordal mean rotation): `radius` in
  baseline units ([rx, ry] in the image plane, optional rz along the viewing axis, one period per
  path), `turns` loops, every camera looking at the point `focus` (world units) in front of the mean
  pose. A closed loop: the last frame does not repeat the first.
- `poses`: an explicit list `{"kind": "poses", "poses": [{"K", "R", "t", "width", "height"}]}`
  in the fadiv convention; K and size default to view A's (a size without K scales view A's K).
- a nerfstudio `camera_path.json` (`camera_path[i].camera_to_world`, a row-major 4x4 OpenGL
  camera-to-world, a uniform scale in it divided out; `fov`, vertical, in degrees; `render_width`,
  `render_height`; `seconds`, `fps`), with the run's `dataparser_transforms.json` undone (nerfstudio's
  viewer works in the dataparser's normalised frame): the file given, else one found where
  nerfstudio puts it (`fadiv_cli.scenes.nerfstudio.find_dataparser_transforms`); that file maps the
  dataset's source world, so over a transforms.json scene its `applied_transform` and `applied_scale`
  are undone too (`_in_scene_world`). Timing as ns-render: one frame per path camera, fps = frames /
  seconds (else the file's fps), kept by -n. One fov per camera: fx != fy inputs are warned.
- a RealEstate10k camera `.txt` (see `fadiv_cli.scenes.realestate`), its intrinsics taken at view
  A's size with square pixels, fps from the timestamps.

A bare name that is no kind and no file names a trajectory file shipped in the package
(`fadiv_cli/trajectories_data/NAME.yaml`, e.g. `demo`; `builtin_trajectory_files`), so names work
outside the repository and from a wheel.

Options in files: `frames` (number of frames), `fps` (video rate). `load_trajectory(frames=N)`
overrides the file's count; for explicit lists it keeps N evenly spaced poses.
Baseline unit b = |C_B - C_A| for A, B the first two views.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import torch

from fadiv_cli.errors import TrajectoryError
from fadiv_cli.geometry import Camera
from fadiv_cli.geometry.rotations import look_at, mean_rotation, slerp
from fadiv_cli.scenes.validate import check_baseline
from fadiv_cli.textio import shorten

BUILTIN_KINDS = ("interpolate", "extrapolate", "spiral", "swing")
KINDS = BUILTIN_KINDS + ("poses",)
DEFAULT_FPS = 30.0
MAX_FRAMES = 100_000

COMMON_KEYS = {"kind", "frames", "fps", "name", "description"}
KIND_KEYS = {
    "interpolate": set(),
    "extrapolate": {"range"},
    "swing": {"range"},
    "spiral": {"radius", "turns", "focus"},
    "poses": {"poses"},
}
DEFAULTS = {
    "interpolate": {"frames": 60},
    "extrapolate": {"frames": 60, "range": [-0.5, 1.5]},
    "swing": {"frames": 90, "range": [0.0, 1.0]},
    "spiral": {"frames": 90, "radius": 0.5, "turns": 2.0, "focus": None},
}


@dataclass
class Trajectory:
    """Target cameras to render.

    Attributes:
        cameras: one Camera per frame, in order.
        fps: frame rate for video output.
        kind: interpolate, extrapolate, swing, spiral, poses, nerfstudio or realestate10k.
        warnings: what the file asked that was adapted (a scale divided out, intrinsics fitted).
    """

    cameras: list[Camera]
    fps: float
    kind: str
    warnings: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------- paths

MAX_BASELINES = 1e6  # the farthest a path may go from the inputs, in baselines (range, radius, focus)


def pose_along(A: Camera, B: Camera, s: float) -> Camera:
    """The camera at s along A -> B: centre A + s (B - A), rotation by SLERP and K linear in s,
    both extended beyond [0, 1] (focal lengths kept at least half the inputs'); exactly A at s = 0
    and B at s = 1. A K that stopped changing at an input would make the image motion jump where
    the path crosses it (rectified pairs differ in their principal point)."""
    if s == 0:
        return A
    if s == 1:
        return B
    C = A.center + s * (B.center - A.center)
    R = slerp(A.R, B.R, s)
    if (A.width, A.height) == (B.width, B.height):
        K = (1 - s) * A.K + s * B.K
        for i in (0, 1):
            K[i, i] = max(float(K[i, i]), 0.5 * min(float(A.K[i, i]), float(B.K[i, i])))
        K[2] = A.K[2]  # the projective row stays (0, 0, 1): (1 - s) + s is not 1 in floats for a large s
    else:
        K = A.K
    return Camera(K=K, R=R, t=-R @ C, width=A.width, height=A.height)


def baseline(views) -> float:
    """The baseline unit b = |C_B - C_A| of the first two views (checked non-zero by `load_trajectory`)."""
    return float((views[1].camera.center - views[0].camera.center).norm())


def interpolate(views, frames: int) -> list[Camera]:
    """Frames evenly spaced along the polyline of the input centres (first = view 0, last = last view)."""
    cams = [v.camera for v in views]
    seg = [float((cams[i + 1].center - cams[i].center).norm()) for i in range(len(cams) - 1)]
    total = sum(seg)  # > 0: the first two views are apart
    if frames == 1:
        return [cams[0]]
    out = []
    for k in range(frames):
        if k == frames - 1:
            out.append(cams[-1])
            continue
        d = total * k / (frames - 1)
        i = 0
        while i < len(seg) - 1 and d > seg[i]:
            d -= seg[i]
            i += 1
        out.append(pose_along(cams[i], cams[i + 1], d / seg[i] if seg[i] > 0 else 0.0))
    return out


def extrapolate(views, frames: int, s0: float, s1: float) -> list[Camera]:
    """Frames at s = linspace(s0, s1, frames) along A -> B (baseline units)."""
    A, B = views[0].camera, views[1].camera
    if frames == 1:
        return [pose_along(A, B, s0)]
    return [pose_along(A, B, s0 + (s1 - s0) * k / (frames - 1)) for k in range(frames)]


def swing(views, frames: int, s0: float, s1: float) -> list[Camera]:
    """s0 -> s1 -> s0 with a cosine ease, a loop of `frames` frames (the last does not repeat the first)."""
    A, B = views[0].camera, views[1].camera
    return [pose_along(A, B, s0 + (s1 - s0) * (1 - math.cos(2 * math.pi * k / frames)) / 2) for k in range(frames)]


def spiral(views, frames: int, radius, turns: float, focus: float) -> list[Camera]:
    """A loop around the mean input pose, every camera looking at the focus point.

    Centre k: c + b (rx cos a x + ry sin a y + rz sin(a / turns) z), a = 2 pi turns k / frames, with
    (x, y, z) the mean pose's axes in world coordinates and b the baseline.
    """
    b = baseline(views)
    cams = [v.camera for v in views]
    C = torch.stack([c.center for c in cams]).mean(0)
    Rm = mean_rotation([c.R for c in cams])
    x, y, z = Rm[0], Rm[1], Rm[2]
    rx, ry, rz = radius
    target = C + focus * z
    out = []
    A = cams[0]
    for k in range(frames):
        a = 2 * math.pi * turns * k / frames
        c = C + b * (rx * math.cos(a) * x + ry * math.sin(a) * y + rz * math.sin(a / turns) * z)
        try:
            R, t = look_at(c, target, y)
        except ValueError as e:
            raise TrajectoryError(f"spiral: {e}: move the focus point") from None
        out.append(Camera(K=A.K, R=R, t=t, width=A.width, height=A.height))
    return out


# ----------------------------------------------------------------------------- files

def _number(value, what: str, where: str, positive=False, integer=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    try:
        ok = ok and math.isfinite(value)
    except OverflowError:  # an integer beyond any float
        raise TrajectoryError(f"{where}: {what} is far too large, got {shorten(value)}") from None
    if ok and integer:
        ok = float(value).is_integer()
    if ok and positive:
        ok = value > 0
    if not ok:
        kind = "a positive " if positive else "a "
        kind += "whole number" if integer else "number"
        raise TrajectoryError(f"{where}: {what} must be {kind}, got {shorten(value)}")
    return int(value) if integer else float(value)


def _frames(value, where: str) -> int:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value == 0:
        raise TrajectoryError(f"{where} has 0 frames: give at least 1 (frames: N in the file, or -n/--num-frames)")
    n = _number(value, "frames", where, positive=True, integer=True)
    if n > MAX_FRAMES:
        raise TrajectoryError(f"{where}: {n} frames is more than fadiv renders in one run ({MAX_FRAMES}, "
                              f"{MAX_FRAMES / 30 / 60:.0f} minutes at 30 fps): render it in parts")
    return n


def read_trajectory_file(path: Path):
    """Parse a YAML or JSON trajectory file; TrajectoryError for an empty or malformed file."""
    from fadiv_cli.textio import parse_json, parse_yaml, read_text

    text = read_text(path, "trajectory file", TrajectoryError, expect="a YAML or JSON file")
    if not text.strip():
        raise TrajectoryError(f"trajectory file {path} is empty: give at least `kind: interpolate`")
    if path.suffix.lower() == ".json":
        return parse_json(text, path, "trajectory file", TrajectoryError)
    return parse_yaml(text, path, "trajectory file", TrajectoryError)


def builtin_trajectory_files() -> dict[str, Path]:
    """The trajectory files shipped in the package, by name (file stem): {"demo": Path, ...}."""
    from importlib.resources import files

    folder = files("fadiv_cli") / "trajectories_data"
    if not folder.is_dir():
        return {}
    return {p.name.rsplit(".", 1)[0]: Path(str(p)) for p in sorted(folder.iterdir(), key=lambda p: p.name)
            if p.name.endswith((".yaml", ".yml", ".json"))}


def load_trajectory(spec: str, views, frames: int | None = None, *, fps: float | None = None,
                    depth_range: tuple[float, float] | None = None, dataparser_transforms: Path | None = None,
                    scene_source: Path | None = None) -> Trajectory:
    """Target cameras from a built-in name or a trajectory file.

    Args:
        spec: `interpolate`, `extrapolate`, `spiral`, `swing`, the name of a shipped trajectory file
            (`demo`, ...), or a path to a YAML/JSON trajectory file, a nerfstudio camera_path.json or
            a RealEstate10k .txt.
        views: the input views (first two define the baseline); their cameras set K and size.
        frames: number of frames, overriding the file (None: the file's or the kind's default).
        fps: frame rate, overriding the file.
        depth_range: the scene's (near, far); the default spiral focus is their harmonic mean
            (the middle plane in disparity). Without it the focus is 10 baselines.
        dataparser_transforms: for a nerfstudio camera path, the run's dataparser_transforms.json
            (default: looked for, see the module docstring; `scene_source` is the scene's file or folder).
    Raises:
        TrajectoryError for a missing or malformed file, an unknown kind or key, or 0 frames.
    """
    views = list(views)
    if not views:
        raise TrajectoryError("a trajectory needs at least one input view")
    if frames is not None:
        frames = _frames(frames, f"trajectory {spec}")
    if fps is not None:
        fps = _number(fps, "fps", f"trajectory {spec}", positive=True)
    spec = str(spec)
    if dataparser_transforms is not None and not spec.lower().endswith(".json"):
        _not_a_camera_path(f"trajectory {spec}")
    if spec in BUILTIN_KINDS:
        return _from_params({"kind": spec}, views, frames, fps, depth_range, f"trajectory {spec}")
    path = Path(spec)
    if not path.exists() and spec in builtin_trajectory_files():
        path = builtin_trajectory_files()[spec]
    if not path.is_file():
        if path.exists():
            raise TrajectoryError(f"trajectory {path} is a folder: give a trajectory file or a built-in name "
                                  f"({', '.join(BUILTIN_KINDS)})")
        if path.suffix or "/" in spec or "\\" in spec:
            raise TrajectoryError(f"trajectory file {path} does not exist: check the path, or use a built-in name "
                                  f"({', '.join(BUILTIN_KINDS)})")
        raise TrajectoryError(f"unknown trajectory {spec!r}: give a trajectory file (YAML/JSON, nerfstudio "
                              f"camera_path.json, RealEstate10k .txt) or a built-in name ({', '.join(BUILTIN_KINDS)})")
    where = f"trajectory file {path}"
    if path.suffix.lower() == ".txt":
        return _from_realestate(path, views, frames, fps)
    if path.suffix.lower() not in (".yaml", ".yml", ".json"):
        raise TrajectoryError(f"{where}: unknown file type {path.suffix!r}: give a .yaml, .json or RealEstate10k .txt file")
    data = read_trajectory_file(path)
    if isinstance(data, dict) and "camera_path" in data:
        return _from_nerfstudio(path, data, views, frames, fps, dataparser_transforms, scene_source)
    if dataparser_transforms is not None:
        _not_a_camera_path(where)
    if not isinstance(data, dict):
        raise TrajectoryError(f"{where} must hold a mapping with a 'kind' (one of {', '.join(KINDS)})")
    return _from_params(data, views, frames, fps, depth_range, where)


def _not_a_camera_path(what: str):
    from fadiv_cli.errors import BadOptionError

    raise BadOptionError(f"--dataparser-transforms applies to nerfstudio camera paths, not to {what}")


def _from_params(data: dict, views, frames, fps, depth_range, where: str) -> Trajectory:
    kind = data.get("kind")
    if kind is None:
        raise TrajectoryError(f"{where} has no 'kind': give one of {', '.join(KINDS)}")
    if kind not in KINDS:
        raise TrajectoryError(f"{where}: unknown kind {shorten(kind, 60)}: the known kinds are {', '.join(KINDS)}")
    allowed = COMMON_KEYS | KIND_KEYS[kind]
    extra = sorted(set(data) - allowed)
    if extra:
        raise TrajectoryError(f"{where}: unknown key {shorten(extra[0], 60)} for kind {kind}: the known keys are "
                              f"{', '.join(sorted(allowed))}")
    p = dict(DEFAULTS.get(kind, {}))
    p.update(data)
    if fps is None:
        fps = _number(p["fps"], "fps", where, positive=True) if p.get("fps") is not None else DEFAULT_FPS
    if kind == "poses":
        cams = _explicit_poses(p.get("poses"), views, where)
        return Trajectory(_subsample(cams, frames, where), fps, kind)
    n = frames if frames is not None else _frames(p["frames"], where)
    if len(views) < 2:
        raise TrajectoryError(f"{where}: {kind} needs at least two input views")
    check_baseline(views[:2], where, error=TrajectoryError)
    if kind == "interpolate":
        cams = interpolate(views, n)
    elif kind in ("extrapolate", "swing"):
        rng = p["range"]
        if not isinstance(rng, (list, tuple)) or len(rng) != 2:
            raise TrajectoryError(f"{where}: range must be [s0, s1] in baseline units (0 = view A, 1 = view B)")
        s0, s1 = (_number(v, "range", where) for v in rng)
        if max(abs(s0), abs(s1)) > MAX_BASELINES:
            raise TrajectoryError(f"{where}: range [{s0:g}, {s1:g}] goes {max(abs(s0), abs(s1)):.3g} baselines from "
                                  f"view A, where nothing of the inputs can be seen: give values within "
                                  f"+-{MAX_BASELINES:g} baselines (0 = view A, 1 = view B)")
        cams = (extrapolate if kind == "extrapolate" else swing)(views, n, s0, s1)
    else:  # spiral
        r = p["radius"]
        r = [r] if isinstance(r, (int, float)) and not isinstance(r, bool) else r
        if not isinstance(r, (list, tuple)) or not 1 <= len(r) <= 3:
            raise TrajectoryError(f"{where}: radius must be a number or [rx, ry] / [rx, ry, rz] in baseline units")
        r = [_number(v, "radius", where) for v in r]
        if max(abs(v) for v in r) > MAX_BASELINES:
            raise TrajectoryError(f"{where}: radius {max(abs(v) for v in r):.3g} baselines is beyond any view of the "
                                  f"inputs: give a radius within {MAX_BASELINES:g} baselines")
        radius = (r[0], r[0], 0.0) if len(r) == 1 else (r[0], r[1], r[2] if len(r) == 3 else 0.0)
        turns = _number(p["turns"], "turns", where, positive=True)
        if p["focus"] is not None:
            focus = _number(p["focus"], "focus", where, positive=True)
            b = baseline(views)
            if not (0.1 * b <= focus <= MAX_BASELINES * b):
                raise TrajectoryError(f"{where}: focus {focus:g} is {focus / b:.3g} baselines in front of the cameras "
                                      f"(the inputs are {b:g} apart): give a focus between 0.1 and 1e6 baselines, "
                                      "e.g. the depth of the main subject")
        elif depth_range is not None:
            focus = 2.0 / (1.0 / depth_range[0] + 1.0 / depth_range[1])
        else:
            focus = 10.0 * baseline(views)
        cams = spiral(views, n, radius, turns, focus)
    return Trajectory(cams, fps, kind)


def _subsample(cams: list[Camera], frames: int | None, where: str) -> list[Camera]:
    """Keep `frames` evenly spaced cameras of an explicit list (all when frames is None)."""
    if frames is None or frames == len(cams):
        return cams
    if frames > len(cams):
        raise TrajectoryError(f"{where} holds {len(cams)} poses, fewer than the {frames} frames asked: "
                              "ask for fewer frames or add poses")
    if frames == 1:
        return [cams[0]]
    idx = [round(k * (len(cams) - 1) / (frames - 1)) for k in range(frames)]
    return [cams[i] for i in idx]


def _explicit_poses(poses, views, where: str) -> list[Camera]:
    from fadiv_cli.scenes.scene_json import as_tensor
    from fadiv_cli.scenes.validate import check_camera
    from fadiv_cli.errors import SceneError

    if not isinstance(poses, list):
        raise TrajectoryError(f"{where}: 'poses' must be a list of {{K, R, t, width, height}}")
    if not poses:
        raise TrajectoryError(f"{where} has 0 frames: 'poses' is empty; give at least one pose")
    A = views[0].camera
    out = []
    for i, p in enumerate(poses):
        w = f"{where}, pose {i}"
        if not isinstance(p, dict):
            raise TrajectoryError(f"{w}: each pose must be a mapping with R and t (K, width, height optional)")
        extra = sorted(set(p) - {"K", "R", "t", "width", "height"})
        if extra:
            raise TrajectoryError(f"{w}: unknown key {shorten(extra[0], 60)}: the known keys are K, R, t, width, height")
        for key in ("R", "t"):
            if key not in p:
                raise TrajectoryError(f"{w} has no {key!r}: every pose needs R and t (world-to-camera)")
        try:
            R = as_tensor(p["R"], (3, 3), w, "R")
            t = as_tensor(p["t"], (3,), w, "t")
            K = as_tensor(p["K"], (3, 3), w, "K") if "K" in p else None
        except SceneError as e:
            raise TrajectoryError(str(e)) from None
        if ("width" in p) != ("height" in p):
            raise TrajectoryError(f"{w}: give both width and height, or neither")
        if "width" in p:
            W = _number(p["width"], "width", w, positive=True, integer=True)
            H = _number(p["height"], "height", w, positive=True, integer=True)
        else:
            W, H = A.width, A.height
        if K is None:
            K = A.K if (W, H) == (A.width, A.height) else A.scaled(W, H).K
        out.append(check_camera(Camera(K=K, R=R, t=t, width=W, height=H), w, error=TrajectoryError))
    return out


def _from_nerfstudio(path: Path, data: dict, views, frames, fps, dp=None, scene_source=None) -> Trajectory:
    from fadiv_cli.scenes.nerfstudio import find_dataparser_transforms, read_dataparser_transforms

    where = f"camera path {path}"
    if data.get("camera_type", "perspective") != "perspective":
        raise TrajectoryError(f"{where}: camera_type {shorten(data['camera_type'], 60)} is not supported: use a perspective camera path")
    path_list = data["camera_path"]
    if not isinstance(path_list, list):
        raise TrajectoryError(f"{where}: camera_path must be a list of cameras")
    if not path_list:
        raise TrajectoryError(f"{where} has 0 frames: camera_path is empty")
    A = views[0].camera
    H = data.get("render_height", A.height)
    H = _number(H, "render_height", where, positive=True, integer=True)
    if "render_width" in data:
        W = _number(data["render_width"], "render_width", where, positive=True, integer=True)
    else:
        aspect = path_list[0].get("aspect", A.width / A.height) if isinstance(path_list[0], dict) else None
        W = max(1, round(H * _number(aspect, "aspect", where, positive=True)))
    T, scale, warnings = None, 1.0, []
    if dp is not None and not Path(dp).is_file():
        raise TrajectoryError(f"dataparser transforms {dp} does not exist: give the dataparser_transforms.json "
                              "that ns-train wrote beside its config.yml")
    dp = Path(dp) if dp is not None else find_dataparser_transforms(path, scene_source, error=TrajectoryError)
    if dp is not None:
        T, scale = read_dataparser_transforms(dp, error=TrajectoryError)
        T, scale = _in_scene_world(T, scale, scene_source)
        if dp.parent != path.parent:
            warnings.append(f"{where}: in nerfstudio's viewer frame, undone with {dp} (scale {scale:.4g})")
    fx, fy = float(A.K[0, 0]), float(A.K[1, 1])
    if abs(fx / fy - 1.0) > 0.01:
        warnings.append(f"{where}: a nerfstudio path gives one field of view per camera (square pixels), but the "
                        f"input cameras have fx {fx:.1f} != fy {fy:.1f} px: each frame's pixels are {fx / fy:.3f} "
                        "times as wide as the inputs' (as ns-render draws them), so even a path camera at an "
                        "input's pose does not give that input's view")
    cams = [_nerfstudio_camera(c, i, where, W, H, T, scale, warnings) for i, c in enumerate(path_list)]
    if fps is None:  # as ns-render: every path camera is a frame, shown over `seconds`
        if data.get("seconds"):
            fps = len(cams) / _number(data["seconds"], "seconds", where, positive=True)
        elif data.get("fps") is not None:
            fps = _number(data["fps"], "fps", where, positive=True)
        else:
            fps = DEFAULT_FPS
    return Trajectory(_subsample(cams, frames, where), fps, "nerfstudio", warnings)


def _in_scene_world(T, scale: float, scene_source):
    """A run's dataparser transform (T (3, 4), scale), which nerfstudio writes for the source world
    (T = T_orient @ applied_transform, scale = scale_factor * applied_scale), as it maps a
    transforms.json scene's own world to the viewer: T_orient = T @ applied_transform^-1 and
    scale_factor = scale / applied_scale (`fadiv_cli.scenes.nerfstudio.applied_transform`)."""
    import numpy as np

    from fadiv_cli.errors import SceneError
    from fadiv_cli.scenes.nerfstudio import applied_transform, is_nerfstudio
    from fadiv_cli.scenes.scene_json import read_json

    src = Path(scene_source) if scene_source is not None else None
    if src is None or src.suffix.lower() != ".json" or not src.is_file():
        return T, scale
    try:
        data = read_json(src)
        if not is_nerfstudio(data):
            return T, scale
        A, applied_scale = applied_transform(src, data)
    except SceneError as e:
        raise TrajectoryError(str(e)) from None
    if A is not None:
        T4, A4 = np.eye(4), np.eye(4)
        T4[:3], A4[:3] = T, A
        T = (T4 @ np.linalg.inv(A4))[:3]
    return T, scale / applied_scale


def _nerfstudio_camera(c, i: int, where: str, W: int, H: int, T, scale: float, warnings: list[str]) -> Camera:
    """Camera i of the nerfstudio camera path `where`, taken out of the dataparser frame (T (3, 4),
    scale) when T is given; a uniform scale in its matrix is divided out, with one warning per path."""
    import numpy as np

    from fadiv_cli.scenes.nerfstudio import SCALE_TOLERANCE, opengl_c2w_to_opencv, read_c2w, remove_scale
    from fadiv_cli.scenes.validate import check_camera

    w = f"{where}, camera {i}"
    if not isinstance(c, dict) or "camera_to_world" not in c or "fov" not in c:
        raise TrajectoryError(f"{w}: each camera needs camera_to_world (4x4) and fov (vertical, degrees)")
    c2w = read_c2w(c["camera_to_world"], w, error=TrajectoryError)  # (3, 4) OpenGL camera-to-world
    c2w, s = remove_scale(c2w, w, error=TrajectoryError)
    if abs(s - 1.0) > SCALE_TOLERANCE and not any("uniform scale" in x for x in warnings):
        warnings.append(f"{where}: camera_to_world matrices carry a uniform scale ({s:.4g} at camera {i}): "
                        "their rotation is used with the scale divided out")
    if T is not None:
        # viewer frame = scale * (T @ world): undo it
        Rt, tt = T[:, :3], T[:, 3]
        c2w = np.concatenate([Rt.T @ c2w[:, :3], (Rt.T @ (c2w[:, 3] / scale - tt))[:, None]], axis=1)
    fov = _number(c["fov"], "fov", w, positive=True)
    if fov >= 180:
        raise TrajectoryError(f"{w}: fov {fov:g} must be below 180 degrees")
    f = H / 2 / math.tan(math.radians(fov) / 2)
    R, t = opengl_c2w_to_opencv(c2w)
    K = [[f, 0.0, W / 2 - 0.5], [0.0, f, H / 2 - 0.5], [0.0, 0.0, 1.0]]  # nerfstudio: cx = W / 2, origin (0.5, 0.5)
    return check_camera(Camera.from_lists(K, R, t, W, H), w, error=TrajectoryError)


def _from_realestate(path: Path, views, frames, fps) -> Trajectory:
    from fadiv_cli.scenes.realestate import read_realestate
    from fadiv_cli.scenes.validate import check_camera

    from fadiv_cli.scenes.realestate import square_pixel_fit

    _, entries = read_realestate(path, error=TrajectoryError)
    A = views[0].camera
    square, note = square_pixel_fit(entries, A.width, A.height, f"camera file {path}")
    cams = [check_camera(e.camera(A.width, A.height, square=square), f"camera file {path}, line {e.lineno}",
                         error=TrajectoryError) for e in entries]
    if fps is None:
        ts = sorted(float(e.timestamp) for e in entries)
        steps = sorted(b - a for a, b in zip(ts, ts[1:]) if b > a)
        fps = 1e6 / steps[len(steps) // 2] if steps else DEFAULT_FPS
    return Trajectory(_subsample(cams, frames, f"camera file {path}"), fps, "realestate10k", [note] if note else [])
