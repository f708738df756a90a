"""Held-out view evaluation and the quality benchmark (library side of `fadiv eval` / `fadiv bench quality`).

A target view is rendered at its own camera from the input views (`fadiv_cli.render.render_views`)
and compared with its real image (`fadiv_cli.metrics`). The `nearest` baseline instead returns the
input view closest to the target, unwarped: the smallest camera-centre distance, ties broken by the
smallest angle between the optical axes, then by input order.

Benchmark definition (YAML, see benchmarks/quality.yaml): scenes, each with a pose file, a depth
range and tasks {inputs, targets, kind}. Aggregates: a group (scene, kind, number of inputs) is the
mean over its targets; a "mean" row is the mean over the scene groups of that kind, so every scene
weighs the same however many targets it has.

Everything returns plain data (dataclasses with `to_dict()`); nothing prints.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
import torch.nn.functional as F

from fadiv_cli import metrics
from fadiv_cli.errors import BadOptionError, FadivError, SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View

NEAREST = "nearest"
KINDS = ("interpolation", "extrapolation")

PredictionCallback = Callable[[int, View, torch.Tensor], None]


class BenchmarkDefinitionError(FadivError):
    """A benchmark definition file that cannot be read or does not make sense."""


# ---------------------------------------------------------------------------------------------
# Results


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
# Views


def find_views(scene: Scene, specs: list[str], what: str) -> list[View]:
    """Views by name (exact, or the name without its file extension) or 0-based index.

    Raises SceneError naming the scene file and listing its views for an unknown name, and
    BadOptionError for a view named twice.
    """
    by_name = {v.name: v for v in scene.views}
    by_stem = {_strip_image_ext(v.name): v for v in scene.views}
    out: list[View] = []
    for spec in specs:
        s = spec.strip()
        v = by_name.get(s) or by_stem.get(_strip_image_ext(s))
        n = len(scene.views)
        if v is None and s.isdigit():
            i = int(s)
            if i >= n:
                raise SceneError(
                    f"{what} view index {i} is out of range: scene {scene.source} has {n} views (indices 0-{n - 1})"
                )
            v = scene.views[i]
        if v is None:
            from fadiv_cli.scenes.validate import short_list

            raise SceneError(
                f"{what} view {s!r} is not in scene {scene.source}: the views are {short_list(scene.names)} "
                f"(or 0-based indices 0-{n - 1})"
            )
        if any(o is v for o in out):
            raise BadOptionError(f"{what} view {v.name!r} is named twice: name each view once")
        out.append(v)
    return out


IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".tif", ".tiff", ".bmp", ".exr")


def _strip_image_ext(name: str) -> str:
    """'image000.png' -> 'image000'; names without an image extension stay as they are."""
    p = Path(name)
    return name[: -len(p.suffix)] if p.suffix.lower() in IMAGE_EXTENSIONS else name


def parse_list(spec: str | None) -> list[str]:
    """'A,B, C' -> ['A', 'B', 'C'] (empty entries dropped)."""
    return [s.strip() for s in (spec or "").split(",") if s.strip()]


def viewing_direction(cam: Camera) -> torch.Tensor:
    """Unit optical axis in world coordinates, (3,): the third row of R."""
    return cam.R[2] / cam.R[2].norm()


def nearest_input(inputs: list[View], target: Camera) -> int:
    """Index of the input whose camera centre is closest to the target's; ties (within 1e-9 of
    the largest distance) go to the smallest angle between optical axes, then to input order."""
    dists = [float((v.camera.center - target.center).norm()) for v in inputs]
    tol = 1e-9 * max(max(dists), 1.0)
    best = min(dists)
    tied = [i for i, d in enumerate(dists) if d - best <= tol]
    z = viewing_direction(target)
    return min(tied, key=lambda i: (-float(viewing_direction(inputs[i].camera) @ z), i))


def nearest_prediction(inputs: list[View], target: Camera) -> tuple[int, torch.Tensor]:
    """The `nearest` baseline: (index, image (3, H, W)) of the nearest input, resized to the target size."""
    i = nearest_input(inputs, target)
    img = inputs[i].image()
    if img.shape[-2:] != (target.height, target.width):
        img = F.interpolate(img[None], size=(target.height, target.width), mode="bilinear", align_corners=False)[0]
    return i, img


def baseline_position(inputs: list[Camera], target: Camera) -> tuple[list[float], float]:
    """Positions of the input centres and the target centre along the inputs' main direction
    (first principal axis of the input centres, oriented from the first input to the last), in
    units of the input span: inputs run from 0 to 1 when the first and last are the extremes."""
    C = torch.stack([c.center for c in inputs])  # (V, 3)
    mean_c = C.mean(dim=0)
    _, _, vh = torch.linalg.svd(C - mean_c, full_matrices=False)
    u = vh[0]
    if float((C[-1] - C[0]) @ u) < 0:
        u = -u
    s = (C - C[0]) @ u  # (V,)
    span = float(s.max() - s.min()) or 1.0
    st = float((target.center - C[0]) @ u)
    return [float(x) / span for x in s], st / span


def classify(inputs: list[Camera], target: Camera) -> str:
    """'interpolation' if the target's centre projects strictly between the inputs' along their
    main direction, else 'extrapolation'."""
    s, st = baseline_position(inputs, target)
    eps = 1e-6
    return "interpolation" if min(s) + eps < st < max(s) - eps else "extrapolation"


# ---------------------------------------------------------------------------------------------
# Evaluation of one set of inputs and targets


def evaluate_views(
    inputs: list[View],
    targets: list[View],
    model,
    *,
    near: float | None = None,
    far: float | None = None,
    scene_range: tuple[float, float] | None = None,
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
        model: a renderer (see `fadiv_cli.render.render_views`) or the string `NEAREST`.
        near, far: explicit plane range (scene units), as `fadiv render --near/--far`.
        scene_range: the scene's depth range (a scene file's, or the benchmark's), or None.
        crop: border (px) excluded from the metrics.
        lpips: an LPIPS-VGG metric to add, or None.
        on_prediction: called as on_prediction(i, target_view, pred (3, H, W)) for each target.
    Returns:
        EvalResult in target order.
    """
    if not targets:
        raise BadOptionError("no target views given: name at least one with --targets")
    in_names = {v.name for v in inputs}
    for t in targets:
        if t.name in in_names:
            raise BadOptionError(
                f"view {t.name!r} is both an input and a target: a target must be held out, pick another"
            )
    sizes = {(t.camera.width, t.camera.height) for t in targets}
    results: dict[int, TargetResult] = {}

    def score(i: int, pred: torch.Tensor, source: str | None = None) -> None:
        gt = targets[i].image()
        p = metrics.psnr(pred, gt, crop)[0]
        s = metrics.ssim(pred, gt, crop)[0]
        lp = lpips(pred, gt, crop)[0] if lpips is not None else None
        results[i] = TargetResult(targets[i].name, p, s, lp, source)
        if on_prediction is not None:
            on_prediction(i, targets[i], pred)

    t0 = time.perf_counter()
    depth, planes = None, None
    if isinstance(model, str):
        if model != NEAREST:
            raise BadOptionError(f"unknown baseline {model!r}: the only built-in baseline is {NEAREST!r}")
        if len(inputs) < 1:
            raise BadOptionError("the nearest baseline needs at least one input view")
        for i, t in enumerate(targets):
            k, img = nearest_prediction(inputs, t.camera)
            score(i, img, inputs[k].name)
        name = NEAREST
    else:
        from fadiv_cli.render import render_views

        name = getattr(model, "name", type(model).__name__)
        planes = int(getattr(model, "num_planes", 0)) or None
        # render_views takes one target size per call: group targets by size, keep their order
        for size in sorted(sizes):
            idx = [i for i, t in enumerate(targets) if (t.camera.width, t.camera.height) == size]
            info = render_views(
                inputs,
                [targets[i].camera for i in idx],
                model,
                near=near,
                far=far,
                scene_range=scene_range,
                batch_size=batch_size,
                on_frame=lambda k, rgb, masks, idx=idx: score(idx[k], rgb),
                device=device,
            )
            if info.depth is not None:
                depth = info.depth.describe()
    seconds = time.perf_counter() - t0
    missing = [targets[i].name for i in range(len(targets)) if i not in results]
    if missing:
        raise RuntimeError(f"render returned no frame for targets {missing}")
    return EvalResult(
        model=name,
        inputs=[v.name for v in inputs],
        targets=[results[i] for i in range(len(targets))],
        crop=crop,
        seconds=seconds,
        depth=depth,
        planes=planes,
    )


# ---------------------------------------------------------------------------------------------
# Benchmark definition


@dataclass
class Task:
    """One benchmark task: render `targets` from `inputs`."""

    scene: str
    inputs: list[str]
    targets: list[str]
    kind: str

    @property
    def views(self) -> int:
        return len(self.inputs)


@dataclass
class SceneSpec:
    key: str
    path: Path
    depth_range: tuple[float, float] | None
    tasks: list[Task]


@dataclass
class Definition:
    source: Path
    data: Path
    crop: int
    scenes: list[SceneSpec]
    skipped: dict[str, str] = field(default_factory=dict)

    @property
    def tasks(self) -> list[Task]:
        return [t for s in self.scenes for t in s.tasks]


def load_definition(path: Path, data: Path | None = None) -> Definition:
    """Read and check a benchmark definition (YAML). `data` overrides the file's `data` folder.

    Raises BenchmarkDefinitionError naming the file and the entry for anything malformed.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise BenchmarkDefinitionError(f"benchmark definition {path} does not exist: pass --definition FILE")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise BenchmarkDefinitionError(f"benchmark definition {path} is not valid YAML: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("scenes"), dict) or not doc["scenes"]:
        raise BenchmarkDefinitionError(f"benchmark definition {path} needs a non-empty `scenes:` mapping")
    if data is None:
        if "data" not in doc:
            raise BenchmarkDefinitionError(f"benchmark definition {path} names no `data:` folder: pass --data DIR")
        data = (path.parent / str(doc["data"])).resolve()
    data = Path(data)
    crop = doc.get("crop", 0)
    if not isinstance(crop, int) or crop < 0:
        raise BenchmarkDefinitionError(f"benchmark definition {path}: `crop` must be a whole number >= 0, got {crop!r}")
    scenes = []
    for key, spec in doc["scenes"].items():
        where = f"benchmark definition {path}, scene {key}"
        if not isinstance(spec, dict) or "path" not in spec or not spec.get("tasks"):
            raise BenchmarkDefinitionError(f"{where}: needs `path:` and a non-empty `tasks:` list")
        dr = spec.get("depth_range")
        if dr is not None:
            ok = isinstance(dr, list) and len(dr) == 2 and all(isinstance(x, (int, float)) for x in dr)
            if not ok or not 0 < dr[0] < dr[1]:
                raise BenchmarkDefinitionError(f"{where}: depth_range must be [near, far] with 0 < near < far, got {dr!r}")
            dr = (float(dr[0]), float(dr[1]))
        tasks = []
        for j, t in enumerate(spec["tasks"]):
            tw = f"{where}, task {j + 1}"
            if not isinstance(t, dict):
                raise BenchmarkDefinitionError(f"{tw}: expected a mapping with inputs, targets, kind")
            ins, tgs, kind = t.get("inputs"), t.get("targets"), t.get("kind")
            if not (isinstance(ins, list) and len(ins) >= 2 and all(isinstance(x, str) for x in ins)):
                raise BenchmarkDefinitionError(f"{tw}: `inputs` must list at least 2 view names")
            if not (isinstance(tgs, list) and tgs and all(isinstance(x, str) for x in tgs)):
                raise BenchmarkDefinitionError(f"{tw}: `targets` must list at least 1 view name")
            if kind not in KINDS:
                raise BenchmarkDefinitionError(f"{tw}: `kind` must be one of {', '.join(KINDS)}, got {kind!r}")
            if set(ins) & set(tgs):
                raise BenchmarkDefinitionError(f"{tw}: views {sorted(set(ins) & set(tgs))} are both inputs and targets")
            tasks.append(Task(scene=str(key), inputs=list(ins), targets=list(tgs), kind=kind))
        scenes.append(SceneSpec(key=str(key), path=data / str(spec["path"]), depth_range=dr, tasks=tasks))
    skipped = {str(k): str(v) for k, v in (doc.get("skipped") or {}).items()}
    return Definition(source=path, data=data, crop=crop, scenes=scenes, skipped=skipped)


def check_task_kinds(scene: Scene, tasks: list[Task]) -> None:
    """Check each task's declared kind against the cameras (see `classify`)."""
    for t in tasks:
        ins = [v.camera for v in find_views(scene, t.inputs, "input")]
        for tv in find_views(scene, t.targets, "target"):
            got = classify(ins, tv.camera)
            if got != t.kind:
                raise BenchmarkDefinitionError(
                    f"benchmark task {t.inputs} -> {tv.name} in scene {t.scene} is declared {t.kind}, "
                    f"but its cameras make it {got}: fix its `kind`"
                )


# ---------------------------------------------------------------------------------------------
# Running the benchmark


@dataclass
class TaskResult:
    task: Task
    result: EvalResult | None
    skipped: str | None = None  # why the model could not run this task


@dataclass
class ModelRun:
    """One model (or baseline) over the whole definition."""

    label: str
    tasks: list[TaskResult]
    seconds: float = 0.0

    def group(self, scene: str, kind: str, views: int) -> list[TargetResult]:
        out = []
        for tr in self.tasks:
            t = tr.task
            if tr.result is not None and t.scene == scene and t.kind == kind and t.views == views:
                out.extend(tr.result.targets)
        return out


def model_views(model) -> int:
    """Input views a model takes: 0 = any number >= 2 (classic, nearest)."""
    return 0 if isinstance(model, str) else int(getattr(model, "num_views", 0) or 0)


def run_benchmark(
    definition: Definition,
    models: list[tuple[str, object]],
    *,
    load: Callable[[Path], Scene] | None = None,
    lpips: metrics.LpipsVGG | None = None,
    batch_size: int = 1,
    device: str = "cpu",
    on_task: Callable[[str, Task, int, int], None] | None = None,
) -> list[ModelRun]:
    """Run every task of `definition` for each (label, model) pair; a model that takes a fixed
    number of views skips the tasks with another number (recorded as skipped).

    Scenes are loaded once (with `load`, default `fadiv_cli.scenes.load_scene`), their task kinds
    checked against the cameras before any rendering.
    """
    if load is None:
        from fadiv_cli.scenes import load_scene as load
    loaded: dict[str, Scene] = {}
    for s in definition.scenes:
        if not s.path.exists():
            raise BenchmarkDefinitionError(
                f"benchmark scene {s.key}: {s.path} does not exist (data folder {definition.data}); pass --data DIR"
            )
        sc = load(s.path)
        check_task_kinds(sc, s.tasks)
        loaded[s.key] = sc
    runs = []
    total = len(definition.tasks)
    for label, model in models:
        run = ModelRun(label=label, tasks=[])
        t0 = time.perf_counter()
        n = 0
        for s in definition.scenes:
            sc = loaded[s.key]
            for task in s.tasks:
                n += 1
                if on_task is not None:
                    on_task(label, task, n, total)
                need = model_views(model)
                if need and need != task.views:
                    run.tasks.append(TaskResult(task, None, f"takes {need} views, task has {task.views}"))
                    continue
                res = evaluate_views(
                    find_views(sc, task.inputs, "input"),
                    find_views(sc, task.targets, "target"),
                    model,
                    scene_range=s.depth_range or sc.depth_range,
                    crop=definition.crop,
                    lpips=lpips,
                    batch_size=batch_size,
                    device=device,
                )
                run.tasks.append(TaskResult(task, res))
        run.seconds = time.perf_counter() - t0
        runs.append(run)
    return runs


@dataclass
class Row:
    """One line of the summary: a (scene, kind, views) group or a mean over scenes."""

    scene: str  # scene key, or "mean"
    kind: str  # interpolation | extrapolation | all
    views: int
    cells: dict[str, tuple[float, float, int] | None]  # label -> (psnr, ssim, targets) or None


def summarise(definition: Definition, runs: list[ModelRun]) -> list[Row]:
    """Rows per (views, scene, kind) with the mean PSNR/SSIM over the group's targets, then per
    view count the means over scenes for each kind and for all targets of a scene."""
    rows: list[Row] = []
    view_counts = sorted({t.views for t in definition.tasks})
    for views in view_counts:
        scene_keys = [s.key for s in definition.scenes if any(t.views == views for t in s.tasks)]
        per_scene: dict[str, dict[tuple[str, str], tuple[float, float, int] | None]] = {}
        for key in scene_keys:
            per_scene[key] = {}
            for kind in KINDS:
                if not any(t.views == views and t.kind == kind for t in definition.tasks if t.scene == key):
                    continue
                cells = {}
                for run in runs:
                    tr = run.group(key, kind, views)
                    cells[run.label] = _cell(tr)
                    per_scene[key][(run.label, kind)] = cells[run.label]
                rows.append(Row(key, kind, views, cells))
            for run in runs:
                per_scene[key][(run.label, "all")] = _cell(
                    run.group(key, "interpolation", views) + run.group(key, "extrapolation", views)
                )
        for kind in KINDS + ("all",):
            cells = {}
            for run in runs:
                vals = [per_scene[k].get((run.label, kind)) for k in scene_keys]
                vals = [v for v in vals if v is not None]
                expected = sum(
                    1 for k in scene_keys
                    if kind == "all" or any(t.views == views and t.kind == kind for t in definition.tasks if t.scene == k)
                )
                if vals and len(vals) == expected:
                    cells[run.label] = (
                        metrics.mean([v[0] for v in vals]),
                        metrics.mean([v[1] for v in vals]),
                        sum(v[2] for v in vals),
                    )
                else:
                    cells[run.label] = None
            if any(c is not None for c in cells.values()):
                rows.append(Row("mean", kind, views, cells))
    return rows


def _cell(targets: list[TargetResult]) -> tuple[float, float, int] | None:
    if not targets:
        return None
    return metrics.mean([t.psnr for t in targets]), metrics.mean([t.ssim for t in targets]), len(targets)


def runs_to_dict(definition: Definition, runs: list[ModelRun], skipped_models: dict[str, str]) -> dict:
    """Everything of a benchmark run as JSON-ready data."""
    rows = summarise(definition, runs)
    return {
        "definition": str(definition.source),
        "data": str(definition.data),
        "crop": definition.crop,
        "models": [r.label for r in runs],
        "skipped_models": skipped_models,
        "skipped_scenes": definition.skipped,
        "summary": [
            {
                "scene": r.scene,
                "kind": r.kind,
                "views": r.views,
                "results": {
                    label: None if c is None else {
                        "psnr": metrics.json_number(c[0]),
                        "psnr_infinite": math.isinf(c[0]),
                        "ssim": c[1],
                        "targets": c[2],
                    }
                    for label, c in r.cells.items()
                },
            }
            for r in rows
        ],
        "runs": [
            {
                "model": run.label,
                "seconds": round(run.seconds, 3),
                "tasks": [
                    {
                        "scene": tr.task.scene,
                        "kind": tr.task.kind,
                        "inputs": tr.task.inputs,
                        "skipped": tr.skipped,
                        "result": tr.result.to_dict() if tr.result is not None else None,
                    }
                    for tr in run.tasks
                ],
            }
            for run in runs
        ],
    }


def markdown_table(
    definition: Definition,
    runs: list[ModelRun],
    skipped_models: dict[str, str],
    command: str,
    source_label: str | None = None,
) -> str:
    """The README's quality section: one table per input-view count, PSNR / SSIM per cell."""
    rows = summarise(definition, runs)
    labels = [r.label for r in runs]
    out = [
        "<!-- generated by `" + command + "`; do not edit by hand -->",
        "",
        f"Held-out real views from `{source_label or definition.source}`: each target view is rendered at its own "
        "camera and compared with the photo. Cells are mean PSNR (dB) / SSIM over the group's targets; "
        "`mean` rows average the scenes (each scene weighs the same). `nearest` is the closest input "
        f"view, unwarped. Border crop: {definition.crop} px.",
        "",
    ]
    for views in sorted({r.views for r in rows}):
        out.append(f"**{views} input views**")
        out.append("")
        out.append("| scene | task | targets | " + " | ".join(labels) + " |")
        out.append("|---|---|---:|" + "---:|" * len(labels))
        for r in (r for r in rows if r.views == views):
            counts = {c[2] for c in r.cells.values() if c is not None}
            n = str(max(counts)) if counts else ""
            scene = "**mean**" if r.scene == "mean" else r.scene
            kind = "all" if r.kind == "all" else r.kind
            cells = [_fmt(r.cells.get(label)) for label in labels]
            out.append(f"| {scene} | {kind} | {n} | " + " | ".join(cells) + " |")
        out.append("")
    notes = []
    for key, why in definition.skipped.items():
        notes.append(f"- scene `{key}` not benchmarked: {why}")
    for label, why in skipped_models.items():
        notes.append(f"- model `{label}` not run: {why}")
    for run in runs:
        n_skip = sum(1 for tr in run.tasks if tr.skipped)
        if n_skip:
            notes.append(f"- `{run.label}` skipped {n_skip} task(s): {next(tr.skipped for tr in run.tasks if tr.skipped)}")
    if notes:
        out.extend(notes)
        out.append("")
    return "\n".join(out)


def _fmt(cell: tuple[float, float, int] | None) -> str:
    if cell is None:
        return "n/a"
    p, s, _ = cell
    ptxt = "inf" if math.isinf(p) else f"{p:.2f}"
    return f"{ptxt} / {s:.3f}"
