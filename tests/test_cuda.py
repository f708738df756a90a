"""CUDA paths (marked `cuda`; benchmarks/gpu_run.sh runs them). The checks of
`fadiv_cli.device_checks` run on the device at hand (CUDA, else the CPU, or skipped with the
reason the check gives); the rest needs a CUDA device:
fp16 and bf16 as `fadiv render --device cuda` runs them, against fp32 on the same device, for every
registered variant, in mixed scale, masks included; and CUDA fp32 against the CPU.

Tolerances, on images and masks in [0, 1] (random weights loaded through a checkpoint, as
`--checkpoint` does; random PSVs at 160x96):
- fp16 (autocast; 11-bit mantissa): max abs diff <= 5e-3, mean abs diff <= 5e-4 (the network run
  entirely in float16 on a CPU differs from fp32 by at most 3.5e-4, mean 1e-4, on these inputs).
- bf16 (bf16 weights; 8-bit mantissa): max abs diff <= 3e-2 (as the CPU bf16 test), mean <= 4e-3.
- CUDA fp32 vs CPU fp32: max abs diff <= 1e-3 (TF32 convolutions are switched off for it).
"""

from __future__ import annotations

import pytest
import torch

from fadiv_cli import device_checks
from fadiv_cli.device_checks import CHECKS, amp_train_step, run_check
from fadiv_cli.models.registry import list_variants

pytestmark = [pytest.mark.cuda]
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
DEVICE = "cuda" if torch.cuda.is_available() else "cpu"

VARIANTS = [s.name for s in list_variants()]
MIXED = [s.name for s in list_variants() if s.soft_masks and getattr(s.config, "architecture", "") == "fadiv"]
TOL = {"fp16": (5e-3, 5e-4), "bf16": (3e-2, 4e-3)}
H, W = 96, 160


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """variant -> a checkpoint of it with random weights (one set of weights for every precision)."""
    from fadiv_cli.checkpoint import save_checkpoint
    from fadiv_cli.models.registry import get_variant

    folder, made = tmp_path_factory.mktemp("ckpt"), {}

    def get(name):
        if name not in made:
            torch.manual_seed(0)
            spec = get_variant(name)
            made[name] = save_checkpoint(folder / f"{name}.safetensors", spec.build(), name, config=spec.config)
        return made[name]

    return get


def _model(ckpt, precision, device="cuda", mixed_scale=False):
    from fadiv_cli.models import get_model

    return get_model(None, checkpoint=ckpt, precision=precision, device=device, mixed_scale=mixed_scale)


def _inputs(model, device="cuda"):
    g = torch.Generator().manual_seed(1)
    V, D = model.num_views, model.num_planes
    volume = torch.rand(1, V, D, 3, H, W, generator=g)
    valid = (torch.rand(1, V, D, 1, H, W, generator=g) > 0.1).float()
    return (volume * valid).to(device), valid.to(device)


def _compare(got, ref, max_tol, mean_tol, what):
    for key in ("rgb", "masks"):
        a, b = got.get(key), ref.get(key)
        assert (a is None) == (b is None), (what, key)
        if a is None:
            continue
        assert a.dtype == torch.float32 and a.shape == b.shape
        d = (a - b).abs()
        assert torch.isfinite(a).all(), (what, key)
        assert float(d.max()) <= max_tol and float(d.mean()) <= mean_tol, (what, key, float(d.max()), float(d.mean()))


@needs_cuda
@pytest.mark.parametrize("precision", ["fp16", "bf16"])
@pytest.mark.parametrize("name", VARIANTS)
def test_reduced_precision_matches_fp32(checkpoints, name, precision):
    ref_model = _model(checkpoints(name), "fp32")
    volume, valid = _inputs(ref_model)
    with torch.inference_mode():
        ref = ref_model(volume, valid)
        got = _model(checkpoints(name), precision)(volume, valid)
    assert float(ref["rgb"].std()) > 1e-3  # a non-constant image is compared
    _compare(got, ref, *TOL[precision], f"{name} {precision}")


@needs_cuda
@pytest.mark.parametrize("name", MIXED)
def test_mixed_scale_fp16_matches_fp32(checkpoints, name):
    ref_model = _model(checkpoints(name), "fp32", mixed_scale=True)
    volume, valid = _inputs(ref_model)
    with torch.inference_mode():
        ref = ref_model(volume, valid)
        got = _model(checkpoints(name), "fp16", mixed_scale=True)(volume, valid)
    assert ref["masks"] is not None and ref["masks"].shape == (1, ref_model.num_planes, H, W)
    _compare(got, ref, *TOL["fp16"], f"{name} mixed fp16")


@needs_cuda
@pytest.mark.parametrize("name", ["fadiv-test-tiny", "fadiv-19", "fadiv-13-nosm"])
def test_cuda_fp32_matches_cpu(checkpoints, name):
    tf32 = torch.backends.cudnn.allow_tf32
    torch.backends.cudnn.allow_tf32 = False
    try:
        cpu = _model(checkpoints(name), "fp32", device="cpu")
        volume, valid = _inputs(cpu, device="cpu")
        with torch.inference_mode():
            ref = cpu(volume, valid)
            got = _model(checkpoints(name), "fp32")(volume.cuda(), valid.cuda())
    finally:
        torch.backends.cudnn.allow_tf32 = tf32
    _compare({k: v.cpu() if v is not None else None for k, v in got.items()}, ref, 1e-3, 1e-4, f"{name} cuda fp32")


@pytest.mark.parametrize("check", list(CHECKS))
def test_device_check(check):
    """Each check of fadiv_cli.device_checks on CUDA when there is one, else on the CPU."""
    res = run_check(check, DEVICE)
    if res["status"] == "skip":
        pytest.skip(res["reason"])
    assert res["status"] == "pass", res
    assert res["figures"]


def test_amp_check_runs_its_steps_on_the_cpu():
    """The AMP check's machinery (two fresh Trainers, one step each, gradients compared) on the CPU,
    in fp32 against fp32: the two runs must give the same loss and gradients."""
    figures = amp_train_step("cpu", precision="fp32")
    assert figures["grad_cosine"] >= 0.999999 and figures["grad_scale"] is None
    assert figures["loss"]["fp32"] == figures["loss"]["fp32 second run"] > 0


def test_a_failing_figure_is_reported_not_raised(monkeypatch):
    monkeypatch.setitem(CHECKS, "plane_sweep", lambda device: device_checks._require(False, "sweeps differ", {"x": 1}))
    res = run_check("plane_sweep", "cpu")
    assert res["status"] == "fail" and "sweeps differ" in res["reason"]
    monkeypatch.setitem(CHECKS, "plane_sweep", lambda device: 1 / 0)
    assert run_check("plane_sweep", "cpu")["status"] == "error"


@needs_cuda
def test_classic_renders_on_cuda_as_on_the_cpu():
    """`--model classic --device cuda`: the PSV built by torch on the GPU, the plan and the bounds
    as on the CPU; the frames of the CPU path within the tolerance of the torch PSV on the CPU
    (tests/test_classic.py: test_psv_path_through_torch_gives_the_cpu_render)."""
    from test_classic import _three_view_scene, two_plane_camera

    from fadiv_cli.models.classic import ClassicRenderer
    from fadiv_cli.psv import plane_depths

    inputs, imgs = _three_view_scene()
    tgt = two_plane_camera(0.35)
    model = ClassicRenderer(num_planes=24, window=11)
    placement = model.place_planes(imgs.cuda(), inputs, [tgt], plane_depths(2.5, 12.0, 24))
    assert placement.bounds([tgt]) is not None
    cpu = model.render(imgs, inputs, [tgt], placement.depths, placement)
    gpu = model.to("cuda").render(imgs.cuda(), inputs, [tgt], placement.depths.cuda(), placement)
    assert gpu["rgb"].device.type == "cuda"
    assert (gpu["rgb"].cpu() - cpu["rgb"]).abs().max() < 5e-5
    a, b = cpu["plane_index"], gpu["plane_index"].cpu()
    assert torch.equal(a.isnan(), b.isnan()) and (a - b).nan_to_num().abs().max() < 2e-3
