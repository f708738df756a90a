"""The inference wrapper: how a network runs for rendering (precision, memory layout, fusion).

`InferenceModel` wraps a network for rendering: eval mode, `torch.inference_mode`, fused
kernels (BN folded, conv + activation in one oneDNN call: `fadiv_cli.models.blocks`),
channels-last weights and activations, and the chosen precision:
- fp32: plain float32.
- bf16: bfloat16 on CPUs with native bf16 units (AVX512-BF16 / AMX). Networks that declare
  `supports_bf16_weights` (the FaDIV-Syn net: it casts its own input and keeps the soft-mask
  sigmoid in float32) get their weights converted once; others run under bf16 autocast.
- fp16: float16 autocast, on CUDA only.
- auto: fp16 on CUDA; on CPU bf16 if a one-off measurement (a 1024^3 matmul, ~0.1 s, once per
  process) shows bf16 at least 1.5x faster than fp32, else fp32.
Outputs always come back as float32 (rgb and masks) on the model's device.

torch.compile is opt-in (`compile=True`; the manual fusion is then left to inductor, with
`freezing`). Measured on this 2-core CPU for fadiv-19 at 512x288 bf16 it took ~90 s to compile
per input size and ran no faster than the fused eager path, so it is off by default.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import torch
from torch import nn

from fadiv_cli.errors import BadOptionError
from fadiv_cli.models.renderer import PlaneSweepRenderer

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
    gating_layout: str = "packed"  # "packed" | "grouped" (fadiv_cli.models.device_defaults)

    @property
    def dtype(self) -> torch.dtype:
        return _DTYPES[self.precision]


class InferenceModel(PlaneSweepRenderer):
    """A network prepared for rendering (see the module doc): a renderer whose facts are those of
    the wrapped network `net` (`fadiv_cli.models.renderer`)."""

    def __init__(self, net: nn.Module, plan: PrecisionPlan):
        super().__init__()
        net = net.eval()
        if plan.fuse and not plan.compile:  # inductor does its own fusion on the plain graph
            from fadiv_cli.models.blocks import fuse_for_inference

            fuse_for_inference(net, gating_layout=plan.gating_layout)
        net = net.to(plan.device)
        # bf16: convert the weights once when the network supports it (the FaDIV-Syn net casts
        # its own input and keeps the mask softmax in float32); other networks get autocast
        self.cast_weights = plan.precision == "bf16" and net.supports_bf16_weights
        self.use_autocast = plan.precision == "fp16" or (plan.precision == "bf16" and not self.cast_weights)
        if self.cast_weights:
            net = net.to(plan.dtype)
        if plan.channels_last:
            net = net.to(memory_format=torch.channels_last)
        self.net = net
        self.plan = plan
        if plan.compile:
            import torch._inductor.config as inductor_config

            inductor_config.freezing = True  # constant-fold weights: conv + BN folding, prepacking
            self._forward = torch.compile(net, dynamic=False)
        else:
            self._forward = net
        super().train(False)

    name = property(lambda self: self.net.name)
    num_views = property(lambda self: self.net.num_views)
    num_planes = property(lambda self: self.net.num_planes)
    depth_range = property(lambda self: self.net.depth_range)
    has_masks = property(lambda self: self.net.has_masks)
    has_depth = property(lambda self: self.net.has_depth)
    places_planes = property(lambda self: self.net.places_planes)
    supports_mixed_scale = property(lambda self: self.net.supports_mixed_scale)
    batchable = property(lambda self: self.net.batchable)
    config = property(lambda self: self.net.config)

    def frame_bytes(self, width: int, height: int, num_views: int) -> int:
        return self.net.frame_bytes(width, height, num_views)

    @property
    def precision(self) -> str:
        """The precision it runs in: fp32, bf16 or fp16."""
        return self.plan.precision

    @property
    def mixed_scale(self) -> bool:
        return self.net.mixed_scale

    @mixed_scale.setter
    def mixed_scale(self, value: bool) -> None:
        self.net.mixed_scale = value

    def place_planes(self, images, sources, targets, depths):
        """The wrapped net's plane placement (for a net that `places_planes`)."""
        return self.net.place_planes(images, sources, targets, depths)

    def render(self, images, sources, targets, depths, placement=None) -> dict:
        """PSV and forward; with the `placement` of a net that places its planes, the per-pixel
        plane bounds it gives."""
        from fadiv_cli.psv import plane_sweep

        rng = None
        if placement is not None:
            placement.check(depths)
            rng = placement.bounds(targets)
        if rng is None:
            return super().render(images, sources, targets, depths)
        psv = plane_sweep(images, sources, targets, depths)
        return self(psv.volume, psv.valid, plane_range=rng.to(self.plan.device))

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
        with torch.inference_mode(), torch.autocast(plan.device.type, dtype=plan.dtype, enabled=self.use_autocast):
            out = self._forward(volume, valid, **kwargs)
        return {k: (v.float() if torch.is_tensor(v) else v) for k, v in out.items()}


def prepare(
    net: nn.Module,
    precision: str = "auto",
    device: str | torch.device = "cpu",
    channels_last: bool = True,
    compile: bool = False,
    gating_layout: str | None = None,
) -> InferenceModel:
    """Wrap `net` for inference with the resolved precision on `device`; `gating_layout` None: the
    device type's default (`fadiv_cli.models.device_defaults`)."""
    from fadiv_cli.models.device_defaults import device_default

    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise BadOptionError("--device cuda asked, but this torch build sees no CUDA device: use --device cpu")
    layout = gating_layout or device_default("gating_layout", dev)
    plan = PrecisionPlan(resolve_precision(precision, dev), dev, channels_last, compile, gating_layout=layout)
    return InferenceModel(net, plan)
