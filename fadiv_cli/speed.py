"""Speed of every rendering stage (library side of `fadiv bench speed`; benchmarks/bench_models.py
uses the same pieces). Returns plain data; `log(msg)` reports progress; nothing prints.

Stages: the matmul peak (`fadiv_cli.timing`), plane sweep volume construction, each model's
forward (batch 1 and the fastest batch per frame, GFLOP/s against the peak), mixed scale, H.264
encoding, and an end-to-end render to MP4. Inputs are a synthetic rig (`rig`, `rig_images`).
"""

from __future__ import annotations

import platform
import tempfile
import time
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch
from skimage.data import astronaut

from fadiv_cli import timing
from fadiv_cli.geometry import Camera
from fadiv_cli.models import get_model
from fadiv_cli.models.classic import kernels
from fadiv_cli.models.registry import get_renderer_spec, get_variant
from fadiv_cli.psv import plane_depths, plane_sweep
from fadiv_cli.render import render_views
from fadiv_cli.scenes.base import View
from fadiv_cli.writers import VideoWriter

PRECISIONS = ("fp32", "bf16", "fp16")


def rig(width: int, height: int, views: int = 2) -> list[Camera]:
    """Cameras 0.1 apart along x, f = width, looking at a scene at depth 1..100."""
    K = [[float(width), 0, (width - 1) / 2], [0, float(width), (height - 1) / 2], [0, 0, 1]]
    eye = torch.eye(3, dtype=torch.float64)
    return [Camera.from_lists(K, eye, [-0.1 * i, 0, 0], width, height) for i in range(views)]


def rig_images(width: int, height: int, views: int) -> torch.Tensor:
    """Real-looking inputs: scikit-image's astronaut, resized and shifted per view, (V, 3, H, W)."""
    base = cv2.resize(astronaut(), (width + 8 * views, height), interpolation=cv2.INTER_AREA)
    imgs = [base[:, 8 * i : 8 * i + width] for i in range(views)]
    return torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float().div(255).contiguous()


def measure_psv(width: int, height: int, planes: int, views: int, repeats: int) -> float:
    """ms per target pose of plane_sweep for `views` inputs and `planes` planes."""
    cams = rig(width, height, views + 1)
    images = rig_images(width, height, views)
    depths = plane_depths(1.0, 100.0, planes)
    return 1e3 * timing.time_call(lambda: plane_sweep(images, cams[:views], [cams[-1]], depths), repeats).wall


def forward_inputs(model, width: int, height: int, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Random PSV for `model`: volume (B, V, D, 3, H, W) and validity (B, V, D, 1, H, W) of ones."""
    V = model.num_views or 2
    D = int(model.num_planes)
    g = torch.Generator().manual_seed(0)
    vol = torch.rand(batch, V, D, 3, height, width, generator=g)  # (B, V, D, 3, H, W)
    val = torch.ones(batch, V, D, 1, height, width)  # (B, V, D, 1, H, W)
    return vol, val


def variant_flops(name: str, width: int, height: int, mixed_scale: bool = False) -> float | None:
    """FLOPs of one forward (batch 1) of a freshly built fp32 copy of the variant (see
    `timing.count_flops`); None for a renderer without a network (classic)."""
    if not get_renderer_spec(name).learned:
        return None
    model = get_variant(name).build().eval()
    if mixed_scale:
        model.mixed_scale = True
    vol, val = forward_inputs(model, width, height, 1)
    return timing.count_flops(lambda: model(vol, val))


def measure_forward(model, width: int, height: int, batch: int, repeats: int) -> float:
    """ms per frame of model.forward at this batch size (median of repeats)."""
    vol, val = forward_inputs(model, width, height, batch)

    def run():
        with torch.inference_mode():
            model(vol, val)

    return 1e3 * timing.time_call(run, repeats).wall / batch


def measure_video(width: int, height: int, frames: int, repeats: int) -> float:
    """ms per frame of H.264 encoding (imageio-ffmpeg, the render's settings) of `frames` frames."""
    imgs = rig_images(width, height, 2)
    shifts = [torch.roll(imgs[i % 2], shifts=i, dims=2) for i in range(frames)]

    def run():
        with tempfile.TemporaryDirectory() as d:
            w = VideoWriter(Path(d) / "bench.mp4", fps=30).open()
            for i, f in enumerate(shifts):
                w.write(i, f)
            w.close()

    return 1e3 * timing.time_call(run, repeats, warmup=0).wall / frames


def measure_end_to_end(model, width: int, height: int, frames: int) -> dict:
    """One render of `frames` target poses between two views into an MP4: frames/s, all stages."""
    views_needed = model.num_views or 2
    cams = rig(width, height, views_needed)
    imgs = rig_images(width, height, views_needed)
    views = [View(name=f"v{i}", image_path=Path(f"v{i}.png"), camera=c, _image=imgs[i]) for i, c in enumerate(cams)]
    c0 = cams[0]
    targets = [c0.with_pose(c0.R, torch.tensor([-0.1 * (views_needed - 1) * k / max(frames - 1, 1), 0.0, 0.0],
                                              dtype=torch.float64)) for k in range(frames)]
    with tempfile.TemporaryDirectory() as d:
        w = VideoWriter(Path(d) / "e2e.mp4", fps=30).open()
        t0 = time.perf_counter()
        render_views(views, targets, model, scene_range=(1.0, 100.0), on_frame=lambda i, rgb, m: w.write(i, rgb))
        w.close()
        s = time.perf_counter() - t0
    return {"frames": frames, "seconds": s, "frames_per_second": frames / s}


def forward_figures(name: str, width: int, height: int, batches: list[int], repeats: int, precision: str,
                    device: str, peaks: dict[str, float], log: Callable[[str], None]) -> tuple[dict, dict | None]:
    """The forward row of one model at one size (ms at each batch, GFLOP/s and share of the peak
    of its precision), and its mixed-scale row (None for models without that mode)."""
    model = get_model(name, allow_untrained=True, precision=precision, device=device)
    prec = model.precision  # what it runs in (auto resolved)
    flops = variant_flops(name, width, height)
    per_batch = {b: measure_forward(model, width, height, b, repeats) for b in batches}
    best_b = min(per_batch, key=per_batch.get)
    row = {"model": name, "width": width, "height": height, "precision": prec, "planes": int(model.num_planes),
           "ms_batch1": per_batch.get(1), "best_batch": best_b, "ms_best": per_batch[best_b],
           "ms_by_batch": {str(k): v for k, v in per_batch.items()}, "gflop_per_frame": None,
           "gflops": None, "peak_fraction": None}
    if flops is not None:
        row["gflop_per_frame"] = flops / 1e9
        row["gflops"] = flops / 1e9 / (per_batch[best_b] / 1e3)
        row["peak_fraction"] = row["gflops"] / (peaks.get(prec) or peaks["fp32"])
    if not model.supports_mixed_scale:
        return row, None
    log(f"mixed scale {name} {width}x{height}")
    mixed = get_model(name, allow_untrained=True, precision=precision, device=device, mixed_scale=True)
    ms = measure_forward(mixed, width, height, 1, repeats)
    return row, {"model": name, "width": width, "height": height, "ms_full": per_batch[1], "ms_mixed": ms,
                 "speedup": per_batch[1] / ms}


def run_speed(resolutions: list[tuple[int, int]], variants: list[str], planes: list[int], batches: list[int],
              repeats: int, frames: int, e2e: list[str], precision: str, device: str, log: Callable[[str], None],
              matmul_size: int = 2048) -> dict:
    """Every speed figure as plain data. Batch 1 is always timed."""
    out = {"torch": torch.__version__, "threads": torch.get_num_threads(), "cpu": cpu_name(), "repeats": repeats,
           "classic_kernels": kernels.STATUS,
           "matmul_size": matmul_size, "peak_gflops": {}, "psv": [], "forward": [], "mixed_scale": [], "video": [],
           "end_to_end": []}
    batches = sorted(set(batches) | {1})
    for dt in ("fp32", "bf16"):
        log(f"matmul peak {dt}")
        out["peak_gflops"][dt] = timing.matmul_peak(timing.DTYPES[dt], (matmul_size,), repeats).wall
    for (w, h) in resolutions:
        for d in planes:
            log(f"PSV {w}x{h} D={d}")
            out["psv"].append({"width": w, "height": h, "planes": d, "views": 2,
                               "ms_per_frame": measure_psv(w, h, d, 2, repeats)})
        for name in variants:
            log(f"forward {name} {w}x{h}")
            row, mixed = forward_figures(name, w, h, batches, repeats, precision, device, out["peak_gflops"], log)
            out["forward"].append(row)
            if mixed is not None:
                out["mixed_scale"].append(mixed)
        log(f"video {w}x{h}")
        out["video"].append({"width": w, "height": h, "frames": frames,
                             "ms_per_frame": measure_video(w, h, frames, max(1, min(repeats, 3)))})
        for name in e2e:
            log(f"end to end {name} {w}x{h}")
            model = get_model(name, allow_untrained=True, precision=precision, device=device)
            out["end_to_end"].append({"model": name, "width": w, "height": h,
                                      **measure_end_to_end(model, w, h, frames)})
    return out


def cpu_name() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
