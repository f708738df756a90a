"""The optional outputs of `fadiv render` and `fadiv batch`: the preview figure and the HTML report."""

from __future__ import annotations

from pathlib import Path

MATPLOTLIB_MISSING = "no preview: matplotlib is not installed (pip install 'fadiv-cli[plot]')"


def check_report_path(report, overwrite: bool = False) -> Path | None:
    """--report FILE: an .html file in a folder that exists, not an existing file unless `overwrite`
    (the render's --overwrite, or --resume: the report of a resumed render replaces the old one);
    checked before any work."""
    from fadiv_cli.errors import OutputError

    if report is None:
        return None
    path = Path(report)
    if path.suffix.lower() not in (".html", ".htm"):
        raise OutputError(f"report {path} must be an .html file: e.g. --report {path.with_suffix('.html')}")
    if not path.parent.is_dir():
        raise OutputError(f"report folder {path.parent} does not exist: create it first")
    if path.is_dir():
        raise OutputError(f"report {path} is a folder: give an .html file name")
    if path.exists() and not overwrite:
        raise OutputError(f"report {path} already exists: pass --overwrite to replace it")
    return path


def matplotlib_ok() -> bool:
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def write_render_preview(job, *, near, far, console) -> Path:
    """`render --preview`: the preview figure beside the output, before the render starts."""
    path = preview_path(job.out, job.kind)
    pv = write_job_preview(job, path, near=near, far=far)
    console.print(f"preview: {path} ({pv.seconds:.1f} s)", highlight=False)
    return path


def write_render_report(report: Path, job, summary: dict | None, *, model: str, preview: Path | None, near, far,
                        status: str = "done", error: str | None = None, console=None) -> Path:
    """`render --report FILE`: one scene's report; without --preview a preview is drawn into the
    report's files folder (a missing matplotlib or a failing preview becomes a warning in the report)."""
    from fadiv_cli.errors import FadivError
    from fadiv_cli.report import files_dir, job_scene, safe_name, write_report

    notes = []
    if preview is None:
        if not matplotlib_ok():
            notes.append(MATPLOTLIB_MISSING)
        else:
            target = files_dir(report) / safe_name(job.scene_arg) / "preview.png"
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                write_job_preview(job, target, near=near, far=far)
                preview = target
            except FadivError as e:
                notes.append(f"no preview: {e}")
    sc = job_scene(report, job.scene_arg, job, summary, preview=preview, status=status, error=error,
                   depth_dir=job.depth_dir)
    sc.warnings += notes
    meta = {"scene": job.scene_arg, "trajectory": job.trajectory_arg, "model": model, "output": str(job.out)}
    write_report(report, "fadiv render", [sc], meta)
    if console is not None:
        console.print(f"report: {report}", highlight=False)
    return report


def batch_preview(job, sdir: Path, *, near, far, frame_format: str) -> Path:
    """A batch scene's preview, sdir/preview.png, its strip taken from the frames just rendered."""
    from fadiv_cli.preview import strip_indices

    frames = sdir / "frames"
    files = [(i, frames / f"{i:06d}.{frame_format}") for i in strip_indices(len(job.targets))]
    path = sdir / "preview.png"
    write_job_preview(job, path, near=near, far=far, strip_files=files)
    return path


class BatchHtmlReport:
    """`fadiv batch`'s HTML report, rewritten after every scene (like the JSON report).

    `wrap(run_job)` keeps each scene's job and summary as the batch renders it; `add(result, sdir)`
    draws the scene's preview (sdir/preview.png, strip from its frames) when asked and matplotlib
    is there, adds the scene's entry and rewrites the page.
    """

    def __init__(self, path: Path, meta: dict, *, preview: bool, near=None, far=None, frame_format: str = "png"):
        self.path = Path(path)
        self.meta = {k: str(v) for k, v in meta.items()}
        self.preview = preview
        self.near, self.far, self.frame_format = near, far, frame_format
        self.entries = []
        self._last = None

    def wrap(self, run_job):
        def run(job):
            self._last = (job, None)
            summary = run_job(job)
            self._last = (job, summary)
            return summary

        return run

    def add(self, result, sdir: Path) -> None:
        from fadiv_cli.errors import FadivError
        from fadiv_cli.report import batch_scene, write_report

        job, summary = self._last or (None, None)
        self._last = None
        notes, preview = [], None
        if self.preview and job is not None and result.status == "done":
            if not matplotlib_ok():
                notes.append(MATPLOTLIB_MISSING)
            else:
                try:
                    preview = batch_preview(job, Path(sdir), near=self.near, far=self.far,
                                            frame_format=self.frame_format)
                except FadivError as e:
                    notes.append(f"no preview: {e}")
        self.entries.append(batch_scene(self.path, result, Path(sdir), job=job,
                                        summary=summary.to_dict() if summary is not None else None,
                                        preview=preview, frame_format=self.frame_format, warnings=notes))
        write_report(self.path, "fadiv batch", self.entries, self.meta)


def preview_title(scene, trajectory, traj, views) -> str:
    return (f"{scene}  |  trajectory {trajectory} ({traj.kind}, {len(traj.cameras)} frames at {traj.fps:g} fps)  |  "
            f"views {', '.join(str(v.name) for v in views)}")


def preview_path(out, kind: str) -> Path:
    """Where `render --preview` puts the figure: OUT_preview.png beside a video, DIR_preview.png beside a folder."""
    out = Path(out)
    return out.with_name(f"{out.stem}_preview.png") if kind == "video" else out.parent / f"{out.name}_preview.png"


def write_job_preview(job, path, *, near=None, far=None, strip_files=None, strip_frames: int = 6):
    """The preview of a render job (`fadiv_cli.render_job.RenderJob`) written to `path`; returns the Preview.

    With `strip_files` ((frame index, file) of frames already rendered) the strip shows those frames
    and nothing is rendered; otherwise `strip_frames` frames are rendered small with the classic renderer.
    """
    from fadiv_cli.preview import build_preview, strip_from_files, write_preview

    pv = build_preview(job.views, job.targets, near=near, far=far, scene_range=job.scene.depth_range,
                       units=job.scene.units, frames=0 if strip_files is not None else strip_frames)
    if strip_files is not None:
        pv.strip = strip_from_files(strip_files)
    write_preview(Path(path), pv, title=preview_title(job.scene_arg, job.trajectory_arg, job.trajectory, job.views))
    return pv
