"""What a render leaves beside its output so that a second run can trust it: a lock, a settings record.

- The lock `.<name>.lock` beside a video or a frames folder holds the PID (and start time) of the
  render that writes it: a second render into the same output refuses while that process lives; a
  lock whose process is gone (killed) is taken over, with a note.
- Temporaries of a dead run (a hidden partial video, half-written frames) are found and removed by
  the next run that holds the lock, with a note saying what was removed.
- A frames folder's settings `.<name>.settings.json` beside it: every option that changes the pixels.
  A `--resume` with other settings is refused (naming the setting); a resumed frame is checked to be
  whole (it decodes, at the render's size) before it counts as done.

Nothing here prints: notes come back as strings.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
import time
from pathlib import Path

from fadiv_cli.atomic import pid_alive
from fadiv_cli.errors import OutputError

SETTINGS_VERSION = 1


class SettingsMismatchError(OutputError):
    """A --resume into a frames folder whose frames were rendered with other settings."""


# ---------------------------------------------------------------------------------------------- lock


def real_path(path: Path) -> Path:
    """The path with every symlink followed (its last part too, where it exists): two names of one
    output (a symlink and its target) give one lock and one settings record."""
    return Path(os.path.realpath(os.path.abspath(path)))


def lock_path(out: Path) -> Path:
    """`.<name>.lock` beside the output (a video file or a frames folder; `-o ./` names the folder),
    keyed on its real path (`real_path`)."""
    out = real_path(out)
    return out.parent / f".{out.name}.lock"


def _process_start(pid: int) -> str | None:
    """The kernel's start time of a process (field 22 of /proc/PID/stat), or None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _alive(pid: int, start: str | None) -> bool:
    """Whether the process that wrote a lock still runs (the same PID and, where known, start time)."""
    if not pid_alive(pid):
        return False
    now = _process_start(pid)
    return start is None or now is None or now == start


class OutputLock:
    """A held lock on one output; `release()` removes it (only while it is still this process's)."""

    def __init__(self, path: Path, note: str | None = None):
        self.path = path
        self.note = note  # set when a dead run's lock was taken over
        self.held = True

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        try:
            if json.loads(self.path.read_text()).get("pid") == os.getpid():
                self.path.unlink()
        except (OSError, ValueError):
            pass


def _lock_record() -> str:
    return json.dumps({"pid": os.getpid(), "start": _process_start(os.getpid()), "host": socket.gethostname(),
                       "since": time.strftime("%Y-%m-%d %H:%M:%S")})


def acquire_lock(out: Path, what: str = "fadiv render", option: str = "-o") -> OutputLock:
    """Lock `out` for this process, or OutputError when another live process holds it.

    `what` names the kind of job that writes `out` ("fadiv render", "fadiv train run", ...) and
    `option` the option that chooses another output, in the refusal."""
    path = lock_path(out)
    note = None
    for _ in range(3):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                held = json.loads(path.read_text())
                pid, start, host = int(held["pid"]), held.get("start"), held.get("host")
            except (OSError, ValueError, KeyError, TypeError):
                held, pid, start, host = {}, -1, None, None
            if host not in (None, socket.gethostname()):
                raise OutputError(
                    f"output {out} is locked by a {what} on host {host} (process {pid}, {path}): wait for it "
                    f"to finish, or delete {path} if none runs there") from None
            if pid == os.getpid() or _alive(pid, start):
                since = f", started {held['since']}" if held.get("since") else ""
                raise OutputError(
                    f"output {out} is being written by another {what} (process {pid}{since}): wait for it "
                    f"to finish or choose another {option}") from None
            note = (f"took over the lock {path.name} of a {what} that is gone (process {pid}); "
                    "its output is checked before it is used")
            try:
                path.unlink()
            except FileNotFoundError:
                pass
            except OSError as e:
                raise OutputError(f"could not remove the stale lock {path}: {e.strerror or e}: delete it") from None
            continue
        except OSError as e:
            raise OutputError(f"could not lock output {out} ({path}): {e.strerror or e}: choose a folder you can "
                              "write to") from None
        with os.fdopen(fd, "w") as f:
            f.write(_lock_record())
        return OutputLock(path, note)
    raise OutputError(f"could not lock output {out}: {path} keeps changing: is another render starting?")


# ------------------------------------------------------------------------------------ dead temporaries

_FRAME_TMP = re.compile(r"^\.\d{6}(\.|_plane).*(tmp|partial)")


def clean_dead_temporaries(out: Path, kind: str) -> list[str]:
    """Remove what a killed run left at `out` (called with the lock held, so no live run owns them).

    A video's hidden partial `.<stem>.partial<ext>` or `.<name>.<pid>-<hex>.partial<ext>` (not
    finishable: its index is written last), and hidden frame temporaries in a frames folder.
    Returns one note per removed file.
    """
    out = real_path(out)
    notes = []
    if kind == "video":
        folder = out.parent
        pat = re.compile(r"^\." + re.escape(out.stem) + r"\.partial" + re.escape(out.suffix) + "$|^\\."
                         + re.escape(out.name) + r"\.(\d+)-[0-9a-f]{8}\.partial" + re.escape(out.suffix) + "$")
    else:
        folder = out
        pat = _FRAME_TMP
    try:
        entries = sorted(folder.iterdir()) if folder.is_dir() else []
    except OSError:
        return []
    for p in entries:
        m = pat.match(p.name)
        if m is None or not p.is_file():
            continue
        pid = int(m.group(1)) if kind == "video" and m.group(1) else None
        if pid is not None and pid != os.getpid() and _alive(pid, None):
            continue  # an older fadiv without the lock is writing it
        size = p.stat().st_size
        try:
            p.unlink()
        except OSError:
            continue
        what = ("a partial video" if kind == "video" else "a half-written frame")
        notes.append(f"removed {p} ({size} bytes), {what} left by a fadiv render that was killed; it could not "
                     "be finished")
    return notes


# --------------------------------------------------------------------------------- frames settings


def settings_path(folder: Path) -> Path:
    """`.<name>.settings.json` beside a frames folder, keyed on its real path (`real_path`)."""
    folder = real_path(folder)
    return folder.parent / f".{folder.name}.settings.json"


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def cameras_hash(cameras) -> str:
    """sha256 over every target camera's K, R, t and size (the trajectory's content)."""
    import numpy as np

    h = hashlib.sha256()
    for c in cameras:
        for a in (c.K, c.R, c.t):
            h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).round(9).tobytes())
        h.update(f"{c.width}x{c.height};".encode())
    return h.hexdigest()


SETTING_NAMES = {
    "scene": "the scene", "views": "the input views (--views)", "trajectory": "the trajectory (-t, -n)",
    "frames": "the number of frames (-n)", "size": "the frame size (--scale)", "scale": "--scale",
    "near": "--near", "far": "--far", "format": "--format", "jpeg_quality": "--jpeg-quality",
    "model": "the model (-m)", "checkpoint": "the checkpoint (--checkpoint)", "precision": "--precision",
    "mixed_scale": "--mixed-scale", "undistort": "--no-undistort", "background": "--background",
}


def read_settings(folder: Path) -> dict | None:
    p = settings_path(folder)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def check_resume_settings(folder: Path, settings: dict) -> None:
    """SettingsMismatchError when the frames in `folder` were rendered with other settings."""
    old = read_settings(folder)
    if old is None:
        return  # frames from before settings were recorded: nothing to compare
    stored = old.get("settings", {}) if isinstance(old.get("settings"), dict) else {}
    keys = sorted(settings, key=lambda k: k == "trajectory")  # the hash last: a named option says more
    for key in keys:
        value = _jsonable(settings[key])
        if key in stored and stored[key] != value:
            if key == "trajectory":
                what = "the trajectory (-t, -n) gives other cameras than before"
            else:
                what = f"{SETTING_NAMES.get(key, key)} was {_show(stored[key])}, now {_show(value)}"
            raise SettingsMismatchError(
                f"the frames in {folder} were rendered with other settings: {what}: re-run with the same options "
                "to resume, --overwrite to render them all again, or choose another -o")


def _show(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 70 else s[:67] + "..."


def _jsonable(v):
    return json.loads(json.dumps(v))


def write_settings(folder: Path, settings: dict) -> None:
    from fadiv_cli.atomic import atomic_write_text

    atomic_write_text(settings_path(folder), json.dumps({"version": SETTINGS_VERSION, "settings": settings},
                                                         indent=2), what="the render settings")


# ------------------------------------------------------------------------------------- kept frames


def frame_problem(path: Path, size: tuple[int, int]) -> str | None:
    """Why a frame on disk does not count as done (empty, does not decode, other size), or None."""
    import cv2
    import numpy as np

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        return f"unreadable ({e.strerror or e})"
    if data.size == 0:
        return "empty"
    if path.suffix.lower() == ".png" and not data[-12:].tobytes().endswith(b"IEND\xaeB`\x82"):
        return "truncated"
    if path.suffix.lower() in (".jpg", ".jpeg") and data[-2:].tobytes() != b"\xff\xd9":
        return "truncated"
    img = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if img is None:
        return "does not decode"
    if (img.shape[1], img.shape[0]) != tuple(size):
        return f"{img.shape[1]}x{img.shape[0]}, not {size[0]}x{size[1]}"
    return None


def frame_files(folder: Path) -> list[Path]:
    """Every frame file `NNNNNN.png|jpg` in a folder."""
    pat = re.compile(r"^\d{6}\.(png|jpg)$")
    try:
        return sorted(p for p in Path(folder).iterdir() if pat.match(p.name) and p.is_file())
    except OSError:
        return []
