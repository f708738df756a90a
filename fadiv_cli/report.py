"""The HTML report of a render or a batch: one static page, relative links, no network.

`write_report(path, title, scenes, meta)` writes `path` (e.g. OUTDIR/report.html) from a list of
`ReportScene`: per scene its summary figures, warnings, the video (an HTML5 `<video>`) or a few
frames, input thumbnails, the preview figure, soft-mask and depth tiles where they were exported,
and, for a failed scene, its message. Files the report makes itself (thumbnails, mask mosaics) go
into `<stem>_files/` beside it (`report_files/` for `report.html`); everything else is linked where
it lies, by a path relative to the report, so the folder can be moved or served as it is. Every
user string (scene names, paths, messages) is HTML-escaped; every link is URL-quoted.

The reports of the commands: `check_report_path` (render's --report, before any work),
`write_render_report` (one render, its preview drawn when none was asked for) and
`BatchHtmlReport` (a batch's page, rewritten after every scene).
"""

from __future__ import annotations

import html
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import numpy as np
import torch

from fadiv_cli.errors import OutputError
from fadiv_cli.writers import frame_file, frame_stem

THUMB_LONG_SIDE = 256
TILE_LONG_SIDE = 480


@dataclass
class ReportScene:
    """One scene of a report.

    Attributes:
        name: the scene's name (batch: its folder relative to the root).
        status: "done", "skipped" (complete from an earlier run), "failed" or "interrupted".
        error: the failure's message.
        video: the rendered video, if one was written.
        frames: a few rendered frame files (shown when there is no video).
        inputs: (view name, image file) of the input thumbnails.
        preview: the preview figure (`fadiv_cli.preview`).
        mask_tiles, depth_tiles: (caption, image file) of exported soft masks and depth.
        depth_video: the colour-mapped depth video, if one was written.
        figures: the summary figures, label -> text, in order.
        warnings: what the loaders or the render could not honour exactly.
        notes: how the render decided what the user left open (e.g. which input views).
        mask_heading: the heading of `mask_tiles`, by what the masks are (`MASK_HEADINGS`).
    """

    name: str
    status: str = "done"
    error: str | None = None
    video: Path | None = None
    frames: list[Path] = field(default_factory=list)
    inputs: list[tuple[str, Path]] = field(default_factory=list)
    preview: Path | None = None
    mask_tiles: list[tuple[str, Path]] = field(default_factory=list)
    depth_tiles: list[tuple[str, Path]] = field(default_factory=list)
    depth_video: Path | None = None
    figures: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    mask_heading: str = "Soft masks"


# masks.json's "kind" (`fadiv_cli.models.masks`) -> the report's heading over the mask mosaics
MASK_HEADINGS = {"soft-mask": "Soft masks", "plane-softmax": "Plane weights (softmax over the planes)"}


def mask_heading(masks_dir: Path | None) -> str:
    """The heading of a masks folder's mosaics, from the kind its masks.json records."""
    import json

    try:
        kind = json.loads((Path(masks_dir) / "masks.json").read_text()).get("kind")
    except (OSError, ValueError, TypeError, AttributeError):
        kind = None
    return MASK_HEADINGS.get(kind, "Masks")


def files_dir(report: Path) -> Path:
    """Where a report's own files go: `<stem>_files/` beside it."""
    report = Path(report)
    return report.with_name(f"{report.stem}_files")


def safe_name(text: str) -> str:
    """A file-name-safe version of a scene name (letters, digits, '-', '_', '.'; others -> '_')."""
    out = "".join(c if c.isalnum() or c in "-_." else "_" for c in str(text)).strip("._")
    return out or "scene"


def _shrink(rgb: np.ndarray, long_side: int) -> np.ndarray:
    import cv2

    h, w = rgb.shape[:2]
    s = long_side / max(h, w)
    if s >= 1.0:
        return rgb
    return cv2.resize(rgb, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)


def write_thumbnail(image: torch.Tensor | np.ndarray, dest: Path, long_side: int = THUMB_LONG_SIDE) -> Path:
    """A JPEG/PNG (by `dest`'s extension) of an image shrunk to `long_side`.

    Args:
        image: (3, H, W) float in [0, 1] or (H, W, 3) / (H, W) uint8.
    """
    from fadiv_cli.writers import atomic_write_image, to_uint8

    arr = to_uint8(image) if isinstance(image, torch.Tensor) else np.asarray(image)
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_image(dest, np.ascontiguousarray(_shrink(arr, long_side)))
    return dest


def write_mask_tile(masks_npy: Path, dest: Path, long_side: int = TILE_LONG_SIDE) -> Path:
    """The mosaic of one frame's soft masks ((D, H, W) .npy as `MaskWriter` writes it) as an image."""
    from fadiv_cli.writers import tile_masks

    masks = torch.from_numpy(np.load(masks_npy).astype(np.float32))
    return write_thumbnail(tile_masks(masks), dest, long_side)


def _link(target: Path, base: Path) -> str:
    """URL of `target` relative to the folder `base`, quoted (spaces, '#', '?', non-ASCII) and ready
    for an HTML attribute."""
    rel = os.path.relpath(os.path.abspath(target), os.path.abspath(base))
    return html.escape(quote(Path(rel).as_posix(), safe="/"), quote=True)


def _e(text) -> str:
    return html.escape(str(text), quote=True)


CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1.5em auto; max-width: 1200px;
       padding: 0 1em; color: #222; background: #fff; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; }
h2 { font-size: 1.2em; margin: 0; }
h3 { font-size: 1em; margin: 1em 0 0.4em; color: #444; }
.meta { color: #555; margin-top: 0; }
table { border-collapse: collapse; margin: 0.5em 0 1em; }
th, td { border-bottom: 1px solid #ddd; padding: 0.25em 0.8em 0.25em 0; text-align: left; vertical-align: top; }
th { font-weight: 600; }
section.scene { border: 1px solid #ddd; border-radius: 6px; padding: 1em; margin: 1.2em 0; }
.status { font-size: 0.8em; padding: 0.1em 0.5em; border-radius: 4px; margin-left: 0.5em; vertical-align: middle; }
.done { background: #dff3df; color: #1d6b1d; } .skipped { background: #e8eefa; color: #2b4f8c; }
.failed, .interrupted { background: #fbe0e0; color: #9b1c1c; }
pre.error { background: #fff4f4; border-left: 4px solid #d33; padding: 0.6em; white-space: pre-wrap; }
ul.warnings { color: #8a5a00; } ul.notes { color: #555; }
.row { display: flex; flex-wrap: wrap; gap: 0.8em; align-items: flex-start; }
figure { margin: 0; } figcaption { font-size: 0.85em; color: #555; text-align: center; }
img.thumb { max-height: 180px; border: 1px solid #ccc; }
img.tile { max-width: 480px; border: 1px solid #ccc; }
img.preview { max-width: 100%; border: 1px solid #ccc; }
video { width: 720px; max-width: 100%; background: #000; }
"""


def _figure(src: str, caption: str, cls: str) -> str:
    return f'<figure><a href="{src}"><img class="{cls}" src="{src}" alt="{_e(caption)}"></a>' \
           f"<figcaption>{_e(caption)}</figcaption></figure>"


def figures_from_summary(s: dict) -> dict[str, str]:
    """The summary figures of a render (`fadiv render --json` keys) as report rows, in order."""
    rows = {}
    if s.get("views"):
        rows["views"] = ", ".join(str(v) for v in s["views"])
    for key in ("model", "weights", "trajectory"):
        if s.get(key) is not None:
            rows[key] = str(s[key])
    if "frames" in s:
        kept = f", {s['skipped']} kept from before" if s.get("skipped") else ""
        rows["frames"] = f"{s['frames']} ({s.get('rendered', s['frames'])} rendered{kept})"
    if s.get("width"):
        rows["size"] = f"{s['width']}x{s['height']}"
        written = (s.get("written_width"), s.get("written_height"))
        if written[0] and written != (s["width"], s["height"]):
            rows["size"] += f" (the video is {written[0]}x{written[1]}: H.264 needs an even size, padded)"
    if s.get("scale") not in (None, 1, 1.0):
        rows["scale"] = f"{s['scale']:g}"
    if s.get("fps") is not None:
        rows["fps"] = f"{s['fps']:g}"
    for key, label in (("planes", "planes"), ("seconds", "seconds"), ("frames_per_second", "frames per second"),
                       ("depth", "depth")):
        if s.get(key) is not None:
            rows[label] = str(s[key])
    return rows


def render_html(title: str, scenes: list[ReportScene], meta: dict[str, str], base: Path) -> str:
    """The report page; links are made relative to the folder `base`."""
    now = time.strftime("%Y-%m-%d %H:%M:%S")
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           '<meta name="viewport" content="width=device-width, initial-scale=1">',
           f"<title>{_e(title)}</title><style>{CSS}</style></head><body>", f"<h1>{_e(title)}</h1>"]
    facts = "; ".join(f"{_e(k)}: {_e(v)}" for k, v in meta.items())
    out.append(f'<p class="meta">{facts}{"; " if facts else ""}written {_e(now)}</p>')
    counts = {s: sum(sc.status == s for sc in scenes) for s in ("done", "skipped", "failed", "interrupted")}
    out.append("<p>" + ", ".join(f"{n} {s}" for s, n in counts.items() if n) + f" of {len(scenes)} scene(s)</p>")
    out += _overview(scenes)
    for k, sc in enumerate(scenes):
        out += _scene_section(k, sc, base)
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def _overview(scenes: list[ReportScene]) -> list[str]:
    """The scene table (for more than one scene) and the list of failures, as HTML lines."""
    out = []
    if len(scenes) > 1:
        out.append("<table><tr><th>scene</th><th>status</th><th>frames</th><th>seconds</th><th>message</th></tr>")
        for k, sc in enumerate(scenes):
            first = sc.error.splitlines()[0] if sc.error else ""
            msg = first if len(first) <= 160 else first[:159] + "\u2026"
            out.append(f'<tr><td><a href="#scene-{k}">{_e(sc.name)}</a></td>'
                       f'<td><span class="status {_e(sc.status)}">{_e(sc.status)}</span></td>'
                       f"<td>{_e(sc.figures.get('frames', ''))}</td><td>{_e(sc.figures.get('seconds', ''))}</td>"
                       f"<td>{_e(msg)}</td></tr>")
        out.append("</table>")
    failed = [(k, sc) for k, sc in enumerate(scenes) if sc.status in ("failed", "interrupted")]
    if failed:
        out.append("<h2>Failures</h2><ul>")
        for k, sc in failed:
            out.append(f'<li><a href="#scene-{k}">{_e(sc.name)}</a>: {_e(sc.error or sc.status)}</li>')
        out.append("</ul>")
    return out


def _video(src: str, suffix: str) -> str:
    kind = {".mp4": "video/mp4", ".mov": "video/mp4", ".webm": "video/webm"}.get(suffix.lower(), "")
    type_attr = f' type="{kind}"' if kind else ""
    return (f'<video controls loop muted playsinline preload="metadata"><source src="{src}"{type_attr}>'
            f'Your browser cannot play this video: <a href="{src}">download it</a>.</video>')


def _scene_section(k: int, sc: ReportScene, base: Path) -> list[str]:
    """One scene's section: status, messages, figures, video or frames, inputs, preview, masks, depth."""
    out = [f'<section class="scene" id="scene-{k}"><h2>{_e(sc.name)}'
           f'<span class="status {_e(sc.status)}">{_e(sc.status)}</span></h2>']
    if sc.error:
        out.append(f'<pre class="error">{_e(sc.error)}</pre>')
    if sc.notes:
        out.append('<ul class="notes">' + "".join(f"<li>Note: {_e(w)}</li>" for w in sc.notes) + "</ul>")
    if sc.warnings:
        out.append('<ul class="warnings">' + "".join(f"<li>Warning: {_e(w)}</li>" for w in sc.warnings) + "</ul>")
    if sc.figures:
        out.append("<table>" + "".join(f"<tr><th>{_e(a)}</th><td>{_e(b)}</td></tr>" for a, b in sc.figures.items())
                   + "</table>")
    if sc.video is not None:
        out.append("<h3>Video</h3>" + _video(_link(sc.video, base), sc.video.suffix))
    elif sc.frames:
        out.append('<h3>Frames</h3><div class="row">'
                   + "".join(_figure(_link(f, base), f.name, "thumb") for f in sc.frames) + "</div>")
    if sc.inputs:
        out.append('<h3>Input views</h3><div class="row">'
                   + "".join(_figure(_link(p, base), name, "thumb") for name, p in sc.inputs) + "</div>")
    if sc.preview is not None:
        out.append(f'<h3>Preview</h3><a href="{_link(sc.preview, base)}">'
                   f'<img class="preview" src="{_link(sc.preview, base)}" alt="preview of {_e(sc.name)}"></a>')
    if sc.mask_tiles:
        out.append(f'<h3>{_e(sc.mask_heading)}</h3><div class="row">'
                   + "".join(_figure(_link(p, base), cap, "tile") for cap, p in sc.mask_tiles) + "</div>")
    if sc.depth_tiles or sc.depth_video is not None:
        out.append("<h3>Depth</h3>")
    if sc.depth_video is not None:
        out.append(_video(_link(sc.depth_video, base), ".mp4"))
    if sc.depth_tiles:
        out.append('<p class="meta">expected depth in scene units: red near, blue far, black where no input '
                   'view sees the pixel</p><div class="row">'
                   + "".join(_figure(_link(p, base), cap, "tile") for cap, p in sc.depth_tiles) + "</div>")
    out.append("</section>")
    return out


def write_report(path: Path, title: str, scenes: list[ReportScene], meta: dict[str, str] | None = None) -> Path:
    """Write the HTML report to `path` via a temporary name (OutputError if its folder is missing)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise OutputError(f"report folder {path.parent} does not exist: create it first")
    text = render_html(title, scenes, dict(meta or {}), path.parent)
    from fadiv_cli.atomic import atomic_write_text

    return atomic_write_text(path, text, what="the report")


def scene_assets(report: Path, key: str, views=None, *, masks_dir: Path | None = None,
                 depth_dir: Path | None = None, frame_count: int = 0, tiles: int = 3) -> dict:
    """Thumbnails and tiles of one scene, written into the report's files folder.

    Args:
        report: the report's path (its files go to `files_dir(report) / safe_name(key)`).
        views: the input views (`fadiv_cli.scenes.View`); their images are shrunk to thumbnails.
        masks_dir: a `--masks` folder: the mosaics of `tiles` evenly spaced frames' masks.
        depth_dir: a depth folder: its colour previews (8-bit PNG/JPEG of those frames) are linked.
        frame_count: frames of the render (to pick the tiles' frames).
    Returns:
        {"inputs": [(name, path)], "mask_tiles": [(caption, path)], "depth_tiles": [(caption, path)]}.
    """
    folder = files_dir(report) / safe_name(key)
    out = {"inputs": [], "mask_tiles": [], "depth_tiles": []}
    for i, v in enumerate(views or []):
        out["inputs"].append((str(v.name), write_thumbnail(v.image(), folder / f"input_{i}_{safe_name(v.name)}.jpg")))
    picks = _picks(frame_count, tiles)
    if masks_dir is not None and Path(masks_dir).is_dir():
        for i in picks:
            npy = frame_file(masks_dir, i, "npy")
            if npy.is_file():
                out["mask_tiles"].append((f"frame {i}: planes near to far",
                                          write_mask_tile(npy, folder / f"masks_{frame_stem(i)}.png")))
    if depth_dir is not None and Path(depth_dir).is_dir():
        for i in picks:
            found = _depth_preview(Path(depth_dir), i)
            if found is not None:
                out["depth_tiles"].append((f"frame {i}", found))
    return out


def _picks(n: int, k: int) -> list[int]:
    if n <= 0:
        return []
    if n <= k:
        return list(range(n))
    return sorted({round(j * (n - 1) / (k - 1)) for j in range(k)}) if k > 1 else [n // 2]


def _depth_preview(folder: Path, i: int) -> Path | None:
    """The 8-bit colour image of frame i's depth in `folder` (not the 16-bit data PNG), if any."""
    import cv2

    cands = sorted(p for p in folder.glob(f"{frame_stem(i)}*") if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    for p in cands:
        try:
            img = cv2.imdecode(np.fromfile(p, np.uint8), cv2.IMREAD_UNCHANGED)  # Python reads: any file name
        except (OSError, ValueError):
            img = None
        if img is not None and img.dtype == np.uint8 and img.ndim == 3:
            return p
    return None


def job_scene(report: Path, name: str, job, summary: dict | None = None, *, preview: Path | None = None,
              video: Path | None = None, status: str = "done", error: str | None = None,
              depth_dir: Path | None = None, tiles: int = 3) -> ReportScene:
    """The report entry of a render job (`fadiv_cli.render_job.RenderJob`) and its summary.

    Thumbnails of the inputs and mosaics of exported soft masks are written into the report's files
    folder; the video (the job's own, or `video`) or a few of its frames, `preview`, the depth
    previews (of `depth_dir`, default the job's --depth folder) and depth video are linked.
    """
    if depth_dir is None:
        depth_dir = getattr(job, "depth_dir", None)
    a = scene_assets(report, name, job.views, masks_dir=job.masks_dir, depth_dir=depth_dir,
                     frame_count=len(job.targets), tiles=tiles)
    sc = ReportScene(name=name, status=status, error=error, inputs=a["inputs"], preview=preview,
                     mask_tiles=a["mask_tiles"], depth_tiles=a["depth_tiles"],
                     mask_heading=mask_heading(job.masks_dir) if job.masks_dir is not None else "Soft masks",
                     figures=figures_from_summary({**(summary or {}), "fps": job.fps}),
                     warnings=list(getattr(job, "warnings", None) or getattr(job.scene, "warnings", []) or []),
                     notes=list(getattr(job, "notes", []) or []))
    if video is None and job.kind == "video" and Path(job.out).is_file():
        video = Path(job.out)
    depth_video = Path(job.depth_video_path) if getattr(job, "depth_video", False) else None
    if depth_video is not None and depth_video.is_file():
        sc.depth_video = depth_video
    if video is not None and Path(video).is_file():
        sc.video = Path(video)
    elif job.kind == "frames":
        frames = [frame_file(job.out, i, job.frame_format) for i in _picks(len(job.targets), tiles)]
        sc.frames = [f for f in frames if f.is_file()]
    return sc


def batch_scene(report: Path, result, sdir: Path, *, job=None, summary: dict | None = None,
                preview: Path | None = None, frame_format: str = "png", warnings=(), tiles: int = 3) -> ReportScene:
    """The report entry of one `fadiv batch` scene (`fadiv_cli.batch.SceneResult`) rendered into `sdir`.

    With the scene's job (rendered in this run) its inputs get thumbnails; a scene skipped as
    complete shows what an earlier run left: sdir/video.mp4 or frames, sdir/preview.png, the depth
    previews of sdir/depth/ and the thumbnails already in the report's files folder.
    """
    status = "interrupted" if result.error in ("interrupted", "terminated") else result.status
    sdir = Path(sdir)
    video = sdir / "video.mp4"
    if job is not None:
        sc = job_scene(report, result.scene, job, summary, preview=preview,
                       video=video if video.is_file() else None, status=status, error=result.error, tiles=tiles)
    else:
        depth = sdir / "depth"
        sc = ReportScene(name=result.scene, status=status, error=result.error,
                         depth_tiles=scene_assets(report, result.scene, depth_dir=depth if depth.is_dir() else None,
                                                  frame_count=result.frames, tiles=tiles)["depth_tiles"])
        if video.is_file():
            sc.video = video
        else:
            frames = [frame_file(sdir / "frames", i, frame_format) for i in _picks(result.frames, tiles)]
            sc.frames = [f for f in frames if f.is_file()]
        old = sorted((files_dir(report) / safe_name(result.scene)).glob("input_*.jpg"))
        sc.inputs = [(p.stem.split("_", 2)[-1], p) for p in old]  # input_<i>_<name>.jpg
        if preview is None and (sdir / "preview.png").is_file():
            preview = sdir / "preview.png"
        sc.preview = preview
        if result.frames:
            sc.figures["frames"] = str(result.frames)
    w, h = (summary or {}).get("width") or 0, (summary or {}).get("height") or 0
    if sc.video is not None and (w % 2 or h % 2) and "padded" not in sc.figures.get("size", "padded"):
        sc.figures["size"] += f" (the video is {w + w % 2}x{h + h % 2}: H.264 needs an even size, padded)"
    if result.seconds:
        sc.figures.setdefault("seconds", f"{result.seconds:g}")
    sc.figures["scene path"] = result.path
    sc.warnings += [w for w in warnings if w not in sc.warnings]
    return sc


MATPLOTLIB_MISSING = "no preview: matplotlib is not installed (pip install 'fadiv-cli[plot]')"


def check_report_path(report, overwrite: bool = False) -> Path | None:
    """--report FILE: an .html file in a folder that exists or can be made (`write_render_report`
    makes it), not an existing file unless `overwrite` (the render's --overwrite, or --resume: the
    report of a resumed render replaces the old one); checked before any work."""
    if report is None:
        return None
    path = Path(report)
    if path.suffix.lower() not in (".html", ".htm"):
        raise OutputError(f"report {path} must be an .html file: e.g. --report {path.with_suffix('.html')}")
    from fadiv_cli.writers import check_output_file

    return check_output_file(path, overwrite=overwrite, what="report", name_hint="an .html file name",
                             folder_what="report folder", create=True)


def write_render_report(report: Path, job, summary: dict | None, *, model: str, preview: Path | None,
                        status: str = "done", error: str | None = None) -> Path:
    """`render --report FILE`: one scene's report; without --preview a preview is drawn into the
    report's files folder (a missing matplotlib or a failing preview becomes a warning in the report)."""
    from fadiv_cli.errors import FadivError
    from fadiv_cli.preview import matplotlib_ok, write_job_preview
    from fadiv_cli.writers import make_folders, missing_folders

    make_folders(missing_folders(Path(report).parent), "report folder")
    notes = []
    if preview is None:
        if not matplotlib_ok():
            notes.append(MATPLOTLIB_MISSING)
        else:
            target = files_dir(report) / safe_name(job.scene_arg) / "preview.png"
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                write_job_preview(job, target)
                preview = target
            except FadivError as e:
                notes.append(f"no preview: {e}")
    sc = job_scene(report, job.scene_arg, job, summary, preview=preview, status=status, error=error,
                   depth_dir=job.depth_dir)
    sc.warnings += notes
    meta = {"scene": job.scene_arg, "trajectory": job.trajectory_arg, "model": model, "output": str(job.out)}
    write_report(report, "fadiv render", [sc], meta)
    return report


def batch_preview(job, sdir: Path, *, frame_format: str) -> Path:
    """A batch scene's preview, sdir/preview.png, its strip taken from the frames just rendered."""
    from fadiv_cli.preview import strip_indices, write_job_preview

    frames = sdir / "frames"
    files = [(i, frame_file(frames, i, frame_format)) for i in strip_indices(len(job.targets))]
    path = sdir / "preview.png"
    write_job_preview(job, path, strip_files=files)
    return path


class BatchHtmlReport:
    """`fadiv batch`'s HTML report, rewritten after every scene (like the JSON report).

    `wrap(run_job)` keeps each scene's job and summary as the batch renders it; `add(result, sdir)`
    draws the scene's preview (sdir/preview.png, strip from its frames) when asked and matplotlib
    is there, adds the scene's entry and rewrites the page.
    """

    def __init__(self, path: Path, meta: dict, *, preview: bool, frame_format: str = "png"):
        self.path = Path(path)
        self.meta = {k: str(v) for k, v in meta.items()}
        self.preview = preview
        self.frame_format = frame_format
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
        from fadiv_cli.preview import matplotlib_ok

        job, summary = self._last or (None, None)
        self._last = None
        notes, preview = [], None
        if self.preview and job is not None and result.status == "done":
            if not matplotlib_ok():
                notes.append(MATPLOTLIB_MISSING)
            else:
                try:
                    preview = batch_preview(job, Path(sdir), frame_format=self.frame_format)
                except FadivError as e:
                    notes.append(f"no preview: {e}")
        self.entries.append(batch_scene(self.path, result, Path(sdir), job=job,
                                        summary=summary.to_dict() if summary is not None else None,
                                        preview=preview, frame_format=self.frame_format, warnings=notes))
        write_report(self.path, "fadiv batch", self.entries, self.meta)
