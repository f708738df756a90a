"""Timing primitives for speed measurements: torch only, so that any layer may use them.

- `time_call` / `time_alternately`: median wall-clock and CPU time of repeated calls. The CPU time
  is the process's CPU time divided by torch's thread count: on a machine shared with other
  processes wall time overstates, CPU time approximates a quiet machine.
- `matmul_seconds` / `matmul_peak`: the best time of an n x n matmul, and the GFLOP/s that makes
  (2 n^3 FLOPs), the peak a network's achieved GFLOP/s is compared with.
- `count_flops`: FLOPs of one call by torch's FlopCounterMode (convolutions and matrix products,
  2 per multiply-add; element-wise work is not counted).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


@dataclass(frozen=True)
class Timing:
    """Seconds per call: wall clock, and process CPU time / threads."""

    wall: float
    cpu: float


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 1) -> Timing:
    """Median Timing of `repeats` calls of fn() after `warmup` untimed calls."""
    return time_alternately([fn], repeats, warmup)[0]


def time_alternately(fns: list[Callable[[], object]], repeats: int, warmup: int = 1) -> list[Timing]:
    """Median Timing of each function, calling them in turn so that a slow spell of the machine
    hits all of them alike."""
    for fn in fns:
        for _ in range(warmup):
            fn()
    walls: list[list[float]] = [[] for _ in fns]
    cpus: list[list[float]] = [[] for _ in fns]
    threads = torch.get_num_threads()
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            w, c = time.perf_counter(), time.process_time()
            fn()
            walls[i].append(time.perf_counter() - w)
            cpus[i].append((time.process_time() - c) / threads)
    return [Timing(statistics.median(w), statistics.median(c)) for w, c in zip(walls, cpus)]


def matmul_seconds(dtype: torch.dtype, n: int, repeats: int = 3) -> Timing:
    """Best Timing of an n x n by n x n matmul in `dtype`, after one warm-up (kernel selection)."""
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    best_w = best_c = float("inf")
    threads = torch.get_num_threads()
    with torch.inference_mode():
        a @ b
        for _ in range(repeats):
            w, c = time.perf_counter(), time.process_time()
            a @ b
            best_w = min(best_w, time.perf_counter() - w)
            best_c = min(best_c, (time.process_time() - c) / threads)
    return Timing(best_w, best_c)


def matmul_peak(dtype: torch.dtype, sizes: tuple[int, ...] = (2048,), repeats: int = 3) -> Timing:
    """Best GFLOP/s (wall, CPU time) of n^3 matmuls in `dtype` over the sizes n (a Timing of rates)."""
    best_w = best_c = 0.0
    for n in sizes:
        t = matmul_seconds(dtype, n, repeats)
        flops = 2 * n**3
        best_w = max(best_w, flops / t.wall / 1e9)
        best_c = max(best_c, flops / max(t.cpu, 1e-9) / 1e9)
    return Timing(best_w, best_c)


def count_flops(fn: Callable[[], object]) -> float:
    """FLOPs of one call of fn() (under inference mode)."""
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops())
