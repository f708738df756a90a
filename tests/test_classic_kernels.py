"""The classic renderer's compiled cost kernels (`fadiv_cli.models.classic.kernels`, `_fused.c`)
against the torch path they replace (`cost`'s functions with `compiled=False`)."""

from __future__ import annotations

import dataclasses
import math
import shutil
import sysconfig

import numpy as np
import pytest
import torch

from fadiv_cli.models.classic import ClassicConfig, ClassicRenderer, kernels
from fadiv_cli.models.classic.cost import CostScratch, PlaneSums, cost_logits, fold_chunk, pair_errors, window_side
from fadiv_cli.psv import plane_depths

from test_classic import _three_view_scene, two_plane_camera

needs_kernels = pytest.mark.skipif(not kernels.available(), reason="the compiled kernels were not built")


def test_the_kernels_are_built_where_a_compiler_is():
    """The package's install compiles `_fused.c` wherever it finds a C compiler (as here and in
    CI): a build that silently fell back to the torch path would pass every other test slower."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None and shutil.which("cc") is None:
        pytest.skip("no C compiler on this machine")
    assert kernels.available()


def _vol(V: int, n: int, h: int, w: int, seed: int, n_max: int | None = None) -> torch.Tensor:
    """Warped views (V, n, 4, h, w) as `warp_rgba` gives them (validity 0 / 1), a slice of a buffer
    of n_max planes (not contiguous when n < n_max, as a worker's last chunk)."""
    g = torch.Generator().manual_seed(seed)
    buf = torch.rand(V, n_max or n, 4, h, w, generator=g)
    buf[:, :, 3] = (buf[:, :, 3] > 0.2).float()
    buf[:, :, :3, :2] = 0.0  # black rows: the brightness floor matters
    return buf[:, :n]


CFG = ClassicConfig(window=9, shift=5, cost_scale=1)


@needs_kernels
@pytest.mark.parametrize("V,normalised", [(2, True), (3, True), (2, False)])
def test_pair_statistics_match_the_torch_path(V, normalised):
    cfg = dataclasses.replace(CFG, normalised=normalised)
    vol = _vol(V, 3, 11, 13, seed=V, n_max=5)
    ref, got = CostScratch(5, 11, 13), CostScratch(5, 11, 13)
    pair_errors(dataclasses.replace(cfg, compiled=False), vol, ref)
    pair_errors(cfg, vol, got)
    assert torch.allclose(got.stats[:, :3], ref.stats[:, :3], rtol=1e-6, atol=1e-7)
    assert bool((ref.stats[1, :3] == 0).any()) and bool((ref.stats[0, :3] > 0).any())


@needs_kernels
@pytest.mark.parametrize("texture,shift", [(0.2, 5), (0.0, 1)])
def test_logits_match_the_torch_path(texture, shift):
    cfg = dataclasses.replace(CFG, texture=texture, shift=shift, min_support=0.6)
    vol = _vol(2, 4, 17, 19, seed=7)
    ref, got = torch.empty(4, 17, 19), torch.empty(4, 17, 19)
    cost_logits(dataclasses.replace(cfg, compiled=False), vol, ref, CostScratch(4, 17, 19))
    cost_logits(cfg, vol, got, CostScratch(4, 17, 19))
    low = ref <= -0.5e4
    assert bool(low.any()) and bool((~low).any())  # the support test is in play
    assert torch.equal(low, got <= -0.5e4)
    assert torch.allclose(got, ref, rtol=2e-6, atol=2e-5)


@needs_kernels
@pytest.mark.parametrize("V,bounds,chunk,soft", [(2, 2, 3, 0.7), (3, 0, 2, 0.7), (2, 2, 1, 0.7), (2, 4, 3, 0.7),
                                                (3, 4, 1, 0.7), (2, 4, 3, 3000.0)])
def test_folds_match_the_torch_path(V, bounds, chunk, soft):
    """Chunks of logits (with -1e4 for too little support) folded into the running sums, with and
    without per-pixel bounds (int16, as the renderer's; four rows: with the soft prior's core,
    the logits lowered in place as `cost.fold_chunk` does), one-plane chunks too: the same best
    planes and logits and, within float rounding, the same sums; a soft cost that takes a
    supported logit below -0.5e4 too (the support test is on the logit as it came)."""
    D, h, w = 7, 9, 10
    g = torch.Generator().manual_seed(11)
    logits = -torch.rand(D, h, w, generator=g) * 60
    logits[2, :3] = -1e4
    logits[:, 0, 0] = -1e4  # never supported
    vol = _vol(V, D, h, w, seed=12)
    rng = None
    if bounds:
        lo = torch.randint(0, 4, (h, w), generator=g)
        hi = lo + torch.randint(0, 4, (h, w), generator=g)
        rows = [lo, hi]
        if bounds == 4:
            clo = torch.minimum(lo + torch.randint(0, 3, (h, w), generator=g), hi)
            rows += [clo, torch.minimum(clo + torch.randint(0, 2, (h, w), generator=g), hi)]
        rng = torch.stack(rows).to(torch.int16)
    view_w = [0.7, 1.3, 0.5][:V]
    cfg = dataclasses.replace(CFG, compiled=False)
    ref, got = PlaneSums(h, w), PlaneSums(h, w)
    for d0 in range(0, D, chunk):
        d1 = min(D, d0 + chunk)
        lowered = []
        for sums, fused in ((ref, False), (got, True)):
            lg = logits[d0:d1].clone()
            if fused:
                kernels.fold(lg, d0, rng, vol[:, d0:d1], view_w, sums, soft)
            else:  # fold_chunk's mask and PlaneSums.add, as the torch path runs them
                off = lg <= -0.5e4
                if rng is not None:
                    j = torch.arange(d0, d1, dtype=rng.dtype)[:, None, None]
                    if bounds == 4:
                        past = (rng[2] - j).clamp_(min=0) + (j - rng[3]).clamp_(min=0)
                        lg.sub_(torch.where(off, 0.0, past * soft))
                    off |= (j < rng[0]) | (j > rng[1])
                sums.add(torch.where(off, -torch.inf, lg), d0, vol[:, d0:d1], view_w)
            lowered.append(lg)
        assert torch.equal(lowered[0], lowered[1])
        assert torch.equal(lowered[0], logits[d0:d1]) == (bounds != 4)
        if soft > 1e3:  # lowered past the support test's threshold, and still folded
            assert bool(((lowered[0] <= -0.5e4) & (logits[d0:d1] > -0.5e4)).any())
    assert torch.equal(got.best, ref.best) and torch.equal(got.arg, ref.arg)
    assert torch.equal(got.ref, ref.ref)
    for name in ("sum", "cnt", "rgb"):
        assert torch.allclose(getattr(got, name), getattr(ref, name), rtol=1e-5, atol=1e-30), name
    assert float(ref.sum[0, 0]) == 0.0 and ref.ref[0, 0] == PlaneSums.NONE  # nothing folded there
    assert bool((ref.sum > 0).sum() > h * w // 2)


@needs_kernels
def test_fold_chunk_uses_the_kernels_and_matches():
    """`fold_chunk` through the kernels (the default) against `compiled=False`, whole."""
    D, h, w = 5, 12, 14
    vol = _vol(2, D, h, w, seed=4)
    out = {}
    for compiled in (True, False):
        cfg = dataclasses.replace(CFG, compiled=compiled)
        sums, logits = PlaneSums(h, w), torch.empty(D, h, w)
        sc = CostScratch(3, h, w)
        for d0 in range(0, D, 3):
            fold_chunk(cfg, vol[:, d0:d0 + 3], logits[d0:d0 + 3], d0, None, [1.0, 1.0], sums, sc)
        out[compiled] = sums, logits
    (a, la), (b, lb) = out[True], out[False]
    assert torch.allclose(la, lb, rtol=2e-6, atol=2e-5)  # (the window sums' order of additions)
    assert torch.equal(a.arg, b.arg)
    assert torch.allclose(a.rgb, b.rgb, rtol=1e-4) and torch.allclose(a.sum, b.sum, rtol=1e-4)


@needs_kernels
def test_the_kernels_exp_is_within_two_ulp():
    x = torch.cat([torch.linspace(-87.0, 0.0, 200_001), torch.linspace(0.0, 1.0, 10_001)])
    got = torch.empty_like(x)
    kernels._fused.exp_floats(x.data_ptr(), x.numel(), got.data_ptr())
    true = np.exp(x.double().numpy())
    ulp = np.spacing(true.astype(np.float32)).astype(np.float64)
    assert float(np.max(np.abs(got.double().numpy() - true) / ulp)) <= 2.0
    assert math.isclose(float(got[-1]), math.e, rel_tol=3e-7)


@needs_kernels
@pytest.mark.parametrize("views,threads", [(2, 2), (3, 1)])
def test_frames_with_and_without_the_kernels_agree(views, threads):
    """Whole frames (plane placement, bounds, two worker threads) with the kernels and with the
    torch path: the same picture to float rounding; a pixel's best plane may flip where two planes
    tie to rounding, and the soft-argmin's plane moves a little where the planes nearly tie (the
    window sums' additions come in another order: logits to 2e-5)."""
    inputs, imgs = _three_view_scene()
    inputs, imgs = inputs[:views], imgs[:views]
    tgt = two_plane_camera(0.1 if views == 2 else 0.35)
    frames = {}
    for compiled in (True, False):
        model = ClassicRenderer(num_planes=24, window=11, threads=threads, compiled=compiled)
        placement = model.place_planes(imgs, inputs, [tgt], plane_depths(2.5, 12.0, model.num_planes))
        frames[compiled] = model.render(imgs, inputs, [tgt], placement.depths, placement)
    a, b = frames[True], frames[False]
    diff = (a["rgb"] - b["rgb"]).abs()
    assert float(diff.mean()) < 1e-5 and float(diff.max()) < 0.05
    pa, pb = a["plane_index"], b["plane_index"]
    assert torch.equal(pa.isnan(), pb.isnan())
    moved = (pa - pb).nan_to_num().abs()
    assert float(moved.mean()) < 2e-3 and float((moved > 1e-2).float().mean()) < 5e-3


@needs_kernels
@pytest.mark.parametrize("shape,m,passes", [((4, 3, 37, 53), 9, 3), ((2, 2, 5, 7), 9, 3), ((1, 1, 1, 1), 1, 1),
                                            ((3, 2, 64, 61), 19, 4), ((2, 1, 40, 33), 63, 2),
                                            ((4, 2, 189, 252), 9, 3)])
def test_matching_window_sums_match_the_torch_path(shape, m, passes):
    """The kernel's window sums (direct sums along the rows, running sums down the columns) against
    cv2's box filters in a row, on maps of a chunk inside a larger buffer (a worker's last chunk),
    maps smaller than the window among them; the kernel leaves its source as it was."""
    from fadiv_cli.models.classic.cost import window_sums

    C, n, h, w = shape
    g = torch.Generator().manual_seed(m + passes)
    src_buf = torch.rand(4, n + 2, h, w, generator=g)
    src_buf[:, :, : h // 3] = 0.0  # a band of nil (no support): the running sums cross it
    src = src_buf[:C, :n]
    ref = torch.empty(C, n, h, w)
    scratch = src.clone()
    for c in range(C):
        for d in range(n):
            window_sums(scratch[c, d].numpy(), ref[c, d].numpy(), m, passes)
    got_buf = torch.full((4, n + 2, h, w), -7.0)
    before = src_buf.clone()
    kernels.window_sums(src, got_buf[:C, :n], m, passes)
    assert torch.equal(src_buf, before)
    assert torch.allclose(got_buf[:C, :n], ref, rtol=2e-5, atol=2e-5 * float(ref.abs().max()))
    assert bool((got_buf[C:] == -7.0).all()) and bool((got_buf[:, n:] == -7.0).all())  # nothing else written


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("window,passes", [(29, 3), (11, 2), (9, 1)])
def test_a_window_seen_whole_passes_the_strictest_support_test(compiled, window, passes):
    """`min_support` 1: a pixel whose whole window both views see counts, on both paths, though
    the passes' means make the validity sum m^2 only to float rounding (it came out 120.99999 for
    m = 11, two passes, without the threshold's tolerance)."""
    if compiled and not kernels.available():
        pytest.skip("the compiled kernels were not built")
    cfg = dataclasses.replace(CFG, window=window, window_passes=passes, cost_scale=1, min_support=1.0, shift=1,
                              compiled=compiled)
    vol = _vol(2, 2, 64, 65, seed=9)
    vol[:, :, 3] = 1.0  # every pixel seen by both views
    out = torch.empty(2, 64, 65)
    cost_logits(cfg, vol, out, CostScratch(2, 64, 65))
    r = passes * (window_side(window, passes) // 2)  # the window's reach: each pass adds its half side
    inner = out[:, r:-r, r:-r]
    assert inner.numel() > 0 and bool((inner > -0.5e4).all())
    assert bool((out[:, 0] <= -0.5e4).all())  # a window the map's edge cuts is not seen whole


@needs_kernels
def test_the_window_sums_kernel_refuses_what_it_cannot_take():
    src = torch.rand(2, 3, 8, 9)
    for bad, m, passes, match in ((torch.empty(2, 3, 8, 8), 5, 3, "window_sums"), (torch.empty_like(src), 4, 3, "side"),
                                  (torch.empty_like(src), 65, 3, "side"), (torch.empty_like(src), 5, 5, "passes"),
                                  (torch.empty(2, 3, 8, 9, dtype=torch.float64), 5, 3, "float32")):
        with pytest.raises(ValueError, match=match):
            kernels.window_sums(src, bad, m, passes)
    with pytest.raises(ValueError, match="contiguous"):
        kernels.window_sums(src.transpose(-1, -2), torch.empty(2, 3, 9, 8), 5, 3)
    with pytest.raises(ValueError, match="side"):
        kernels.window_sums(src, torch.empty_like(src), 5.5, 3)
    buf = torch.rand(2, 4, 8, 9)
    with pytest.raises(ValueError, match="overlaps"):  # dst one plane on from src: a wrong result
        kernels.window_sums(buf[:, :3], buf[:, 1:], 5, 3)
    same = buf.clone()
    kernels.window_sums(same, same, 5, 3)  # in place: src itself as dst
    want = torch.empty_like(buf)
    kernels.window_sums(buf, want, 5, 3)
    assert torch.equal(same, want)


@needs_kernels
def test_the_kernels_refuse_tensors_they_cannot_take():
    vol = _vol(2, 3, 5, 6, seed=1)
    sums = PlaneSums(5, 6)
    with pytest.raises(ValueError, match="logits"):
        kernels.fold(torch.zeros(3, 5, 6, dtype=torch.float64), 0, None, vol, [1.0, 1.0], sums)
    with pytest.raises(ValueError, match="view weights"):
        kernels.fold(torch.zeros(3, 5, 6), 0, None, vol, [1.0], sums)
    with pytest.raises(ValueError, match="do not match"):
        kernels.pair_stats(vol, torch.zeros(4, 2, 5, 6), 0.3, True)
    with pytest.raises(ValueError, match="contiguous"):
        kernels.pair_stats(vol.transpose(-1, -2), torch.zeros(4, 3, 6, 5), 0.3, True)


@needs_kernels
@pytest.mark.parametrize("V,sharpen", [(2, 0.15), (3, 0.15), (2, 0.0)])
def test_window_sums_match_the_torch_path(V, sharpen):
    """`colour.window_blend` of a band of rows through the kernel and through torch: a pixel's
    planes with -inf logits (outside its bounds), one whole plane skipped (no pixel has it), views
    that do not see a pixel."""
    from fadiv_cli.models.classic.colour import window_blend

    K, H, W = 5, 12, 9
    g = torch.Generator().manual_seed(21 + V)
    lg = -torch.rand(K, H, W, generator=g) * 3
    lg[1, :4] = -torch.inf
    lg[4] = -torch.inf  # skipped: its colours are zeroed, not sampled
    lg[:, 5, 5] = -torch.inf  # a pixel with no plane
    planes = torch.arange(K, dtype=torch.float32)[:, None, None].expand(K, H, W).contiguous() + 3
    u = 1.0 / planes
    colours = torch.rand(V, K, 3, H, W, generator=g).numpy()
    seen = (torch.rand(V, K, H, W, generator=g) > 0.2).float().numpy()

    def sample(v, p, inv, rows, out, valid):
        k = int(p[0, 0]) - 3
        out[:] = colours[v, k][:, rows]
        valid[:] = seen[v, k][rows]

    rows = slice(3, 11)
    view_w = [0.6, 1.4, 0.9][:V]
    cfg = dataclasses.replace(CFG, sharpen=sharpen)
    got = window_blend(cfg, planes, u, lg, rows, sample, view_w)
    ref = window_blend(dataclasses.replace(cfg, compiled=False), planes, u, lg, rows, sample, view_w)
    for name, a, b in zip(("sum", "idx", "cnt", "rgb", "ref"), got, ref):
        assert a.shape == b.shape, name
        assert torch.allclose(a, b, rtol=2e-6, atol=1e-7, equal_nan=True), name
    assert float(ref[0][2, 5]) == 0.0 and ref[4][2, 5] == -torch.inf  # the pixel with no plane
    assert bool((ref[0] > 0).sum() > 60)


def _window_inputs(D: int, h: int, w: int, seed: int, bounds: int):
    """Logits (D, h, w) with unsupported ones, best planes (h, w) int64 near both ends (so that some
    window planes fall outside 0..D-1) and bounds (bounds rows, h, w) int16 or None."""
    g = torch.Generator().manual_seed(seed)
    logits = -torch.rand(D, h, w, generator=g) * 6
    logits[torch.rand(D, h, w, generator=g) < 0.1] = -1e4
    arg = torch.randint(0, D, (h, w), generator=g)
    arg[0], arg[-1] = 0, D - 1
    rng = None
    if bounds:
        first = torch.randint(0, D, (h, w), generator=g)
        last = (first + torch.randint(0, 6, (h, w), generator=g)).clamp(max=D - 1)
        rows = [first, last] + ([first + 1, last - 1] if bounds == 4 else [])
        rng = torch.stack(rows).to(torch.int16)
    return logits, arg, rng


@needs_kernels
@pytest.mark.parametrize("h,w,H,W,bounds", [(19, 26, 37, 51, 2), (9, 12, 18, 24, 0), (10, 13, 19, 25, 4),
                                            (7, 7, 7, 7, 2)])
def test_window_planes_match_the_cv2_path_bit_for_bit(h, w, H, W, bounds):
    """`colour.window_jobs` with the compiled kernel and without: the same planes, inverse depths
    and logits to the bit, at sizes that are no multiple of the costs' (cv2's nearest pixel), with
    and without bounds, planes outside the range at both ends."""
    from fadiv_cli.models.classic.colour import window_jobs

    D, reach = 9, 2
    logits, arg, rng = _window_inputs(D, h, w, seed=h + bounds, bounds=bounds)
    inv = 1.0 / torch.linspace(1.0, 5.0, D)
    outs = []
    for compiled in (True, False):
        out, jobs = window_jobs(logits, arg, rng, reach, H, W, inv, compiled)
        for job in jobs:
            job()
        outs.append(out)
    for name, a, b in zip(("planes", "inverse depths", "logits"), *outs):
        assert torch.equal(a, b), name
    lg = outs[1][2]
    assert bool(torch.isinf(lg).any()) and bool(torch.isfinite(lg).any())  # both kinds occur


@needs_kernels
@pytest.mark.parametrize("bounds", [0, 2, 4])
def test_the_window_share_matches_the_torch_path(bounds):
    from fadiv_cli.models.classic.cost import window_share

    D, h, w = 11, 23, 17
    logits, arg, rng = _window_inputs(D, h, w, seed=5 + bounds, bounds=bounds)
    sums = PlaneSums(h, w)
    sums.arg, sums.ref = arg, logits.amax(0)
    sums.sum = torch.exp(logits - sums.ref).sum(0)
    sums.sum[0, :3] = 0.0  # no weight: share 1
    got = window_share(logits, sums, rng, 2, compiled=True)
    ref = window_share(logits, sums, rng, 2, compiled=False)
    assert torch.allclose(got, ref, rtol=1e-6, atol=1e-7)
    assert bool((ref[0, :3] == 1).all()) and 0.05 < float(ref.mean()) < 0.999
    with pytest.raises(ValueError, match="bounds"):
        kernels.window_share(logits, arg, torch.zeros(2, h, w + 1, dtype=torch.int16), 2, sums.ref, sums.sum)


@needs_kernels
def test_a_kernels_module_of_another_version_is_left_unused():
    """An install built from an older `_fused.c` (no or another VERSION: its functions may take
    other arguments) is not called: the torch path renders, and the status says how to rebuild."""
    import importlib
    import sys
    import types

    import fadiv_cli.models.classic as package

    name = "fadiv_cli.models.classic._fused"
    real = sys.modules[name]
    try:
        older = types.ModuleType(name)  # as built before the version existed
        sys.modules[name], package._fused = older, older
        importlib.reload(kernels)
        assert not kernels.available() and "out of date" in kernels.STATUS and "pip install" in kernels.STATUS
        inputs, imgs = _three_view_scene()
        model = ClassicRenderer(num_planes=12, window=11, threads=1)
        out = model.render(imgs[:2], inputs[:2], [two_plane_camera(0.1)], plane_depths(2.5, 12.0, 12))
        assert bool(torch.isfinite(out["rgb"]).all())
    finally:
        sys.modules[name], package._fused = real, real
        importlib.reload(kernels)
    assert kernels.available() and kernels.STATUS == "compiled kernels"


@needs_kernels
def test_the_placements_matching_kernels_match_the_torch_path():
    """`matching.plane_errors` and `best_view_costs` against the kernels, on a stack with pad rows
    and two other views: the same floats, and so the same plane placement bit for bit."""
    from fadiv_cli.models.classic.matching import best_view_costs, box_planes, plane_errors

    g = torch.Generator().manual_seed(31)
    Vo, Dc, h, w, pad = 2, 6, 10, 13, 2
    vol = torch.rand(Vo, Dc, 3, h, w, generator=g)
    ref = torch.rand(3, h, w, generator=g)
    stacks = []
    for _ in range(2):
        stack = torch.zeros(Vo, 2, Dc, h + 2 * pad, w)
        seen = torch.rand(Vo, Dc, h, w, generator=torch.Generator().manual_seed(32)) > 0.3
        stack[:, 1, :, pad:pad + h] = seen.float()
        stacks.append(stack)
    plane_errors(CFG, vol, ref, stacks[0], pad)
    kernels.plan_errors(vol, ref, stacks[1], CFG.brightness_floor)
    assert torch.equal(stacks[0], stacks[1])
    boxed = torch.from_numpy(box_planes(stacks[0].numpy(), 5, np.empty_like(stacks[0].numpy())))
    cost, seen = best_view_costs(boxed[..., pad:pad + h, :], 12.5)
    kcost, kseen = kernels.plan_best_view(boxed, h, 12.5)
    assert torch.equal(seen, kseen) and torch.equal(cost, kcost)
    assert bool(torch.isinf(cost).any()) and bool(torch.isfinite(cost).any())


@needs_kernels
def test_plane_placements_with_and_without_the_kernels_are_the_same():
    inputs, imgs = _three_view_scene()
    tgts = [two_plane_camera(0.1), two_plane_camera(0.35)]
    out = []
    for compiled in (True, False):
        model = ClassicRenderer(num_planes=24, window=11, compiled=compiled)
        out.append(model.place_planes(imgs, inputs, tgts, plane_depths(2.0, 20.0, 24)))
    a, b = out
    assert a.points is not None and torch.equal(a.points, b.points) and torch.equal(a.depths, b.depths)
    assert torch.equal(a.bounds(tgts), b.bounds(tgts))


@needs_kernels
def test_folds_the_kernels_cannot_take_go_the_torch_way():
    """Nine views (the kernels take eight), bounds beyond int16 and fractional bounds: fold_chunk
    gives the torch path's sums (no error, no wrapped bounds)."""
    D, h, w = 4, 6, 7
    g = torch.Generator().manual_seed(41)
    cases = [(_vol(9, D, h, w, seed=42), None)]
    lo = torch.randint(0, 2, (h, w), generator=g)
    cases.append((_vol(2, D, h, w, seed=43), torch.stack([lo, torch.full((h, w), 40000)])))  # int64, past int16
    cases.append((_vol(2, D, h, w, seed=44), torch.stack([lo + 0.5, torch.full((h, w), 2.5)])))  # fractional
    for vol, rng in cases:
        V = vol.shape[0]
        sums = {}
        for compiled in (True, False):
            cfg = dataclasses.replace(CFG, compiled=compiled)
            s, logits = PlaneSums(h, w), torch.empty(D, h, w)
            fold_chunk(cfg, vol, logits, 0, rng, [1.0] * V, s, CostScratch(D, h, w))
            sums[compiled] = s
        a, b = sums[True], sums[False]
        assert torch.equal(a.arg, b.arg), (V, None if rng is None else rng.dtype)
        assert torch.allclose(a.best, b.best, rtol=2e-6, atol=2e-5)  # the logits: the window sums' rounding
        assert torch.allclose(a.rgb, b.rgb, rtol=1e-4) and bool((b.sum > 0).any())


@needs_kernels
def test_logits_without_the_texture_term_ignore_its_scale():
    cfg = dataclasses.replace(CFG, texture=0.0, texture_scale=0.0)
    vol = _vol(2, 2, 9, 9, seed=5)
    got, ref = torch.empty(2, 9, 9), torch.empty(2, 9, 9)
    cost_logits(cfg, vol, got, CostScratch(2, 9, 9))
    cost_logits(dataclasses.replace(cfg, compiled=False), vol, ref, CostScratch(2, 9, 9))
    assert torch.allclose(got, ref, rtol=2e-6, atol=2e-5)
