"""`fadiv eval` as a library: a job checked before any work, then run.

`prepare_eval_job` checks the options and the scene before a model loads (the views, that every
target is held out, the crop, the --save folder); `run_eval_job` renders and scores the targets
(`targets.evaluate_views`) and writes the comparison images. `prepare_triplet_job` /
`run_triplet_job` do the same for the RealEstate10k protocol (a triplet list on a split folder,
`triplets.evaluate_triplets`). Nothing here prints; the results are dataclasses with `to_dict()`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from fadiv_cli.depth_range import DepthRange
from fadiv_cli.errors import BadOptionError, OutputError, SceneError
from fadiv_cli.evaluation.targets import EvalResult
from fadiv_cli.evaluation.triplets import Triplet
from fadiv_cli.scenes.base import Scene, View
from fadiv_cli.textio import parse_list


def check_save_dir(save: str | Path | None) -> Path | None:
    """The --save folder (created if its parent exists), checked before any work."""
    if save is None:
        return None
    p = Path(save)
    if p.exists() and not p.is_dir():
        raise OutputError(f"--save {p} is a file, not a folder: give a folder for the comparison images")
    if not p.exists():
        if p.parent.exists() and not p.parent.is_dir():
            raise OutputError(f"--save folder {p} cannot be made: {p.parent} is a file, not a folder: "
                              "choose another folder")
        if not p.parent.exists():
            raise OutputError(f"--save folder's parent {p.parent} does not exist: create it first")
        if not os.access(p.parent, os.W_OK):
            raise OutputError(f"--save folder {p} cannot be made: {p.parent} is not writable: choose another folder")
        return p  # made at the first comparison image, so that a failure before leaves nothing
    if not os.access(p, os.W_OK):
        raise OutputError(f"--save folder {p} is not writable: choose another folder")
    return p


def check_crop(crop: int, targets: list[View]) -> None:
    """Refuse a --crop that leaves nothing, or too little for SSIM's 11x11 window, of the target images."""
    w = min(t.camera.width for t in targets)
    h = min(t.camera.height for t in targets)
    left = min(w, h) - 2 * crop
    if left <= 0:
        raise BadOptionError(f"--crop {crop} leaves nothing of the {w}x{h} target images: give a crop below "
                             f"{(min(w, h) + 1) // 2}")
    if left < 11:
        fix = f"give --crop {max(0, (min(w, h) - 11) // 2)} or less" if min(w, h) >= 11 else \
            "use larger images"
        raise BadOptionError(f"the {w}x{h} target images{' after --crop ' + str(crop) if crop else ''} are smaller "
                             f"than SSIM's 11x11 window: {fix}")


@dataclass
class EvalJob:
    """A checked `fadiv eval` of held-out views: what `run_eval_job` renders and scores.

    Attributes:
        scene_arg: SCENE as given.
        scene: the loaded scene.
        inputs, targets: the input views and the held-out target views.
        crop: border (px) excluded from the metrics.
        save: the --save folder for the comparison images, or None.
        depth_range: --near/--far, or None (the scene's own range).
        size: (W, H) the views were resized to (`View.resized`), or None (their own size).
    """

    scene_arg: str
    scene: Scene
    inputs: list[View]
    targets: list[View]
    crop: int = 0
    save: Path | None = None
    depth_range: DepthRange | None = None
    size: tuple[int, int] | None = None


@dataclass
class EvalRun:
    """What `run_eval_job` measured: the scores, the comparison images written, and the size ("WxH")
    the views were resized to (None: their own size)."""

    scene: str
    result: EvalResult
    saved: list[str] = field(default_factory=list)
    size: str | None = None

    def to_dict(self) -> dict:
        return {"scene": self.scene, "size": self.size, **self.result.to_dict(), "saved": self.saved}


def prepare_eval_job(scene: str, inputs: str | None, targets: str | None, *, crop: int = 0,
                     save_dir: str | Path | None = None, view_count: int | None = None, model_name: str | None = None,
                     depth_range: DepthRange | None = None, undistort: bool = True,
                     on_warning: Callable[[str], None] | None = None,
                     size: tuple[int, int] | None = None) -> EvalJob:
    """Check everything an evaluation needs before a model loads.

    Args:
        scene: the scene folder or pose file.
        inputs, targets: "A,B[,C]" and "T1[,T2...]": view names or 0-based indices.
        view_count: the input views the model takes (None: any number from 2); model_name names
            the model in the message when --inputs names another number.
        on_warning: called with each of the scene's warnings as soon as it is loaded.
        size: (W, H) every view and its intrinsics are resized to before the sweep, or None.
    Raises:
        BadOptionError for too few views, the wrong number for the model, a view named twice or
        one that is both an input and a target, a crop too large; SceneError for the scene and
        unknown views; OutputError for the --save folder.
    """
    from fadiv_cli.evaluation.targets import find_views
    from fadiv_cli.scenes import load_scene

    in_specs, tg_specs = parse_list(inputs), parse_list(targets)
    if len(in_specs) < 2:
        raise BadOptionError(f"--inputs needs at least 2 views, got {len(in_specs)}: e.g. --inputs A,B")
    if not tg_specs:
        raise BadOptionError("--targets needs at least 1 view: e.g. --targets C")
    if view_count and len(in_specs) != view_count:
        raise BadOptionError(f"model {model_name} takes {view_count} input views, but --inputs names {len(in_specs)}")
    save = check_save_dir(save_dir)
    sc = load_scene(Path(scene), undistort=undistort)
    for warn in sc.warnings:  # before the work: what the scene could not honour exactly (e.g. lens distortion)
        if on_warning is not None:
            on_warning(warn)
    in_views = find_views(sc, in_specs, "input")
    tg_views = find_views(sc, tg_specs, "target")
    both = [t.name for t in tg_views if any(t is v for v in in_views)]
    if both:
        raise BadOptionError(f"view {both[0]!r} is both an input and a target: a target must be held out")
    if size is not None:
        in_views, tg_views = [v.resized(*size) for v in in_views], [v.resized(*size) for v in tg_views]
    check_crop(crop, tg_views)
    if save is not None:  # a comparison never replaces one of the scene's images (--save into its folder)
        from fadiv_cli.evaluation.targets import ComparisonSaver

        ComparisonSaver(save, sc, tg_views)
    return EvalJob(scene_arg=str(scene), scene=sc, inputs=in_views, targets=tg_views, crop=crop, save=save,
                   depth_range=depth_range, size=size)


def run_eval_job(job: EvalJob, model, *, lpips=None, batch_size: int = 1, device: str = "cpu") -> EvalRun:
    """Render and score the job's targets (`targets.evaluate_views`); with --save, each target's
    comparison image (prediction | photo | error) goes into the folder as it is scored."""
    from fadiv_cli.evaluation.targets import ComparisonSaver, evaluate_views

    saver = ComparisonSaver(job.save) if job.save is not None else None
    near, far = job.depth_range if job.depth_range is not None else (None, None)
    result = evaluate_views(job.inputs, job.targets, model, near=near, far=far, scene_range=job.scene.depth_range,
                            units=job.scene.units, crop=job.crop, lpips=lpips, batch_size=batch_size,
                            device=device, on_prediction=saver)
    return EvalRun(scene=job.scene_arg, result=result, saved=saver.saved if saver is not None else [],
                   size=f"{job.size[0]}x{job.size[1]}" if job.size else None)


@dataclass
class TripletJob:
    """A checked `fadiv eval SPLIT --triplets FILE`: the split folder and the triplet list (as
    given) and its triplets."""

    split: str
    triplets_file: str
    triplets: list[Triplet]
    crop: int = 0
    size: tuple[int, int] | None = None  # (W, H) the frames are resized to; None: their stored size


@dataclass
class TripletRun:
    """Per-task means of a triplet evaluation (`triplets.evaluate_triplets`) and how it was made.

    Attributes:
        tasks: {task: `triplets.TaskScore`}, tasks in the protocol's order.
        depth: how the planes were placed, each description once (the same for all triplets:
            the dataset's units).
        size: "WxH" the frames were resized to, or None (their stored size).
    """

    split: str
    triplets: str
    model: str
    crop: int
    planes: int | None
    depth: list[str]
    tasks: dict
    size: str | None = None

    def to_dict(self) -> dict:
        return {"split": self.split, "triplets": self.triplets, "model": self.model, "crop": self.crop,
                "size": self.size, "planes": self.planes, "depth": self.depth,
                "tasks": {task: m.to_dict() for task, m in self.tasks.items()}}


def prepare_triplet_job(split: str | Path, triplets_file: str | Path, *, crop: int = 0,
                        size: tuple[int, int] | None = None) -> TripletJob:
    """Read the triplet list and check the split folder, before a model loads; `size` (W, H): the
    frames and their intrinsics resized to it before the sweep."""
    from fadiv_cli.evaluation.triplets import read_triplets

    triplets = read_triplets(Path(triplets_file))
    if not Path(split).is_dir():
        raise SceneError(f"RealEstate10k split {split} is not a folder: give the folder of the camera .txt files")
    return TripletJob(split=str(split), triplets_file=str(triplets_file), triplets=triplets, crop=crop, size=size)


def run_triplet_job(job: TripletJob, model, *, lpips=None, device: str = "cpu",
                    on_triplet: Callable | None = None) -> TripletRun:
    """Evaluate every triplet; `on_triplet(i, triplet, EvalResult)` after each."""
    from fadiv_cli.evaluation.triplets import evaluate_triplets

    depths: list[str] = []

    def each(i, t, res):
        if res.depth and res.depth not in depths:
            depths.append(res.depth)
        if on_triplet is not None:
            on_triplet(i, t, res)

    tasks = evaluate_triplets(Path(job.split), job.triplets, model, crop=job.crop, lpips=lpips, device=device,
                              on_triplet=each, size=job.size)
    return TripletRun(split=job.split, triplets=job.triplets_file, model=model.name, crop=job.crop,
                      planes=int(model.num_planes) or None, depth=depths, tasks=tasks,
                      size=f"{job.size[0]}x{job.size[1]}" if job.size else None)
