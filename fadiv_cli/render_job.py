"""A render job: one scene, one trajectory, one output, as `fadiv render` and `fadiv batch` run it.

`prepare_render_job` checks everything that can be checked before a model is loaded (output,
scene, views, trajectory, that the trajectory's cameras see the inputs, frames already on disk)
and returns a `RenderJob`; `run_render_job`
renders it with a renderer into its writers: batch size choice, resume (frames already complete
are skipped), and on Ctrl-C or a failure every finished frame kept (a video is finalised
shorter). Nothing here prints: progress goes to `on_progress`, the note on a stopped render to
`on_stop`, and the result comes back as a `RenderSummary`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from fadiv_cli.depth_range import DepthRange
from fadiv_cli.errors import BadOptionError, OutputError, Terminated
from fadiv_cli.geometry import Camera
from fadiv_cli.models.renderer import Renderer
from fadiv_cli.scenes.base import Scene, View
from fadiv_cli.trajectories import Trajectory

ProgressCallback = Callable[[int, float], None]  # (frames done so far, frames per second)


@dataclass(frozen=True)
class InputOptions:
    """What a render reads and how: the options `prepare_inputs` and `prepare_render_job` share.

    Attributes:
        scene: a scene folder or pose file, or "skimage:NAME".
        trajectory: a trajectory file or built-in name.
        views: "A,B[,C]" by name or index; None: the scene's `inputs`, else a set chosen to fit the
            trajectory (`fadiv_cli.scenes.choose`), else the first views.
        frames_dir: frames of a RealEstate10k sequence; num_frames: overrides the trajectory's.
        scale: resize inputs and output by this factor.
        view_count: how many views to choose when `views` is None.
        depth_range: --near/--far (`DepthRange.from_options`): the planes' range, else None (the
            scene's own or estimated); the visibility check uses it too.
        dataparser: a nerfstudio run's dataparser_transforms.json for its camera paths.
        undistort, background: as `fadiv_cli.scenes.load_scene` takes them.
    """

    scene: str | Path
    trajectory: str = "interpolate"
    views: str | None = None
    frames_dir: str | Path | None = None
    num_frames: int | None = None
    scale: float = 1.0
    view_count: int | None = None
    depth_range: DepthRange | None = None
    dataparser: str | Path | None = None
    undistort: bool = True
    background: tuple[float, float, float] | None = None


@dataclass
class RenderJob:
    """Everything a render needs but the model, checked.

    Attributes:
        scene: the loaded scene; views: the chosen input views (scaled, images decoded).
        trajectory: the loaded trajectory; targets: its cameras at the render size.
        kind: "video" or "frames"; out: the video file or the frames folder.
        fps: video frame rate; frame_format: "png" or "jpg" (frames output).
        masks_dir: folder for per-plane soft masks, or None; mask_video: also a tiled mask video.
        depth_dir: folder for per-frame depth (`fadiv_cli.depth_export`), or None; depth_video: also
            a colour-mapped depth video.
        skip: frame indices already complete on disk (with resume).
        scene_arg, trajectory_arg: what the user passed (for the summary).
        warnings: what the scene and trajectory could not honour exactly, one sentence each.
        notes: how the input views were chosen when none were named (empty otherwise).
        jpeg_quality: quality of jpg frames.
        output_notes: what was found at the output and done about it (a dead run's lock or
            temporaries removed, damaged frames rendered again, old frames an --overwrite removes,
            odd sizes a video pads).
        settings: every option that changes the pixels (recorded beside a frames folder).
        overwrite: replace what is at the output; locks: the `fadiv_cli.jobstate.OutputLock`s of the
            output and of the masks and depth folders.
        scale: the --scale the inputs and output were resized by.
        cameras: where every frame's camera was written (`fadiv_cli.frame_cameras`), or None.
        depth_range: the planes' range given as --near/--far, or None.
    """

    scene: Scene
    views: list[View]
    trajectory: Trajectory
    targets: list[Camera]
    kind: str
    out: Path
    fps: float
    frame_format: str = "png"
    masks_dir: Path | None = None
    mask_video: bool = False
    skip: set[int] = field(default_factory=set)
    scene_arg: str = ""
    trajectory_arg: str = ""
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    jpeg_quality: int = 95
    output_notes: list[str] = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    overwrite: bool = False
    locks: list = field(default_factory=list)
    depth_dir: Path | None = None
    depth_video: bool = False
    scale: float = 1.0
    cameras: str | None = None
    depth_range: DepthRange | None = None

    def release(self) -> None:
        """Give up the output's locks (`run_render_job` does it when it ends)."""
        for lock in self.locks:
            lock.release()

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames."""
        return self.targets[0].width, self.targets[0].height

    @property
    def written_size(self) -> tuple[int, int]:
        """(width, height) of the files written: a video's is even (H.264 pads by one edge pixel)."""
        w, h = self.size
        return (w + w % 2, h + h % 2) if self.kind == "video" else (w, h)

    @property
    def mask_video_path(self) -> Path:
        return mask_video_path(self.out)

    @property
    def depth_video_path(self) -> Path:
        return depth_video_path(self.out)


def mask_video_path(out: Path) -> Path:
    """OUT_masks.mp4 beside OUT.mp4."""
    out = Path(out)
    return out.with_name(f"{out.stem}_masks{out.suffix}")


def depth_video_path(out: Path) -> Path:
    """OUT_depth.mp4 beside OUT.mp4."""
    out = Path(out)
    return out.with_name(f"{out.stem}_depth{out.suffix}")


@dataclass
class RenderSummary:
    """What a finished render did (`to_dict()`: the `fadiv render --json` object).

    `width`, `height`: the rendered frames; `written_width`, `written_height`: the files written
    (a video of an odd size is padded to even by one edge pixel). `notes`: what was found at the
    output and how the views were chosen; `report`: the HTML report, if one is written; `cameras`:
    the file (or COLMAP folder) holding every frame's camera, if asked for."""

    scene: str
    views: list[str]
    model: str
    weights: str
    trajectory: str
    frames: int
    rendered: int
    skipped: int
    width: int
    height: int
    planes: int
    batch_size: int
    seconds: float
    frames_per_second: float | None
    depth: str | None
    output: str
    outputs: list[str]
    views_chosen: str | None
    fps: float
    warnings: list[str]
    written_width: int = 0
    written_height: int = 0
    scale: float = 1.0
    notes: list[str] = field(default_factory=list)
    report: str | None = None
    cameras: str | None = None

    KEYS = ("scene", "model", "weights", "trajectory", "frames", "rendered", "skipped", "width", "height",
            "written_width", "written_height", "planes", "batch_size", "seconds", "frames_per_second", "depth",
            "output", "outputs", "views", "views_chosen", "fps", "scale", "warnings", "notes", "report", "cameras")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: d[k] for k in self.KEYS}


def prepare_render_job(
    *,
    output: str | Path,
    fps: float | None = None,
    frame_format: str = "png",
    jpeg_quality: int = 95,
    masks_dir: str | Path | None = None,
    mask_video: bool = False,
    depth_dir: str | Path | None = None,
    depth_video: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    settings: dict | None = None,
    inputs: InputOptions | None = None,
    **input_options,
) -> RenderJob:
    """Check the output, load the scene, views and trajectory (see the module doc).

    Args:
        output: OUT.mp4 or DIR/ (see `fadiv_cli.writers.check_output`).
        fps: video frame rate (default: the trajectory's, else 30).
        masks_dir, mask_video: soft masks per frame into a folder, and/or a tiled mask video.
        depth_dir, depth_video: depth per frame into a folder, and/or a colour depth video.
        settings: what else changes the pixels and only the caller knows (model, checkpoint hash,
            precision, mixed scale); recorded with the frames and compared on --resume.
        inputs: what to read (`InputOptions`); or its fields given as keywords (scene=..., ...).

    The output is locked for this process until `run_render_job` ends (or `job.release()`).
    """
    from fadiv_cli.jobstate import acquire_lock, clean_dead_temporaries
    from fadiv_cli.writers import remove_made_folders

    opts = inputs if inputs is not None else InputOptions(**input_options)
    kind, out_path = _check_outputs(output, overwrite, resume, masks_dir, mask_video, depth_dir, depth_video)
    check_frame_count(opts.num_frames)
    made = _make_output_folder(out_path)
    try:
        locks = [acquire_lock(out_path)]
    except BaseException:
        remove_made_folders(made)
        raise
    try:
        for folder in (masks_dir, depth_dir):  # two renders must not share a masks or depth folder either
            if folder:
                locks.append(acquire_lock(Path(folder)))
        output_notes = [f"created the output folder {made[-1]}"] if made else []
        output_notes += [lock.note for lock in locks if lock.note]
        output_notes += clean_dead_temporaries(out_path, kind)
        job = _prepare(opts, out_path, kind, fps, frame_format, jpeg_quality, masks_dir, mask_video, depth_dir,
                       depth_video, resume, overwrite, settings or {}, output_notes)
    except BaseException:
        for lock in locks:
            lock.release()
        remove_made_folders(made)
        raise
    job.locks = locks
    return job


def _make_output_folder(out_path: Path) -> list[Path]:
    """Make the missing folders above the output (`check_output` found that they can be made)."""
    from fadiv_cli.writers import make_folders, missing_folders

    return make_folders(missing_folders(out_path.parent))


def _prepare(opts: InputOptions, out_path, kind, fps, frame_format, jpeg_quality, masks_dir, mask_video, depth_dir,
             depth_video, resume, overwrite, extra_settings, output_notes) -> RenderJob:
    inp = prepare_inputs(opts)
    traj, targets = inp.trajectory, inp.targets
    check_outputs_spare_inputs(inp.scene, out_path, kind, masks_dir, depth_dir)
    if kind == "video":
        from fadiv_cli.writers import check_fps

        check_fps(fps or traj.fps or 30.0, "--fps" if fps else f"trajectory {opts.trajectory}")
    check_disk_space(out_path, kind, targets)
    job_settings = {}
    skip: set[int] = set()
    if kind == "frames":
        job_settings = frame_settings(opts, inp.views, targets, frame_format, jpeg_quality, extra_settings)
        skip = _complete_frames(out_path, frame_format, targets, resume, overwrite, job_settings, output_notes)
        if depth_dir and skip:  # a kept frame whose depth is missing is rendered again, depth and all
            from fadiv_cli.writers import DepthWriter

            have = DepthWriter(Path(depth_dir)).existing(len(targets)) if Path(depth_dir).is_dir() else set()
            if skip - have:
                output_notes.append(f"{len(skip - have)} kept frame(s) have no depth in {depth_dir} and are "
                                    "rendered again")
            skip &= have
    job = RenderJob(scene=inp.scene, views=inp.views, trajectory=traj, targets=targets, kind=kind, out=out_path,
                    fps=fps or traj.fps or 30.0, frame_format=frame_format,
                    masks_dir=Path(masks_dir) if masks_dir else None, mask_video=mask_video, skip=skip,
                    scene_arg=str(opts.scene), trajectory_arg=opts.trajectory, warnings=inp.warnings,
                    notes=inp.notes, jpeg_quality=jpeg_quality, output_notes=output_notes, settings=job_settings,
                    overwrite=overwrite, depth_dir=Path(depth_dir) if depth_dir else None, depth_video=depth_video,
                    scale=float(opts.scale), depth_range=opts.depth_range)
    if job.written_size != job.size:
        w, h = job.size
        ww, wh = job.written_size
        output_notes.append(f"the frames are {w}x{h}, an odd size H.264 cannot hold: the video is written "
                            f"{ww}x{wh}, padded by repeating the last {'column' if ww != w else ''}"
                            f"{' and ' if ww != w and wh != h else ''}{'row' if wh != h else ''} of pixels "
                            "(write frames with -o DIR/ to keep the exact size)")
    return job


@dataclass
class RenderInputs:
    """What a render reads, without its output: scene, input views, trajectory, target cameras,
    and the warnings and notes of `RenderJob`."""

    scene: Scene
    views: list[View]
    trajectory: Trajectory
    targets: list[Camera]
    warnings: list[str]
    notes: list[str]


def prepare_inputs(opts: InputOptions | None = None, **input_options) -> RenderInputs:
    """The scene, views and trajectory exactly as `prepare_render_job` reads them (an `InputOptions`,
    or its fields as keywords), for what needs no output (`fadiv preview`)."""
    from fadiv_cli.scenes import load_scene
    from fadiv_cli.trajectories import load_trajectory

    o = opts if opts is not None else InputOptions(**input_options)
    scene, trajectory = o.scene, o.trajectory
    sc = load_scene(Path(scene) if not str(scene).startswith("skimage:") else scene,
                    frames=Path(o.frames_dir) if o.frames_dir else None, undistort=o.undistort,
                    background=o.background)
    traj_opts = dict(frames=o.num_frames, depth_range=sc.depth_range, scene_source=sc.source,
                     dataparser_transforms=Path(o.dataparser) if o.dataparser else None)
    chosen, notes = _choose_views(sc, o.views, o.view_count, o.scale,
                                  lambda vs: load_trajectory(trajectory, vs, **traj_opts))
    traj = load_trajectory(trajectory, chosen, **traj_opts)
    if not traj.cameras:
        raise BadOptionError(f"trajectory {trajectory} has 0 frames: give it at least 1 (-n/--num-frames)")
    targets = _scaled_targets(traj.cameras, chosen[0].camera, o.scale)
    warnings = list(sc.warnings) + list(traj.warnings) + _visibility_warnings(chosen, targets, o.depth_range, sc,
                                                                               trajectory)
    return RenderInputs(sc, chosen, traj, targets, warnings, notes)


def _check_outputs(output, overwrite: bool, resume: bool, masks_dir, mask_video: bool, depth_dir=None,
                   depth_video: bool = False) -> tuple[str, Path]:
    from fadiv_cli.writers import check_output, check_parent_folder, ffmpeg_exe

    kind, out_path = check_output(str(output), overwrite=overwrite, create=True)
    if kind == "video":
        if resume:
            raise BadOptionError("--resume works with a frames folder (-o DIR/), not with a video file")
        ffmpeg_exe()
    if mask_video and kind != "video":
        raise BadOptionError("--mask-video needs a video output (-o OUT.mp4); use --masks DIR with frames")
    if depth_video and kind != "video":
        raise BadOptionError("--depth-video needs a video output (-o OUT.mp4); use --depth DIR with frames")
    for wanted, side, what in ((mask_video, mask_video_path(out_path), "mask"),
                               (depth_video, depth_video_path(out_path), "depth")):
        if wanted and side.exists() and not overwrite:
            raise OutputError(f"{what} video {side} already exists: pass --overwrite to replace it")
    for folder, option, what in ((masks_dir, "--masks", "masks"), (depth_dir, "--depth", "depth")):
        if not folder:
            continue
        mp = Path(folder)
        check_no_collision(mp, option, out_path, kind)
        if mp.exists() and not mp.is_dir():
            raise OutputError(f"{what} folder {mp} is a file, not a folder: choose another {option}")
        check_parent_folder(mp if mp.exists() else mp.parent, f"{what} folder")
    if masks_dir and depth_dir and Path(masks_dir).resolve() == Path(depth_dir).resolve():
        raise BadOptionError(f"--depth {depth_dir} is the --masks folder: both write NNNNNN.npy, so give "
                             "--depth a folder of its own")
    return kind, out_path


_WRITTEN_NAME = re.compile(r"^\d{6}(\.|_)")  # what a frames, masks or depth folder is written as


def check_outputs_spare_inputs(scene: Scene, out: Path, kind: str, masks_dir=None, depth_dir=None) -> None:
    """Refuse an output that could replace an input or be counted as rendered: a frames, masks or
    depth folder that holds one of the scene's images named like the files fadiv writes there
    (000000.png, ...), or a video that is one of them. Checked before any work."""
    from fadiv_cli.jobstate import real_path

    images = {real_path(v.image_path) for v in scene.views if getattr(v, "image_path", None)}
    if kind == "video":
        if real_path(out) in images:
            raise OutputError(f"output {out} is an input image of the scene: choose another -o")
        folders = []
    else:
        folders = [(out, "-o", "output folder")]
    folders += [(d, opt, f"{what} folder") for d, opt, what in ((masks_dir, "--masks", "masks"),
                                                                 (depth_dir, "--depth", "depth")) if d]
    for folder, option, what in folders:
        real = real_path(folder)
        clash = sorted(p for p in images if p.parent == real and _WRITTEN_NAME.match(p.name))
        if clash:
            more = f" and {len(clash) - 1} more" if len(clash) > 1 else ""
            raise OutputError(
                f"{what} {folder} holds the scene's input image {clash[0].name}{more}, named like the files fadiv "
                f"writes there: a render would replace it or count it as rendered: give {option} a folder of its "
                "own")


def check_no_collision(path: Path, option: str, out: Path, kind: str) -> None:
    """Refuse a folder option (e.g. --masks, --depth) that is the output, inside it, or holds it."""
    a, b = Path(path).resolve(), Path(out).resolve()
    side_videos = (mask_video_path(b), depth_video_path(b))
    what = "video" if kind == "video" else "frames folder"
    if a == b or (kind == "video" and a in side_videos):
        why = f"it is the output {what} itself" if a == b else f"it is the {a.name} video written beside the output"
    elif b in a.parents:
        why = f"it is inside the output {what}"
    elif a in b.parents:
        why = f"the output {what} is inside it"
    else:
        return
    raise BadOptionError(f"{option} {path} collides with the output {out} ({why}): give {option} a folder of "
                         "its own, beside the output")


MAX_FRAMES = 100_000


def check_frame_count(num_frames: int | None) -> None:
    """Refuse a frame count no render can finish, before the trajectory is built (with the estimate)."""
    if num_frames is None or num_frames <= MAX_FRAMES:
        return
    hours = num_frames / 30 / 3600
    span = f"{hours:,.0f} hours" if hours >= 2 else f"{num_frames / 30 / 60:,.0f} minutes"
    raise BadOptionError(
        f"-n {num_frames} asks for {num_frames:,} frames ({span} of video at 30 fps; at 1 frame per second "
        f"{num_frames / 86400:,.1f} days of rendering): fadiv renders at most {MAX_FRAMES:,} frames in one run: "
        "give a smaller -n, or render it in parts")


def check_disk_space(out: Path, kind: str, targets: list[Camera]) -> None:
    """Refuse frames that cannot fit the output's disk (estimate: half the raw RGB size per frame)."""
    import shutil

    if kind != "frames":
        return
    w, h = targets[0].width, targets[0].height
    need = len(targets) * w * h * 3 // 2
    try:
        free = shutil.disk_usage(out if out.exists() else out.parent).free
    except OSError:
        return
    if need > free:
        from fadiv_cli.render import format_bytes

        raise OutputError(
            f"{len(targets):,} frames of {w}x{h} need about {format_bytes(need)} in {out}, but only "
            f"{format_bytes(free)} is free there: give a smaller -n or --scale, or write to another disk")


def no_depth_error(name: str) -> BadOptionError:
    """The refusal of --depth/--depth-video for a model without a plane index, naming those with one."""
    from fadiv_cli.models.catalog import models_with

    can = ", ".join(models_with("has_depth"))
    return BadOptionError(f"model {name} does not know which plane each pixel comes from, so it has no depth to "
                          f"export: drop --depth/--depth-video, or use a model that has one: {can}")


def check_render_options(resume: bool, overwrite: bool, views: str | None, model_name: str | None, checkpoint,
                         wants_masks: bool, wants_depth: bool = False) -> int | None:
    """Refuse option combinations that cannot work, before anything is read (what the registry
    knows of the model, without loading it; a checkpoint alone is checked once loaded,
    `check_model_outputs`); returns how many input views to choose (None: the scene's default)."""
    from fadiv_cli.models.registry import DEFAULT_RENDERER, get_renderer_spec
    from fadiv_cli.textio import parse_list

    if resume and overwrite:
        raise BadOptionError("--resume and --overwrite contradict each other: choose one")
    n_views_asked = None if views is None else len(parse_list(views))
    name = model_name or (None if checkpoint else DEFAULT_RENDERER)
    spec = get_renderer_spec(name) if name is not None else None
    need_views = spec.num_views if spec is not None else None
    if wants_masks and spec is not None and not spec.has_masks:
        raise BadOptionError(
            f"model {name} has no soft masks to export: drop --masks/--mask-video, "
            "or use a soft-mask variant such as fadiv-19 with --checkpoint PATH (or plane-select, which runs as "
            "is: its masks are per-plane weights)"
        )
    if wants_depth and spec is not None and not spec.has_depth:
        raise no_depth_error(spec.name)
    if need_views and n_views_asked is not None and n_views_asked != need_views:
        raise BadOptionError(f"model {model_name} takes {need_views} input views, but --views names {n_views_asked}")
    return need_views or n_views_asked or None


def check_model_outputs(model: Renderer, *, masks: bool, depth: bool) -> None:
    """Refuse --masks or --depth for a loaded model that has none to give."""
    if masks and not model.has_masks:
        raise BadOptionError(f"model {model.name} has no soft masks to export: drop --masks/--mask-video")
    if depth and not model.has_depth:
        raise no_depth_error(model.name)


def model_settings(model_name: str | None, checkpoint, precision: str, mixed_scale: bool) -> dict:
    """The model options that change a render's pixels, as a frames folder records them (beside
    `frame_settings`): the model (the default renderer when neither it nor a checkpoint is given),
    the checkpoint's sha256, the precision and the mixed-scale mode."""
    from fadiv_cli.jobstate import file_sha256
    from fadiv_cli.models.registry import DEFAULT_RENDERER

    ckpt = None
    if checkpoint:
        try:
            ckpt = file_sha256(checkpoint)
        except OSError:
            ckpt = str(checkpoint)  # the model loader says what is wrong with it
    return {"model": model_name or (None if checkpoint else DEFAULT_RENDERER), "checkpoint": ckpt,
            "precision": precision, "mixed_scale": bool(mixed_scale)}


def frame_settings(opts: InputOptions, views: list[View], targets: list[Camera], frame_format, jpeg_quality,
                   extra: dict) -> dict:
    """Every option that changes the pixels of a frames render (`fadiv_cli.jobstate`)."""
    from fadiv_cli.jobstate import cameras_hash

    scene, dr = opts.scene, opts.depth_range
    scene_id = str(scene) if str(scene).startswith("skimage:") else str(Path(scene).resolve())
    s = {"scene": scene_id, "views": [v.name for v in views], "trajectory": cameras_hash(targets),
         "frames": len(targets), "size": [targets[0].width, targets[0].height], "scale": float(opts.scale),
         "near": dr.near if dr else None, "far": dr.far if dr else None, "format": frame_format,
         "jpeg_quality": int(jpeg_quality) if frame_format == "jpg" else None,
         "undistort": bool(opts.undistort), "background": list(opts.background) if opts.background else None}
    s.update(extra)
    return s


def _choose_views(sc: Scene, views: str | None, view_count: int | None, scale: float,
                  trajectory_for: Callable) -> tuple[list[View], list[str]]:
    """(input views, notes): scaled, every image decoded now (a bad image fails before a model
    loads). With many views and none named, the set that fits the trajectory (`trajectory_for(views)`
    gives it for a provisional choice), with a note saying why."""
    from fadiv_cli.scenes import input_views

    choice = input_views(sc, views, view_count, trajectory_for)
    chosen, notes = choice.views, [choice.reason] if choice.fitted else []
    if scale != 1.0:  # new views: the image is read again at the new size
        chosen = [View(name=v.name, image_path=v.image_path,
                       camera=v.camera.scaled(max(1, round(v.camera.width * scale)),
                                              max(1, round(v.camera.height * scale)))) for v in chosen]
    for v in chosen:
        v.image()
    return chosen, notes


def _visibility_warnings(chosen: list[View], targets: list[Camera], depth_range: DepthRange | None, sc: Scene,
                         trajectory: str) -> list[str]:
    """Warnings for targets that do not see the inputs over the depth range the render will use
    (`fadiv_cli.scenes.visibility`); none when that range cannot be known yet."""
    from fadiv_cli.depth_range import estimate_depth_range
    from fadiv_cli.errors import FadivError
    from fadiv_cli.scenes.visibility import check_targets_see_inputs

    view_range = tuple(depth_range) if depth_range is not None else sc.depth_range
    if view_range is None:
        try:
            view_range = estimate_depth_range(chosen)[:2]
        except FadivError:
            return []  # the render itself says what to do about the depth range
    return check_targets_see_inputs([v.camera for v in chosen], targets, view_range, trajectory)


def _scaled_targets(cameras: list[Camera], first_input: Camera, scale: float) -> list[Camera]:
    """Trajectory cameras at the render size (those not already at the inputs' size are scaled)."""
    if scale == 1.0:
        return cameras
    size = (first_input.width, first_input.height)
    return [c if (c.width, c.height) == size else
            c.scaled(max(1, round(c.width * scale)), max(1, round(c.height * scale))) for c in cameras]


def _complete_frames(out_path: Path, frame_format: str, targets: list[Camera], resume: bool, overwrite: bool,
                     settings: dict, notes: list[str]) -> set[int]:
    """Frames already in the output folder that a resumed render skips; refuses to mix otherwise.

    A resume checks the folder's recorded settings (`fadiv_cli.jobstate.check_resume_settings`) and
    each kept frame (it decodes, at the render's size); a damaged one is rendered again (noted).
    An overwrite notes the frames of the previous render that `run_render_job` removes."""
    from fadiv_cli.jobstate import check_resume_settings, frame_files, frame_problem
    from fadiv_cli.writers import FrameWriter

    total = len(targets)
    done = FrameWriter(out_path, frame_format).existing(total) if out_path.exists() else set()
    if done and not (resume or overwrite):
        raise OutputError(
            f"output folder {out_path} already holds {len(done)} of {total} frames: "
            "pass --resume to keep them and render the rest, or --overwrite to render all again"
        )
    if overwrite:
        old = frame_files(out_path)
        if old:
            notes.append(f"--overwrite: the {len(old)} frame(s) of the previous render in {out_path} are removed "
                         "before the first new frame is written")
        return set()
    if not resume or not done:
        return set()
    check_resume_settings(out_path, settings)
    size = (targets[0].width, targets[0].height)
    writer = FrameWriter(out_path, frame_format)
    bad = {}
    for i in sorted(done):
        problem = frame_problem(writer.path(i), size)
        if problem:
            bad[i] = problem
    if bad:
        shown = ", ".join(f"{writer.path(i).name} ({why})" for i, why in list(bad.items())[:5])
        more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
        notes.append(f"{len(bad)} kept frame(s) are damaged and are rendered again: {shown}{more}")
    return done - set(bad)


class _Outputs:
    """The writers of a job: frames or video, soft masks, mask video, depth, depth video."""

    def __init__(self, job: RenderJob, crf: int):
        from fadiv_cli.writers import DepthWriter, FrameWriter, MaskWriter, VideoWriter

        if job.kind == "video":
            self.main = VideoWriter(job.out, fps=job.fps, crf=crf).open()
        else:
            self.main = FrameWriter(job.out, job.frame_format, quality=job.jpeg_quality).open()
        self.masks = MaskWriter(job.masks_dir).open() if job.masks_dir else None
        self.mask_video = VideoWriter(job.mask_video_path, fps=job.fps, crf=crf).open() if job.mask_video else None
        self.depth = DepthWriter(job.depth_dir).open() if job.depth_dir else None
        self.depth_info: dict | None = None  # depth.json's content (its range colours the depth video too)
        self.depth_video = VideoWriter(job.depth_video_path, fps=job.fps, crf=crf).open() if job.depth_video else None

    def set_planes(self, info: dict) -> None:
        """Before the first frame: the depth's description (written as depth.json with --depth)."""
        self.depth_info = info
        if self.depth is not None:
            self.depth.write_info(info)

    def write(self, i: int, rgb, masks, depth=None) -> None:
        from fadiv_cli.depth_export import depth_color
        from fadiv_cli.writers import color_to_tensor, tile_masks

        self.main.write(i, rgb)
        if self.masks is not None and masks is not None:
            self.masks.write(i, masks)
        if self.mask_video is not None and masks is not None:
            self.mask_video.write(i, tile_masks(masks))
        if depth is not None:
            color = self.depth.write(i, depth) if self.depth is not None else depth_color(depth, self.depth_info)
            if self.depth_video is not None:
                self.depth_video.write(i, color_to_tensor(color))

    def close(self, complete: bool = True) -> None:
        """Finalise the writers; after a stop (`complete=False`) a video never replaces an existing one.
        Every video is closed even when one of them fails (the first failure is raised)."""
        first = None
        for w in (self.main, self.mask_video, self.depth_video):
            if w is None:
                continue
            try:
                w.close(complete)
            except Exception as e:
                first = first or e
        if first is not None:
            raise first

    def side_note(self) -> str:
        """After a stop: which side outputs (mask and depth videos, depth folder) hold the finished frames too."""
        videos = [w.path.name for w in (self.mask_video, self.depth_video) if w is not None and w.finalised]
        parts = []
        if videos:
            parts.append(f"{' and '.join(videos)} {'was' if len(videos) == 1 else 'were'} finalised with the same "
                         "frames")
        if self.depth is not None and self.depth.written:
            parts.append(f"the depth of every finished frame is in {self.depth.folder}")
        return "".join(f"; {p}" for p in parts)

    def paths(self) -> list[str]:
        writers = (self.main, self.mask_video, self.depth_video, self.masks, self.depth)
        return [p for w in writers if w is not None for p in w.outputs()]


def choose_job_batch_size(job: RenderJob, model: Renderer, requested: int | None, device: str,
                          memory_limit: int | None) -> int:
    """Target poses per pass: `requested`, else measured (`recommended_batch_size`), capped by memory."""
    from fadiv_cli.render import choose_batch_size, recommended_batch_size

    w, h = job.size
    if requested is None:  # measured per device and size; batch 1 unless a larger batch is faster per frame
        requested = recommended_batch_size(model, h, w, device, frames=len(job.targets) - len(job.skip),
                                           memory_limit=memory_limit)
    return choose_batch_size(model, w, h, len(job.views), requested, memory_limit)


def run_render_job(
    job: RenderJob,
    model: Renderer,
    *,
    crf: int = 18,
    batch_size: int | None = None,
    device: str = "cpu",
    memory_limit: int | None = None,
    on_progress: ProgressCallback | None = None,
    on_stop: Callable[[str], None] | None = None,
) -> RenderSummary:
    """Render a prepared job into its outputs.

    Args:
        crf: H.264 quality of video outputs.
        batch_size: target poses per pass; None: chosen by measurement.
        memory_limit: bytes the render may use (None: no limit); caps the batch size.
        on_progress: called after every frame with (frames done, frames per second).
        on_stop: called with one line saying what is kept when the render stops early.
    Raises:
        KeyboardInterrupt, or whatever stopped the render, after every finished frame is kept.
    """
    try:
        return _run(job, model, crf, batch_size, device, memory_limit, on_progress, on_stop)
    finally:
        job.release()


def _start_frames(job: RenderJob) -> None:
    """Before the first frame of a frames render: remove the previous render's frames on --overwrite,
    and record this render's settings beside the folder."""
    from fadiv_cli.jobstate import frame_files, write_settings

    if job.overwrite:
        for p in frame_files(job.out):
            try:
                p.unlink()
            except OSError as e:
                raise OutputError(f"could not remove the old frame {p} for --overwrite: {e.strerror or e}") from None
    job.out.mkdir(parents=True, exist_ok=True)
    write_settings(job.out, job.settings)


def _run(job, model, crf, batch_size, device, memory_limit, on_progress, on_stop) -> RenderSummary:
    import torch

    from fadiv_cli.render import render_views

    bsz = choose_job_batch_size(job, model, batch_size, device, memory_limit)
    if job.kind == "frames":
        _start_frames(job)
    outputs = _Outputs(job, crf)
    t_start = time.perf_counter()
    done = [0]
    wants_depth = job.depth_dir is not None or job.depth_video

    def on_frame(i, rgb, masks, depth=None):
        if not bool(torch.isfinite(rgb).all()):
            from fadiv_cli.errors import ModelError

            raise ModelError(f"model {model.name} ({model.weights_source}) gave NaN or inf pixels in frame {i}: its "
                             "weights or the input make it compute nothing usable; no such frame is written")
        with _signals_held():  # a frame on disk is a frame counted: Ctrl-C / SIGTERM wait for both
            outputs.write(i, rgb, masks, depth)
            done[0] += 1
        if on_progress is not None:
            el = time.perf_counter() - t_start
            on_progress(done[0], done[0] / el if el > 0 else 0.0)

    def on_planes(plan, depths):  # before the first frame: what the masks and the depth files are
        if outputs.masks is not None:
            _write_masks_info(outputs.masks, model, plan, depths)
        if wants_depth:
            from fadiv_cli.depth_export import depth_info

            outputs.set_planes(depth_info(model, depths, scene_scale=plan.scale))

    near, far = job.depth_range if job.depth_range is not None else (None, None)
    try:
        info = render_views(job.views, job.targets, model, near=near, far=far, scene_range=job.scene.depth_range,
                            units=job.scene.units, batch_size=bsz, skip=job.skip, on_frame=on_frame, device=device,
                            depth=wants_depth, on_planes=on_planes)
    except BaseException as e:
        outputs.close(complete=False)
        interrupted = isinstance(e, KeyboardInterrupt)
        nothing_written = done[0] + len(job.skip) == 0
        if on_stop is not None and (interrupted or not nothing_written):  # else the error alone says what to do
            status = ("terminated" if isinstance(e, Terminated) else "interrupted") if interrupted else "failed"
            on_stop(stop_note(job, status, done[0], outputs.main) + outputs.side_note())
        raise
    outputs.close()
    seconds = time.perf_counter() - t_start
    w, h = job.size
    ww, wh = job.written_size
    return RenderSummary(
        scene=job.scene_arg, views=[v.name for v in job.views], model=model.name, weights=model.weights_source,
        trajectory=job.trajectory_arg, frames=len(job.targets), rendered=done[0], skipped=len(job.skip),
        width=w, height=h, planes=int(model.num_planes), batch_size=bsz, seconds=round(seconds, 3),
        frames_per_second=round(done[0] / seconds, 3) if seconds > 0 else None,
        depth=info.depth.describe() if info.depth else None, output=str(job.out), outputs=outputs.paths(),
        views_chosen=job.notes[0] if job.notes else None, fps=job.fps, warnings=list(job.warnings),
        written_width=ww, written_height=wh, scale=job.scale, notes=list(job.output_notes) + list(job.notes),
        cameras=job.cameras,
    )


def _write_masks_info(writer, model: Renderer, plan, depths: list[float]) -> None:
    """masks.json beside the masks: the renderer, what its masks mean, the plane depths (as swept)."""
    from fadiv_cli.models.masks import masks_info

    writer.write_info(masks_info(model, depths, scene_scale=plan.scale))


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM that arrive during the block are answered when it ends (by the handler that
    was in place), so a frame is never cut or left uncounted. A signal mask would not do: the signal
    may be delivered to another thread (torch's), and Python runs the handler in the main thread at once."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: pending.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if pending:
            handler = old[pending[0]]
            if callable(handler):
                handler(pending[0], None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(pending[0])


def stop_note(job: RenderJob, status: str, n: int, writer=None) -> str:
    """The line that says what a render stopped after `n` new frames left behind (`writer`: the video
    writer, which knows whether it finalised the shorter video or left an existing one in place)."""
    total = len(job.targets)
    if job.kind == "video":
        if n and getattr(writer, "finalised", True):
            where = (f"{job.out} was finalised as a valid video of {n} of {total} frames; "
                     "re-run with --overwrite to render it whole, or write frames (-o DIR/) to resume later")
        elif n and getattr(writer, "kept_old", False):
            where = f"the existing {job.out} was left as it was (not replaced by a shorter video)"
        else:
            where = "no frame was finished, so no video was written" if not n else "no video was written"
    else:
        where = (f"{n + len(job.skip)} of {total} frames are complete in {job.out}; "
                 "re-run the same command with --resume to render the rest")
    return f"Stopped ({status}) after {n} frame(s): {where}"
