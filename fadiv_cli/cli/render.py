"""`fadiv render`: posed photos + trajectory -> video or frames (and soft masks)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import click

from fadiv_cli.cli.common import (
    DEFAULT_MODEL,
    load_model,
    memory_limit,
    model_options,
    parse_views_count,
    stderr_console,
    variant_facts,
)


@click.command("render")
@click.argument("scene", metavar="SCENE")
@click.option("-t", "--trajectory", default="interpolate", show_default=True, metavar="FILE|NAME",
              help="Trajectory file (YAML/JSON, nerfstudio camera_path.json, RealEstate10k .txt) or a built-in name.")
@click.option("-o", "--output", required=True, metavar="OUT.mp4|DIR/",
              help="Video file (.mp4), or a folder (trailing / or existing) for frames 000000.png, ...")
@click.option("--views", "--inputs", "views", default=None, metavar="A,B[,C]",
              help="Input views by name or 0-based index (default: the scene's inputs, else a pair chosen to fit "
                   "the trajectory; see `fadiv views SCENE`).")
@click.option("--frames", "frames_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of a RealEstate10k sequence's frames (default: beside the .txt, named like it).")
@click.option("-n", "--num-frames", type=click.IntRange(min=0), default=None,
              help="Override the trajectory's number of frames.")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True), default=None, help="Video frame rate (default: the trajectory's, else 30).")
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
@click.option("--near", type=float, default=None, help="Nearest plane depth in scene units (with --far).")
@click.option("--far", type=float, default=None, help="Farthest plane depth in scene units (with --near).")
@click.option("--scale", type=click.FloatRange(min=0, min_open=True, max=4), default=1.0, show_default=True,
              help="Resize inputs and output by this factor (K scaled).")
@click.option("--batch-size", type=click.IntRange(min=1), default=None, help="Target poses per forward pass.")
@click.option("--masks", "masks_dir", type=click.Path(file_okay=False), default=None,
              help="Write per-plane soft masks per frame (PNG per plane + float16 .npy) into this folder.")
@click.option("--mask-video", is_flag=True, help="Also write a tiled soft-mask video beside the RGB video.")
@click.option("--resume", is_flag=True, help="Skip frames that already exist in the output folder.")
@click.option("--overwrite", is_flag=True, help="Replace an existing output.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout (and nothing else there).")
@model_options
def render_cmd(scene, trajectory, output, views, frames_dir, num_frames, fps, crf, frame_format, jpeg_quality,
               dataparser, no_undistort, background, near, far, scale,
               batch_size, masks_dir, mask_video, resume, overwrite, as_json, model_name, checkpoint,
               allow_untrained, precision, mixed_scale, device):
    """Render a fly-through of SCENE (a scene folder or pose file, or skimage:motorcycle)."""
    from fadiv_cli.depth_range import DepthRange
    from fadiv_cli.errors import BadOptionError

    # 1. options that conflict, before anything is read
    DepthRange.from_options(near, far)
    if resume and overwrite:
        raise BadOptionError("--resume and --overwrite contradict each other: choose one")
    n_views_asked = parse_views_count(views)
    need_views, has_masks = variant_facts(model_name, checkpoint)
    if (masks_dir or mask_video) and has_masks is False:
        raise BadOptionError(
            f"model {model_name or DEFAULT_MODEL} has no soft masks to export: drop --masks/--mask-video, "
            "or use a soft-mask variant such as fadiv-19"
        )
    if need_views and n_views_asked is not None and n_views_asked != need_views:
        raise BadOptionError(f"model {model_name} takes {need_views} input views, but --views names {n_views_asked}")
    job = prepare_render_job(
        scene, trajectory, output, views, frames_dir, num_frames, fps, frame_format, scale,
        masks_dir, mask_video, resume, overwrite, need_views or n_views_asked or None,
        near=near, far=far, dataparser=dataparser, undistort=not no_undistort,
        background=parse_background(background), jpeg_quality=jpeg_quality,
    )
    console = stderr_console()
    model = load_model(model_name, checkpoint, allow_untrained, precision, mixed_scale, device)
    if (masks_dir or mask_video) and not model.has_masks:
        raise BadOptionError(f"model {model.name} has no soft masks to export: drop --masks/--mask-video")
    summary = run_render_job(job, model, crf=crf, near=near, far=far, batch_size=batch_size, device=device,
                             console=console, quiet=False)
    if as_json:
        click.echo(json.dumps(summary, indent=2))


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


def prepare_render_job(scene, trajectory, output, views, frames_dir, num_frames, fps, frame_format, scale,
                       masks_dir, mask_video, resume, overwrite, view_count, *, near=None, far=None,
                       dataparser=None, undistort=True, background=None, jpeg_quality=95):
    """Everything that can be checked before a model is loaded: output, scene, views, trajectory.

    Also checks that the trajectory's cameras see the inputs (`fadiv_cli.scenes.visibility`), and
    collects in job["warnings"] what the scene and trajectory could not honour exactly.
    """
    from fadiv_cli.errors import BadOptionError, OutputError
    from fadiv_cli.scenes import load_scene, select_views
    from fadiv_cli.scenes.choose import FEW_VIEWS, WORLD_KINDS, choose_views
    from fadiv_cli.trajectories import load_trajectory
    from fadiv_cli.writers import check_output, ffmpeg_exe

    kind, out_path = check_output(str(output), overwrite=overwrite)
    if kind == "video":
        if resume:
            raise BadOptionError("--resume works with a frames folder (-o DIR/), not with a video file")
        ffmpeg_exe()
    if mask_video and kind != "video":
        raise BadOptionError("--mask-video needs a video output (-o OUT.mp4); use --masks DIR with frames")
    if masks_dir:
        mp = Path(masks_dir)
        if not (mp if mp.exists() else mp.parent).exists():
            raise OutputError(f"masks folder {mp.parent} does not exist: create it first")
    sc = load_scene(Path(scene) if not str(scene).startswith("skimage:") else scene,
                    frames=Path(frames_dir) if frames_dir else None, undistort=undistort, background=background)
    count = view_count or (len(sc.inputs) if sc.inputs else 2)
    spec = views if views is not None else (",".join(sc.inputs[:count]) if sc.inputs else None)
    chosen = select_views(sc, spec, count)
    traj_opts = dict(dataparser_transforms=Path(dataparser) if dataparser else None, scene_source=sc.source)
    notes = []
    if spec is None and len(sc.views) > FEW_VIEWS:  # many views, none named: the set that fits the path
        provisional = load_trajectory(trajectory, chosen, frames=num_frames, depth_range=sc.depth_range, **traj_opts)
        idx, why = choose_views(sc.views, count, provisional.cameras if provisional.kind in WORLD_KINDS else None)
        chosen = select_views(sc, ",".join(str(i) for i in idx), count)
        notes.append(why)
    if scale != 1.0:
        for v in chosen:
            cam = v.camera
            v.camera = cam.scaled(max(1, round(cam.width * scale)), max(1, round(cam.height * scale)))
            v._image = None
    for v in chosen:
        v.image()  # decode every input now: a bad image must fail before any model is loaded
    traj = load_trajectory(trajectory, chosen, frames=num_frames, depth_range=sc.depth_range, **traj_opts)
    if not traj.cameras:
        raise BadOptionError(f"trajectory {trajectory} has 0 frames: give it at least 1 (-n/--num-frames)")
    targets = traj.cameras
    w0, h0 = chosen[0].camera.width, chosen[0].camera.height
    targets = [c if (c.width, c.height) == (w0, h0) or scale == 1.0 else
               c.scaled(max(1, round(c.width * scale)), max(1, round(c.height * scale))) for c in targets]
    warnings = list(sc.warnings) + list(traj.warnings)
    view_range = (near, far) if near is not None else sc.depth_range
    if view_range is None:
        from fadiv_cli.depth_range import estimate_depth_range
        from fadiv_cli.errors import FadivError

        try:
            view_range = estimate_depth_range(chosen)[:2]
        except FadivError:
            view_range = None  # the render itself says what to do about the depth range
    if view_range is not None:
        from fadiv_cli.scenes.visibility import check_targets_see_inputs

        warnings += check_targets_see_inputs([v.camera for v in chosen], targets, view_range, trajectory)
    skip: set[int] = set()
    if kind == "frames":
        from fadiv_cli.writers import FrameWriter

        fw = FrameWriter(out_path, frame_format)
        done = fw.existing(len(targets)) if out_path.exists() else set()
        if done and not (resume or overwrite):
            raise OutputError(
                f"output folder {out_path} already holds {len(done)} of {len(targets)} frames: "
                "pass --resume to keep them and render the rest, or --overwrite to render all again"
            )
        if resume:
            skip = done
    return dict(scene=sc, views=chosen, trajectory=traj, targets=targets, kind=kind, out=out_path,
                fps=fps or traj.fps or 30.0, fmt=frame_format, masks_dir=Path(masks_dir) if masks_dir else None,
                mask_video=mask_video, skip=skip, scene_arg=str(scene), traj_arg=trajectory, warnings=warnings,
                notes=notes, jpeg_quality=jpeg_quality)


def run_render_job(job, model, *, crf, near, far, batch_size, device, console, quiet=False, progress=None):
    """Render a prepared job with progress; on Ctrl-C or a failure keep every finished frame."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from fadiv_cli.render import choose_batch_size, render_views
    from fadiv_cli.writers import FrameWriter, MaskWriter, VideoWriter, tile_masks

    targets = job["targets"]
    w, h = targets[0].width, targets[0].height
    limit = memory_limit()
    if batch_size is None:
        from fadiv_cli.render import recommended_batch_size

        # measured per device and size; batch 1 unless a larger batch is faster per frame
        batch_size = recommended_batch_size(model, h, w, device, frames=len(targets) - len(job["skip"]),
                                            memory_limit=limit)
    bsz = choose_batch_size(model, w, h, len(job["views"]), batch_size, limit)
    if job["kind"] == "video":
        writer = VideoWriter(job["out"], fps=job["fps"], crf=crf).open()
    else:
        writer = FrameWriter(job["out"], job["fmt"], quality=job.get("jpeg_quality", 95)).open()
    mwriter = MaskWriter(job["masks_dir"]).open() if job["masks_dir"] else None
    mvideo = None
    if job["mask_video"]:
        out = job["out"]
        mvideo = VideoWriter(out.with_name(f"{out.stem}_masks{out.suffix}"), fps=job["fps"], crf=crf).open()
    if not quiet:  # before the first frame: what was adapted, and which views were chosen
        for note in job.get("notes", []):
            console.print(f"Note: {note}", markup=False, highlight=False)
        for warn in job.get("warnings", []):
            console.print(f"[yellow]Warning:[/yellow] {warn}", highlight=False)
    todo = len(targets) - len(job["skip"])
    t_start = time.perf_counter()
    done = {"n": 0}
    own_progress = progress is None
    if own_progress:
        progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[fps]:.2f} frames/s"), TimeRemainingColumn(),
            console=console, transient=False, disable=quiet,
        )
    task = progress.add_task("rendering", total=todo, fps=0.0)

    def on_frame(i, rgb, masks):
        writer.write(i, rgb)
        if mwriter is not None and masks is not None:
            mwriter.write(i, masks)
        if mvideo is not None and masks is not None:
            mvideo.write(i, tile_masks(masks))
        done["n"] += 1
        el = time.perf_counter() - t_start
        progress.update(task, advance=1, fps=done["n"] / el if el > 0 else 0.0)

    status = "complete"
    error = None
    try:
        if own_progress:
            progress.start()
        info = render_views(job["views"], targets, model, near=near, far=far,
                            scene_range=job["scene"].depth_range, units=job["scene"].units, batch_size=bsz,
                            skip=job["skip"],
                            on_frame=on_frame, device=device)
    except KeyboardInterrupt:
        status = "interrupted"
        info = None
    except BaseException as e:
        status = "failed"
        error = e
        info = None
    finally:
        if own_progress:
            progress.stop()
        writer.close()
        if mvideo is not None:
            mvideo.close()
    seconds = time.perf_counter() - t_start
    n = done["n"]
    total = len(targets)
    have = n + len(job["skip"])
    if status == "failed" and have == 0:
        raise error  # nothing was written, so nothing to resume: the error alone says what to do
    if status != "complete":
        if job["kind"] == "video":
            where = (f"{job['out']} was finalised as a valid video of {n} of {total} frames; "
                     "re-run with --overwrite to render it whole, or write frames (-o DIR/) to resume later"
                     if n else "no frame was finished, so no video was written")
        else:
            where = (f"{have} of {total} frames are complete in {job['out']}; "
                     "re-run the same command with --resume to render the rest")
        console.print(f"[yellow]Stopped ({status}) after {n} frame(s): {where}[/yellow]")
        if status == "interrupted":
            raise KeyboardInterrupt
        raise error
    if mwriter is not None and info.depth is not None:  # what the masks are, their plane depths
        from fadiv_cli.models.masks import masks_info
        from fadiv_cli.psv import plane_depths

        plan = info.depth
        depths = plane_depths(plan.plane_near, plan.plane_far, int(model.num_planes)).tolist()
        mwriter.write_info(masks_info(model, depths, scene_scale=plan.scale))
    summary = {
        "scene": job["scene_arg"],
        "model": model.name,
        "weights": model.weights_source,
        "trajectory": job["traj_arg"],
        "frames": total,
        "rendered": n,
        "skipped": len(job["skip"]),
        "width": w,
        "height": h,
        "planes": int(model.num_planes),
        "batch_size": bsz,
        "seconds": round(seconds, 3),
        "frames_per_second": round(n / seconds, 3) if seconds > 0 else None,
        "depth": info.depth.describe() if info and info.depth else None,
        "output": str(job["out"]),
        "outputs": writer.outputs() + (mvideo.outputs() if mvideo else []) + (mwriter.outputs() if mwriter else []),
        "views": [v.name for v in job["views"]],
        "views_chosen": job.get("notes", [None])[0] if job.get("notes") else None,
        "fps": job["fps"],
        "warnings": list(job.get("warnings", [])),
    }
    if not quiet:
        print_summary(console, summary, job)
    return summary


def print_summary(console, s, job):
    from rich.table import Table

    if "warnings" not in job:  # a job prepared elsewhere: its scene's warnings were not printed before
        for warn in getattr(job["scene"], "warnings", []) or []:
            console.print(f"[yellow]Warning:[/yellow] {warn}")
    t = Table(title="fadiv render", show_header=False, box=None)
    for k in ("scene", "views", "model", "weights", "trajectory", "frames", "rendered", "skipped", "width", "height",
              "planes", "batch_size", "seconds", "frames_per_second", "depth", "output"):
        v = s[k]
        t.add_row(k, ", ".join(v) if isinstance(v, list) else str(v))
    console.print(t)
