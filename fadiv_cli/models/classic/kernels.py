"""The classic renderer's fused kernels (`_fused.c`, built with the package where a C compiler is
found), each one pass over a chunk of planes instead of the torch path's ten to twenty: the pairs'
matching statistics, the matching window's sums, the logits from them and the fold into the
running sums (`cost`), the colour window's sums (`colour.window_blend`) and the plane placement's
coarse matching errors and best view's costs (`matching`).

The torch functions there are the reference: the kernels follow their float operations in order
and differ in exp alone (a polynomial within 2 ulp), except the window sums, which add in another
order than cv2's box filters (to about 2e-6 of the largest sum); so frames match within float rounding
and placements bit for bit (tests/test_classic_kernels.py). Without the built module
(`available()` False) the callers run their torch path; `ClassicConfig.compiled` False asks for it.

Every function takes CPU float32 tensors in the layouts its caller uses and checks them before
handing their addresses to C.
"""

from __future__ import annotations

import torch

VERSION = 5  # of the C module's interface (`_fused.c`: KERNELS_VERSION)

try:
    import fadiv_cli.models.classic._fused as _fused
except ImportError:  # not built (no C compiler when the package was installed)
    _fused = None
    STATUS = ("not built (no C compiler at install, or a source tree never installed: `pip install -e .` "
              "builds it): the torch path")
else:
    if getattr(_fused, "VERSION", None) != VERSION:  # built from another _fused.c: reinstall to rebuild
        _fused = None
        STATUS = "out of date (built from an older _fused.c; `pip install -e .` rebuilds it): the torch path"
    else:
        STATUS = "compiled kernels"


def available() -> bool:
    """True when the compiled kernels were built with the package (and are of this version)."""
    return _fused is not None


MAX_CHUNK, MAX_WINDOW, MAX_VIEWS = 16, 16, 8  # as _fused.c's
MAX_SIDE, MAX_PASSES = 63, 4  # of the window sums' boxes, as _fused.c's
MAX_PLANES = 2**15 - 1  # planes the fold's int16 bounds can number (0 .. MAX_PLANES - 1)


def usable(*tensors: torch.Tensor) -> bool:
    """True when the kernels are built and can take these tensors: float32 on the CPU. Callers
    take the torch path otherwise."""
    return _fused is not None and all(t.device.type == "cpu" and t.dtype == torch.float32 for t in tensors)


def integer_bounds(rng: torch.Tensor | None) -> bool:
    """True for plane bounds the fold takes: None, or integers on the CPU (fractional bounds take
    the torch path, whose comparisons with the plane numbers they need)."""
    return rng is None or (rng.device.type == "cpu" and not rng.is_floating_point())


def _check(t: torch.Tensor, name: str, dtype=torch.float32, ndim: int | None = None) -> None:
    if t.dtype != dtype or t.device.type != "cpu":
        raise ValueError(f"{name}: a CPU {dtype} tensor, not {t.dtype} on {t.device}")
    if ndim is not None and t.dim() != ndim:
        raise ValueError(f"{name}: {ndim} dimensions, not {t.dim()}")


def _planes(t: torch.Tensor, name: str) -> tuple[int, int]:
    """(h * w, stride of dim -3) of t (..., n, h, w) whose (h, w) maps are contiguous."""
    h, w = t.shape[-2:]
    if t.stride(-1) != 1 or t.stride(-2) != w:
        raise ValueError(f"{name}: its (h, w) maps must be contiguous")
    return h * w, t.stride(-3)


def pair_stats(vol: torch.Tensor, stats: torch.Tensor, brightness_floor: float, normalised: bool) -> None:
    """`cost.pair_errors` of vol (V, n, 4, h, w) into stats (4, n, h, w) (error, pair validity,
    brightness and its square; plane maps contiguous, each statistic's planes one map apart)."""
    _check(vol, "vol", ndim=5)
    _check(stats, "stats", ndim=4)
    V, n = vol.shape[:2]
    hw, sc = _planes(vol, "vol")
    _planes(stats, "stats")
    if (tuple(stats.shape) != (4, n, *vol.shape[-2:]) or stats.stride(1) != hw or stats.stride(0) < n * hw
            or vol.shape[2] != 4 or sc != hw or V < 2):
        raise ValueError(f"pair_stats: vol {tuple(vol.shape)} and stats {tuple(stats.shape)} do not match")
    _fused.pair_stats(vol.data_ptr(), V, n, hw, vol.stride(0), vol.stride(1), sc, float(brightness_floor),
                      bool(normalised), stats.data_ptr(), stats.stride(0))


def logits(boxed: torch.Tensor, out: torch.Tensor, scale: float, texture: float, texture_scale: float,
           inv_t: float, threshold: float) -> None:
    """`cost.cost_logits` after its box sums boxed (4, n, h, w) (error, validity, brightness and its
    square): out (n, h, w) contiguous = error / validity * scale, plus -texture * inv_t *
    exp(-variance / texture_scale) (clamped at -80) when texture > 0, -1e4 where the validity sum is
    below `threshold`."""
    _check(boxed, "boxed", ndim=4)
    _check(out, "out", ndim=3)
    n = out.shape[0]
    hw, _ = _planes(boxed, "boxed")
    if (not out.is_contiguous() or tuple(boxed.shape) != (4, n, *out.shape[-2:]) or boxed.stride(1) != hw
            or boxed.stride(0) < n * hw):
        raise ValueError(f"logits: boxed {tuple(boxed.shape)} and out {tuple(out.shape)} do not match")
    tex_scale = -1.0 / texture_scale if texture > 0 else 0.0
    _fused.logits(boxed.data_ptr(), boxed.stride(0), n, hw, float(scale), texture > 0, tex_scale,
                  -texture * inv_t, float(threshold), out.data_ptr())


def window_sums(src: torch.Tensor, dst: torch.Tensor, m: int, passes: int) -> None:
    """`cost.window_sums` of every map of src (C, n, h, w) into dst (C, n, h, w): `passes` m x m
    box filters in a row, the first a sum and the others means, zero outside the map after each
    (the same sums as cv2's, in another order: to about 2e-6 of a map's largest). src is left as
    it was; (h, w) maps contiguous in both, and dst either src itself or apart from it."""
    _check(src, "src", ndim=4)
    _check(dst, "dst", ndim=4)
    C, n, h, w = src.shape
    _planes(src, "src")
    _planes(dst, "dst")
    if (tuple(dst.shape) != (C, n, h, w) or min(C, n, h, w) < 1 or type(m) is not int or type(passes) is not int
            or not 1 <= m <= MAX_SIDE or m % 2 == 0 or not 1 <= passes <= MAX_PASSES):
        raise ValueError(f"window_sums: src {tuple(src.shape)}, dst {tuple(dst.shape)}, side {m!r} (odd, 1 to "
                         f"{MAX_SIDE}), {passes!r} passes (1 to {MAX_PASSES})")
    if _overlap(src, dst) and (src.data_ptr() != dst.data_ptr() or src.stride() != dst.stride()):
        raise ValueError("window_sums: dst overlaps src (in place is src itself as dst)")
    _fused.window_sums(src.data_ptr(), src.stride(0), src.stride(1), dst.data_ptr(), dst.stride(0), dst.stride(1),
                       C, n, h, w, int(m), int(passes))


def _overlap(a: torch.Tensor, b: torch.Tensor) -> bool:
    """True when the memory spans of a and b (from their first to their last element) meet."""
    def span(t):
        last = sum((size - 1) * stride for size, stride in zip(t.shape, t.stride()))
        return t.data_ptr(), t.data_ptr() + (last + 1) * t.element_size()

    (a0, a1), (b0, b1) = span(a), span(b)
    return a0 < b1 and b0 < a1


def fold(lg: torch.Tensor, d0: int, rng, vol: torch.Tensor, view_w: list, sums, soft: float = 0.0) -> None:
    """`cost.fold_chunk`'s mask and `cost.PlaneSums.add`: the logits lg (n, h, w) of the planes
    d0..d0+n-1, -inf where at most -0.5e4 or outside the bounds rng (2, h, w) integers (None: all
    planes), with the warped views vol (V, n, 4, h, w), folded into `sums` in place. With rng
    (4, h, w): first lg less `soft` per plane past rows 2-3, in place, where it is supported (over
    -0.5e4 as it came: `cost.fold_chunk`)."""
    _check(lg, "logits", ndim=3)
    _check(vol, "vol", ndim=5)
    n = lg.shape[0]
    hw, sc = _planes(vol, "vol")
    if (not lg.is_contiguous() or tuple(vol.shape[1:]) != (n, 4, *lg.shape[-2:]) or len(view_w) != vol.shape[0]
            or sc != hw):
        raise ValueError(f"fold: logits {tuple(lg.shape)}, vol {tuple(vol.shape)}, {len(view_w)} view weights")
    h, w = lg.shape[-2:]
    for t, shape in ((sums.best, (h, w)), (sums.ref, (h, w)), (sums.sum, (h, w)), (sums.cnt, (h, w)),
                     (sums.rgb, (3, h, w))):
        _check(t, "sums")
        if tuple(t.shape) != shape or not t.is_contiguous():
            raise ValueError(f"fold: sums of {tuple(t.shape)} for logits {tuple(lg.shape)}")
    _check(sums.arg, "sums.arg", torch.int64)
    if tuple(sums.arg.shape) != (h, w) or not sums.arg.is_contiguous():
        raise ValueError(f"fold: best planes of {tuple(sums.arg.shape)} for logits {tuple(lg.shape)}")
    lo = hi = clo = chi = 0
    if rng is not None:
        if rng.is_floating_point() or rng.device.type != "cpu" or tuple(rng.shape) not in ((2, h, w), (4, h, w)):
            raise ValueError(f"fold: integer CPU bounds (2 or 4, {h}, {w}), not {tuple(rng.shape)} {rng.dtype} "
                             f"on {rng.device}")
        if d0 + n > MAX_PLANES:
            raise ValueError(f"fold: planes up to {d0 + n - 1}: the bounds' kernel takes plane numbers under "
                             f"{MAX_PLANES}")
        if rng.dtype != torch.int16:  # a plane number is in [0, n + d0) <= MAX_PLANES: clamping changes no test
            rng = rng.clamp(-1, MAX_PLANES).to(torch.int16)
        rng = rng.contiguous()
        lo, hi = rng[0].data_ptr(), rng[1].data_ptr()
        if rng.shape[0] == 4:
            clo, chi = rng[2].data_ptr(), rng[3].data_ptr()
    _fused.fold(lg.data_ptr(), n, hw, int(d0), lo, hi, clo, chi, float(soft), vol.data_ptr(), vol.shape[0],
                vol.stride(0), vol.stride(1), sc, [float(x) for x in view_w], sums.best.data_ptr(), sums.arg.data_ptr(),
                sums.ref.data_ptr(), sums.sum.data_ptr(), sums.cnt.data_ptr(), sums.rgb.data_ptr())


def window(c: torch.Tensor, valid: torch.Tensor, lg: torch.Tensor, planes: torch.Tensor, view_w: list,
           sharpen: float, brightness_floor: float) -> list:
    """`colour.window_blend`'s sums [sum, idx, cnt (r, W), rgb (3, r, W), ref (r, W)] of a band of
    r rows over its K window planes: colours c (K, V, 3, r, W) and validity (K, V, r, W)
    contiguous, logits lg and plane numbers planes (K, r, W), each plane's (r, W) contiguous (a
    band of rows of (K, H, W) maps); sharpen: `sharpen / temperature / 3` (0: off)."""
    for t, name, nd in ((c, "colours", 5), (valid, "validity", 4), (lg, "logits", 3), (planes, "planes", 3)):
        _check(t, name, ndim=nd)
    K, V = valid.shape[:2]
    r, W = lg.shape[-2:]
    if (not (c.is_contiguous() and valid.is_contiguous()) or tuple(c.shape) != (K, V, 3, r, W)
            or tuple(valid.shape) != (K, V, r, W) or tuple(planes.shape) != (K, r, W) or tuple(lg.shape) != (K, r, W)
            or lg.stride() != planes.stride() or len(view_w) != V):
        raise ValueError(f"window: colours {tuple(c.shape)}, validity {tuple(valid.shape)}, logits "
                         f"{tuple(lg.shape)}, planes {tuple(planes.shape)}, {len(view_w)} view weights")
    _planes(lg, "logits")
    out = [torch.empty(r, W, dtype=torch.float32) for _ in range(3)]
    out += [torch.empty(3, r, W, dtype=torch.float32), torch.empty(r, W, dtype=torch.float32)]
    _fused.window(c.data_ptr(), valid.data_ptr(), lg.data_ptr(), planes.data_ptr(), lg.stride(0), K, V, r * W,
                  [float(x) for x in view_w], float(sharpen), float(brightness_floor), *(t.data_ptr() for t in out))
    return out


def _bound_rows(rng, h: int, w: int, name: str) -> tuple[int, int]:
    """The addresses of rows 0 and 1 (first and last plane) of the bounds rng (2 or 4, h, w) int16,
    contiguous; (0, 0) for None (all planes)."""
    if rng is None:
        return 0, 0
    _check(rng, "bounds", torch.int16, ndim=3)
    if rng.shape[0] not in (2, 4) or tuple(rng.shape[1:]) != (h, w) or not rng.is_contiguous():
        raise ValueError(f"{name}: bounds (2 or 4, {h}, {w}) int16, contiguous, not {tuple(rng.shape)}")
    return rng[0].data_ptr(), rng[1].data_ptr()


def window_share(logits: torch.Tensor, arg: torch.Tensor, rng, reach: int, ref: torch.Tensor,
                 sums: torch.Tensor) -> torch.Tensor:
    """`cost.window_share`: (h, w) the share of each pixel's soft-argmin weight `sums` (h, w), relative
    to `ref` (h, w), on the planes of logits (D, h, w) within `reach` of its best plane arg (h, w)
    int64 and within the bounds rng (2 or 4, h, w) int16: rows 0-1 (None: all planes); 1 where it
    has none."""
    _check(logits, "logits", ndim=3)
    _check(arg, "arg", torch.int64, ndim=2)
    D, h, w = logits.shape
    for t, name in ((ref, "ref"), (sums, "sums")):
        _check(t, name, ndim=2)
    if (not all(t.is_contiguous() for t in (logits, arg, ref, sums)) or D < 1 or h * w < 1
            or not tuple(arg.shape) == tuple(ref.shape) == tuple(sums.shape) == (h, w) or int(reach) < 0):
        raise ValueError(f"window_share: logits {tuple(logits.shape)}, arg {tuple(arg.shape)}, ref "
                         f"{tuple(ref.shape)}, sums {tuple(sums.shape)}, reach {reach}")
    lo, hi = _bound_rows(rng, h, w, "window_share")
    out = torch.empty(h, w, dtype=torch.float32)
    _fused.window_share(logits.data_ptr(), D, h * w, arg.data_ptr(), lo, hi, int(reach), ref.data_ptr(),
                        sums.data_ptr(), out.data_ptr())
    return out


def window_plane(arg: torch.Tensor, rng, o: int, inv_depth: torch.Tensor, planes: torch.Tensor, u: torch.Tensor,
                 lg: torch.Tensor) -> None:
    """`colour._window_plane` after its logit's enlargement: into planes and u (H, W) the plane
    arg + o (arg (h, w) int64, its nearest small pixel's, as cv2's INTER_NEAREST takes it) and its
    inverse depth inv_depth (D,); lg (H, W), the enlarged logits, -inf in place where that plane
    is outside the planes, the bounds rng (2 or 4, h, w) int16: rows 0-1 (None: all planes), or
    where lg <= -0.5e4."""
    for t, name in ((planes, "planes"), (u, "u"), (lg, "logits"), (inv_depth, "inv_depth")):
        _check(t, name)
    _check(arg, "arg", torch.int64, ndim=2)
    h, w = arg.shape
    H, W = lg.shape[-2:] if lg.dim() == 2 else (0, 0)
    if (not all(t.is_contiguous() for t in (arg, planes, u, lg, inv_depth)) or inv_depth.dim() != 1
            or tuple(planes.shape) != (H, W) or tuple(u.shape) != (H, W) or min(h, w, H, W) < 1):
        raise ValueError(f"window_plane: arg {tuple(arg.shape)}, planes {tuple(planes.shape)}, u {tuple(u.shape)}, "
                         f"logits {tuple(lg.shape)}, inv_depth {tuple(inv_depth.shape)}")
    lo, hi = _bound_rows(rng, h, w, "window_plane")
    _fused.window_plane(arg.data_ptr(), h, w, lo, hi, int(o), inv_depth.shape[0], inv_depth.data_ptr(), H, W,
                        planes.data_ptr(), u.data_ptr(), lg.data_ptr())


def _plan_stack(stack: torch.Tensor, Vo: int, Dc: int, h: int, w: int, name: str) -> tuple[int, int]:
    """(the stride of stack (Vo, 2, Dc, h + 2 pad, w)'s dim 1, the offset of its first unpadded row)."""
    _check(stack, name, ndim=5)
    pad2 = stack.shape[-2] - h
    if (not stack.is_contiguous() or tuple(stack.shape[:3]) != (Vo, 2, Dc) or stack.shape[-1] != w or pad2 < 0
            or pad2 % 2):
        raise ValueError(f"{name} {tuple(stack.shape)} for {Vo} views, {Dc} planes of {(h, w)}")
    return stack.stride(1), pad2 // 2 * w


def plan_errors(vol: torch.Tensor, ref: torch.Tensor, stack: torch.Tensor, brightness_floor: float) -> None:
    """`matching.plane_errors`: the errors of vol (Vo, Dc, 3, h, w) against ref (3, h, w) times the
    validity stack[:, 1], into stack[:, 0] (Vo, 2, Dc, h + 2 pad, w) below its pad rows."""
    _check(vol, "vol")
    _check(ref, "ref")
    if vol.dim() != 5:
        raise ValueError(f"plan_errors: vol (Vo, Dc, 3, h, w), not {tuple(vol.shape)}")
    Vo, Dc, _, h, w = vol.shape
    if (not (vol.is_contiguous() and ref.is_contiguous()) or vol.shape[2] != 3 or tuple(ref.shape) != (3, h, w)
            or min(Vo, Dc, h * w) < 1):
        raise ValueError(f"plan_errors: vol {tuple(vol.shape)} and ref {tuple(ref.shape)} do not match")
    ss, off = _plan_stack(stack, Vo, Dc, h, w, "stack")
    _fused.plan_errors(vol.data_ptr(), Vo, Dc, h * w, ref.data_ptr(), 3 * brightness_floor, stack.data_ptr(), ss, off)


def plan_best_view(boxed: torch.Tensor, h: int, half: float) -> tuple[torch.Tensor, torch.Tensor]:
    """`matching.best_view_costs` of the box sums boxed (Vo, 2, Dc, h + 2 pad, w): the best view's
    windowed cost (Dc, h, w) (+inf where no view sees `half` of the window) and where some view
    does (Dc, h, w) bool."""
    Vo, _, Dc = boxed.shape[:3]
    w = boxed.shape[-1]
    ss, off = _plan_stack(boxed, Vo, Dc, h, w, "boxed")
    if Vo < 1 or Dc < 1 or h * w < 1:
        raise ValueError(f"plan_best_view: box sums {tuple(boxed.shape)}")
    cost, dmax = torch.empty(Dc, h, w, dtype=torch.float32), torch.empty(Dc, h, w, dtype=torch.float32)
    _fused.plan_best_view(boxed.data_ptr(), Vo, Dc, h * w, ss, off, float(half), cost.data_ptr(), dmax.data_ptr())
    return cost, dmax >= half
