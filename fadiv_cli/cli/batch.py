"""`fadiv batch`: render every scene under a folder, loading the model once; resumable and shardable."""

from __future__ import annotations

import json
import time
from pathlib import Path

import click

from fadiv_cli.cli.common import load_model, model_options, parse_views_count, stderr_console, variant_facts


@click.command("batch")
@click.argument("root", type=click.Path(file_okay=False))
@click.option("-t", "--trajectory", default="interpolate", show_default=True, metavar="FILE|NAME",
              help="Trajectory for every scene (file or built-in name).")
@click.option("-o", "--output", "outdir", required=True, type=click.Path(file_okay=False),
              help="Output folder; each scene goes to OUTDIR/<scene>/frames/ (and video.mp4 with --video).")
@click.option("--views", default=None, metavar="A,B[,C]",
              help="Input views for every scene (default: scene.json `inputs`, else the first two).")
@click.option("-n", "--num-frames", type=click.IntRange(min=0), default=None, help="Override the trajectory's frame count.")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=None, help="Video frame rate.")
@click.option("--crf", type=click.IntRange(0, 51), default=18, show_default=True)
@click.option("--format", "frame_format", type=click.Choice(["png", "jpg"]), default="png", show_default=True)
@click.option("--video", is_flag=True, help="Also encode OUTDIR/<scene>/video.mp4 once a scene's frames are complete.")
@click.option("--near", type=float, default=None)
@click.option("--far", type=float, default=None)
@click.option("--scale", type=click.FloatRange(min=0, min_open=True, max=4), default=1.0, show_default=True)
@click.option("--batch-size", type=click.IntRange(min=1), default=None)
@click.option("--shard", default=None, metavar="K/N", help="Render only the K-th of N disjoint slices of the scenes (K from 1).")
@click.option("--report", type=click.Path(dir_okay=False), default=None,
              help="JSON report path (default: OUTDIR/batch_report.json, or batch_report_K_of_N.json with --shard).")
@click.option("--json", "as_json", is_flag=True, help="Print the report on stdout.")
@model_options
def batch_cmd(root, trajectory, outdir, views, num_frames, fps, crf, frame_format, video, near, far, scale,
              batch_size, shard, report, as_json, model_name, checkpoint, allow_untrained, precision,
              mixed_scale, device):
    """Render every scene found under ROOT into OUTDIR/<scene>/.

    A failing scene is reported and skipped; a re-run skips complete scenes and frames. The exit code
    is the number of scenes that failed (0: all fine; capped at 100).
    """
    from fadiv_cli.batch import SceneResult, discover_scenes, parse_shard, scene_key, write_report
    from fadiv_cli.batch import shard as take_shard
    from fadiv_cli.cli.render import prepare_render_job, run_render_job
    from fadiv_cli.depth_range import DepthRange
    from fadiv_cli.errors import BadOptionError, FadivError, OutputError
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    DepthRange.from_options(near, far)
    k, n = parse_shard(shard)
    rootp, outp = Path(root), Path(outdir)
    if not outp.parent.exists():
        raise OutputError(f"output folder {outp.parent} does not exist: create it first")
    scenes = take_shard(discover_scenes(rootp), k, n)
    if not scenes:
        raise BadOptionError(f"no scene found under {rootp}" + (f" in shard {k}/{n}" if n > 1 else ""))
    outp.mkdir(exist_ok=True)
    report_path = Path(report) if report else outp / ("batch_report.json" if n == 1 else f"batch_report_{k}_of_{n}.json")
    need_views, _ = variant_facts(model_name, checkpoint)
    view_count = need_views or parse_views_count(views)
    console = stderr_console()
    model = load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
    meta = {"root": str(rootp), "output": str(outp), "trajectory": trajectory, "model": model.name,
            "shard": f"{k}/{n}"}
    results: list[SceneResult] = []
    interrupted = False
    progress = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[fps]:.2f}/s"), TimeRemainingColumn(), console=console)
    with progress:
        scenes_task = progress.add_task("scenes", total=len(scenes), fps=0.0)
        t_batch = time.perf_counter()
        for scene in scenes:
            key = scene_key(rootp, scene)
            sdir = outp / key
            done_marker = sdir / "done.json"
            res = SceneResult(scene=key, path=str(scene), status="failed")
            t0 = time.perf_counter()
            try:
                if done_marker.is_file() and _same_job(done_marker, trajectory, meta["model"], num_frames):
                    prev = json.loads(done_marker.read_text())
                    res.status, res.frames, res.outputs = "skipped", prev.get("frames", 0), prev.get("outputs", [])
                else:
                    sdir.mkdir(parents=True, exist_ok=True)
                    frames_dir = sdir / "frames"
                    job = prepare_render_job(str(scene), trajectory, str(frames_dir) + "/", views, None, num_frames,
                                             fps, frame_format, scale, None, False, True, False, view_count)
                    summary = run_render_job(job, model, crf=crf, near=near, far=far, batch_size=batch_size,
                                             device=device, console=console, quiet=True, progress=progress)
                    outputs = [str(frames_dir)]
                    if video:
                        vpath = sdir / "video.mp4"
                        _encode(frames_dir, frame_format, summary["frames"], vpath, job["fps"], crf)
                        outputs.append(str(vpath))
                    res.status, res.frames, res.rendered, res.outputs = "done", summary["frames"], summary["rendered"], outputs
                    _write_marker(done_marker, {"trajectory": trajectory, "model": meta["model"],
                                                "num_frames": num_frames, "frames": summary["frames"],
                                                "outputs": outputs})
            except KeyboardInterrupt:
                res.error = "interrupted"
                interrupted = True
            except FadivError as e:
                res.error = str(e)
            except Exception as e:  # one broken scene must not end the night: report it and go on
                res.error = f"{type(e).__name__}: {e}"
            res.seconds = round(time.perf_counter() - t0, 3)
            results.append(res)
            if res.status == "failed":
                console.print(f"[red]failed[/red] {key} ({scene}): {res.error}")
            el = time.perf_counter() - t_batch
            progress.update(scenes_task, advance=1, fps=len(results) / el if el > 0 else 0.0)
            write_report(report_path, results, meta)
            if interrupted:
                break
    failed = sum(r.status == "failed" for r in results)
    _print_table(console, results, report_path)
    if as_json:
        click.echo(report_path.read_text())
    if interrupted:
        console.print("Interrupted: complete scenes and frames are kept; re-run the same command to continue.")
        raise click.exceptions.Exit(130)
    raise click.exceptions.Exit(min(failed, 100))


def _same_job(marker: Path, trajectory: str, model: str, num_frames) -> bool:
    try:
        m = json.loads(marker.read_text())
    except (OSError, ValueError):
        return False
    return m.get("trajectory") == trajectory and m.get("model") == model and m.get("num_frames") == num_frames


def _write_marker(path: Path, data: dict) -> None:
    import os

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _encode(frames_dir: Path, fmt: str, count: int, out: Path, fps: float, crf: int) -> None:
    from fadiv_cli.scenes.base import load_image
    from fadiv_cli.writers import VideoWriter

    w = VideoWriter(out, fps=fps, crf=crf).open()
    try:
        for i in range(count):
            w.write(i, load_image(frames_dir / f"{i:06d}.{fmt}"))
    except BaseException:
        w.abort()
        raise
    w.close()


def _print_table(console, results, report_path):
    from rich.table import Table

    t = Table(title="fadiv batch")
    for c in ("scene", "status", "frames", "seconds", "error"):
        t.add_column(c)
    for r in results:
        t.add_row(r.scene, r.status, str(r.frames), f"{r.seconds:.1f}", (r.error or "")[:80])
    console.print(t)
    console.print(f"report: {report_path}")
