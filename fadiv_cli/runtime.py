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
