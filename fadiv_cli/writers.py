"""Video, frame and soft-mask writers: the only place that turns float images into uint8.

Every file is written under a temporary name in its destination folder and renamed when complete,
so an interrupted run leaves only whole files. A video is encoded to a temporary file and renamed
when it is closed, including on interruption (then it is a valid, shorter video).
"""

from __future__ import annotations

import errno
import functools
import math
import os
from pathlib import Path

import numpy as np
import torch

from fadiv_cli.atomic import atomic_write, atomic_write_bytes, remove_stale_temporaries, temp_path, write_error
from fadiv_cli.errors import BadOptionError, OutputError, ResourceError

VIDEO_EXTENSIONS = (".mp4", ".mkv", ".mov", ".avi")


def to_uint8(img: torch.Tensor) -> np.ndarray:
    """(3, H, W) float in [0, 1] -> (H, W, 3) uint8, rounded (clamped to [0, 1], times 255 in
    float32, rounded half to even).

    A frame of finite values takes cv2 (a clip, a saturating multiply into uint8 and the
    interleave, plane by plane: about 4x less time than the torch ops at 1920x1080), which gives
    the torch ops' bytes exactly: the clip is exact, cv2's multiply rounds float32 products half
    to even as torch does (compared on every float32 in [0, 1]); anything else (NaN or infinite
    values, another channel count) takes the torch ops.
    """
    import cv2

    a = img.detach().float().cpu().numpy()
    if a.ndim != 3 or a.shape[0] != 3 or a.size == 0 or not np.isfinite(a.sum()):
        arr = img.detach().float().clamp(0, 1).mul(255.0).round().to(torch.uint8)
        return arr.permute(1, 2, 0).contiguous().numpy()
    tmp = np.empty(a.shape[1:], np.float32)  # (H, W)
    planes = []
    # cv2 single-threaded here: a call split over cv2's own thread pool starts that pool, and a
    # process forked after that (the DataLoader workers of `fadiv train`) hangs in its first cv2 call
    prev = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for channel in a:
            np.clip(channel, 0.0, 1.0, out=tmp)
            planes.append(cv2.multiply(tmp, 255.0, dtype=cv2.CV_8U))
        return cv2.merge(planes)  # (H, W, 3)
    finally:
        cv2.setNumThreads(prev)


def atomic_write_image(path: Path, rgb: np.ndarray, quality: int = 95) -> None:
    """Write an (H, W, 3) or (H, W) uint8 image (or an (H, W) uint16 PNG) to `path` via a temporary name
    and rename.

    The image is encoded in memory and written by Python (any file name works, whatever the locale);
    a full disk or a permission problem is an OutputError naming the file.
    """
    import cv2

    path = Path(path)
    bgr = rgb[..., ::-1] if rgb.ndim == 3 else rgb
    ext = path.suffix.lower() or ".png"
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if ext in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(bgr), params)
    if not ok:
        raise OutputError(f"could not encode {path} as {ext}: choose a .png or .jpg name")
    atomic_write_bytes(path, buf.tobytes())


def atomic_save_npy(path: Path, arr: np.ndarray) -> None:
    """np.save to `path` via a temporary name and rename."""
    with atomic_write(path) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, arr)


_FFMPEG: str | None = None  # the binary `use_ffmpeg` chose; None: imageio-ffmpeg's


def use_ffmpeg(path: str | None) -> None:
    """Write videos with this ffmpeg binary (the command line's FADIV_FFMPEG); None: imageio-ffmpeg's."""
    global _FFMPEG
    _FFMPEG = path


def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary: the one `use_ffmpeg` set, else the one imageio-ffmpeg ships."""
    exe = _FFMPEG
    if exe is None:
        try:
            import imageio_ffmpeg

            exe = imageio_ffmpeg.get_ffmpeg_exe()
        except Exception:
            exe = None
    if not exe or not Path(exe).is_file() or not os.access(exe, os.X_OK):
        raise ResourceError(
            "ffmpeg was not found, so no video can be written: reinstall imageio-ffmpeg "
            "(pip install imageio-ffmpeg), or write frames instead with -o DIR/"
        )
    problem = _ffmpeg_problem(exe)
    if problem:
        src = f"FADIV_FFMPEG={exe}" if _FFMPEG is not None else f"ffmpeg {exe}"
        raise ResourceError(f"{src} is not a working ffmpeg ({problem}), so no video can be written: point it at "
                            "an ffmpeg with libx264 (or unset it), or write frames instead with -o DIR/")
    return exe


@functools.cache
def _ffmpeg_problem(exe: str) -> str | None:
    """Why `exe -version` shows it is no ffmpeg (it fails, hangs, or does not say "ffmpeg version"), or
    None; asked once per executable and process."""
    import subprocess

    try:
        r = subprocess.run([exe, "-hide_banner", "-version"], stdin=subprocess.DEVNULL, capture_output=True,
                           timeout=30)
    except subprocess.TimeoutExpired:
        return "it did not answer -version within 30 s"
    except OSError as e:
        return f"it cannot be started: {e.strerror or e}"
    text = (r.stdout + r.stderr).decode("utf-8", "replace")
    if r.returncode != 0 or "ffmpeg version" not in text:
        first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
        said = f": {first[:80]}" if first else " without a word"
        return f"-version exited with status {r.returncode}{said}"
    return None


MIN_FPS, MAX_FPS = 0.01, 1000.0


def check_fps(fps, source: str = "--fps") -> float:
    """A video frame rate as float, or BadOptionError when it is not a number in [0.01, 1000]."""
    try:
        value = float(fps)
    except (TypeError, ValueError, OverflowError):
        value = float("nan")
    if not (MIN_FPS <= value <= MAX_FPS):  # also false for NaN
        shown = f"{value:g}" if value == value else repr(str(fps)[:40])
        raise BadOptionError(f"frame rate {shown} (from {source}) is out of range: give a frame rate between "
                             f"{MIN_FPS:g} and {MAX_FPS:g} frames per second")
    return value


def frame_stem(i: int) -> str:
    """How every per-frame file's name begins: frame 12 -> "000012" (frames, masks, depth)."""
    return f"{i:06d}"


def frame_file(folder: Path, i: int, ext: str) -> Path:
    """Frame i's file with extension `ext` in `folder`: folder/000012.png."""
    return Path(folder) / f"{frame_stem(i)}.{ext}"


class FrameWriter:
    """Writes frames `000000.png`, `000001.png`, ... into a folder."""

    def __init__(self, folder: Path, fmt: str = "png", quality: int = 95):
        self.folder = Path(folder)
        self.fmt = fmt
        self.quality = int(quality)  # JPEG quality
        self.written: list[Path] = []

    def path(self, i: int) -> Path:
        return frame_file(self.folder, i, self.fmt)

    def existing(self, n: int) -> set[int]:
        """Indices among 0..n-1 whose frame file is already complete on disk."""
        return {i for i in range(n) if self.path(i).is_file() and self.path(i).stat().st_size > 0}

    def open(self) -> "FrameWriter":
        make_folder(self.folder, "output folder")
        return self

    def write(self, i: int, rgb: torch.Tensor) -> None:
        p = self.path(i)
        atomic_write_image(p, to_uint8(rgb), quality=self.quality)
        self.written.append(p)

    def close(self, complete: bool = True) -> None:
        pass

    def outputs(self) -> list[str]:
        return [str(p) for p in self.written]


FRAMES_ADVICE = "or write frames instead (-o DIR/), which keeps every finished frame and can --resume"


class VideoWriter:
    """H.264 video through ffmpeg (frames piped in order), written to a temporary file and renamed when complete.

    ffmpeg's exit status and messages are checked, and an MP4/MOV is checked to be whole (its boxes
    cover the file and it has a `moov` index) before it is renamed: a full disk or a failed encoder is
    an OutputError, the temporary is removed, and a file already at `path` stays as it was. After an
    interruption (`close(complete=False)`) the shorter video is kept only when it replaces nothing:
    an existing video is never replaced by an incomplete one.

    Attributes after `close`: `finalised` (the file at `path` is this writer's video), `kept_old`
    (an existing file was left in place), `cleaned` (temporaries of dead runs removed by `open`).
    """

    def __init__(self, path: Path, fps: float = 30.0, crf: int = 18):
        self.path = Path(path)
        self.dest = Path(os.path.realpath(self.path))  # a symlinked name: the video goes where it points
        self.fps = check_fps(fps)
        self.crf = int(crf)
        self.tmp = temp_path(self.dest, "partial")
        self._proc = None
        self._log = None
        self.exe = None
        self.count = 0
        self.size: tuple[int, int] | None = None
        self.finalised = False
        self.kept_old = False
        self.cleaned: list[Path] = []

    def open(self) -> "VideoWriter":
        ffmpeg_exe()
        self.cleaned = remove_stale_temporaries(self.dest.parent, self.dest.name)
        return self

    def _start(self, w: int, h: int) -> None:
        import subprocess
        import tempfile
        from fractions import Fraction

        rate = Fraction(self.fps).limit_denominator(100000)
        self.exe = ffmpeg_exe()
        cmd = [self.exe, "-y", "-hide_banner", "-f", "rawvideo", "-vcodec", "rawvideo", "-s", f"{w}x{h}",
               "-pix_fmt", "rgb24", "-r", str(rate), "-i", "-", "-an", "-vcodec", "libx264", "-pix_fmt", "yuv420p",
               "-crf", str(self.crf), "-preset", "medium"]
        if self.path.suffix.lower() in (".mp4", ".mov"):
            cmd += ["-movflags", "+faststart"]
        cmd += ["-v", "error", str(self.tmp)]
        self._log = tempfile.TemporaryFile()
        try:
            # its own session: a Ctrl-C in the terminal reaches fadiv, which then finalises the video
            self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                          stderr=self._log, start_new_session=True, bufsize=0)
        except OSError as e:
            self._log.close()
            self._log = None
            if e.errno in (errno.EMFILE, errno.ENFILE, errno.EAGAIN, errno.ENOMEM):
                raise ResourceError(f"ffmpeg could not be started: {e.strerror or e} (the process limits are reached: "
                                    "ulimit -n for open files, ulimit -u for processes): raise the limit, "
                                    f"{FRAMES_ADVICE}") from None
            raise ResourceError(f"ffmpeg could not be started ({e.strerror or e}): reinstall imageio-ffmpeg, "
                                f"{FRAMES_ADVICE}") from None
        _widen_pipe(self._proc.stdin)

    def write(self, i: int, rgb: torch.Tensor) -> None:
        frame = to_uint8(rgb)
        h, w = frame.shape[:2]
        if self._proc is None:
            if self.finalised or self.kept_old:
                raise OutputError(f"video {self.path} is already closed")
            # H.264 with yuv420p needs even sizes: pad by one pixel (edge) where needed.
            self.size = (w + (w % 2), h + (h % 2))
            self._start(*self.size)
        if (w + w % 2, h + h % 2) != self.size:
            raise OutputError(f"frame {i} is {w}x{h}, but the video {self.path} is {self.size[0]}x{self.size[1]}")
        if (w, h) != self.size:
            frame = np.pad(frame, ((0, self.size[1] - h), (0, self.size[0] - w), (0, 0)), mode="edge")
        try:
            self._send(memoryview(np.ascontiguousarray(frame)).cast("B"))
        except OSError:  # ffmpeg stopped (full disk, encoder error): say why and drop the temporary
            raise self._failure(self._finish()) from None
        self.count += 1

    def _send(self, data) -> None:
        """Write one whole frame (bytes, or a memoryview of them) to ffmpeg (the render job holds
        Ctrl-C / SIGTERM back meanwhile)."""
        view = memoryview(data)
        while view:
            n = self._proc.stdin.write(view)
            view = view[n or 0:]

    def _finish(self) -> tuple[int, str]:
        """Close ffmpeg's input, wait for it; (exit status, its messages)."""
        proc, self._proc = self._proc, None
        try:
            proc.stdin.close()
        except OSError:
            pass
        rc = proc.wait()
        text = ""
        if self._log is not None:
            try:
                self._log.seek(0)
                text = self._log.read()[-4000:].decode("utf-8", "replace")
            finally:
                self._log.close()
                self._log = None
        return rc, text

    def _failure(self, finished: tuple[int, str], reason: str | None = None) -> OutputError:
        rc, text = finished
        if self.tmp.exists():
            self.tmp.unlink()
        old = f"; the existing {self.path.name} was left as it was" if self.path.exists() else ""
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        if reason is None:
            if any("File too large" in ln for ln in lines):
                reason = "the file size limit is reached (ffmpeg: File too large; ulimit -f)"
            elif any("No space left" in ln or "Disk quota" in ln for ln in lines):
                reason = "the disk is full (ffmpeg: No space left on device)"
            elif rc != 0:
                last = lines[-1][:160] if lines else "no message"
                reason = f"ffmpeg failed (exit status {rc}: {last})"
            elif lines:
                reason = f"ffmpeg reported an error ({lines[-1][:160]})"
            else:
                reason = (f"ffmpeg ({self.exe}) stopped without a word before taking every frame: is it a working "
                          "ffmpeg?")
        return OutputError(f"could not write video {self.path}: {reason}{old}: free some space or choose "
                           f"another output, {FRAMES_ADVICE}")

    def close(self, complete: bool = True) -> None:
        """Finalise the file and move it to its final name (after an interruption: see the class docstring).

        Raises OutputError (the temporary removed, an existing file untouched) when ffmpeg failed or
        the file it wrote is not whole.
        """
        if self._proc is None:
            return
        rc, text = self._finish()
        if self.count == 0:
            if self.tmp.exists():
                self.tmp.unlink()
            return
        errors = [ln for ln in text.splitlines() if ln.strip()]
        full = any("No space left" in ln or "Disk quota" in ln or "File too large" in ln for ln in errors)
        if rc != 0 or full or (errors and complete):
            raise self._failure((rc, text))
        problem = video_file_problem(self.tmp)
        if problem:
            raise self._failure((rc, text), f"the file ffmpeg wrote is not whole ({problem})")
        if not complete and self.path.exists():
            self.tmp.unlink()
            self.kept_old = True
            return
        try:
            os.replace(self.tmp, self.dest)
        except OSError as e:
            self.tmp.unlink(missing_ok=True)
            raise write_error(self.path, e, "video") from None
        self.finalised = True

    def abort(self) -> None:
        """Stop ffmpeg and drop the temporary file."""
        if self._proc is not None:
            try:
                self._proc.kill()
            except OSError:
                pass
            self._finish()
        if self.tmp.exists():
            self.tmp.unlink()

    def outputs(self) -> list[str]:
        return [str(self.path)] if self.finalised else []


PIPE_BYTES = 1 << 20  # ffmpeg's input pipe: 1 MiB (Linux's default limit for a process) instead of 64 KiB


def _widen_pipe(stream) -> None:
    """Give the pipe to ffmpeg a `PIPE_BYTES` buffer where the system allows it (Linux): a 1920x1080
    frame (6 MB) then passes in 6 writes instead of 95, with fewer switches between fadiv and ffmpeg
    (measured: 15.6 -> 10.6 ms of waiting per 1080p frame). Anything else keeps the default."""
    try:
        import fcntl

        fcntl.fcntl(stream.fileno(), getattr(fcntl, "F_SETPIPE_SZ", 1031), PIPE_BYTES)
    except (ImportError, OSError, ValueError):
        pass


def video_file_problem(path: Path) -> str | None:
    """Why an MP4/MOV file is not whole (a box runs past the end, no `moov` index), or None.

    Other containers are not inspected (None).
    """
    path = Path(path)
    if path.suffix.lower() not in (".mp4", ".mov"):
        return None
    try:
        size = path.stat().st_size
        seen = set()
        with open(path, "rb") as f:
            pos = 0
            while pos < size:
                f.seek(pos)
                head = f.read(16)
                if len(head) < 8:
                    return f"{size - pos} stray bytes at the end"
                box = int.from_bytes(head[:4], "big")
                kind = head[4:8].decode("latin-1")
                if box == 1:
                    if len(head) < 16:
                        return "a box header is cut"
                    box = int.from_bytes(head[8:16], "big")
                elif box == 0:
                    box = size - pos
                if box < 8 or pos + box > size:
                    return f"the {kind!r} box runs past the end of the file (cut at {size} bytes)"
                seen.add(kind)
                pos += box
    except OSError as e:
        return f"it cannot be read back: {e.strerror or e}"
    if "moov" not in seen:
        return "it has no 'moov' index"
    return None


def normalise_masks(masks: torch.Tensor) -> torch.Tensor:
    """Per-plane normalisation for viewing (as the paper's Fig. 6): each plane scaled by its own max.

    Args:
        masks: (D, H, W) soft masks.
    Returns:
        (D, H, W) in [0, 1].
    """
    peak = masks.flatten(1).amax(dim=1).clamp(min=1e-8)  # (D,)
    return (masks / peak[:, None, None]).clamp(0, 1)


def tile_masks(masks: torch.Tensor) -> torch.Tensor:
    """(D, H, W) -> one grayscale mosaic (3, rows*H, cols*W), planes row-major, near plane first."""
    d, h, w = masks.shape
    cols = math.isqrt(d - 1) + 1 if d > 1 else 1  # ceil(sqrt(d))
    rows = -(-d // cols)
    norm = normalise_masks(masks)
    canvas = torch.zeros(rows * h, cols * w)
    for k in range(d):
        r, c = divmod(k, cols)
        canvas[r * h : (r + 1) * h, c * w : (c + 1) * w] = norm[k]
    return canvas.unsqueeze(0).expand(3, -1, -1)


class _FolderWriter:
    """A folder of per-frame files with a JSON file describing them (the masks and depth writers)."""

    what = "folder"  # for messages: "masks folder", "depth folder"
    info_name = "info.json"

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.written: list[Path] = []

    def open(self):
        make_folder(self.folder, self.what)
        return self

    def _write_json(self, info: dict) -> Path:
        import json

        from fadiv_cli.atomic import atomic_write_text

        return atomic_write_text(self.folder / self.info_name, json.dumps(info, indent=1) + "\n")

    def close(self, complete: bool = True) -> None:
        pass

    def outputs(self) -> list[str]:
        return [str(self.folder)] if self.written else []


class MaskWriter(_FolderWriter):
    """Per frame: one PNG per plane (`000000_plane00.png`, normalised) and `000000.npy` (float16, (D, H, W))."""

    what = "masks folder"
    info_name = "masks.json"

    def write(self, i: int, masks: torch.Tensor) -> None:
        norm = normalise_masks(masks.float())
        for k in range(masks.shape[0]):
            p = self.folder / f"{frame_stem(i)}_plane{k:02d}.png"
            atomic_write_image(p, norm[k].mul(255).round().to(torch.uint8).numpy())
        p = frame_file(self.folder, i, "npy")
        atomic_save_npy(p, masks.float().numpy().astype(np.float16))
        self.written.append(p)

    def write_info(self, info: dict) -> Path:
        """`masks.json` beside the masks: what they are (`fadiv_cli.models.masks.masks_info`)."""
        return self._write_json(info)


class DepthWriter(_FolderWriter):
    """Per frame the depth of the rendered view (`fadiv_cli.depth_export`): `000000.npy` (float32 (H, W),
    scene units, NaN: no depth), `000000.png` (16-bit) and `000000_color.png` (colour preview), and
    `depth.json` describing them (written by `write_info` before the first frame)."""

    what = "depth folder"
    info_name = "depth.json"

    def __init__(self, folder: Path):
        super().__init__(folder)
        self.info: dict | None = None

    def paths(self, i: int) -> tuple[Path, Path, Path]:
        """(npy, 16-bit png, colour png) of frame i."""
        stem = frame_stem(i)
        return (self.folder / f"{stem}.npy", self.folder / f"{stem}.png", self.folder / f"{stem}_color.png")

    def existing(self, n: int) -> set[int]:
        """Indices among 0..n-1 whose three depth files are all on disk (non-empty)."""
        return {i for i in range(n)
                if all(p.is_file() and p.stat().st_size > 0 for p in self.paths(i))}

    def write_info(self, info: dict) -> Path:
        """`depth.json`: how to read the files (`fadiv_cli.depth_export.depth_info`); its range and
        16-bit scale are used for every frame written after it."""
        self.info = info
        return self._write_json(info)

    def write(self, i: int, depth: torch.Tensor) -> np.ndarray:
        """Write frame i's depth (H, W) float32 (scene units, NaN: no depth); returns its colour preview."""
        from fadiv_cli.depth_export import depth_color, encode_png16

        if self.info is None:
            raise OutputError(f"depth folder {self.folder}: depth.json must be written before the first frame")
        d = depth.detach().float().cpu()
        npy, png, col = self.paths(i)
        color = depth_color(d, self.info)
        atomic_write_image(png, encode_png16(d.numpy(), self.info["png16_scale"]))
        atomic_write_image(col, color)
        atomic_save_npy(npy, d.numpy().astype(np.float32))  # last: the .npy on disk marks a whole frame
        self.written.append(npy)
        return color


def color_to_tensor(rgb: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float32 in [0, 1] (what the video writer takes; exact round trip)."""
    return torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div(255.0)


def folder_writable(folder: Path) -> bool:
    """Whether a file can really be created in `folder` (permission bits alone mislead root)."""
    import tempfile

    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".fadiv-probe-"):
            return True
    except OSError:
        return False


def _blocking_ancestor(folder: Path) -> tuple[Path, str]:
    """The nearest existing ancestor of `folder` (itself included) and 'dir', 'file' or 'none'."""
    p = Path(folder)
    while True:
        try:
            if p.is_dir():
                return p, "dir"
            if p.exists() or p.is_symlink():
                return p, "file"
        except OSError:
            return p, "none"
        if p.parent == p:
            return p, "none"
        p = p.parent


def check_parent_folder(folder: Path, what: str = "output folder", hint: str = "create it first") -> None:
    """Refuse an output whose folder is missing, is (under) a file, or is not writable; one clear line each."""
    folder = Path(folder)
    if folder.is_dir():
        if not folder_writable(folder):
            raise OutputError(f"{what} {folder} is not writable: choose another folder")
        return
    found, kind = _blocking_ancestor(folder)
    if kind == "file":
        raise OutputError(f"{what} {folder} is not a folder ({found} is a file): choose another path")
    raise OutputError(f"{what} {folder} does not exist: {hint}")


def check_output_file(path: str | Path, *, overwrite: bool, what: str = "output", name_hint: str = "a file name",
                      folder_what: str = "output folder", folder_hint: str = "create it first",
                      exists_hint: str = "pass --overwrite to replace it", create: bool = False) -> Path:
    """Check a file an output will be written to, before any work: its folder exists and is writable
    (`check_parent_folder`; with `create`: or can be made, `check_creatable`, the caller making it),
    it is not a folder, and it is not there already unless `overwrite`.

    The messages name the output (`what`, `folder_what`) and say what to do (the hints); the file's
    format (its extension) is the caller's to check.
    """
    path = Path(path)
    if create:
        check_creatable(path.parent, folder_what)
    else:
        check_parent_folder(path.parent, folder_what, folder_hint)
    if path.is_dir():
        raise OutputError(f"{what} {path} is a folder: give {name_hint}")
    if path.exists() and not overwrite:
        raise OutputError(f"{what} {path} already exists: {exists_hint}")
    return path


def missing_folders(folder: Path) -> list[Path]:
    """The folders from `folder` up that do not exist yet, outermost first ([] when it exists)."""
    out = []
    p = Path(folder)
    while not (p.exists() or p.is_symlink()) and p.parent != p:
        out.append(p)
        p = p.parent
    return out[::-1]


def check_creatable(folder: Path, what: str = "output folder") -> list[Path]:
    """Check that `folder` is a writable folder or can be made (no file in the way, the nearest
    existing folder above it writable); returns the folders to make, outermost first."""
    folder = Path(folder)
    missing = missing_folders(folder)
    found, kind = _blocking_ancestor(folder)
    if kind == "file":
        raise OutputError(f"{what} {folder} is not a folder ({found} is a file): choose another path")
    if kind == "dir" and not folder_writable(found):
        raise OutputError(f"{what} {found} is not writable: choose another folder")
    return missing


def make_folders(folders: list[Path], what: str = "output folder") -> list[Path]:
    """Make the folders `check_creatable` listed (outermost first); returns those made."""
    made = []
    for f in folders:
        if not Path(f).is_dir():
            make_folder(f, what)
            made.append(Path(f))
    return made


def remove_made_folders(folders: list[Path]) -> None:
    """Remove folders `make_folders` made, innermost first, where they are still empty."""
    for f in reversed(folders):
        try:
            Path(f).rmdir()
        except OSError:
            return


def make_folder(folder: Path, what: str = "output folder") -> Path:
    """mkdir -p with one clear OutputError (a file in the way, no permission, a full disk)."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OutputError(f"{what} {folder} is a file, not a folder: choose another path") from None
    except OSError as e:
        raise write_error(folder, e, what) from None
    return folder


def _check_makeable(folder: Path) -> None:
    """-o into a folder that does not exist: it can be made (the messages of `check_output`)."""
    found, kind = _blocking_ancestor(folder)
    if kind == "file":
        raise OutputError(f"output folder {folder} cannot be made: {found} is a file, not a folder: choose another -o")
    if kind != "dir" or not folder_writable(found):
        raise OutputError(f"output folder {found} is not writable: choose another -o")


def check_output(path: str | Path, overwrite: bool, create: bool = False) -> tuple[str, Path]:
    """Classify and check an output path before any work.

    Returns ("video", path) or ("frames", folder; a trailing slash or an existing folder). Raises
    OutputError for a missing or read-only parent folder (or a file where a folder should be), an
    existing video without --overwrite, or an unsupported extension. Existing frames are checked by
    the caller, which knows the count. With `create` a missing folder is accepted when it can be
    made (`check_creatable`); the caller makes it.
    """
    raw = str(path)
    path = Path(path)
    is_dir = raw.endswith(("/", os.sep)) or path.is_dir()
    if is_dir:
        if path.exists() and not path.is_dir():
            raise OutputError(f"output folder {path} is a file, not a folder: choose another -o")
        parent = path if path.exists() else path.parent
        if create and not parent.is_dir():
            _check_makeable(parent)
            return "frames", path
        if not parent.is_dir():
            found, kind = _blocking_ancestor(parent)
            if kind == "file":
                raise OutputError(f"output folder {parent} cannot be made: {found} is a file, not a folder: "
                                  "choose another -o")
            raise OutputError(f"output folder {path.parent} does not exist: create it first")
        if not folder_writable(parent):
            raise OutputError(f"output folder {parent} is not writable: choose another -o")
        return "frames", path
    ext = path.suffix.lower()
    if ext not in VIDEO_EXTENSIONS:
        raise OutputError(
            f"output {path} has unsupported extension {ext or '(none)'!r}: use .mp4 for a video, "
            "or end the path with / to write frames"
        )
    if create and not path.parent.is_dir():
        _check_makeable(path.parent)
        return "video", path
    if not path.parent.is_dir():
        found, kind = _blocking_ancestor(path.parent)
        if kind == "file":
            raise OutputError(f"output folder {path.parent} cannot be made: {found} is a file, not a folder: "
                              "choose another -o")
        raise OutputError(f"output folder {path.parent} does not exist: create it first")
    if not folder_writable(path.parent):
        raise OutputError(f"output folder {path.parent} is not writable: choose another -o")
    if path.exists() and not overwrite:
        raise OutputError(f"output {path} already exists: pass --overwrite to replace it")
    return "video", path
