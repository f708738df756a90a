"""Run the quality benchmark: every task of a definition for each renderer, at the benchmark's
depth range and optionally at a loosened one (`definition.LOOSE`); and every RealEstate10k triplet
set (`Definition.triplet_sets`), in the dataset's units (`fadiv_cli.evaluation.triplets`), once per
renderer (the range setting does not apply: the planes are the model's own, as in training)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from fadiv_cli import metrics
from fadiv_cli.errors import FadivError
from fadiv_cli.models import get_model
from fadiv_cli.models.registry import get_renderer_spec, list_variants
from fadiv_cli.evaluation.definition import TIGHT, BenchmarkDefinitionError, Definition, RangeSetting, Task, check_task_kinds
from fadiv_cli.evaluation.targets import NEAREST, EvalResult, TargetResult, evaluate_views, find_views
from fadiv_cli.scenes import load_scene
from fadiv_cli.scenes.base import Scene

TaskCallback = Callable[[str, Task, int, int], None]
TripletCallback = Callable[[str, str, int], None]  # (model label, triplet set, number of triplets)


@dataclass
class TaskResult:
    task: Task
    result: EvalResult | None
    skipped: str | None = None  # why the model could not run this task


@dataclass
class TripletSetResult:
    """A triplet set's metrics per task ({task: {"count", "psnr", "ssim", "lpips"}}), or why not run."""

    key: str
    tasks: dict | None
    skipped: str | None = None


@dataclass
class ModelRun:
    """One model (or baseline) over the whole definition at one range setting."""

    label: str
    tasks: list[TaskResult]
    seconds: float = 0.0
    setting: RangeSetting = TIGHT
    triplets: list[TripletSetResult] = field(default_factory=list)  # with the first range setting only

    @property
    def column(self) -> str:
        """The model's label with the range setting's suffix: one table column per run."""
        return self.label + self.setting.suffix

    def group(self, scene: str, kind: str, views: int) -> list[TargetResult]:
        out = []
        for tr in self.tasks:
            t = tr.task
            if tr.result is not None and t.scene == scene and t.kind == kind and t.views == views:
                out.extend(tr.result.targets)
        return out


def benchmark_models(names: list[str] | None, checkpoints: list[Path], precision: str = "auto",
                     device: str = "cpu") -> tuple[list[tuple[str, object]], dict[str, str]]:
    """[(label, model)] to benchmark and {label: why not run}.

    `names` None: `nearest`, `classic`, then every registered variant that has weights; those
    without weights (or whose bundled weights do not load) are listed with the reason instead;
    the variants for the tests alone (`test_only`) are left out.
    Explicit names must all load (their errors pass through). Each checkpoint is added as
    "<its variant> (<file name>)".
    """
    explicit = names is not None
    if names is None:
        names = [NEAREST, "classic"] + [v.name for v in list_variants() if not v.test_only]
    chosen, skipped = [], {}
    for name in names:
        spec = get_renderer_spec(name)
        if not explicit and spec.learned and spec.weights_path is None:
            skipped[name] = f"variant {name} has no trained weights"
        else:
            try:
                chosen.append((name, get_model(name, precision=precision, device=device)))
            except FadivError as e:
                if explicit:
                    raise
                skipped[name] = str(e)
    for ck in checkpoints:
        model = get_model(None, checkpoint=Path(ck), precision=precision, device=device)
        chosen.append((f"{model.name} ({Path(ck).name})", model))
    return chosen, skipped


def model_views(model) -> int:
    """Input views a model takes: 0 = any number >= 2 (classic, nearest)."""
    return model.num_views or 0


def uses_depth_range(model) -> bool:
    """Whether the depth range changes what the model renders (not for the nearest baseline)."""
    return model.num_planes > 0


def run_benchmark(
    definition: Definition,
    models: list[tuple[str, object]],
    *,
    settings: tuple[RangeSetting, ...] = (TIGHT,),
    load: Callable[[Path], Scene] = load_scene,
    lpips: metrics.LpipsVGG | None = None,
    batch_size: int = 1,
    device: str = "cpu",
    on_task: TaskCallback | None = None,
    on_triplets: TripletCallback | None = None,
) -> list[ModelRun]:
    """Run every task of `definition` for each (label, model) pair and each range setting (only
    the first for models the range does not affect); a model that takes a fixed number of views
    skips the tasks with another number (recorded as skipped).

    Scenes are loaded once (with `load`), their task kinds checked against the cameras, and the
    triplet lists read, before any rendering. Runs come back model by model, settings in the given
    order; the triplet sets are run with each model's first setting (`ModelRun.triplets`).
    """
    loaded = _load_scenes(definition, load)
    lists = _load_triplet_sets(definition)
    runs = []
    for label, model in models:
        for k, setting in enumerate(settings if uses_depth_range(model) else settings[:1]):
            progress = None if on_task is None else (
                lambda task, n, total, col=label + setting.suffix: on_task(col, task, n, total))
            run = _run_model(definition, loaded, label, model, setting, progress,
                             lpips=lpips, batch_size=batch_size, device=device)
            if k == 0:
                t0 = time.perf_counter()
                run.triplets = [_run_triplets(ts, lists[ts.key], label, model, definition.crop, lpips, device,
                                              on_triplets) for ts in definition.triplet_sets]
                run.seconds += time.perf_counter() - t0
            runs.append(run)
    return runs


def _load_triplet_sets(definition: Definition) -> dict[str, list]:
    """Every triplet list read and its split folder checked, before any rendering."""
    from fadiv_cli.evaluation.triplets import read_triplets

    out = {}
    for ts in definition.triplet_sets:
        if not ts.split.is_dir():
            raise BenchmarkDefinitionError(f"benchmark triplet set {ts.key}: split folder {ts.split} does not exist "
                                           f"(data folder {definition.data}); pass --data DIR or fix its `split:`")
        out[ts.key] = read_triplets(ts.triplets)
    return out


def _run_triplets(ts, triplets: list, label: str, model, crop: int, lpips, device: str,
                  on_triplets: TripletCallback | None) -> TripletSetResult:
    from fadiv_cli.evaluation.triplets import evaluate_triplets

    need = model_views(model)
    have = len(triplets[0].sources)
    if need and need != have:
        return TripletSetResult(ts.key, None, f"takes {need} views, triplets have {have} sources")
    if on_triplets is not None:
        on_triplets(label, ts.key, len(triplets))
    return TripletSetResult(ts.key, evaluate_triplets(ts.split, triplets, model, crop=crop, lpips=lpips,
                                                      device=device, size=ts.size))


def _load_scenes(definition: Definition, load: Callable[[Path], Scene]) -> dict[str, Scene]:
    loaded: dict[str, Scene] = {}
    for s in definition.scenes:
        if not s.path.exists():
            raise BenchmarkDefinitionError(
                f"benchmark scene {s.key}: {s.path} does not exist (data folder {definition.data}); pass --data DIR"
            )
        sc = load(s.path)
        check_task_kinds(sc, s.tasks)
        loaded[s.key] = sc
    return loaded


def _run_model(definition: Definition, loaded: dict[str, Scene], label: str, model, setting: RangeSetting,
               progress, **options) -> ModelRun:
    run = ModelRun(label=label, tasks=[], setting=setting)
    t0 = time.perf_counter()
    total = len(definition.tasks)
    need = model_views(model)
    for s in definition.scenes:
        sc = loaded[s.key]
        for task in s.tasks:
            if progress is not None:
                progress(task, len(run.tasks) + 1, total)
            if need and need != task.views:
                run.tasks.append(TaskResult(task, None, f"takes {need} views, task has {task.views}"))
                continue
            res = evaluate_views(find_views(sc, task.inputs, "input"), find_views(sc, task.targets, "target"), model,
                                 scene_range=setting.apply(s.depth_range or sc.depth_range), units=sc.units,
                                 crop=definition.crop,
                                 **options)
            run.tasks.append(TaskResult(task, res))
    run.seconds = time.perf_counter() - t0
    return run
