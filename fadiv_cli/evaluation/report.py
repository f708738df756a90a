"""Aggregate benchmark runs and write them as JSON-ready data or as the README's Markdown table.

A group (scene, kind, number of inputs) is the mean over its targets; a "mean" row is the mean
over the scene groups of that kind, so every scene weighs the same however many targets it has.
Each run is one column (`ModelRun.column`: the model's label, with a suffix for a loosened range).
`stability_markdown` writes the temporal-stability figures of one trajectory; `splice_readme` puts a
generated block between its markers in a README.
"""

from __future__ import annotations

import math
import shlex
from dataclasses import dataclass
from pathlib import Path

from fadiv_cli import metrics
from fadiv_cli.evaluation.cameras import KINDS
from fadiv_cli.evaluation.definition import LOOSE, TIGHT, Definition
from fadiv_cli.evaluation.runner import ModelRun
from fadiv_cli.evaluation.stability import StabilityResult
from fadiv_cli.evaluation.targets import TargetResult


def readme_markers(block: str) -> tuple[str, str]:
    """The begin and end markers of a generated README block ("quality", "stability")."""
    return f"<!-- {block}:begin -->", f"<!-- {block}:end -->"


README_BEGIN, README_END = readme_markers("quality")

Cell = tuple[float, float, int]  # (mean PSNR, mean SSIM, targets)


@dataclass
class Row:
    """One line of the summary: a (scene, kind, views) group or a mean over scenes."""

    scene: str  # scene key, or "mean"
    kind: str  # interpolation | extrapolation | all
    views: int
    cells: dict[str, Cell | None]  # column -> (psnr, ssim, targets) or None


def summarise(definition: Definition, runs: list[ModelRun]) -> list[Row]:
    """Rows per (views, scene, kind) with the mean PSNR/SSIM over the group's targets, then per
    view count the means over scenes for each kind and for all targets of a scene."""
    rows: list[Row] = []
    for views in sorted({t.views for t in definition.tasks}):
        keys = [s.key for s in definition.scenes if any(t.views == views for t in s.tasks)]
        kinds = {k: [kind for kind in KINDS if _has(definition, k, kind, views)] for k in keys}
        per_scene = {(k, kind): {r.column: _cell(_targets(r, k, kind, views)) for r in runs}
                     for k in keys for kind in kinds[k] + ["all"]}
        rows += [Row(k, kind, views, per_scene[(k, kind)]) for k in keys for kind in kinds[k]]
        for kind in KINDS + ("all",):
            scenes = [k for k in keys if kind == "all" or kind in kinds[k]]
            cells = {r.column: _mean_cell([per_scene[(k, kind)][r.column] for k in scenes]) for r in runs}
            if any(c is not None for c in cells.values()):
                rows.append(Row("mean", kind, views, cells))
    return rows


def _has(definition: Definition, scene: str, kind: str, views: int) -> bool:
    return any(t.views == views and t.kind == kind and t.scene == scene for t in definition.tasks)


def _targets(run: ModelRun, scene: str, kind: str, views: int) -> list[TargetResult]:
    if kind == "all":
        return run.group(scene, "interpolation", views) + run.group(scene, "extrapolation", views)
    return run.group(scene, kind, views)


def _cell(targets: list[TargetResult]) -> Cell | None:
    if not targets:
        return None
    return metrics.mean([t.psnr for t in targets]), metrics.mean([t.ssim for t in targets]), len(targets)


def _mean_cell(cells: list[Cell | None]) -> Cell | None:
    """The mean over scenes, or None unless every scene has a value."""
    if not cells or any(c is None for c in cells):
        return None
    return metrics.mean([c[0] for c in cells]), metrics.mean([c[1] for c in cells]), sum(c[2] for c in cells)


def runs_to_dict(definition: Definition, runs: list[ModelRun], skipped_models: dict[str, str]) -> dict:
    """Everything of a benchmark run as JSON-ready data. `summary` results are keyed by column."""
    return {
        "definition": str(definition.source) if definition.source is not None else None,
        "data": str(definition.data),
        "crop": definition.crop,
        "models": list(dict.fromkeys(r.label for r in runs)),
        "columns": [r.column for r in runs],
        "skipped_models": skipped_models,
        "skipped_scenes": definition.skipped,
        "summary": [
            {"scene": r.scene, "kind": r.kind, "views": r.views,
             "results": {col: _cell_dict(c) for col, c in r.cells.items()}}
            for r in summarise(definition, runs)
        ],
        "runs": [_run_dict(run) for run in runs],
        "triplet_sets": [{"key": ts.key, "split": str(ts.split), "triplets": str(ts.triplets)}
                         for ts in definition.triplet_sets],
    }


def _cell_dict(c: Cell | None) -> dict | None:
    if c is None:
        return None
    return {"psnr": metrics.json_number(c[0]), "psnr_infinite": math.isinf(c[0]), "ssim": c[1], "targets": c[2]}


def _run_dict(run: ModelRun) -> dict:
    return {
        "model": run.label,
        "column": run.column,
        "range": {"setting": run.setting.name, "near_scale": run.setting.near_scale,
                  "far_scale": run.setting.far_scale},
        "seconds": round(run.seconds, 3),
        "triplets": [{"key": tr.key, "skipped": tr.skipped, "tasks": _triplet_tasks_dict(tr.tasks)}
                     for tr in run.triplets],
        "tasks": [
            {"scene": tr.task.scene, "kind": tr.task.kind, "inputs": tr.task.inputs, "skipped": tr.skipped,
             "result": tr.result.to_dict() if tr.result is not None else None}
            for tr in run.tasks
        ],
    }


def _triplet_tasks_dict(tasks: dict | None) -> dict | None:
    if tasks is None:
        return None
    return {task: {**m.to_dict(), "psnr": metrics.json_number(m.psnr), "psnr_infinite": math.isinf(m.psnr)}
            for task, m in tasks.items()}


def markdown_table(definition: Definition, runs: list[ModelRun], skipped_models: dict[str, str], command: str,
                   source_label: str | None = None) -> str:
    """The README's quality section: one table per input-view count, PSNR / SSIM per cell; a
    loosened-range column also gives its PSNR change against the model's column at the benchmark's range."""
    rows = summarise(definition, runs)
    loose = [r for r in runs if r.setting != TIGHT]
    if definition.scenes:
        intro = (f"Held-out real views from `{source_label or definition.source}`: each target view is rendered at "
                 "its own camera and compared with the photo. Cells are mean PSNR (dB) / SSIM over the group's "
                 "targets; `mean` rows average the scenes (each scene weighs the same). `nearest` is the closest "
                 f"input view, unwarped. Border crop: {definition.crop} px.")
    else:
        intro = f"RealEstate10k triplet sets only (no scene definition). Border crop: {definition.crop} px."
    if loose and definition.scenes:
        intro += (f" Columns marked `{LOOSE.suffix.lstrip(', ')}` render with the depth range loosened to "
                  f"[near x{LOOSE.near_scale:g}, far x{LOOSE.far_scale:g}] (as a user's rough guess would be); "
                  "in brackets the PSNR change against the benchmark's range.")
    out = ["<!-- generated by `" + command + "`; do not edit by hand -->", "", intro, ""]
    for views in sorted({r.views for r in rows}):
        out += _view_table(views, [r for r in rows if r.views == views], runs)
    if definition.triplet_sets:
        out += _triplet_table(definition, [r for r in runs if r.triplets])
    notes = _notes(definition, runs, skipped_models)
    if notes:
        out += notes + [""]
    return "\n".join(out)


def _view_table(views: int, rows: list[Row], runs: list[ModelRun]) -> list[str]:
    tight_of = {r.label: r.column for r in runs if r.setting == TIGHT}
    out = [f"**{views} input views**", "",
           "| scene | task | targets | " + " | ".join(r.column for r in runs) + " |",
           "|---|---|---:|" + "---:|" * len(runs)]
    for row in rows:
        counts = {c[2] for c in row.cells.values() if c is not None}
        n = str(max(counts)) if counts else ""
        scene = "**mean**" if row.scene == "mean" else row.scene
        cells = []
        for run in runs:
            ref = row.cells.get(tight_of.get(run.label)) if run.setting != TIGHT else None
            cells.append(_fmt(row.cells.get(run.column), ref))
        out.append(f"| {scene} | {row.kind} | {n} | " + " | ".join(cells) + " |")
    return out + [""]


def _triplet_table(definition: Definition, runs: list[ModelRun]) -> list[str]:
    """The RealEstate10k-protocol sets: one row per (set, task), PSNR / SSIM per model (`n/a`: not run)."""
    out = ["**RealEstate10k protocol** (triplet lists of `fadiv triplets`, rendered in the dataset's units as "
           "`fadiv eval SPLIT --triplets LIST`; the model's own planes, no rescale)", "",
           "| set | task | triplets | " + " | ".join(r.label for r in runs) + " |",
           "|---|---|---:|" + "---:|" * len(runs)]
    for ts in definition.triplet_sets:
        results = [next((t for t in r.triplets if t.key == ts.key), None) for r in runs]
        tasks = [task for task in KINDS if any(t is not None and t.tasks and task in t.tasks for t in results)]
        for task in tasks:
            counts = {t.tasks[task].count for t in results if t is not None and t.tasks and task in t.tasks}
            cells = []
            for t in results:
                m = t.tasks.get(task) if t is not None and t.tasks else None
                cells.append(_fmt((m.psnr, m.ssim, m.count)) if m else "n/a")
            out.append(f"| {ts.key} | {task} | {max(counts)} | " + " | ".join(cells) + " |")
    return out + [""]


def _notes(definition: Definition, runs: list[ModelRun], skipped_models: dict[str, str]) -> list[str]:
    notes = [f"- scene `{key}` not benchmarked: {why}" for key, why in definition.skipped.items()]
    notes += [f"- model `{label}` not run: {why}" for label, why in skipped_models.items()]
    for run in runs:
        skipped = [tr.skipped for tr in run.tasks if tr.skipped]
        if skipped and run.setting == TIGHT:
            notes.append(f"- `{run.label}` skipped {len(skipped)} task(s): {skipped[0]}")
        notes += [f"- `{run.label}` did not run triplet set `{t.key}`: {t.skipped}" for t in run.triplets if t.skipped]
    return notes


def _fmt(cell: Cell | None, ref: Cell | None = None) -> str:
    if cell is None:
        return "n/a"
    p, s, _ = cell
    txt = f"{'inf' if math.isinf(p) else f'{p:.2f}'} / {s:.3f}"
    if ref is not None and math.isfinite(p) and math.isfinite(ref[0]):
        txt += f" ({p - ref[0]:+.2f})"
    return txt


def splice_readme(text: str, table: str, block: str = "quality") -> str:
    """`text` with the lines between the block's markers replaced by `table`; ValueError when the
    markers are missing."""
    begin, end = readme_markers(block)
    if not has_readme_block(text, block):
        raise ValueError(f"no {begin} ... {end} block")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{begin}\n{table.rstrip()}\n{end}{tail}"


def has_readme_block(text: str, block: str = "quality") -> bool:
    begin, end = readme_markers(block)
    return begin in text and end in text


def stability_markdown(res: StabilityResult, command: str) -> str:
    """The README's stability section: one row per segment and per kind (see `stability`)."""
    out = ["<!-- generated by `" + command + "`; do not edit by hand -->", "",
           f"`{res.model}` along the trajectory, {len(res.frames)} frames; {res.depth}. Change: mean |frame - "
           "previous frame| in grey levels (0-255); motion: how far the camera step moves the scene's middle plane "
           f"(depth {res.middle_depth:.3g}), in pixels; 2nd diff: mean |next - 2 x frame + previous| (a frame that "
           "jumps and comes back raises it; on a textured scene steady motion of a pixel or more per frame does "
           "too). A render that follows the camera has the same change per pixel of motion in every segment. "
           "Rigid change: what the step would change in the frame itself moved as one image with the middle plane "
           "(a sharper frame changes more for the same motion, as steady as it may be); relative: change over "
           "rigid change, near 1 for a frame that moves rigidly whatever the step, so it compares renders of "
           "unlike sharpness (parallax off the middle plane moves it too).", "",
           "| frames | segment | change | motion (px) | change / px | rigid change | relative | 2nd diff | max 2nd diff |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for s in res.segments:
        out.append(f"| {s.first}-{s.last} | {s.kind} | {_num(s.change)} | {_num(s.motion_px)} | "
                   f"{_num(s.change_per_px)} | {_num(s.rigid_change)} | {_num(s.relative, 3)} | "
                   f"{_num(s.second_diff)} | {_num(s.max_second_diff)} |")
    for kind, m in res.kind_summary().items():
        out.append(f"| all {m['frames']} | **{kind}** | {_num(m['change'])} | {_num(m['motion_px'])} | "
                   f"{_num(m['change_per_px'])} | {_num(m['rigid_change'])} | {_num(m['relative'], 3)} | "
                   f"{_num(m['second_diff'])} | |")
    return "\n".join(out + [""])


def _num(v: float | None, digits: int = 2) -> str:
    return "" if v is None else f"{v:.{digits}f}"


def command_line(name: str, options: list[tuple[str, object]]) -> str:
    """`fadiv bench NAME` with the options that were given (value None or False: left out; True: a
    flag; option "": an argument)."""
    args = [f"fadiv bench {name}"]
    for opt, value in options:
        if value is True:
            args.append(opt)
        elif value not in (None, False):
            args += ([opt] if opt else []) + [shlex.quote(str(value))]
    return " ".join(args)


def check_markdown_outputs(out_path: str | None, readme_path: str | None, block: str) -> None:
    """Refuse a missing --out folder and a --readme without the block's markers, before any work."""
    from fadiv_cli.errors import OutputError
    from fadiv_cli.writers import check_output_file

    if out_path is not None:
        check_output_file(out_path, overwrite=True, folder_hint="create it first (or change --out)")
    if readme_path is not None and not has_readme_block(Path(readme_path).read_text(), block):
        begin, end = readme_markers(block)
        raise OutputError(f"{readme_path} has no {begin} ... {end} block: add one where the table goes")


def write_markdown_outputs(md: str, out_path: str | None, readme_path: str | None, block: str) -> list[tuple[str, str]]:
    """The Markdown to `out_path` and into the `block` of `readme_path` (each written whole or not at
    all); returns what was done, ("wrote", path) and ("updated", path)."""
    from fadiv_cli.atomic import atomic_write_text

    done = []
    if out_path is not None:
        atomic_write_text(Path(out_path), md)
        done.append(("wrote", str(out_path)))
    if readme_path is not None:
        atomic_write_text(Path(readme_path), splice_readme(Path(readme_path).read_text(), md, block))
        done.append(("updated", str(readme_path)))
    return done
