"""One way to write a file: under a temporary name in its own folder, renamed over the target when complete.

A reader (or a second run) never sees a half-written file at the final name, and an interrupted or
failed write leaves the old file as it was. Temporary names are unique per process and per write,
`.<name>.<pid>-<8 hex>.<tag><suffix>` (the suffix kept last so that encoders still recognise the
format), so two processes writing the same output never share one; a temporary whose process is
gone is recognised by `stale_temporaries` and can be removed by the next run.

Write failures (a full disk, no permission, a missing folder) become one `OutputError` that says
which file and why.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import secrets
from pathlib import Path

from fadiv_cli.errors import OutputError

_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)-[0-9a-f]{8}\.(?P<tag>[a-z]+)(?P<suffix>\.[^.]*)?$")

DISK_FULL = (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC), errno.EFBIG)
NO_PERMISSION = (errno.EACCES, errno.EPERM, errno.EROFS)


def temp_path(path: str | os.PathLike, tag: str = "tmp") -> Path:
    """A fresh temporary name beside `path`: `.<name>.<pid>-<random>.<tag><suffix>`."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.{tag}{path.suffix}")


def write_error(path: str | os.PathLike, e: OSError, what: str = "") -> OutputError:
    """An OutputError naming `path` and the cause of an OSError raised while writing it."""
    path = Path(path)
    what = f"{what} " if what else ""
    if e.errno == errno.EFBIG:
        return OutputError(f"could not write {what}{path}: the file size limit is reached (ulimit -f, or the file "
                           "system's largest file): raise the limit (ulimit -f unlimited) or write smaller files "
                           "(frames: -o DIR/)")
    if e.errno in DISK_FULL:
        return OutputError(f"could not write {what}{path}: the disk is full (no space left on device): "
                           "free some space or write to another disk")
    if e.errno in NO_PERMISSION:
        return OutputError(f"could not write {what}{path}: permission denied: choose a folder you can write to")
    if e.errno == errno.ENOENT:
        return OutputError(f"could not write {what}{path}: folder {path.parent} does not exist: create it first")
    if e.errno == errno.ENOTDIR:
        return OutputError(f"could not write {what}{path}: a part of {path.parent} is a file, not a folder: "
                           "choose another path")
    reason = e.strerror or type(e).__name__
    return OutputError(f"could not write {what}{path}: {reason}")


def _unlink(p: Path) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, tag: str = "tmp", what: str = ""):
    """Context manager yielding a temporary path to write; renamed onto `path` when the block succeeds.

    On any exception the temporary is removed and `path` is untouched; an OSError (full disk,
    permission) is raised as an OutputError naming `path`.

        with atomic_write(out) as tmp:
            tmp.write_bytes(data)
    """
    path = Path(path)
    tmp = temp_path(path, tag)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        _unlink(tmp)
        raise write_error(path, e, what) from None
    except BaseException:
        _unlink(tmp)
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes, what: str = "", sync: bool = False) -> Path:
    """Write `data` to `path` atomically (fsync before the rename with `sync=True`)."""
    path = Path(path)
    with atomic_write(path, what=what) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            if sync:
                f.flush()
                os.fsync(f.fileno())
    return path


def atomic_write_text(path: str | os.PathLike, text: str, what: str = "") -> Path:
    """Write `text` (UTF-8) to `path` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"), what=what)


def pid_alive(pid: int) -> bool:
    """Whether a process with this id exists (a zombie or another user's process counts as alive)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def parse_temp_name(name: str) -> tuple[str, int, str] | None:
    """(target name, pid, tag) of a temporary made by `temp_path`, or None for any other name."""
    m = _TEMP_RE.match(name)
    if m is None:
        return None
    return m.group("name"), int(m.group("pid")), m.group("tag")


def stale_temporaries(folder: str | os.PathLike, target: str | None = None) -> list[Path]:
    """Temporaries in `folder` (for the file named `target`, or for any) left by processes that are gone."""
    folder = Path(folder)
    out = []
    try:
        entries = list(folder.iterdir())
    except OSError:
        return []
    for p in entries:
        parsed = parse_temp_name(p.name)
        if parsed is None or (target is not None and parsed[0] != target):
            continue
        if parsed[1] != os.getpid() and not pid_alive(parsed[1]):
            out.append(p)
    return sorted(out)


def remove_stale_temporaries(folder: str | os.PathLike, target: str | None = None) -> list[Path]:
    """Remove what `stale_temporaries` finds; returns the removed paths."""
    removed = []
    for p in stale_temporaries(folder, target):
        try:
            p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed
