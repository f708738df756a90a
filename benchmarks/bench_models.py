"""Network speed on this machine: ms per frame, achieved GFLOP/s and its fraction of a large
matmul's peak measured in the same run, for fp32 and bf16, eager and torch.compile; mixed scale
against full scale; batch sizes.

    .venv/bin/python benchmarks/bench_models.py                  # F-19 and F-13-NoSM, 512x288 and 960x540
    .venv/bin/python benchmarks/bench_models.py --quick          # F-19 at 512x288 only, fewer runs
    .venv/bin/python benchmarks/bench_models.py --compile        # also torch.compile (tens of s each)
    .venv/bin/python benchmarks/bench_models.py --json out.json

Times are medians over --runs calls after two warm-up calls, wall clock; "cpu" is the process
CPU time divided by the thread count, which stays meaningful when other processes share the
cores (wall time then overstates, cpu time approximates a quiet machine). FLOPs are counted with
torch.utils.flop_counter (convolutions and matmuls; element-wise work is not counted).
Untrained weights: speed does not depend on them.

Like the `fadiv` command, the script keeps freed memory in the process (`fadiv_cli.runtime`):
without it every large activation is mapped and zero-filled by the kernel again on each call.
`--system-malloc` measures the C library's default instead. The matmul peak is the best of
several sizes (2048^3 to 4096^3). Mixed and full scale are timed alternately, call by call, so
that a slow spell of the machine hits both.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import torch

from fadiv_cli.speed import variant_flops
from fadiv_cli.timing import DTYPES, matmul_peak, time_alternately, time_call


PEAK_SIZES = (2048, 3072, 4096)


def timed(fn, runs: int) -> tuple[float, float]:
    """(median wall s, median cpu s / threads) of fn() after two warm-up calls."""
    t = time_call(fn, runs, warmup=2)
    return t.wall, t.cpu


def timed_alternately(fns, runs: int) -> list[tuple[float, float]]:
    """timed() for several functions, calling them in turn."""
    return [(t.wall, t.cpu) for t in time_alternately(fns, runs, warmup=2)]


def make(name: str, precision: str, compile: bool = False, mixed: bool = False):
    from fadiv_cli.models import get_model

    return get_model(name, allow_untrained=True, precision=precision, mixed_scale=mixed, compile=compile)


def psv(model, h: int, w: int, batch: int = 1):
    return torch.rand(batch, model.num_views, model.num_planes, 3, h, w)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default="fadiv-19,fadiv-13-nosm")
    ap.add_argument("--sizes", default="512x288,960x540", help="WxH list")
    ap.add_argument("--precisions", default="fp32,bf16")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--compile", action="store_true", help="also measure torch.compile (slow to compile)")
    ap.add_argument("--quick", action="store_true", help="fadiv-19 at 512x288, bf16 and fp32, 3 runs")
    ap.add_argument("--no-extras", action="store_true", help="skip the mixed-scale and batch sections")
    ap.add_argument("--json", help="write all figures to this file")
    ap.add_argument("--system-malloc", action="store_true",
                    help="leave the C library's allocator as it is (what fadiv does with FADIV_MALLOC=system)")
    args = ap.parse_args(argv)
    kept = False
    if not args.system_malloc:
        from fadiv_cli.runtime import keep_freed_memory

        kept = keep_freed_memory()
    if args.quick:
        args.variants, args.sizes, args.runs = "fadiv-19", "512x288", 3

    from fadiv_cli.models.inference import cpu_bf16_speedup

    variants = args.variants.split(",")
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",")]
    precisions = args.precisions.split(",")
    if "bf16" in precisions and cpu_bf16_speedup() == 0.0:
        precisions.remove("bf16")
    results: dict = {"threads": torch.get_num_threads(), "torch": torch.__version__, "keep_freed_memory": kept,
                     "rows": []}

    peaks = {}
    for p in precisions:
        peak = matmul_peak(DTYPES[p], PEAK_SIZES, repeats=6)
        peaks[p] = (peak.wall, peak.cpu)
    results["matmul_peak_gflops"] = {p: {"wall": round(v[0]), "cpu": round(v[1])} for p, v in peaks.items()}
    print(f"threads {torch.get_num_threads()}; freed memory kept: {kept}; matmul peak (best of n^3, n in {PEAK_SIZES}): "
          + ", ".join(f"{p} {v[0]:.0f} GFLOP/s (cpu-time {v[1]:.0f})" for p, v in peaks.items()), flush=True)

    print(f"{'variant':15s} {'size':>8s} {'prec':>5s} {'mode':>8s} {'GFLOP':>6s} {'ms wall':>8s} {'ms cpu':>7s}"
          f" {'GFLOP/s':>8s} {'%peak':>6s} {'%peak(cpu)':>10s} {'compile s':>9s}")
    for name in variants:
        for (w, h) in sizes:
            flops = variant_flops(name, w, h)
            for p in precisions:
                modes = [False, True] if args.compile else [False]
                for comp in modes:
                    model = make(name, p, compile=comp)
                    volume = psv(model, h, w)
                    t0 = time.perf_counter()
                    model(volume)
                    first = time.perf_counter() - t0
                    wall, cpu = timed(lambda: model(volume), args.runs)
                    gf = flops / wall / 1e9
                    row = {
                        "variant": name, "size": f"{w}x{h}", "precision": p, "compile": comp,
                        "gflop": round(flops / 1e9, 1), "ms_wall": round(wall * 1e3, 1), "ms_cpu": round(cpu * 1e3, 1),
                        "gflops": round(gf), "peak_fraction": round(gf / peaks[p][0], 3),
                        "peak_fraction_cpu": round(flops / cpu / 1e9 / peaks[p][1], 3),
                        "first_call_s": round(first, 1),
                    }
                    results["rows"].append(row)
                    print(f"{name:15s} {w}x{h:<4d} {p:>5s} {'compile' if comp else 'eager':>8s} {flops/1e9:6.1f}"
                          f" {wall*1e3:8.0f} {cpu*1e3:7.0f} {gf:8.0f} {row['peak_fraction']*100:5.0f}%"
                          f" {row['peak_fraction_cpu']*100:9.0f}% {first if comp else 0:9.1f}", flush=True)
                    del model

    if not args.no_extras and not args.quick:
        p = "bf16" if "bf16" in precisions else precisions[0]
        print(f"\nmixed scale vs full, fadiv-19, 960x540, {p}:")
        models = {mixed: make("fadiv-19", p, mixed=mixed) for mixed in (False, True)}
        volume = psv(models[False], 540, 960)
        times = timed_alternately([lambda: models[False](volume), lambda: models[True](volume)], args.runs)
        out = dict(zip((False, True), times))
        for mixed in (False, True):
            print(f"  {'mixed' if mixed else 'full ':5s}: {out[mixed][0]*1e3:6.0f} ms wall, {out[mixed][1]*1e3:6.0f} ms cpu", flush=True)
        del models
        speed = out[False][0] / out[True][0]
        print(f"  speed-up {speed:.2f}x (wall), {out[False][1] / out[True][1]:.2f}x (cpu)")
        # what mixed scale can save at most: the SM net's own time at full and at half resolution
        sm = make("fadiv-19", p).net.soft_mask
        dt = DTYPES[p]
        D, V = 19, 2
        grays = [torch.rand(1, D * V, 544 // s, 960 // s).to(dt).contiguous(memory_format=torch.channels_last) for s in (1, 2)]
        with torch.inference_mode():
            (sm_full, _), (sm_half, _) = timed_alternately([lambda: sm(grays[0]), lambda: sm(grays[1])], args.runs)
        bound = out[False][0] / (out[False][0] - sm_full + sm_half)
        print(f"  SM net alone: {sm_full * 1e3:.0f} ms at 960x544, {sm_half * 1e3:.0f} ms at half resolution: "
              f"saving only that bounds the speed-up at {bound:.2f}x")
        results["mixed_scale_960x540"] = {"full_ms": round(out[False][0] * 1e3), "mixed_ms": round(out[True][0] * 1e3),
                                          "speedup_wall": round(speed, 2),
                                          "speedup_cpu": round(out[False][1] / out[True][1], 2),
                                          "sm_full_ms": round(sm_full * 1e3), "sm_half_ms": round(sm_half * 1e3),
                                          "speedup_bound": round(bound, 3)}

        print(f"\nbatch size, fadiv-19, 512x288, {p}: ms per frame")
        model = make("fadiv-19", p)
        results["batch_512x288"] = {}
        for b in (1, 2, 4):
            volume = psv(model, 288, 512, batch=b)
            wall, cpu = timed(lambda: model(volume), max(2, args.runs // 2))
            results["batch_512x288"][b] = {"ms_per_frame_wall": round(wall / b * 1e3), "ms_per_frame_cpu": round(cpu / b * 1e3)}
            print(f"  batch {b}: {wall / b * 1e3:6.0f} ms/frame wall, {cpu / b * 1e3:6.0f} ms/frame cpu", flush=True)

    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
