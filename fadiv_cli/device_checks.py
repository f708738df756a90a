"""Checks of the accelerator paths against their CPU references (benchmarks/gpu_run.sh runs them on
CUDA; tests/test_cuda.py runs each on the device at hand, or skips it with its reason).

Each check is `check(device) -> dict` of the figures it measured; it raises `CheckFailed` when a
figure is outside its bound and `CheckSkipped(reason)` when the device cannot run it. Inputs are
seeded, small, and the networks untrained (random weights, batch-norm statistics as built).

| check | compares | bound |
|---|---|---|
| `gating_layouts` | fp32 forward of the grouped and the packed gating layout (TF32 off) | max abs 1e-4 |
| `fp16_inference` | fp16 autocast against fp32 (TF32 off), plain and mixed scale, both layouts (CUDA only) | max 5e-3, mean 5e-4 |
| `amp_train_step` | one `Trainer.step` in fp16 AMP with `GradScaler` against fp32 (CUDA only) | gradient cosine >= 0.98 |
| `plane_sweep` | the torch `grid_sample` sweep on the device against the cv2 one on the CPU | max abs 1e-4, masks 99.9 % equal |
| `classic` | `classic` rendering on the device (torch sweep + forward) against the CPU's fused path | mean abs 1e-3, 99.9th pct 2e-2 |
| `loader_workers` | batches of forked data-loader workers (after CUDA is initialised) against in-process ones | equal |

The tolerances of fp16 are those of tests/test_cuda.py (fp16 autocast: 11-bit mantissa; the network
run entirely in float16 on a CPU differs from fp32 by at most 3.5e-4, mean 1e-4).
"""

from __future__ import annotations

import contextlib
import copy
import math
import tempfile
import time
from pathlib import Path
from typing import Callable

import torch


class CheckSkipped(Exception):
    """The device cannot run this check; the message says why."""


class CheckFailed(AssertionError):
    """A measured figure is outside its bound."""


def _require(ok: bool, what: str, figures: dict) -> None:
    if not ok:
        raise CheckFailed(f"{what}: {figures}")


@contextlib.contextmanager
def tf32(enabled: bool):
    """TF32 for float32 convolutions and matrix products on CUDA on (`enabled`) or off, restored after."""
    conv = torch.backends.cudnn
    mat = torch.backends.cuda.matmul
    old = (conv.allow_tf32, mat.allow_tf32)
    conv.allow_tf32 = mat.allow_tf32 = bool(enabled)
    try:
        yield
    finally:
        conv.allow_tf32, mat.allow_tf32 = old


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _net(name: str, seed: int = 0):
    from fadiv_cli.models.registry import get_variant

    torch.manual_seed(seed)
    return get_variant(name).build().eval()


def _psv(net, width: int, height: int, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    V, D = net.num_views, net.num_planes
    valid = (torch.rand(1, V, D, 1, height, width, generator=g) > 0.1).float()
    volume = torch.rand(1, V, D, 3, height, width, generator=g) * valid
    return volume, valid


def _diff(a: torch.Tensor, b: torch.Tensor) -> tuple[float, float]:
    d = (a.float().cpu() - b.float().cpu()).abs()
    return float(d.max()), float(d.mean())


def _forward(net, precision: str, device, layout: str, volume, valid, mixed: bool = False) -> dict:
    from fadiv_cli.models.inference import prepare

    net = copy.deepcopy(net)
    if mixed:
        net.mixed_scale = True
    model = prepare(net, precision=precision, device=device, gating_layout=layout)
    out = model(volume, valid)
    return {k: v.cpu() for k, v in out.items() if torch.is_tensor(v)}


def gating_layouts(device, names: tuple[str, ...] | None = None, size=(160, 96)) -> dict:
    """fp32 outputs of the grouped and the packed gating layout agree on `device` (fadiv-19 and
    fadiv-13-nosm on CUDA; on the CPU the tiny variants, whose gating has the same layouts)."""
    device = torch.device(device)
    names = names or (("fadiv-19", "fadiv-13-nosm") if device.type == "cuda" else
                      ("fadiv-test-tiny", "fadiv-test-tiny-nosm"))
    figures = {}
    with tf32(False):
        for name in names:
            net = _net(name)
            volume, valid = _psv(net, *size)
            a = _forward(net, "fp32", device, "grouped", volume, valid)
            b = _forward(net, "fp32", device, "packed", volume, valid)
            figures[name] = {k: _diff(a[k], b[k])[0] for k in a if k in b}
    worst = max(v for f in figures.values() for v in f.values())
    _require(worst <= 1e-4, "grouped and packed gating differ", figures)
    return {"max_abs": figures, "bound": 1e-4}


def fp16_inference(device, names=("fadiv-19", "fadiv-19-nosm", "fadiv-19-3view"), size=(160, 96)) -> dict:
    """fp16 autocast inference against fp32 (TF32 off) on CUDA, plain and in mixed scale, both layouts."""
    from fadiv_cli.models.device_defaults import GATING_LAYOUTS

    device = torch.device(device)
    if device.type != "cuda":
        raise CheckSkipped("fp16 inference is CUDA-only (`--precision fp16` is refused on CPU; bf16 is "
                           "checked there by tests/test_models.py)")
    figures = {}
    with tf32(False):
        for name in names:
            net = _net(name)
            volume, valid = _psv(net, *size)
            for mixed in ([False, True] if net.has_masks else [False]):
                for layout in GATING_LAYOUTS:
                    ref = _forward(net, "fp32", device, layout, volume, valid, mixed)
                    got = _forward(net, "fp16", device, layout, volume, valid, mixed)
                    for key in ("rgb", "masks"):
                        if key in ref:
                            _require(bool(torch.isfinite(got[key]).all()), f"{name} fp16 {key} not finite", {})
                            figures[f"{name}{' mixed' if mixed else ''} {layout} {key}"] = _diff(got[key], ref[key])
    bad = {k: v for k, v in figures.items() if v[0] > 5e-3 or v[1] > 5e-4}
    _require(not bad, "fp16 differs from fp32", bad)
    return {"max_mean_abs": figures, "bound": [5e-3, 5e-4]}


def _trainer(precision: str, device, out: Path, name: str, size: tuple[int, int], batch: int):
    from fadiv_cli.train import Trainer, TrainConfig

    config = TrainConfig(variant=name, width=size[0], height=size[1], batch_size=batch, iterations=1,
                         val_scenes=0, precision=precision, device=device.type, seed=0, log_every=1)
    return Trainer(config, out)


def amp_train_step(device, name: str | None = None, size: tuple[int, int] | None = None, batch: int = 2,
                   precision: str | None = None) -> dict:
    """One `Trainer.step` in fp16 AMP with the GradScaler against the same step in fp32: finite
    loss, unscaled gradients pointing the same way (cosine over all weights), every weight finite
    after the step. `precision` another than fp16 (e.g. fp32 on a CPU, to exercise the check
    itself) compares that one instead."""
    device = torch.device(device)
    if precision is None:
        if device.type != "cuda":
            raise CheckSkipped("fp16 AMP with GradScaler is CUDA-only (training refuses fp16 on CPU; bf16 autocast "
                               "training runs in tests/test_train.py)")
        precision = "fp16"
    name = name or ("fadiv-19" if device.type == "cuda" else "fadiv-test-tiny")
    size = size or ((256, 144) if device.type == "cuda" else (48, 32))
    other = precision if precision != "fp32" else "fp32 second run"  # fp32: two fresh runs must agree
    bound = 0.98  # fp16 keeps 11 mantissa bits (bf16 8: 0.78-0.86 measured on a CPU for the tiny net)
    grads, losses, scale, skipped = {}, {}, None, {}
    with tempfile.TemporaryDirectory() as d, tf32(False):
        batch_data = None
        for key, prec in (("fp32", "fp32"), (other, precision)):
            tr = _trainer(prec, device, Path(d) / key.replace(" ", "_"), name, size, batch)
            if batch_data is None:
                batch_data = next(iter(tr.batches()))
            _require((tr.scaler is not None) == (prec == "fp16"), f"{prec}: grad scaler present", {})
            for tries in range(1, 9):  # the scaler skips a step whose scaled gradients overflow, halving its scale
                before = tr.scaler.get_scale() if tr.scaler is not None else None
                loss, _ = tr.step(batch_data)  # a skipped step leaves the weights as they were: the same step again
                if tr.scaler is None or tr.scaler.get_scale() >= before:
                    break
            skipped[key] = tries - 1
            losses[key] = float(loss.detach())
            grads[key] = torch.cat([p.grad.float().flatten().cpu() for p in tr.model.parameters()
                                     if p.grad is not None])
            _require(all(bool(torch.isfinite(p).all()) for p in tr.model.parameters()), f"{prec}: weights finite", {})
            if tr.scaler is not None:
                scale = float(tr.scaler.get_scale())
    a, b = grads["fp32"], grads[other]
    cos = float(torch.dot(a, b) / (a.norm() * b.norm()).clamp_min(1e-30))
    figures = {"precision": precision, "variant": name, "loss": losses, "grad_cosine": round(cos, 6),
               "grad_norm": {"fp32": float(a.norm()), other: float(b.norm())}, "grad_scale": scale,
               "overflow_steps_skipped": skipped}
    _require(all(math.isfinite(v) for v in losses.values()), "loss not finite", figures)
    _require(bool(torch.isfinite(b).all()), "the scaler never found a scale without overflow", figures)
    _require(abs(losses["fp32"] - losses[other]) <= 0.02 * abs(losses["fp32"]) + 1e-3, "losses differ", figures)
    figures["bound"] = bound
    _require(cos >= bound, "AMP gradients differ from fp32", figures)
    return figures


def _rig(width: int, height: int, views: int):
    from fadiv_cli.geometry import Camera
    from fadiv_cli.speed import rig, rig_images

    cams = rig(width, height, views)
    c = cams[0]
    angle = 0.03  # the target turned a little and moved forward: a warp that is not a pure shift
    R = torch.tensor([[math.cos(angle), 0, math.sin(angle)], [0, 1, 0], [-math.sin(angle), 0, math.cos(angle)]],
                     dtype=torch.float64)
    target = Camera.from_lists(c.K.tolist(), R.tolist(), [-0.05, 0.01, -0.1], width, height)
    return rig_images(width, height, views), cams, target


def plane_sweep(device, size=(160, 96), planes: int = 24) -> dict:
    """The torch plane sweep on `device` against the cv2 sweep on the CPU (the CPU default)."""
    from fadiv_cli.psv import plane_depths, plane_sweep as sweep

    device = torch.device(device)
    images, cams, target = _rig(*size, 2)
    depths = plane_depths(1.0, 100.0, planes)
    ref = sweep(images, cams, [target], depths, backend="cv2")
    got = sweep(images.to(device), cams, [target], depths, backend="torch")
    _require(got.volume.device.type == device.type, "sweep left the device", {})
    both = (ref.valid > 0.5) & (got.valid.cpu() > 0.5)
    mask_agree = float(((ref.valid > 0.5) == (got.valid.cpu() > 0.5)).float().mean())
    d = (ref.volume - got.volume.float().cpu()).abs() * both
    figures = {"max_abs_where_both_valid": float(d.max()), "mean_abs": float(d.mean()),
               "valid_agreement": mask_agree, "valid_share": float(ref.valid.mean())}
    _require(figures["max_abs_where_both_valid"] <= 1e-4 and mask_agree >= 0.999, "plane sweeps differ", figures)
    return figures


def classic(device, size=(160, 96), planes: int = 24) -> dict:
    """`classic` on `device` (torch sweep there, then its forward) against the CPU's fused render;
    on the CPU itself, its forward on the torch sweep against the fused render (the same path
    minus the device)."""
    from fadiv_cli.models import get_model
    from fadiv_cli.psv import plane_depths, plane_sweep as sweep

    device = torch.device(device)
    images, cams, target = _rig(*size, 2)
    depths = plane_depths(1.0, 100.0, planes)
    cpu = get_model("classic", device="cpu")
    ref = cpu.render(images, cams, [target], depths)
    if device.type == "cpu":
        psv = sweep(images, cams, [target], depths, backend="torch")
        got = cpu(psv.volume, psv.valid)
    else:
        got = get_model("classic", device=str(device)).render(images.to(device), cams, [target], depths)
    d = (ref["rgb"] - got["rgb"].float().cpu()).abs().flatten()
    figures = {"mean_abs": float(d.mean()), "p999_abs": float(torch.quantile(d, 0.999)), "max_abs": float(d.max())}
    _require(figures["mean_abs"] <= 1e-3 and figures["p999_abs"] <= 2e-2, "classic differs from the CPU path",
             figures)
    return figures


def loader_workers(device, workers: int = 2, steps: int = 2) -> dict:
    """Data-loader workers forked after CUDA is initialised (as `fadiv train --workers N` does on a
    GPU) give the batches the training process would build itself."""
    from fadiv_cli.train import SampleSource, StepBatches, TrainConfig

    device = torch.device(device)
    if device.type == "cuda":
        torch.zeros(1, device=device)  # CUDA initialised before the fork
    config = TrainConfig(variant="fadiv-test-tiny", width=64, height=48, batch_size=2, iterations=steps, seed=3)
    source = SampleSource(config, 2)
    data = StepBatches(source, 0, steps, 4, (1.0, 100.0))
    t = time.perf_counter()
    loader = torch.utils.data.DataLoader(data, batch_size=None, num_workers=workers, prefetch_factor=2)
    forked = [b.to(device) for b in loader]
    seconds = time.perf_counter() - t
    local = list(StepBatches(source, 0, steps, 4, (1.0, 100.0)))
    same = len(forked) == len(local) and all(
        torch.equal(a.volume.cpu(), b.volume) and torch.equal(a.target.cpu(), b.target) for a, b in zip(forked, local))
    figures = {"batches": len(forked), "workers": workers, "seconds": round(seconds, 2),
               "start_method": torch.multiprocessing.get_start_method()}
    _require(same, "worker batches differ from in-process ones", figures)
    return figures


CHECKS: dict[str, Callable[..., dict]] = {
    "gating_layouts": gating_layouts,
    "fp16_inference": fp16_inference,
    "amp_train_step": amp_train_step,
    "plane_sweep": plane_sweep,
    "classic": classic,
    "loader_workers": loader_workers,
}


def run_check(name: str, device) -> dict:
    """{"status": "pass" | "fail" | "skip" | "error", "seconds", "figures" or "reason"} of one check."""
    t = time.perf_counter()
    try:
        figures = CHECKS[name](device)
        res = {"status": "pass", "figures": figures}
    except CheckSkipped as e:
        res = {"status": "skip", "reason": str(e)}
    except CheckFailed as e:
        res = {"status": "fail", "reason": str(e)[:2000]}
    except Exception as e:  # a broken path is a result too: the run goes on to the next check
        res = {"status": "error", "reason": f"{type(e).__name__}: {e}"[:2000]}
    res["seconds"] = round(time.perf_counter() - t, 2)
    return res
