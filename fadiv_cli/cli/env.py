"""The environment variables fadiv reads, all of them here, at the command-line boundary.

    FADIV_MEMORY_LIMIT   bytes a render may use (e.g. 8G, 512M); default 80 % of MemAvailable
    FADIV_FFMPEG         the ffmpeg binary that writes videos (also IMAGEIO_FFMPEG_EXE); default imageio-ffmpeg's
    FADIV_DEBUG=1        a real bug's traceback with locals
    FADIV_MALLOC=system  leave the C library's allocator as it is (`fadiv_cli.runtime.keep_freed_memory`)
    RANK, WORLD_SIZE, LOCAL_RANK   set by torchrun: this training process's place in the run

The library below takes what these say as arguments (`fadiv_cli.writers.use_ffmpeg` for the
ffmpeg binary, set for the length of one command).
"""

from __future__ import annotations

import os


def debug() -> bool:
    return os.environ.get("FADIV_DEBUG") == "1"


def keep_allocator() -> bool:
    """FADIV_MALLOC=system: do not tune the allocator (keep, the default: tune it); another value is
    a BadOptionError."""
    value = os.environ.get("FADIV_MALLOC", "keep")
    if value not in ("keep", "system"):
        from fadiv_cli.errors import BadOptionError
        from fadiv_cli.textio import shorten

        raise BadOptionError(f"FADIV_MALLOC={shorten(value, 40)} is not a setting: use FADIV_MALLOC=system (the C "
                             "library's own malloc) or keep (the default), or unset it")
    return value == "system"


def ffmpeg() -> str | None:
    """FADIV_FFMPEG, else IMAGEIO_FFMPEG_EXE, else None (imageio-ffmpeg's own binary)."""
    return os.environ.get("FADIV_FFMPEG") or os.environ.get("IMAGEIO_FFMPEG_EXE") or None


def world_size() -> int:
    return processes().world_size


def processes():
    """This training process's `fadiv_cli.train.Processes` (rank, world size, local rank), or
    BadOptionError when they are not whole numbers with 0 <= RANK < WORLD_SIZE, LOCAL_RANK >= 0."""
    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.textio import shorten
    from fadiv_cli.train import Processes

    raw = {k: os.environ.get(k, d) for k, d in (("RANK", "0"), ("WORLD_SIZE", "1"), ("LOCAL_RANK", "0"))}
    try:
        rank, world, local = (int(raw[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    except ValueError:
        rank, world, local = -1, 0, -1
    if not (world >= 1 and 0 <= rank < world and local >= 0):
        shown = " ".join(f"{k}={shorten(v, 20)}" for k, v in raw.items())
        raise BadOptionError(f"{shown} is not a place in a process group (whole numbers, 0 <= RANK < WORLD_SIZE): "
                             "start distributed training with torchrun, which sets them, or unset them for one "
                             "process")
    return Processes(rank=rank, world_size=world, local_rank=local)


def memory_limit() -> int | None:
    """Bytes a render may use: FADIV_MEMORY_LIMIT (e.g. 8G, 512M) if set, else 80 % of MemAvailable."""
    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.render import available_memory_bytes

    env = os.environ.get("FADIV_MEMORY_LIMIT")
    if env:
        import math

        units = {"K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
        txt = env.strip().upper().rstrip("B")
        shown = env if len(env) <= 40 else env[:37] + "..."
        try:
            mult = units.get(txt[-1:], 1)
            value = float(txt[:-1] if txt[-1:] in units else txt) * mult
        except ValueError:
            raise BadOptionError(f"FADIV_MEMORY_LIMIT={shown!r} is not a size: use e.g. 8G or 512M") from None
        if not math.isfinite(value) or value < 2**20 or value > 2**60:
            raise BadOptionError(f"FADIV_MEMORY_LIMIT={shown!r} is not a usable memory limit: give a size from 1M "
                                 "up, e.g. 8G or 512M, or unset it to use 80 % of the available memory")
        return int(value)
    avail = available_memory_bytes()
    return None if avail is None else int(avail * 0.8)
