"""Networks: every registered variant (forward, backward, shapes), the paper's structure and
parameter counts, gating exactly as eqs. (3)-(5), padding, mixed scale, inference fusion, get_model."""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn.functional as F

from conftest import StandIn, randomise_bn
from fadiv_cli.errors import BadOptionError, CheckpointError, ModelError
from fadiv_cli.models import get_model
from fadiv_cli.models.blocks import fuse_for_inference
from fadiv_cli.models.config import ModelConfig, paper_config
from fadiv_cli.models.registry import list_variants, get_variant

ALL = [s.name for s in list_variants()]
FADIV = [s.name for s in list_variants() if s.config.architecture == "fadiv"]
# forward + backward of the full-size networks costs seconds each (oneDNN builds kernels per shape):
# fadiv-19 stands for them in the default run (with the tiny test variants), the others run with -m slow
FAST = {"fadiv-19"} | {s.name for s in list_variants() if s.test_only}
BACKWARD = [n if n in FAST or get_variant(n).config.architecture != "fadiv"
            else pytest.param(n, marks=pytest.mark.slow) for n in ALL]

# exact counts of this implementation (BN affine parameters included), and the paper's (Tab. 2)
PINNED = {
    "fadiv-32": 11_447_843,
    "fadiv-32-nosm": 16_226_851,
    "fadiv-19": 8_707_703,
    "fadiv-19-nosm": 14_265_771,
    "fadiv-17-nosm": 13_869_975,
    "fadiv-13-nosm": 13_175_583,
    "fadiv-19-3view": 8_735_633,
    "fadiv-test-tiny": 34_135,
    "fadiv-test-tiny-nosm": 34_427,
}
PAPER = {"fadiv-32": 12e6, "fadiv-32-nosm": 16e6, "fadiv-19": 9e6, "fadiv-19-nosm": 14e6, "fadiv-17-nosm": 14e6}


def count(name: str) -> int:
    with torch.device("meta"):
        net = get_variant(name).build()
    return sum(p.numel() for p in net.parameters())


def psv(spec, b=1, h=32, w=48, seed=0, views=None):
    g = torch.Generator().manual_seed(seed)
    V = views or spec.num_views
    volume = torch.rand(b, V, spec.num_planes, 3, h, w, generator=g)
    valid = (torch.rand(b, V, spec.num_planes, 1, h, w, generator=g) > 0.1).float()
    return volume * valid, valid


# ---------------------------------------------------------------------------------------------
# every registered variant


@pytest.mark.parametrize("name", ALL)
def test_variant_declares_the_interface(name):
    spec = get_variant(name)
    with torch.device("meta"):
        net = spec.build()
    assert net.name == name
    assert net.num_planes == spec.num_planes and net.num_views == spec.num_views
    assert isinstance(net.has_masks, bool)
    assert net.depth_range is None or tuple(net.depth_range) == tuple(spec.depth_range)


@pytest.mark.parametrize("name", BACKWARD)
def test_forward_backward_every_variant(name):
    torch.manual_seed(0)
    spec = get_variant(name)
    net = spec.build().train()
    volume, valid = psv(spec, b=2, h=32, w=32)
    out = net(volume, valid)
    rgb, masks = out["rgb"], out["masks"]
    assert rgb.shape == (2, 3, 32, 32)
    assert torch.isfinite(rgb).all() and rgb.min() >= 0 and rgb.max() <= 1
    if net.has_masks:
        assert masks.shape == (2, spec.num_planes, 32, 32)
        assert torch.isfinite(masks).all() and masks.min() >= 0 and masks.max() <= 1
    else:
        assert masks is None
    loss = (rgb - 0.5).square().mean() + (masks.mean() if masks is not None else 0)
    loss.backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing
    if spec.config.architecture == "fadiv":  # ours: random init reaches every parameter
        zero = [n for n, p in net.named_parameters() if not p.grad.abs().gt(0).any()]
        assert not zero, zero


@pytest.mark.parametrize("name", ALL)
def test_inference_path_odd_size(name):
    """What `fadiv render` runs: get_model (fused kernels, automatic precision), odd frame size."""
    spec = get_variant(name)
    model = get_model(name, allow_untrained=True, precision="auto")
    volume, valid = psv(spec, h=37, w=53)
    out = model(volume, valid)
    assert out["rgb"].shape == (1, 3, 37, 53) and out["rgb"].dtype == torch.float32
    assert torch.isfinite(out["rgb"]).all() and out["rgb"].min() >= 0 and out["rgb"].max() <= 1
    if model.has_masks:
        assert out["masks"].shape == (1, spec.num_planes, 37, 53) and out["masks"].dtype == torch.float32


# ---------------------------------------------------------------------------------------------
# the paper's structure and sizes


@pytest.mark.parametrize("name", list(PINNED))
def test_parameter_count_pinned(name):
    assert count(name) == PINNED[name]


@pytest.mark.parametrize("name", list(PAPER))
def test_parameter_count_within_15_percent_of_paper(name):
    assert abs(count(name) - PAPER[name]) <= 0.15 * PAPER[name], (count(name), PAPER[name])


@pytest.mark.parametrize("name", list(PAPER))
def test_parameter_count_within_5_percent_of_paper(name):
    # the NoSM up_2 cap at 256 channels (see paper_config) brings Ours-32-NoSM to 16.23M
    assert abs(count(name) - PAPER[name]) <= 0.05 * PAPER[name], (count(name), PAPER[name])


@pytest.mark.parametrize("n", [13, 17, 19, 21, 22, 32])
def test_nosm_up2_is_capped_at_256_channels(n):
    from fadiv_cli.models.config import paper_config
    from fadiv_cli.models.fadiv import FadivNet

    cfg = paper_config(n, soft_masks=False)
    assert cfg.up_widths[1] == (min(12 * n, 256), min(12 * n, 256))
    assert cfg.up_widths[2] == (6 * n, 6 * n)  # up_3 is not capped: 6 N stays below 256 for N <= 42
    with torch.device("meta"):
        net = FadivNet(cfg)
    assert net.ups[1].conv2.conv.out_channels == min(12 * n, 256)
    assert net.ups[2].conv1.conv.in_channels == min(12 * n, 256) + cfg.down_widths[0][1]


def test_nosm_has_more_parameters_than_soft_masking():
    # Sec. 3.2.4: gating every down block and wider deep layers add "approximately 33%-55%"
    for n in (19, 32):
        ratio = count(f"fadiv-{n}-nosm") / count(f"fadiv-{n}")
        assert 1.3 < ratio < 1.7, (n, ratio)


def test_fadiv19_layer_shapes_follow_the_tables():
    net = get_variant("fadiv-19").build()
    N = 19
    sm = net.soft_mask
    # Soft-Masking table: min(c N, 256), c = 2, 8, 16, 32 | 16, 8, 4, 2; input 2N gray planes
    assert [c.conv.out_channels for c in sm.down] == [38, 152, 256, 256]
    assert [c.conv.out_channels for c in sm.up] == [256, 152, 76, 38]
    assert sm.down[0].conv.in_channels == 2 * N
    assert sm.final.conv.out_channels == 2 * N and sm.final.conv.in_channels == 38 + 2 * N
    # gating: groupconv row 7N -> 7N -> 12N, grouped per plane
    w1, w23 = net.gating.w1.conv, net.gating.w23.conv.conv
    assert (w1.in_channels, w1.out_channels, w1.groups) == (7 * N, 7 * N, N)
    assert (w23.in_channels, w23.out_channels, w23.groups) == (7 * N, 12 * N, N)
    # bottleneck 6N, 3N; down 6N, 128, 256, 256 (stride 2); dilated 256
    b = net.bottleneck
    assert (b.conv1.conv.in_channels, b.conv1.conv.out_channels, b.conv2.conv.out_channels) == (6 * N, 6 * N, 3 * N)
    assert [d.conv2.conv.out_channels for d in net.downs] == [6 * N, 128, 256, 256]
    assert all(d.conv2.conv.stride == (2, 2) for d in net.downs)
    assert [m.conv.dilation for m in net.middle] == [(2, 2), (2, 2)]
    # up rows: inputs Up(prev) + skip
    assert [(u.conv1.conv.in_channels, u.conv2.conv.out_channels) for u in net.ups] == [
        (512, 128), (256, 6 * N), (12 * N, 3 * N), (6 * N, 32)]
    assert net.head.conv.kernel_size == (1, 1) and net.head.conv.out_channels == 3


def test_nosm_gates_every_down_block():
    net = get_variant("fadiv-19-nosm").build()
    N = 19
    assert not hasattr(net, "soft_mask")
    assert net.gating.w1.conv.in_channels == 6 * N  # P_1, P_2 only
    # gated convs output twice the table's G width: 6N (bottleneck), 12N, 256, 512, 1024
    outs = [net.bottleneck.conv2.conv.conv.out_channels] + [d.conv2.conv.conv.out_channels for d in net.downs]
    assert outs == [6 * N, 12 * N, 256, 512, 1024]
    assert [m.conv.out_channels for m in net.middle] == [512, 512]


def test_depth_ranges_and_views_of_the_variants():
    assert get_variant("fadiv-19").depth_range == (1.0, 100.0)
    assert get_variant("fadiv-32-nosm").depth_range == (1.0, 100.0)
    assert get_variant("fadiv-13-nosm").depth_range == (0.3, 16.0)
    assert get_variant("fadiv-17-nosm").depth_range == (0.3, 16.0)
    assert get_variant("fadiv-19-3view").num_views == 3
    assert [get_variant(n).soft_masks for n in ("fadiv-32", "fadiv-19", "fadiv-19-nosm")] == [True, True, False]


# ---------------------------------------------------------------------------------------------
# gating, soft masks, padding, mixed scale


def test_gating_is_exactly_eqs_3_to_5_per_plane():
    torch.manual_seed(1)
    spec = get_variant("fadiv-test-tiny")
    gating = spec.build().gating
    D, cin = spec.num_planes, spec.config.gate_inputs_per_plane
    f = spec.config.gate_features_per_plane
    x = torch.rand(2, D * cin, 16, 16)
    with torch.no_grad():
        got = gating(x)
        w1, w23 = gating.w1.conv, gating.w23.conv.conv
        h = w1.out_channels // D
        for j in range(D):
            xj = x[:, j * cin : (j + 1) * cin]  # [P_1^j, P_2^j, m^j]
            ggc1 = torch.relu(F.conv2d(xj, w1.weight[j * h : (j + 1) * h], w1.bias[j * h : (j + 1) * h], padding=1))
            y = F.conv2d(ggc1, w23.weight[j * 2 * f : (j + 1) * 2 * f], w23.bias[j * 2 * f : (j + 1) * 2 * f], padding=1)
            m_tilde = torch.sigmoid(y[:, f:])  # eq. (4), W_2 rows
            ggc2 = torch.relu(y[:, :f]) * m_tilde  # eq. (5), W_3 rows
            torch.testing.assert_close(got[:, j * f : (j + 1) * f], ggc2, rtol=1e-5, atol=1e-6)


def test_gating_keeps_planes_apart():
    spec = get_variant("fadiv-test-tiny")
    gating = spec.build().eval().gating
    D, cin, f = spec.num_planes, spec.config.gate_inputs_per_plane, spec.config.gate_features_per_plane
    x = torch.rand(1, D * cin, 16, 16)
    x2 = x.clone()
    x2[:, 2 * cin : 3 * cin] += 1.0  # change plane 2 only
    with torch.no_grad():
        a, b = gating(x), gating(x2)
    changed = [(a[:, j * f : (j + 1) * f] != b[:, j * f : (j + 1) * f]).any().item() for j in range(D)]
    assert changed == [j == 2 for j in range(D)]


def test_masks_are_per_plane_softmax_of_the_sm_logits():
    spec = get_variant("fadiv-test-tiny")
    net = spec.build().eval()
    volume, valid = psv(spec)
    seen = {}
    net.soft_mask.final.register_forward_hook(lambda m, i, o: seen.setdefault("logits", o))
    with torch.no_grad():
        masks = net(volume, valid)["masks"]
    logits = seen["logits"]  # (B, 2D, H, W)
    B, _, H, W = logits.shape
    expected = torch.softmax(logits.reshape(B, spec.num_planes, 2, H, W), dim=2)[:, :, 1]
    torch.testing.assert_close(masks, expected[:, :, :32, :48], rtol=1e-5, atol=1e-6)


def test_padding_is_zero_fill_and_crop():
    """An input smaller than a multiple of 16 gives the crop of the zero-extended input's output."""
    spec = get_variant("fadiv-test-tiny")
    net = spec.build().eval()
    volume, valid = psv(spec, h=32, w=48)
    volume[..., 27:, :] = 0
    volume[..., :, 41:] = 0
    with torch.no_grad():
        full = net(volume, valid)
        small = net(volume[..., :27, :41].contiguous(), valid[..., :27, :41].contiguous())
    assert small["rgb"].shape == (1, 3, 27, 41)
    torch.testing.assert_close(small["rgb"], full["rgb"][..., :27, :41], rtol=0, atol=1e-6)
    torch.testing.assert_close(small["masks"], full["masks"][..., :27, :41], rtol=0, atol=1e-6)


def test_full_hd_half_size_input_runs():
    # 960x540 is not a multiple of 16 in height (540 = 33.75 * 16)
    spec = get_variant("fadiv-test-tiny")
    net = spec.build().eval()
    volume, valid = psv(spec, h=540, w=960)
    with torch.no_grad():
        out = net(volume, valid)
    assert out["rgb"].shape == (1, 3, 540, 960) and out["masks"].shape == (1, 4, 540, 960)


@pytest.mark.parametrize("name", ["fadiv-test-tiny", "fadiv-19"])
def test_mixed_scale_runs_and_differs(name):
    spec = get_variant(name)
    net = spec.build().eval()
    volume, valid = psv(spec, h=37, w=53)
    with torch.no_grad():
        full = net(volume, valid)
        net.mixed_scale = True
        mixed = net(volume, valid)
    assert mixed["rgb"].shape == (1, 3, 37, 53) and mixed["masks"].shape == full["masks"].shape
    assert torch.isfinite(mixed["rgb"]).all()
    assert not torch.equal(mixed["masks"], full["masks"])


def test_mixed_scale_runs_the_masks_at_half_resolution():
    spec = get_variant("fadiv-test-tiny")
    net = spec.build().eval()
    sizes = []
    net.soft_mask.register_forward_hook(lambda m, i, o: sizes.append(tuple(i[0].shape[-2:])))
    volume, valid = psv(spec, h=64, w=96)
    with torch.no_grad():
        net(volume, valid, mixed_scale=True)
        net(volume, valid, mixed_scale=False)
    assert sizes == [(32, 48), (64, 96)]


def test_sm_input_is_the_plane_major_gray_psv_full_and_pooled():
    spec = get_variant("fadiv-test-tiny")
    net = spec.build().eval()
    seen = []
    net.soft_mask.register_forward_hook(lambda m, i, o: seen.append(i[0]))
    volume, valid = psv(spec, h=64, w=96)
    with torch.no_grad():
        net(volume, valid)
        net(volume, valid, mixed_scale=True)
    r, g, b = volume.unbind(3)  # (B, V, D, H, W) each
    gray = (0.299 * r + 0.587 * g + 0.114 * b).permute(0, 2, 1, 3, 4).reshape(1, -1, 64, 96)  # (B, D*V, H, W)
    torch.testing.assert_close(seen[0], gray, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(seen[1], F.avg_pool2d(gray, 2), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", ["fadiv-test-tiny", "fadiv-19"])
def test_fused_mixed_scale_matches_eager(name):
    spec = get_variant(name)
    net = randomise_bn(spec.build(), mean_spread=0.4)
    volume, valid = psv(spec, h=37, w=53)
    with torch.no_grad():
        ref = net(volume, valid, mixed_scale=True)
        got = fuse_for_inference(copy.deepcopy(net))(volume, valid, mixed_scale=True)
    torch.testing.assert_close(got["rgb"], ref["rgb"], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(got["masks"], ref["masks"], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", ["fadiv-test-tiny-nosm", "fadiv-13-nosm"])
def test_mixed_scale_refused_without_masks(name):
    with torch.device("meta"):
        net = get_variant(name).build()
    with pytest.raises(BadOptionError, match="no soft masks"):
        net.mixed_scale = True


def test_three_view_variant_takes_three_and_refuses_two():
    spec = get_variant("fadiv-19-3view")
    net = spec.build().eval()
    volume, valid = psv(spec, h=16, w=16)
    assert volume.shape[1] == 3
    with torch.no_grad():
        assert net(volume, valid)["rgb"].shape == (1, 3, 16, 16)
    volume2, valid2 = psv(spec, h=16, w=16, views=2)
    with pytest.raises(ModelError, match="takes 3 input views, got 2"):
        net(volume2, valid2)
    assert net.gating.w1.conv.in_channels == 10 * 19  # [P_1, P_2, P_3, m] per plane


def test_wrong_plane_count_and_shape_refused():
    spec = get_variant("fadiv-test-tiny")
    net = spec.build().eval()
    with pytest.raises(ModelError, match="takes a PSV of 4 planes, got 5"):
        net(torch.rand(1, 2, 5, 3, 16, 16), None)
    with pytest.raises(ModelError, match=r"\(B, V, D, 3, H, W\)"):
        net(torch.rand(2, 4, 3, 16, 16), None)


def test_batch_items_are_independent_in_eval():
    spec = get_variant("fadiv-test-tiny")
    net = randomise_bn(spec.build(), mean_spread=0.4)
    volume, valid = psv(spec, b=3)
    with torch.no_grad():
        both = net(volume, valid)["rgb"]
        one = net(volume[1:2], valid[1:2])["rgb"]
    torch.testing.assert_close(both[1:2], one, rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# inference path: fusion, precision


@pytest.mark.parametrize("name", ["fadiv-test-tiny", "fadiv-test-tiny-nosm", "fadiv-19"])
def test_fused_inference_matches_eager(name):
    spec = get_variant(name)
    net = randomise_bn(spec.build(), mean_spread=0.4)
    volume, valid = psv(spec, h=37, w=53)
    with torch.no_grad():
        ref = net(volume, valid)
        fused = fuse_for_inference(copy.deepcopy(net))
        got = fused(volume, valid)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    torch.testing.assert_close(got["rgb"], ref["rgb"], rtol=1e-4, atol=1e-5)
    if ref["masks"] is not None:
        torch.testing.assert_close(got["masks"], ref["masks"], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_get_model_precisions_close_to_eager(precision):
    from fadiv_cli.models.inference import cpu_bf16_speedup

    if precision == "bf16" and cpu_bf16_speedup() == 0.0:
        pytest.skip("CPU without bf16")
    model = get_model("fadiv-test-tiny", allow_untrained=True, precision=precision)
    ref = copy.deepcopy(model.net)  # fused copy, run in float32 for reference
    ref.float()
    spec = get_variant("fadiv-test-tiny")
    volume, valid = psv(spec)
    out = model(volume, valid)
    assert out["rgb"].dtype == torch.float32 and out["masks"].dtype == torch.float32
    with torch.no_grad():
        expected = ref(volume.contiguous(), valid)
    tol = 1e-5 if precision == "fp32" else 3e-2
    torch.testing.assert_close(out["rgb"], expected["rgb"], rtol=0, atol=tol)


def test_inference_model_refuses_training_mode():
    model = get_model("fadiv-test-tiny", allow_untrained=True, precision="fp32")
    with pytest.raises(RuntimeError, match="inference"):
        model.train()


# ---------------------------------------------------------------------------------------------
# get_model


def test_untrained_variant_needs_the_flag():
    with pytest.raises(ModelError) as e:
        get_model("fadiv-19")
    assert str(e.value) == (
        "variant fadiv-19 has no trained weights: pass --checkpoint PATH or --allow-untrained "
        "to run it with random weights"
    )


def test_allow_untrained_gives_a_wrapped_model():
    model = get_model("fadiv-test-tiny", allow_untrained=True, precision="fp32")
    assert model.name == "fadiv-test-tiny" and model.num_planes == 4 and model.has_masks
    assert model.weights_source == "untrained (random weights)"
    assert not model.training


def test_unknown_model():
    with pytest.raises(ModelError, match="unknown model 'fadiv-99'.*fadiv-19"):
        get_model("fadiv-99")


def test_no_model_at_all():
    with pytest.raises(ModelError, match="no model given"):
        get_model(None)


def test_mixed_scale_on_nosm_refused_before_loading():
    with pytest.raises(BadOptionError, match="fadiv-13-nosm has no soft masks"):
        get_model("fadiv-13-nosm", mixed_scale=True)  # no weights needed to refuse


def test_mixed_scale_on_classic_refused():
    with pytest.raises(BadOptionError, match="classic has no soft masks"):
        get_model("classic", mixed_scale=True)


def test_classic_with_checkpoint_refused(tmp_path):
    with pytest.raises(BadOptionError, match="classic renderer has no weights"):
        get_model("classic", checkpoint=tmp_path / "x.safetensors")


def test_classic_resolves_when_present():
    pytest.importorskip("fadiv_cli.models.classic")
    model = get_model("classic")
    assert model.name == "classic" and model.num_views is None and not model.has_masks


def test_bundled_plane_select_weights_load_under_both_names():
    """The bundled file stores the former name `fadiv-default`: it loads as `plane-select`."""
    from fadiv_cli.models.loading import load_checkpoint
    from fadiv_cli.models.registry import get_renderer_spec

    spec = get_renderer_spec("plane-select")
    assert load_checkpoint(spec.weights_path).variant == "fadiv-default"
    for name in ("plane-select", "fadiv-default"):
        model = get_model(name, precision="fp32")
        assert model.name == "plane-select" and model.weights_source == "bundled plane-select.safetensors"
        assert model.has_masks and not model.supports_mixed_scale
    assert get_renderer_spec("fadiv-default-tiny") is get_renderer_spec("plane-select-tiny")


def test_mixed_scale_on_plane_select_refused():
    with pytest.raises(BadOptionError, match="plane-select does not support --mixed-scale: drop it"):
        get_model("plane-select", mixed_scale=True)


def test_nearest_renderer_copies_the_closest_input(tiny_scene):
    from fadiv_cli.render import render_views
    from fadiv_cli.scenes import load_scene

    sc = load_scene(tiny_scene)
    model = get_model("nearest")
    assert (model.num_planes, model.num_views, model.depth_range, model.has_masks) == (0, None, None, False)
    inputs = [sc.views[0], sc.views[2]]
    frames = {}
    info = render_views(inputs, [sc.views[0].camera, sc.views[1].camera, sc.views[2].camera], model,
                        on_frame=lambda i, rgb, m: frames.setdefault(i, rgb))
    assert info.depth is None and info.sources == {0: 0, 1: 0, 2: 1}  # v1 is as far from both: first wins
    assert torch.equal(frames[2], sc.views[2].image())
    with pytest.raises(BadOptionError, match="nearest renderer has no weights"):
        get_model("nearest", checkpoint="x.safetensors")


def test_every_registered_renderer_has_the_interface():
    from fadiv_cli.models.registry import list_renderers
    from fadiv_cli.models.renderer import MEMBERS, Renderer, missing_members

    for spec in list_renderers():
        with torch.device("meta"):  # shapes only
            model = spec.build()
        assert isinstance(model, Renderer) and missing_members(model) == [], spec.name
        assert (model.num_views, model.num_planes, model.depth_range, model.has_masks, model.supports_mixed_scale,
                model.has_depth, model.places_planes) == (
            spec.num_views, spec.num_planes, spec.depth_range, spec.has_masks, spec.supports_mixed_scale,
            spec.has_depth, spec.places_planes), spec.name
    wrapped = get_model("fadiv-test-tiny", allow_untrained=True, precision="fp32")
    assert missing_members(wrapped) == [] and wrapped.frame_bytes(48, 32, 2) == wrapped.net.frame_bytes(48, 32, 2)
    assert missing_members(object()) == list(MEMBERS)
    # what the registry declares of each renderer, so that no caller reads it from a name
    by = {s.name: s for s in list_renderers()}
    assert {n for n, s in by.items() if s.test_only} == {"fadiv-test-tiny", "fadiv-test-tiny-nosm", "plane-select-tiny"}
    assert {n for n, s in by.items() if s.onnx_exportable} == {n for n, s in by.items() if n.startswith("fadiv-")}
    assert by["fadiv-19"].mask_kind == "soft-mask" and by["plane-select"].mask_kind == "plane-softmax"
    assert by["fadiv-19-nosm"].mask_kind is None and by["classic"].mask_kind is None
    # the renderers that place their own planes, as the registry declares them
    assert [s.name for s in list_renderers() if s.places_planes] == ["classic", "plane-select", "plane-select-tiny"]
    assert wrapped.places_planes is False and get_model("plane-select-tiny", allow_untrained=True).places_planes
    # the precision each reports: the wrapper's choice for a network, fp32 for the others
    assert wrapped.precision == "fp32" and get_model("classic").precision == "fp32"
    assert get_model("nearest").precision == "fp32"
    from fadiv_cli.models.inference import cpu_bf16_speedup

    if cpu_bf16_speedup() > 0:
        assert get_model("fadiv-test-tiny", allow_untrained=True, precision="bf16").precision == "bf16"


def test_mixed_scale_sets_the_model_attribute():
    model = get_model("fadiv-test-tiny", allow_untrained=True, precision="fp32", mixed_scale=True)
    assert model.mixed_scale and model.net.mixed_scale


def test_bad_precisions():
    with pytest.raises(BadOptionError, match="unknown precision 'fp8'"):
        get_model("fadiv-test-tiny", allow_untrained=True, precision="fp8")
    with pytest.raises(BadOptionError, match="fp16 needs a CUDA device"):
        get_model("fadiv-test-tiny", allow_untrained=True, precision="fp16")


def test_checkpoint_through_get_model(tmp_path):
    from fadiv_cli.checkpoint import save_checkpoint

    spec = get_variant("fadiv-test-tiny")
    net = randomise_bn(spec.build(), mean_spread=0.4)
    path = save_checkpoint(tmp_path / "t.safetensors", net, spec.name, spec.config, step=11)
    volume, valid = psv(spec)
    with torch.no_grad():
        ref = net(volume, valid)["rgb"]
    for name in (None, "fadiv-test-tiny"):
        model = get_model(name, checkpoint=path, precision="fp32")
        assert model.name == "fadiv-test-tiny" and model.weights_source == f"checkpoint {path}"
        torch.testing.assert_close(model(volume, valid)["rgb"], ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(CheckpointError, match="holds variant 'fadiv-test-tiny', not the asked 'fadiv-test-tiny-nosm'"):
        get_model("fadiv-test-tiny-nosm", checkpoint=path)
    with pytest.raises(ModelError, match="unknown model"):
        get_model("nope", checkpoint=path)


def test_bundled_weights_are_used(tmp_path, monkeypatch):
    from fadiv_cli.checkpoint import save_checkpoint
    from fadiv_cli.models import registry

    spec = get_variant("fadiv-test-tiny")
    net = spec.build().eval()
    save_checkpoint(tmp_path / "fadiv-test-tiny.safetensors", net, spec.name, spec.config, weights_dtype=torch.float16)
    monkeypatch.setattr(registry, "WEIGHTS_DIR", tmp_path)
    model = get_model("fadiv-test-tiny", precision="fp32")
    assert model.weights_source == "bundled fadiv-test-tiny.safetensors"


# ---------------------------------------------------------------------------------------------
# config and registry


def test_config_validation():
    with pytest.raises(ModelError, match="num_planes must be a positive integer"):
        paper_config(0)
    with pytest.raises(ModelError, match="depth_range"):
        paper_config(19, depth_range=(5.0, 1.0))
    with pytest.raises(ModelError, match="num_views"):
        paper_config(19, num_views=1)
    with pytest.raises(ModelError, match="sm_widths needs 8"):
        ModelConfig(num_planes=4, sm_widths=(1, 2), bottleneck_widths=(4, 4),
                    down_widths=((4, 4),) * 4, up_widths=((4, 4),) * 4)


def test_config_dict_round_trip():
    cfg = get_variant("fadiv-19-3view").config
    again = ModelConfig.from_dict(cfg.to_dict())
    assert again == cfg
    with pytest.raises(ModelError, match="unknown fields"):
        ModelConfig.from_dict({**cfg.to_dict(), "colour": "red"})


def test_derived_variants_share_their_base():
    import dataclasses

    assert get_variant("fadiv-19-3view").config == dataclasses.replace(get_variant("fadiv-19").config, num_views=3)


def test_duplicate_variant_refused():
    from fadiv_cli.models import registry

    spec = get_variant("fadiv-19")
    with pytest.raises(ValueError, match="already registered"):
        registry.register_variant(registry.VariantSpec("fadiv-19", "other", get_variant("fadiv-32").config))
    assert registry.register_variant(spec) is spec  # the same declaration twice is harmless


# ---------------------------------------------------------------------------------------------
# precision choice and batch size


def test_auto_precision_follows_the_measurement(monkeypatch):
    from fadiv_cli.models import inference as precision

    monkeypatch.setattr(precision, "cpu_bf16_speedup", lambda: 3.0)
    assert precision.resolve_precision("auto", "cpu") == "bf16"
    monkeypatch.setattr(precision, "cpu_bf16_speedup", lambda: 1.1)
    assert precision.resolve_precision("auto", "cpu") == "fp32"
    monkeypatch.setattr(precision, "cpu_bf16_speedup", lambda: 0.0)
    with pytest.raises(BadOptionError, match="no bfloat16 support"):
        precision.resolve_precision("bf16", "cpu")
    assert precision.resolve_precision("fp32", "cpu") == "fp32"
    assert precision.resolve_precision("auto", "cuda") == "fp16"


def test_inference_outputs_carry_no_graph():
    model = get_model("fadiv-test-tiny", allow_untrained=True, precision="fp32")
    volume, valid = psv(get_variant("fadiv-test-tiny"))
    out = model(volume.requires_grad_(), valid)
    assert not out["rgb"].requires_grad and out["rgb"].dtype == torch.float32


def _FakeRenderer(cost):
    """The stand-in renderer, sleeping `cost(batch)` seconds per call."""
    return StandIn(planes=2, views=2, name="fake", cost=cost)


def test_batch_size_choice_by_measurement():
    from fadiv_cli.render import recommended_batch_size

    faster = _FakeRenderer(lambda b: 0.04 * b ** 0.25)  # per frame 0.04, 0.024, 0.014 s
    assert recommended_batch_size(faster, 8, 8, candidates=(1, 2, 4)) == 4
    slower = _FakeRenderer(lambda b: 0.04 * b * 2 if b > 1 else 0.04)  # batching doubles the cost
    slower.name = "slower"
    assert recommended_batch_size(slower, 8, 8, candidates=(1, 2, 4)) == 1
    assert slower.batches == [1, 1, 2, 2, 4, 4]  # one warm-up and one timed call each


def test_batch_size_not_measured_for_short_renders():
    from fadiv_cli.render import recommended_batch_size

    fake = _FakeRenderer(lambda b: 0.0)
    fake.name = "short"
    assert recommended_batch_size(fake, 8, 8, frames=10, candidates=(1, 2, 4)) == 1
    assert fake.batches == []


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("channels_last", [False, True])
@pytest.mark.parametrize("shape", [(2, 5, 7, 9), (1, 3, 1, 6), (1, 1, 4, 4)])
def test_upsample2x_is_bilinear_interpolation(dtype, channels_last, shape):
    from fadiv_cli.models.blocks import upsample2x

    torch.manual_seed(0)
    x = torch.randn(*shape).to(dtype)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    ref = F.interpolate(x.float(), scale_factor=2, mode="bilinear", align_corners=False)
    y = upsample2x(x)
    assert y.shape == ref.shape and y.dtype == dtype
    if channels_last and shape[1] > 1:
        assert y.is_contiguous(memory_format=torch.channels_last)
    # float32: the same function; bf16: within about one bf16 step of the neighbouring values
    tol = 1e-6 if dtype == torch.float32 else 2 ** -8 * float(x.float().abs().max()) * 2
    assert float((y.float() - ref).abs().max()) <= tol


def test_keep_freed_memory_takes_effect_on_glibc():
    import platform

    from fadiv_cli.runtime import keep_freed_memory

    took = keep_freed_memory()
    assert isinstance(took, bool)
    if platform.libc_ver()[0] == "glibc":
        assert took


@pytest.mark.parametrize("views,planes", [(2, 5), (3, 5), (2, 8)])
def test_packed_gating_is_the_same_function(views, planes):
    """Fused inference packs the per-plane gating into wider block-diagonal groups and pads the
    plane count; the output must not change (plane padding 5 -> 8 with 2 views, 5 -> 6 with 3)."""
    import dataclasses

    from fadiv_cli.models.blocks import PackedPlaneGating
    from fadiv_cli.models.fadiv import FadivNet

    config = dataclasses.replace(get_variant("fadiv-test-tiny").config, num_planes=planes, num_views=views)
    torch.manual_seed(1)
    net = randomise_bn(FadivNet(config), mean_spread=0.4)
    volume = torch.rand(2, views, planes, 3, 21, 35)
    with torch.no_grad():
        ref = net(volume)
        fused = fuse_for_inference(copy.deepcopy(net))
        got = fused(volume)
        got_mixed = fused(volume, mixed_scale=True)
        ref_mixed = net(volume, mixed_scale=True)
    gating = fused.gating
    assert isinstance(gating, PackedPlaneGating)
    assert gating.k == (4 if views == 2 else 2) and gating.padded_planes % gating.k == 0
    assert gating.padded_planes >= planes
    torch.testing.assert_close(got["rgb"], ref["rgb"], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(got["masks"], ref["masks"], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(got_mixed["rgb"], ref_mixed["rgb"], rtol=1e-4, atol=1e-5)


def test_the_registry_imports_no_torch_and_no_renderer_code():
    """The registry describes its renderers without loading them: the command line reads it (the
    default model, the names) before any model is loaded."""
    import subprocess
    import sys

    code = ("import sys, fadiv_cli.models.registry as r; r.list_renderers(); r.get_renderer_spec('classic').num_planes; "
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('fadiv_cli')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert eval(out) == ["fadiv_cli", "fadiv_cli.errors", "fadiv_cli.models", "fadiv_cli.models.config",
                         "fadiv_cli.models.registry"]
