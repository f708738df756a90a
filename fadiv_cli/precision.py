"""Inference precision and memory layout: how a network runs for rendering.

`InferenceModel` wraps a network for rendering: eval mode, `torch.inference_mode`, channels-last
weights and activations, and the chosen precision:
- fp32: plain float32.
- bf16: weights and activations in bfloat16 (CPU with native bf16 matrix units: AVX512-BF16 /
  AMX), softmax of the soft masks in float32. The weights are converted once rather than cast by
  autocast at every call (measured faster on CPU: no per-call weight casts).
- fp16: float16 autocast, on CUDA only.
- auto: fp16 on CUDA; on CPU bf16 if a one-off measurement (a 1024^3 matmul, ~0.1 s, once per
  process) shows bf16 at least 1.5x faster than fp32, else fp32.
Outputs always come back as float32 (rgb and masks), on the CPU side of the caller's device.

torch.compile is opt-in (`compile=True`): it changes nothing numerically, costs a compile per
input size (tens of seconds on CPU), and pays only over long trajectories; see
benchmarks/bench_models.py for the figures.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import torch
from torch import nn

from fadiv_cli.errors import BadOptionError

PRECISIONS = ("auto", "fp32", "bf16", "fp16")
_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def _time_matmul(dtype: torch.dtype, n: int = 1024, reps: int = 3) -> float:
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    a @ b  # warm-up (oneDNN kernel selection)
    best = float("inf")
    for _ in range(reps):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return best


@functools.lru_cache(maxsize=1)
def cpu_bf16_speedup() -> float:
    """fp32 time / bf16 time of a 1024^3 matmul on this CPU (measured once per process); 0 when
    the CPU has no bf16 support in oneDNN."""
    supported = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    if not torch.backends.mkldnn.is_available() or (supported is not None and not supported()):
        return 0.0
    with torch.inference_mode():
        return _time_matmul(torch.float32) / _time_matmul(torch.bfloat16)


def resolve_precision(precision: str, device: str | torch.device) -> str:
    """Turn "auto" into fp32 / bf16 / fp16 for `device`; refuse combinations that cannot work."""
    if precision not in PRECISIONS:
        raise BadOptionError(f"unknown precision {precision!r}: use one of {', '.join(PRECISIONS)}")
    kind = torch.device(device).type
    if precision == "auto":
        if kind == "cuda":
            return "fp16"
        if kind == "cpu":
            return "bf16" if cpu_bf16_speedup() >= 1.5 else "fp32"
        return "fp32"
    if precision == "fp16" and kind != "cuda":
        raise BadOptionError("--precision fp16 needs a CUDA device (--device cuda); on CPU use bf16 or fp32")
    if precision == "bf16" and kind == "cpu" and cpu_bf16_speedup() == 0.0:
        raise BadOptionError("this CPU has no bfloat16 support: use --precision fp32")
    return precision


@dataclass(frozen=True)
class PrecisionPlan:
    """How to run: precision name, compute dtype, device, channels-last, compile."""

    precision: str
    device: torch.device
    channels_last: bool = True
    compile: bool = False
    fuse: bool = True

    @property
    def dtype(self) -> torch.dtype:
        return _DTYPES[self.precision]

    @property
    def cast_weights(self) -> bool:
        """bf16 on CPU: convert weights once; fp16 on CUDA uses autocast (BN and softmax stay fp32)."""
        return self.precision == "bf16"

    @property
    def autocast(self) -> bool:
        return self.precision == "fp16"


class InferenceModel(nn.Module):
    """A network prepared for rendering (see the module doc). Attribute reads that the wrapper
    does not define go to the wrapped network (`name`, `num_planes`, `has_masks`, ...)."""

    def __init__(self, net: nn.Module, plan: PrecisionPlan):
        super().__init__()
        net = net.eval()
        if plan.fuse:
            from fadiv_cli.models.blocks import fuse_for_inference

            fuse_for_inference(net)
        net = net.to(plan.device)
        if plan.cast_weights:
            net = net.to(plan.dtype)
        if plan.channels_last:
            net = net.to(memory_format=torch.channels_last)
        self.net = net
        self.plan = plan
        self._forward = torch.compile(net, dynamic=False) if plan.compile else net
        super().train(False)

    def __getattr__(self, name: str):
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(super().__getattr__("net"), name)

    @property
    def mixed_scale(self) -> bool:
        return bool(getattr(self.net, "mixed_scale", False))

    @mixed_scale.setter
    def mixed_scale(self, value: bool) -> None:
        self.net.mixed_scale = value

    def train(self, mode: bool = True):
        if mode:
            raise RuntimeError("InferenceModel is for inference; train the wrapped .net instead")
        return super().train(False)

    def forward(self, volume: torch.Tensor, valid: torch.Tensor | None = None, **kwargs) -> dict:
        """Same contract as the wrapped network; rgb and masks returned as float32 on the device."""
        plan = self.plan
        volume = volume.to(plan.device, non_blocking=True)
        if valid is not None:
            valid = valid.to(plan.device, non_blocking=True)
        if plan.cast_weights:
            volume = volume.to(plan.dtype)
        with torch.inference_mode(), torch.autocast(plan.device.type, dtype=plan.dtype, enabled=plan.autocast):
            out = self._forward(volume, valid, **kwargs)
        return {k: (v.float() if torch.is_tensor(v) else v) for k, v in out.items()}


def prepare(
    net: nn.Module,
    precision: str = "auto",
    device: str | torch.device = "cpu",
    channels_last: bool = True,
    compile: bool = False,
) -> InferenceModel:
    """Wrap `net` for inference with the resolved precision on `device`."""
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise BadOptionError("--device cuda asked, but this torch build sees no CUDA device: use --device cpu")
    plan = PrecisionPlan(resolve_precision(precision, dev), dev, channels_last, compile)
    return InferenceModel(net, plan)
