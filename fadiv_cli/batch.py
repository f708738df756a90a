"""`fadiv batch` as a library: scene discovery, sharding, one scene's render (skipped when done,
resumed when half done, its failure recorded rather than raised) and the report. No printing here.
"""

from __future__ import annotations

import json
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from fadiv_cli.depth_range import DepthRange
from fadiv_cli.errors import BadOptionError, FadivError, OutputError, SceneError


def discover_scenes(root: Path) -> list[Path]:
    """Every scene under `root`, sorted: each folder that `detect_format` recognises (not searched
    further), and each RealEstate10k camera `.txt` of a folder that holds several sequences.
    """
    from fadiv_cli.scenes import detect_format
    from fadiv_cli.scenes.realestate import is_realestate

    root = Path(root)
    if not root.exists():
        raise SceneError(f"batch root {root} does not exist: check the path")
    if not root.is_dir():
        raise SceneError(f"batch root {root} is not a folder: give the folder that holds the scenes")
    found: list[Path] = []
    for dirpath, dirnames, _ in os.walk(root):
        dirnames.sort()
        d = Path(dirpath)
        try:
            detect_format(d)
        except SceneError:
            found.extend(p for p in sorted(d.glob("*.txt")) if is_realestate(p))
            continue
        found.append(d)
        dirnames[:] = []
    return sorted(found)


def batch_scenes(root: Path, out: Path, k: int, n: int) -> list[Path]:
    """The scenes of shard k of n under `root`; the output folder `out` is made (and the folders above it)."""
    from fadiv_cli.writers import check_creatable, make_folder

    if out.exists() and not out.is_dir():
        raise OutputError(f"output folder {out} is a file, not a folder: choose another OUTDIR")
    check_creatable(out if out.exists() else out.parent, "output folder")
    found = discover_scenes(root)
    if not found:
        raise BadOptionError(f"no scene found under {root}" + (f" in shard {k}/{n}" if n > 1 else ""))
    check_outputs_outside_scenes(root, out, found)
    make_folder(out)
    return shard(found, k, n)  # empty for a shard past the last scene (a job array larger than needed)


def check_outputs_outside_scenes(root: Path, out: Path, scenes: list[Path]) -> None:
    """Refuse an OUTDIR whose scene folders OUTDIR/<scene>/ would be the scenes' own folders (OUTDIR =
    ROOT): frames/, preview.png, video.mp4 and done.json would go among the inputs (a RealEstate10k
    sequence's: into its frames folder)."""
    from fadiv_cli.jobstate import real_path

    for scene in scenes:
        own = Path(scene).with_suffix("") if Path(scene).suffix == ".txt" else Path(scene)
        if real_path(Path(out) / scene_key(root, scene)) == real_path(own):
            raise OutputError(f"output folder {out} would put the outputs of scene {scene} into its own folder "
                              f"{own}: give -o a folder outside {root}")


def empty_shard_note(root: Path, k: int, n: int) -> str:
    """What an empty shard says (it is no failure: its job-array task succeeds with nothing to do)."""
    total = len(discover_scenes(root))
    return (f"shard {k}/{n} has no scene: {root} holds {total} scene(s), so shards {min(total, n) + 1} to {n} are "
            f"empty; nothing to do (use --shard K/{total} or fewer tasks)")


def lock_reports(*paths: Path) -> list:
    """Lock a batch's reports (`fadiv_cli.jobstate.acquire_lock`, keyed on their real paths) for this
    process: a second batch writing the same reports into one OUTDIR is refused before any work
    (shards write reports of their own, so a job array's tasks share an OUTDIR). Returns the locks
    (the caller releases them)."""
    from fadiv_cli.jobstate import acquire_lock

    locks = []
    try:
        for p in paths:
            locks.append(acquire_lock(Path(p), what="fadiv batch", option="-o (or --shard, --report)"))
    except BaseException:
        for lock in locks:
            lock.release()
        raise
    return locks


def scene_key(root: Path, scene: Path) -> str:
    """The name of a scene's output folder: its path relative to the root ("." -> root's name)."""
    rel = Path(scene).relative_to(root)
    if rel.suffix == ".txt":
        rel = rel.with_suffix("")
    key = rel.as_posix()
    return Path(root).resolve().name if key in ("", ".") else key


def parse_shard(spec: str | None) -> tuple[int, int]:
    """'K/N' (1 <= K <= N) -> (K, N); None -> (1, 1)."""
    if spec is None:
        return 1, 1
    try:
        k, n = (int(x) for x in spec.split("/"))
    except ValueError:
        raise BadOptionError(f"--shard must look like K/N with whole numbers, e.g. 3/8; got {spec!r}") from None
    if n < 1 or not 1 <= k <= n:
        raise BadOptionError(f"--shard {spec}: need 1 <= K <= N")
    return k, n


def shard(items: list, k: int, n: int) -> list:
    """The K-th of N disjoint slices (round robin over the sorted list), K from 1."""
    return [x for i, x in enumerate(items) if i % n == k - 1]


@dataclass
class SceneResult:
    scene: str
    path: str
    status: str  # "done", "skipped" (already complete), "failed", "interrupted" (Ctrl-C or SIGTERM: see error)
    frames: int = 0
    rendered: int = 0
    seconds: float = 0.0
    outputs: list[str] = field(default_factory=list)
    error: str | None = None
    views: list[str] = field(default_factory=list)  # the input views used
    fps: float | None = None
    scale: float | None = None
    warnings: list[str] = field(default_factory=list)


def write_report(path: Path, results: list[SceneResult], meta: dict) -> None:
    """Write the JSON report atomically (its folder made if missing)."""
    from fadiv_cli.writers import make_folder

    make_folder(Path(path).parent, "--report folder")
    data = dict(meta)
    data["scenes"] = [asdict(r) for r in results]
    data["failed"] = sum(r.status == "failed" for r in results)
    data["done"] = sum(r.status == "done" for r in results)
    data["skipped"] = sum(r.status == "skipped" for r in results)
    data["interrupted"] = sum(r.status == "interrupted" for r in results)
    _write_json(Path(path), data)


@dataclass
class BatchRun:
    """What `run_batch` did: one result per scene tried, in order, and whether a stop ended it."""

    results: list[SceneResult]
    interrupted: bool = False

    @property
    def failed(self) -> int:
        return sum(r.status == "failed" for r in self.results)

    @property
    def terminated(self) -> bool:
        """Stopped by SIGTERM (else by Ctrl-C), when `interrupted`."""
        return self.interrupted and self.results[-1].error == "terminated"


def run_batch(scenes: list[Path], root: Path, out: Path, settings: "BatchSettings", model_name: str,
              run_job: Callable, *, report_path: Path, meta: dict, html=None,
              on_scene: Callable | None = None) -> BatchRun:
    """Render every scene into out/<scene key>/ (`render_scene`), in order.

    After each scene its entry goes into `html` (a `fadiv_cli.report.BatchHtmlReport`, if given),
    `on_scene(result)` is called and the JSON report `report_path` is rewritten; an interrupted or
    terminated scene ends the batch there.
    """
    run = BatchRun(results=[])
    job_runner = html.wrap(run_job) if html is not None else run_job
    for scene in scenes:
        key = scene_key(root, scene)
        res = render_scene(scene, key, out / key, settings, model_name, job_runner)
        run.results.append(res)
        run.interrupted = res.error in ("interrupted", "terminated")
        if html is not None:
            try:
                html.add(res, out / key)
            except KeyboardInterrupt as e:  # stopped while drawing the preview: the report is still written
                _stopped_after_render(res, out / key, e)
                run.interrupted = True
        if on_scene is not None:
            on_scene(res)
        write_report(report_path, run.results, meta)
        if run.interrupted:
            break
    return run


def _stopped_after_render(res: SceneResult, sdir: Path, e: KeyboardInterrupt) -> None:
    """A scene whose frames are complete but whose preview a stop cut: recorded as interrupted (not
    failed), and its done.json removed so that the re-run draws the preview (its frames are kept)."""
    res.status = "interrupted"
    res.error = "terminated" if getattr(e, "exit_code", 130) == 143 else "interrupted"
    res.warnings = list(res.warnings) + ["stopped while its preview was drawn: every frame is complete; re-run the "
                                         "same command to draw the preview"]
    (Path(sdir) / "done.json").unlink(missing_ok=True)


_SHARD_REPORT = re.compile(r"^batch_report_(\d+)_of_(\d+)\.json$")


def merge_shard_reports(out: Path) -> tuple[Path, dict]:
    """OUTDIR/batch_report.json from the shards' reports batch_report_K_of_N.json there (N: that of
    the newest one), with the shards found and those still missing; returns (its path, its content).
    Each task of a job array can call it when it ends: the last one leaves the whole picture."""
    out = Path(out)
    found: dict[int, dict[int, Path]] = {}
    for p in sorted(out.glob("batch_report_*_of_*.json")):
        m = _SHARD_REPORT.match(p.name)
        if m:
            found.setdefault(int(m.group(2)), {})[int(m.group(1))] = p
    if not found:
        raise OutputError(f"no shard report (batch_report_K_of_N.json) in {out}: run fadiv batch --shard K/N first")
    n = max(found, key=lambda n: max(p.stat().st_mtime for p in found[n].values()))
    scenes, shards = [], []
    for k in sorted(found[n]):
        try:
            data = json.loads(found[n][k].read_text())
        except (OSError, ValueError):
            continue  # being written: the next merge takes it
        shards.append(k)
        scenes += data.get("scenes", []) if isinstance(data, dict) else []
    merged = {"output": str(out), "shards": f"{len(shards)} of {n}", "shards_reported": shards,
              "shards_missing": [k for k in range(1, n + 1) if k not in shards], "scenes": scenes}
    for status in ("failed", "done", "skipped", "interrupted"):
        merged[status] = sum(sc.get("status") == status for sc in scenes)
    path = out / "batch_report.json"
    _write_json(path, merged)
    return path, merged


@dataclass(frozen=True)
class BatchSettings:
    """The render options every scene of a batch shares (as `fadiv render` takes them)."""

    trajectory: str = "interpolate"
    views: str | None = None
    view_count: int | None = None
    num_frames: int | None = None
    fps: float | None = None
    crf: int = 18
    frame_format: str = "png"
    video: bool = False
    depth: bool = False
    depth_range: DepthRange | None = None
    scale: float = 1.0
    batch_size: int | None = None
    device: str = "cpu"
    model_settings: dict = field(default_factory=dict, hash=False)
    cameras: str | None = None  # also write every frame's camera in this format (`fadiv_cli.frame_cameras`)

    def options(self, model_name: str) -> dict:
        """Every option that changes a scene's outputs (its done.json must match them to skip the scene)."""
        d = asdict(self)
        for k in ("batch_size", "device", "cameras", "depth_range"):  # the cameras file is checked on its own (`_done_marker`)
            d.pop(k)
        d["near"], d["far"] = self.depth_range if self.depth_range is not None else (None, None)
        d["model"] = model_name
        d["trajectory_file"] = _file_hash(self.trajectory)
        return d


def _file_hash(spec: str) -> str | None:
    """sha256 of a trajectory file (None for a built-in name)."""
    from fadiv_cli.jobstate import file_sha256

    try:
        return file_sha256(spec) if Path(spec).is_file() else None
    except OSError:
        return None


def render_scene(scene: Path, key: str, sdir: Path, settings: BatchSettings, model_name: str,
                 run_job: Callable) -> SceneResult:
    """One scene into `sdir` (frames/, video.mp4 with settings.video, depth/ with settings.depth,
    done.json when complete).

    Skipped when its done.json records the same options (`BatchSettings.options`) and every output
    it lists is still there; otherwise rendered with `run_job(job)` (a `fadiv_cli.render_job.RenderJob`
    -> `RenderSummary`), resuming frames already there (rendered again when they were made with other
    settings). A failure is recorded in the result (error "interrupted" after Ctrl-C, "terminated"
    after SIGTERM), never raised.
    """
    marker = sdir / "done.json"
    res = SceneResult(scene=key, path=str(scene), status="failed")
    t0 = time.perf_counter()
    options = settings.options(model_name)
    try:
        prev = _done_marker(marker, options, settings)
        if prev is not None:
            res.status, res.frames, res.outputs = "skipped", prev.get("frames", 0), prev.get("outputs", [])
            res.views, res.fps = list(prev.get("views", [])), prev.get("fps")
            res.scale, res.warnings = prev.get("scale"), list(prev.get("warnings", []))
        else:
            _render_into(scene, sdir, settings, model_name, run_job, options, res)
    except KeyboardInterrupt as e:  # stopped, not failed: its finished frames are kept for the re-run
        res.status = "interrupted"
        res.error = "terminated" if getattr(e, "exit_code", 130) == 143 else "interrupted"
    except FadivError as e:
        res.error = str(e)
    except Exception as e:  # one broken scene must not end the night: report it and go on
        res.error = f"{type(e).__name__}: {e}"
    res.seconds = round(time.perf_counter() - t0, 3)
    return res


def _render_into(scene: Path, sdir: Path, settings: BatchSettings, model_name: str, run_job: Callable,
                 options: dict, res: SceneResult) -> None:
    """Render one scene into `sdir` (resuming its frames), encode its video, fill `res`, write done.json."""
    from fadiv_cli.jobstate import SettingsMismatchError
    from fadiv_cli.render_job import InputOptions, prepare_render_job

    marker = sdir / "done.json"
    sdir.mkdir(parents=True, exist_ok=True)
    frames_dir = sdir / "frames"
    marker.unlink(missing_ok=True)
    inputs = InputOptions(scene=str(scene), trajectory=settings.trajectory, views=settings.views,
                          num_frames=settings.num_frames, scale=settings.scale,
                          view_count=settings.view_count, depth_range=settings.depth_range)

    def prepare(resume: bool):
        return prepare_render_job(inputs=inputs, output=f"{frames_dir}/", fps=settings.fps,
                                  frame_format=settings.frame_format, resume=resume, overwrite=not resume,
                                  depth_dir=sdir / "depth" if settings.depth else None,
                                  settings={**settings.model_settings, "model": model_name})

    try:
        job = prepare(resume=True)
    except SettingsMismatchError:  # the options changed: the scene's frames are rendered again
        job = prepare(resume=False)
    cameras = []
    if settings.cameras:
        from fadiv_cli.frame_cameras import write_job_cameras

        try:
            write_job_cameras(job, cameras_path(sdir, settings.cameras), settings.cameras)
        except BaseException:
            job.release()
            raise
        cameras = [str(cameras_path(sdir, settings.cameras))]
    summary = run_job(job)
    outputs = [str(frames_dir)] + ([str(sdir / "depth")] if settings.depth else []) + cameras
    if settings.video:
        vpath = sdir / "video.mp4"
        encode_frames(frames_dir, settings.frame_format, summary.frames, vpath, job.fps, settings.crf)
        outputs.append(str(vpath))
    res.status, res.frames, res.rendered, res.outputs = "done", summary.frames, summary.rendered, outputs
    res.views, res.fps, res.scale, res.warnings = summary.views, summary.fps, summary.scale, summary.warnings
    w, h = job.size
    if settings.video and (w % 2 or h % 2):  # H.264 pads an odd size: say what video.mp4 really is
        res.warnings = res.warnings + [f"video.mp4 is {w + w % 2}x{h + h % 2}: the frames are {w}x{h}, an odd "
                                       "size H.264 cannot hold, padded by repeating the edge pixels"]
    _write_json(marker, {"trajectory": settings.trajectory, "model": model_name,
                         "num_frames": settings.num_frames, "frames": summary.frames, "outputs": outputs,
                         "options": options, "views": res.views, "fps": res.fps, "scale": res.scale,
                         "warnings": res.warnings})


def cameras_path(sdir: Path, fmt: str) -> Path:
    """Where a batch scene's cameras go: cameras.json (fadiv), transforms.json (nerfstudio) or
    sparse/0 (colmap; `fadiv render SDIR` reads it back with the frames)."""
    return Path(sdir) / {"fadiv": "cameras.json", "nerfstudio": "transforms.json"}.get(fmt, "sparse/0")


def _done_marker(marker: Path, options: dict, settings: BatchSettings) -> dict | None:
    """The scene's done.json when it records these options and its outputs are all there, else None."""
    from fadiv_cli.writers import frame_file

    try:
        m = json.loads(marker.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(m, dict) or m.get("options") != json.loads(json.dumps(options)):
        return None
    frames_dir = marker.parent / "frames"
    n = m.get("frames", 0)
    if not all(frame_file(frames_dir, i, settings.frame_format).is_file() for i in range(n)):
        return None
    if settings.video and not (marker.parent / "video.mp4").is_file():
        return None
    if settings.cameras and not cameras_path(marker.parent, settings.cameras).exists():
        return None  # rendered again: the frames are kept (resumed), the cameras written
    if settings.depth:
        from fadiv_cli.writers import DepthWriter

        if len(DepthWriter(marker.parent / "depth").existing(n)) != n:
            return None
    return m


def _write_json(path: Path, data: dict) -> None:
    """Write JSON atomically (temporary name, then rename)."""
    from fadiv_cli.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(data, indent=2))


def encode_frames(frames_dir: Path, fmt: str, count: int, out: Path, fps: float, crf: int) -> None:
    """Encode frames 000000.<fmt> ... of a folder into a video (nothing left under `out` on failure)."""
    from fadiv_cli.scenes.base import load_image
    from fadiv_cli.writers import VideoWriter, frame_file

    w = VideoWriter(out, fps=fps, crf=crf).open()
    try:
        for i in range(count):
            w.write(i, load_image(frame_file(frames_dir, i, fmt)))
    except BaseException:
        w.abort()
        raise
    w.close()
