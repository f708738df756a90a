"""Fused CPU kernels (numba) of the plan's coarse matching (`matching.plan_depth_map`).

Each kernel does in one pass over memory what the straightforward torch code does in some twenty
whole-volume ops, with the same float32 (and float64) operations in the same order, so its results
are the torch code's bit for bit (pinned by tests/test_classic_plan.py against that code):

- `plane_errors`: per coarse plane and other view, the normalised matching error against the
  reference view and the view's validity, written into the rows of a stack of planes with zero rows
  between them, so that one `cv2.boxFilter` call boxes every plane (zero outside each, as a box of
  each plane on its own);
- `depth_decisions`: per pixel, from the boxed sums, the best view's cost per plane, its mean over
  the seen planes (summed in torch's order: `cascade_sum`), the best plane, the best one more than
  two planes away, the confidence tests and the parabola refinement: the depth map, the uniqueness
  mask and the best-to-second ratio.

numba is imported here only: the module is imported when a plan runs, never on the command line's
import path.
"""

from __future__ import annotations

import numba
import numpy as np

_OPTS = dict(cache=True, nogil=True, error_model="numpy")


@numba.njit(**_OPTS)
def plane_errors(vol, val, ref, floor3, pad, out) -> None:  # pragma: no cover - compiled
    """Matching error and validity of the planes of the other views, into the stack `out`.

    vol (Vo, Dc, 3, h, w) float32 warped colours (need not be zero where invalid), val
    (Vo, Dc, 1, h, w) float32 validity, ref (3, h, w) float32 the reference view, floor3 float32
    3 x the brightness floor; out (Vo, 2, Dc, h + 2 pad, w) float32 with its first and last `pad`
    rows of every plane zero: [:, 0] the error 3 |v - r|_mean / ((sum v + sum r) / 2 + floor3)
    where valid (0 elsewhere), [:, 1] the validity.
    """
    Vo, Dc, _, h, w = vol.shape
    half = np.float32(0.5)
    for j in range(Vo):
        for d in range(Dc):
            for y in range(h):
                for x in range(w):
                    v0, v1, v2 = vol[j, d, 0, y, x], vol[j, d, 1, y, x], vol[j, d, 2, y, x]
                    r0, r1, r2 = ref[0, y, x], ref[1, y, x], ref[2, y, x]
                    m = val[j, d, 0, y, x]
                    e = (abs(v0 - r0) + abs(v1 - r1)) + abs(v2 - r2)
                    e = e / (((v0 + v1) + v2 + ((r0 + r1) + r2)) * half + floor3)
                    out[j, 0, d, pad + y, x] = e * m
                    out[j, 1, d, pad + y, x] = m


@numba.njit(**_OPTS)
def _ceil_log2(n: int) -> int:  # pragma: no cover - compiled
    if n <= 2:
        return 1
    b, m = 0, n - 1
    while m > 0:
        m >>= 1
        b += 1
    return b


def sum_tail(n: int) -> int:
    """The first of n columns that torch's CPU sum over a non-inner dimension (`cascade_sum`, its
    `vectorized_outer_sum`) adds in its tail order (`row_sum`) rather than four vectors at a time
    (`multi_row_sum`): n rounded down to a multiple of 4 vectors (of 16 floats with AVX-512, else 8)."""
    import torch

    lanes = 16 if torch.backends.cpu.get_cpu_capability().startswith("AVX512") else 8
    return n // (4 * lanes) * (4 * lanes)


@numba.njit(**_OPTS)
def seen_sums(cost, acc, tail) -> None:  # pragma: no cover - compiled
    """Per column x of cost (Dc, w) float32 the sum of its finite values (+inf: an unseen plane,
    counted 0) into acc[0] (w,), in the order of torch's CPU sum over a non-inner dimension: its
    `multi_row_sum` (runs of 2^p planes (p >= 4) summed in turn, each run's sum carried into four
    levels of partial sums) for the columns before `tail`, its `row_sum` from there
    (`_tail_sum`); acc (4, w) float32 scratch."""
    Dc, w = cost.shape
    power = max(4, _ceil_log2(Dc) // 4)
    step = 1 << power
    mask = step - 1
    acc[:] = 0
    d = 0
    while d + step <= Dc:
        for _ in range(step):
            _add_seen(cost, d, acc)
            d += 1
        top = 1 if (d & (mask << power)) != 0 else (2 if (d & (mask << (2 * power))) != 0 else 3)
        for j in range(1, top + 1):  # level j takes level j - 1 while d is a multiple of its span
            for x in range(w):
                acc[j, x] += acc[j - 1, x]
                acc[j - 1, x] = 0
    while d < Dc:
        _add_seen(cost, d, acc)
        d += 1
    for j in range(1, 4):
        for x in range(w):
            acc[0, x] += acc[j, x]
    for x in range(max(tail, 0), w):
        acc[0, x] = _tail_sum(cost, x)


@numba.njit(**_OPTS)
def _seen(cost, d, x):  # pragma: no cover - compiled
    c = cost[d, x]
    return c if c != np.inf else np.float32(0)


@numba.njit(**_OPTS)
def _tail_sum(cost, x):  # pragma: no cover - compiled
    """Sum of the finite values of column x of cost (Dc, w) in the order of torch's `row_sum`: four
    interleaved streams (planes 4 i + k) in `multi_row_sum`'s order, the planes left over added to
    the first, then the streams added up."""
    Dc = cost.shape[0]
    rows = Dc // 4
    power = max(4, _ceil_log2(rows) // 4)
    step = 1 << power
    mask = step - 1
    acc = np.zeros((4, 4), np.float32)  # (level, stream)
    i = 0
    while i + step <= rows:
        for _ in range(step):
            for k in range(4):
                acc[0, k] += _seen(cost, 4 * i + k, x)
            i += 1
        for j in range(1, 4):
            for k in range(4):
                acc[j, k] += acc[j - 1, k]
                acc[j - 1, k] = 0
            if (i & (mask << (j * power))) != 0:
                break
    while i < rows:
        for k in range(4):
            acc[0, k] += _seen(cost, 4 * i + k, x)
        i += 1
    for j in range(1, 4):
        for k in range(4):
            acc[0, k] += acc[j, k]
    for d in range(4 * rows, Dc):
        acc[0, 0] += _seen(cost, d, x)
    return ((acc[0, 0] + acc[0, 1]) + acc[0, 2]) + acc[0, 3]


@numba.njit(**_OPTS)
def _add_seen(cost, d, acc) -> None:  # pragma: no cover - compiled
    zero = np.float32(0)
    for x in range(cost.shape[1]):
        c = cost[d, x]
        acc[0, x] += c if c != np.inf else zero


@numba.njit(**_OPTS)
def _row_costs(boxed, r, half_kk, cost, den, n_seen) -> None:  # pragma: no cover - compiled
    """The best view's windowed cost per plane of the pixels of row r of the boxed sums into cost
    (Dc, w) (+inf where no view sees half its window), and per pixel the number of planes some
    view sees so into n_seen (w,) int64; den (w,) float32 scratch."""
    Vo, _, Dc = boxed.shape[:3]
    w = cost.shape[1]
    tiny, inf = np.float32(1e-6), np.float32(np.inf)
    n_seen[:] = 0
    for d in range(Dc):
        row = cost[d]
        num, den_j = boxed[0, 0, d, r], boxed[0, 1, d, r]
        for x in range(w):
            c = num[x] / max(den_j[x], tiny)
            row[x], den[x] = (inf if den_j[x] < half_kk else c), den_j[x]
        for j in range(1, Vo):  # the best view per plane
            num, den_j = boxed[j, 0, d, r], boxed[j, 1, d, r]
            for x in range(w):
                c = num[x] / max(den_j[x], tiny)
                row[x], den[x] = min(row[x], inf if den_j[x] < half_kk else c), max(den[x], den_j[x])
        for x in range(w):
            seen = den[x] >= half_kk
            n_seen[x] += seen
            row[x] = row[x] if seen else inf


@numba.njit(**_OPTS)
def row_minima(cost, best, idx, second) -> None:  # pragma: no cover - compiled
    """Per column x of cost (Dc, w) float32: the least value into best (w,), its first plane into
    idx (w,) int32, the least more than two planes from it into second (w,) (+inf: none)."""
    Dc, w = cost.shape
    best[:] = cost[0]
    idx[:] = 0
    for d in range(1, Dc):
        row, dd = cost[d], np.int32(d)
        for x in range(w):  # branch-free, so that it vectorises (no NaN: `<` is torch's test)
            less = row[x] < best[x]
            best[x] = row[x] if less else best[x]
            idx[x] = dd if less else idx[x]
    second[:] = np.inf
    inf = np.float32(np.inf)
    for d in range(Dc):
        row, dd = cost[d], np.int32(d)
        for x in range(w):
            k = idx[x] - dd
            second[x] = min(second[x], row[x] if (k > 2) | (k < -2) else inf)


@numba.njit(**_OPTS)
def _refined(cost, x, best, idx, disp):  # pragma: no cover - compiled
    """Disparity of plane idx refined by a parabola through the costs cost (Dc, w) of column x
    at it and its neighbours (float64), of a confident match."""
    Dc = cost.shape[0]
    c_lo, c_hi = cost[max(idx - 1, 0), x], cost[min(idx + 1, Dc - 1), x]
    curv = (c_lo + c_hi) - np.float32(2) * best
    off = np.float32(0)
    if curv > np.float32(1e-9) and np.isfinite(c_lo + c_hi):
        off = np.float32(0.5) * (c_lo - c_hi) / max(curv, np.float32(1e-9))
    off = min(max(off, np.float32(-0.5)), np.float32(0.5))
    return disp[idx] + np.float64(off) * (disp[1] - disp[0])


@numba.njit(**_OPTS)
def depth_decisions(boxed, pad, var, disp, half_kk, plan_var, plan_ratio, plan_unique, unique_test, ambiguous,
                    tail, z_checked, z_loose) -> None:  # pragma: no cover - compiled
    """Per pixel of the boxed sums boxed (Vo, 2, Dc, h + 2 pad, w) float32 ([:, 0] of the error,
    [:, 1] of the validity): the checked depth z_checked (h, w) float64 (NaN: none) and, where the
    ratio of the best cost to the best more than two planes away is below `ambiguous`, the depth
    into z_loose (h, w) float64 (NaN elsewhere), as `matching.plan_depth_map` and its caller make
    them. var (h, w) float32 the window's brightness variance, disp (Dc,) float64 the planes'
    disparities; the thresholds float32 (`unique_test` False: no uniqueness test, ratio 0); tail
    the first pixel (flat index) that torch sums in its tail order (`sum_tail`)."""
    Dc = boxed.shape[2]
    h, w = var.shape
    cost, den, acc = np.empty((Dc, w), np.float32), np.empty(w, np.float32), np.empty((4, w), np.float32)
    best, second = np.empty(w, np.float32), np.empty(w, np.float32)
    idx, n_seen = np.empty(w, np.int32), np.empty(w, np.int64)
    nan, zero = np.nan, np.float32(0)
    for y in range(h):
        _row_costs(boxed, pad + y, half_kk, cost, den, n_seen)
        seen_sums(cost, acc, tail - y * w)
        row_minima(cost, best, idx, second)
        for x in range(w):
            b, i = best[x], idx[x]
            mean = acc[0, x] / np.float32(max(n_seen[x], 1))
            ok = (n_seen[x] > Dc // 4) and (b < plan_ratio * mean) and i > 0 and i < Dc - 1 and var[y, x] > plan_var
            unique, ratio = ok, zero
            if unique_test:
                unique = ok and b < plan_unique * second[x]
                ratio = b / second[x]
            z = nan
            if ok:
                z = 1.0 / _refined(cost, x, b, i, disp)
            z_checked[y, x] = z if unique else nan
            z_loose[y, x] = z if ratio < ambiguous else nan
