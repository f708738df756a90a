"""`fadiv batch`: render every scene under a folder, loading the model once; resumable and shardable."""

from __future__ import annotations

import time
from pathlib import Path

import click

from fadiv_cli.cli.common import FiniteFloatRange, fps_option_callback

from fadiv_cli.cli.common import (
    depth_range_options,
    views_option,
    load_model,
    model_options,
    parse_views_count,
    stderr_console,
    stop_on_signals,
    variant_facts,
)


@click.command("batch")
@click.argument("root", type=click.Path(file_okay=False))
@click.option("-t", "--trajectory", default="interpolate", show_default=True, metavar="FILE|NAME",
              help="Trajectory for every scene (file or built-in name).")
@click.option("-o", "--output", "outdir", default=None, type=click.Path(file_okay=False),
              help="Output folder; each scene goes to OUTDIR/<scene>/frames/ (and video.mp4 with --video). "
                   "Required unless --count.")
@click.option("--merge-reports", is_flag=True,
              help="Merge the shards' reports OUTDIR/batch_report_K_of_N.json into OUTDIR/batch_report.json "
                   "(the shards found and those missing) and exit.")
@click.option("--count", is_flag=True,
              help="Print the number of scenes under ROOT (e.g. the size of a job array: sbatch --array=1-N) "
                   "and exit.")
@views_option(help="Input views for every scene (default: each scene's inputs, else a pair chosen to fit the "
              "trajectory, as for `fadiv render`).")
@click.option("-n", "--num-frames", type=click.IntRange(min=0), default=None, help="Override the trajectory's frame count.")
@click.option("--fps", type=float, default=None, callback=fps_option_callback, help="Video frame rate.")
@click.option("--crf", type=click.IntRange(0, 51), default=18, show_default=True)
@click.option("--format", "frame_format", type=click.Choice(["png", "jpg"]), default="png", show_default=True)
@click.option("--video", is_flag=True, help="Also encode OUTDIR/<scene>/video.mp4 once a scene's frames are complete.")
@click.option("--depth", is_flag=True,
              help="Also write each frame's depth in scene units into OUTDIR/<scene>/depth/ (as fadiv render "
                   "--depth DIR: .npy, 16-bit PNG, colour preview, depth.json).")
@click.option("--cameras", "cameras_format", type=click.Choice(["fadiv", "colmap", "nerfstudio"]), default=None,
              help="Also write every frame's camera: OUTDIR/<scene>/cameras.json (fadiv), transforms.json "
                   "(nerfstudio) or sparse/0/ (a COLMAP text model; `fadiv render OUTDIR/<scene>` reads it back).")
@depth_range_options
@click.option("--scale", type=FiniteFloatRange(min=0, min_open=True, max=4), default=1.0, show_default=True)
@click.option("--batch-size", type=click.IntRange(min=1), default=None)
@click.option("--shard", default=None, metavar="K/N", help="Render only the K-th of N disjoint slices of the scenes (K from 1).")
@click.option("--report", type=click.Path(dir_okay=False), default=None,
              help="JSON report path (default: OUTDIR/batch_report.json, or batch_report_K_of_N.json with --shard).")
@click.option("--json", "as_json", is_flag=True, help="Print the report on stdout.")
@click.option("--preview/--no-preview", default=True, show_default=True,
              help="Draw OUTDIR/<scene>/preview.png (cameras, trajectory, frames) for the HTML report "
                   "OUTDIR/report.html (needs matplotlib; without it the report says so).")
@model_options
def batch_cmd(root, trajectory, outdir, merge_reports, count, views, num_frames, fps, crf, frame_format, video, depth,
              cameras_format, depth_range, scale,
              batch_size, shard, report, as_json, preview, model_name, checkpoint, allow_untrained, precision,
              mixed_scale, device):
    """Render every scene found under ROOT into OUTDIR/<scene>/.

    A failing scene is reported and skipped; a re-run skips complete scenes and frames. The exit code
    is the number of scenes that failed (0: all fine; capped at 100).
    """
    from fadiv_cli.batch import BatchSettings, batch_scenes, lock_reports, parse_shard
    from fadiv_cli.render_job import check_model_outputs, check_render_options, model_settings

    if count:
        from fadiv_cli.batch import discover_scenes

        click.echo(len(discover_scenes(Path(root))))
        return
    if outdir is None:
        raise click.UsageError("Missing option '-o' / '--output'.")
    if merge_reports:
        from fadiv_cli.batch import merge_shard_reports

        path, merged = merge_shard_reports(Path(outdir))
        click.echo(f"{path}: shards {merged['shards']}, {merged['done'] + merged['skipped']} scene(s) complete, "
                   f"{merged['failed']} failed, {merged['interrupted']} interrupted"
                   + (f"; missing shards {merged['shards_missing']}" if merged["shards_missing"] else ""), err=True)
        if as_json:
            click.echo(path.read_text())
        return
    stop_on_signals()
    from fadiv_cli.cli import env

    env.memory_limit()  # FADIV_MEMORY_LIMIT checked once, before any scene (not failing each of them)
    if depth:  # a model without depth is refused before the output folder is made
        check_render_options(False, False, views, model_name, checkpoint, False, True)
    k, n = parse_shard(shard)
    rootp, outp = Path(root), Path(outdir)
    if report:
        from fadiv_cli.writers import check_creatable

        check_creatable(Path(report).parent, "--report folder")
    new_out = not outp.exists()
    scenes = batch_scenes(rootp, outp, k, n)
    report_path = Path(report) if report else outp / ("batch_report.json" if n == 1 else f"batch_report_{k}_of_{n}.json")
    html_path = outp / ("report.html" if n == 1 else f"report_{k}_of_{n}.html")
    for lock in lock_reports(report_path, html_path):  # one batch per report: given back when the command ends
        click.get_current_context().call_on_close(lock.release)
    if not scenes:  # a job array's task past the last scene: nothing to do is not a failure
        from fadiv_cli.batch import empty_shard_note, write_report

        write_report(report_path, [], {"root": str(rootp), "output": str(outp), "trajectory": trajectory,
                                       "model": model_name, "shard": f"{k}/{n}"})
        click.echo(f"Note: {empty_shard_note(rootp, k, n)}", err=True)
        if as_json:
            click.echo(report_path.read_text())
        return
    need_views, _ = variant_facts(model_name, checkpoint)
    console = stderr_console()
    if new_out:
        console.print(f"Note: created the output folder {outp}", markup=False, highlight=False)
    model = load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
    check_model_outputs(model, masks=False, depth=depth)
    settings = BatchSettings(trajectory=trajectory, views=views, view_count=need_views or parse_views_count(views),
                             num_frames=num_frames, fps=fps, crf=crf, frame_format=frame_format, video=video,
                             depth=depth, cameras=cameras_format,
                             depth_range=depth_range, scale=scale, batch_size=batch_size, device=device,
                             model_settings=model_settings(model_name, checkpoint, precision, mixed_scale))
    meta = {"root": str(rootp), "output": str(outp), "trajectory": trajectory, "model": model.name,
            "shard": f"{k}/{n}"}
    from fadiv_cli.report import BatchHtmlReport

    html = BatchHtmlReport(html_path, meta, preview=preview,
                           frame_format=frame_format)
    run = _render_all(scenes, rootp, outp, model, settings, meta, report_path, console, html)
    _print_table(console, run.results, report_path, html.path)
    if as_json:
        click.echo(report_path.read_text())
    if run.interrupted:
        how = "Terminated" if run.terminated else "Interrupted"
        console.print(f"{how}: complete scenes and frames are kept; re-run the same command to continue.")
        raise click.exceptions.Exit(143 if how == "Terminated" else 130)
    raise click.exceptions.Exit(min(run.failed, 100))


def _render_all(scenes, rootp, outp, model, settings, meta, report_path, console, html):
    """`fadiv_cli.batch.run_batch` with one progress bar over the scenes and one per scene."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from fadiv_cli.batch import run_batch
    from fadiv_cli.cli.render import render_with_progress

    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[fps]:.2f}/s"), TimeRemainingColumn(), console=console)

    def run_job(job):
        for note in job.output_notes:  # what was found at the scene's output (a dead run's leftovers, ...)
            console.print(f"Note: {job.out}: {note}", markup=False, highlight=False)
        return render_with_progress(job, model, console=console, crf=settings.crf,
                                    batch_size=settings.batch_size, device=settings.device,
                                    progress=progress)

    done = []

    def on_scene(res):
        done.append(res)
        if res.status == "failed":
            console.print(f"[red]failed[/red] {res.scene} ({res.path}): {res.error}")
        el = time.perf_counter() - t_batch
        progress.update(scenes_task, advance=1, fps=len(done) / el if el > 0 else 0.0)

    with progress:
        scenes_task = progress.add_task("scenes", total=len(scenes), fps=0.0)
        t_batch = time.perf_counter()
        return run_batch(scenes, rootp, outp, settings, model.name, run_job, report_path=report_path, meta=meta,
                         html=html, on_scene=on_scene)


def _print_table(console, results, report_path, html_path):
    from rich.table import Table

    t = Table(title="fadiv batch")
    for c in ("scene", "status", "frames", "seconds", "error"):
        t.add_column(c)
    for r in results:
        t.add_row(r.scene, r.status, str(r.frames), f"{r.seconds:.1f}", (r.error or "")[:80])
    console.print(t)
    console.print(f"report: {report_path}")
    console.print(f"HTML report: {html_path}")
