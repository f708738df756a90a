"""Process-wide settings that make the CPU paths faster.

`keep_freed_memory()`: glibc's malloc hands every block over 32 MiB (its largest mmap threshold)
straight to `mmap` and back to the kernel on `free`. A network forward at 512x288 allocates and
frees a dozen such tensors per frame (a (1, 114, 288, 512) bf16 activation is 33.6 MB), and each
time the kernel maps and zero-fills them again, page by page. Measured here on fadiv-19 at 512x288
bf16: 275 ms -> 225 ms per frame (`benchmarks/bench_models.py --system-malloc` shows the other side).
Turning off mmap for allocations (M_MMAP_MAX = 0) and never trimming the heap (M_TRIM_THRESHOLD)
keeps freed blocks in the process for the next frame. The cost: memory freed by the process is
not returned to the system until it exits (its peak stays resident), which suits a render or
training job. No-op (returns False) where the C library is not glibc.
"""

from __future__ import annotations

import ctypes
import functools

# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4


@functools.cache
def keep_freed_memory() -> bool:
    """Keep freed large blocks in the process heap (glibc); True if the setting took effect."""
    try:
        libc = ctypes.CDLL(None)  # the process's own symbols: no library search (find_library runs ldconfig)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # glibc only
    except (OSError, AttributeError, TypeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(_M_MMAP_MAX, 0) == 1
    ok = mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1 and ok  # int: the largest threshold mallopt takes
    return ok


def check_device(value: str, option: str = "--device") -> str:
    """A torch device name this machine can run on, or BadOptionError (exit 2) saying why not: not a
    device name, a CUDA device on a torch built without CUDA or on a machine without a visible GPU, an
    index past the GPUs there are, or a kind fadiv does not run on. Checked before any work."""
    from fadiv_cli.errors import BadOptionError

    shown = repr(value) if len(str(value)) <= 40 else repr(str(value)[:37] + "...")
    if value in (None, "auto"):
        return value
    import torch

    try:
        dev = torch.device(value)
    except (RuntimeError, TypeError, ValueError):
        raise BadOptionError(f"{option} {shown} is not a device: use cpu, or cuda (cuda:N) on a machine with an "
                             "NVIDIA GPU") from None
    if dev.type == "cpu":
        return value
    if dev.type == "cuda":
        if torch.version.cuda is None:
            raise BadOptionError(f"{option} {value}: this torch ({torch.__version__}) was built without CUDA: use "
                                 f"{option} cpu, or install a CUDA build of torch")
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise BadOptionError(f"{option} {value}: no CUDA GPU is visible on this machine: use {option} cpu "
                                 "(or check CUDA_VISIBLE_DEVICES and the driver)")
        if dev.index is not None and dev.index >= count:
            raise BadOptionError(f"{option} {value}: this machine has {count} CUDA GPU(s) (cuda:0 to cuda:{count - 1})"
                                 f": give one of them")
        return value
    if dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise BadOptionError(f"{option} {value}: Apple's MPS is not available here: use {option} cpu")
        return value
    raise BadOptionError(f"{option} {shown}: fadiv runs on cpu or cuda, not on {dev.type}: use {option} cpu or "
                         f"{option} cuda")
