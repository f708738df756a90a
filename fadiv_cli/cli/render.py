"""`fadiv render`: posed photos + trajectory -> video or frames (and soft masks)."""

from __future__ import annotations

import json

import click

from fadiv_cli.cli.common import FiniteFloatRange, fps_option_callback

from fadiv_cli.cli.common import (
    depth_range_options,
    load_model,
    model_options,
    stderr_console,
    stop_on_signals,
    views_option,
)


@click.command("render")
@click.argument("scene", metavar="SCENE")
@click.option("-t", "--trajectory", default="interpolate", show_default=True, metavar="FILE|NAME",
              help="Trajectory file (YAML/JSON, nerfstudio camera_path.json, RealEstate10k .txt) or a built-in name.")
@click.option("-o", "--output", required=True, metavar="OUT.mp4|DIR/",
              help="Video file (.mp4), or a folder (trailing / or existing) for frames 000000.png, ...")
@views_option("--views", "--inputs", help="Input views by name or 0-based index (default: the scene's inputs, else a "
              "pair chosen to fit the trajectory; see `fadiv views SCENE`).")
@click.option("--frames", "frames_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of a RealEstate10k sequence's frames (default: beside the .txt, named like it).")
@click.option("-n", "--num-frames", type=click.IntRange(min=0), default=None,
              help="Override the trajectory's number of frames.")
@click.option("--fps", type=float, default=None, callback=fps_option_callback, help="Video frame rate (default: the trajectory's, else 30).")
@click.option("--crf", type=click.IntRange(0, 51), default=18, show_default=True, help="H.264 quality (lower is better).")
@click.option("--format", "frame_format", type=click.Choice(["png", "jpg", "jpeg"]), default="png", show_default=True,
              callback=lambda ctx, p, v: "jpg" if v == "jpeg" else v,
              help="Frame file format when writing a folder (jpeg = jpg).")
@click.option("--jpeg-quality", type=click.IntRange(1, 100), default=95, show_default=True,
              help="JPEG quality of jpg frames.")
@click.option("--dataparser-transforms", "dataparser", type=click.Path(dir_okay=False), default=None, metavar="FILE",
              help="nerfstudio run's dataparser_transforms.json for a camera path in the viewer's frame "
                   "(default: looked for beside the path, the scene and in outputs/*/*/*/).")
@click.option("--no-undistort", is_flag=True,
              help="Use COLMAP images with lens distortion as they are (default: undistort when it moves the "
                   "corners by more than 1 px).")
@click.option("--background", default=None, metavar="white|black|R,G,B",
              help="Colour behind transparent (RGBA) input images (default: white for Blender scenes, else "
                   "alpha is dropped).")
@depth_range_options
@click.option("--scale", type=FiniteFloatRange(min=0, min_open=True, max=4), default=1.0, show_default=True,
              help="Resize inputs and output by this factor (K scaled).")
@click.option("--batch-size", type=click.IntRange(min=1), default=None, help="Target poses per forward pass.")
@click.option("--masks", "masks_dir", type=click.Path(file_okay=False), default=None,
              help="Write per-plane soft masks per frame (PNG per plane + float16 .npy) into this folder.")
@click.option("--mask-video", is_flag=True, help="Also write a tiled soft-mask video beside the RGB video.")
@click.option("--depth", "depth_dir", type=click.Path(file_okay=False), default=None, metavar="DIR",
              help="Write each frame's depth in scene units into this folder: NNNNNN.npy (float32, NaN: no view "
                   "sees the pixel), NNNNNN.png (16-bit), NNNNNN_color.png (preview) and depth.json (how to read "
                   "them). For models that know each pixel's plane (`fadiv models`, column --depth).")
@click.option("--depth-video", is_flag=True, help="Also write a colour-mapped depth video OUT_depth.mp4 beside the "
              "RGB video.")
@click.option("--cameras", "cameras_out", default=None, metavar="FILE.json|DIR",
              help="Write every frame's camera (K, R, t world-to-camera in the scene's world) into FILE.json "
                   "(the convention written in the file), or as --cameras-format says.")
@click.option("--cameras-format", type=click.Choice(["fadiv", "colmap", "nerfstudio"]), default="fadiv",
              show_default=True,
              help="--cameras as fadiv's JSON, a COLMAP text model (a folder: e.g. -o OUT/images/ --cameras "
                   "OUT/sparse/0, read back by `fadiv render OUT`) or a nerfstudio transforms.json.")
@click.option("--resume", is_flag=True, help="Skip frames that already exist in the output folder.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout (and nothing else there).")
@click.option("--preview", is_flag=True,
              help="Before rendering, write OUT_preview.png beside the output: the cameras, the trajectory and "
                   "6 small frames (needs matplotlib).")
@click.option("--report", type=click.Path(dir_okay=False), default=None, metavar="FILE.html",
              help="Write an HTML report of the render (video or frames, inputs, preview, masks, figures).")
@model_options
def render_cmd(scene, trajectory, output, views, frames_dir, num_frames, fps, crf, frame_format, jpeg_quality,
               dataparser, no_undistort, background, depth_range, scale,
               batch_size, masks_dir, mask_video, depth_dir, depth_video, cameras_out, cameras_format, resume,
               overwrite, as_json, preview, report, model_name, checkpoint, allow_untrained, precision, mixed_scale, device):
    """Render a fly-through of SCENE (a scene folder or pose file, or skimage:motorcycle)."""
    from fadiv_cli.render_job import InputOptions, check_render_options, model_settings, prepare_render_job
    from fadiv_cli.report import check_report_path

    stop_on_signals()
    from fadiv_cli.cli import env

    env.memory_limit()  # FADIV_MEMORY_LIMIT checked before any work
    view_count = check_render_options(resume, overwrite, views, model_name, checkpoint,
                                      bool(masks_dir or mask_video), bool(depth_dir or depth_video))
    report_path = check_report_path(report, overwrite=overwrite or resume)
    if cameras_out is not None:
        from fadiv_cli.frame_cameras import check_cameras_output

        cameras_out = check_cameras_output(cameras_out, cameras_format, overwrite=overwrite or resume)
    if preview:
        from fadiv_cli.preview import require_matplotlib

        require_matplotlib()
    inputs = InputOptions(scene=scene, trajectory=trajectory, views=views, frames_dir=frames_dir,
                          num_frames=num_frames, scale=scale, view_count=view_count, depth_range=depth_range,
                          dataparser=dataparser, undistort=not no_undistort, background=parse_background(background))
    job = prepare_render_job(
        inputs=inputs, output=output, fps=fps, frame_format=frame_format, jpeg_quality=jpeg_quality,
        masks_dir=masks_dir, mask_video=mask_video, depth_dir=depth_dir, depth_video=depth_video, resume=resume,
        overwrite=overwrite, settings=model_settings(model_name, checkpoint, precision, mixed_scale),
    )
    console = stderr_console()
    model, preview_file = _model_for(job, preview, console, model_name, checkpoint, allow_untrained,
                                     precision, mixed_scale, device, masks=bool(masks_dir or mask_video),
                                     depth=bool(depth_dir or depth_video))
    for note in job.output_notes + job.notes:  # before the first frame: which views were chosen, and what was adapted
        console.print(f"Note: {note}", markup=False, highlight=False)
    for warn in job.warnings:
        console.print(f"[yellow]Warning:[/yellow] {warn}", highlight=False)
    report_args = dict(model=model.name, preview=preview_file)
    if cameras_out is not None:
        _write_cameras(job, cameras_out, cameras_format, console)
    try:
        summary = render_with_progress(job, model, console=console, crf=crf,
                                       batch_size=batch_size, device=device)
    except BaseException as e:
        if report_path is not None:  # the report says what stopped it, beside what was kept
            from fadiv_cli.errors import Terminated

            stopped = "interrupted" if isinstance(e, (KeyboardInterrupt, Terminated)) else "failed"
            _write_report(console, report_path, job, None, status=stopped, error=str(e) or stopped, **report_args)
        raise
    if report_path is not None:
        summary.report = str(report_path)
    print_summary(console, summary)
    if report_path is not None:
        _write_report(console, report_path, job, summary.to_dict(), **report_args)
    if as_json:
        click.echo(json.dumps(summary.to_dict(), indent=2))


def _model_for(job, preview, console, model_name, checkpoint, allow_untrained, precision, mixed_scale,
               device, *, masks: bool, depth: bool):
    """(the model, the preview file or None): writes the preview first when asked, loads the model and
    checks it can give the masks or depth asked for; the job's locks are released on any failure."""
    preview_file = None
    try:
        if preview:
            from fadiv_cli.preview import preview_path, write_job_preview

            preview_file = preview_path(job.out, job.kind)
            pv = write_job_preview(job, preview_file)
            console.print(f"preview: {preview_file} ({pv.seconds:.1f} s)", highlight=False)
        from fadiv_cli.render_job import check_model_outputs

        model = load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
        check_model_outputs(model, masks=masks, depth=depth)
    except BaseException:
        job.release()
        raise
    return model, preview_file


def _write_report(console, report_path, job, summary, **kw) -> None:
    from fadiv_cli.report import write_render_report

    made = not report_path.parent.is_dir()
    write_render_report(report_path, job, summary, **kw)
    if made:
        console.print(f"Note: created the report folder {report_path.parent}", markup=False, highlight=False)
    console.print(f"report: {report_path}", highlight=False)


def _write_cameras(job, path, fmt: str, console) -> None:
    """--cameras: every frame's camera, before the first frame (the job's locks released on a failure)."""
    from fadiv_cli.frame_cameras import write_job_cameras

    try:
        write_job_cameras(job, path, fmt)
    except BaseException:
        job.release()
        raise
    job.cameras = str(path)
    console.print(f"cameras: {path} ({fmt}, {len(job.targets)} frames)", highlight=False)


def parse_background(value):
    """--background: white, black, or R,G,B (0-255 or 0-1) -> (r, g, b) in [0, 1], or None."""
    from fadiv_cli.errors import BadOptionError

    if value is None:
        return None
    named = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}
    if value.strip().lower() in named:
        return named[value.strip().lower()]
    try:
        rgb = [float(x) for x in value.split(",")]
    except ValueError:
        rgb = []
    if len(rgb) != 3 or not all(0 <= c <= 255 for c in rgb):
        raise BadOptionError(f"--background {value!r}: give white, black, or R,G,B (0-255 each, e.g. 128,128,128)")
    return tuple(c / 255.0 for c in rgb) if max(rgb) > 1 else tuple(rgb)


def render_with_progress(job, model, *, console, crf, batch_size, device, progress=None):
    """Run a render job with a progress bar (its own, or a task on `progress`); on a stop, print
    what is kept and re-raise."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from fadiv_cli.cli import env
    from fadiv_cli.render_job import run_render_job

    own = progress is None
    if own:
        progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[fps]:.2f} frames/s"), TimeRemainingColumn(), console=console, transient=False,
        )
    try:
        limit = env.memory_limit()  # FADIV_MEMORY_LIMIT checked before the first frame; the job's locks released if bad
    except BaseException:
        job.release()
        raise
    task = progress.add_task("rendering", total=len(job.targets) - len(job.skip), fps=0.0)
    if own:
        progress.start()
    try:
        return run_render_job(
            job, model, crf=crf, batch_size=batch_size, device=device,
            memory_limit=limit,
            on_progress=lambda n, fps: progress.update(task, completed=n, fps=fps),
            on_stop=lambda note: console.print(f"[yellow]{note}[/yellow]"),
        )
    finally:
        if own:
            progress.stop()


def print_summary(console, s):
    from rich.table import Table

    t = Table(title="fadiv render", show_header=False, box=None)
    d = s.to_dict()
    for k in ("scene", "views", "model", "weights", "trajectory", "frames", "rendered", "skipped", "width", "height",
              "planes", "batch_size", "seconds", "frames_per_second", "depth", "output"):
        v = d[k]
        t.add_row(k, ", ".join(v) if isinstance(v, list) else str(v))
        if k == "height" and (d["written_width"], d["written_height"]) != (d["width"], d["height"]):
            t.add_row("written", f"{d['written_width']}x{d['written_height']} (H.264 needs an even size: padded by "
                                 "repeating the edge pixels)")
    console.print(t)
