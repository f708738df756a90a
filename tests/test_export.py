"""ONNX export: the traced graph equals FadivNet.forward; the exported files run in onnxruntime
and match PyTorch (max abs diff < 1e-3 on [0, 1] images, fp32) at two sizes; `fadiv export`."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from click.testing import CliRunner

from fadiv_cli.cli import cli
from fadiv_cli.models.fadiv import FadivNet
from fadiv_cli.models.registry import get_variant

from conftest import randomise_bn

SIZES = [(48, 64), (37, 90)]  # (H, W): a multiple of 16, and one that needs padding (dynamic sizes)
TOL = 1e-3


def _tiny(kind: str) -> FadivNet:
    torch.manual_seed(0)
    if kind == "3view":  # no registered tiny 3-view variant: the tiny config with three views
        cfg = dataclasses.replace(get_variant("fadiv-test-tiny").config, num_views=3)
        net = FadivNet(cfg)
        net.name = "tiny-3view"
    else:
        net = get_variant(kind).build()
    return randomise_bn(net)


TINY = [("fadiv-test-tiny", False), ("fadiv-test-tiny", True), ("fadiv-test-tiny-nosm", False), ("3view", False),
        ("3view", True)]


@pytest.mark.parametrize("kind,mixed", TINY)
def test_export_graph_is_the_network_function(kind, mixed):
    from fadiv_cli.models.export import ExportGraph

    net = _tiny(kind)
    graph = ExportGraph(net, mixed_scale=mixed)
    for H, W in SIZES:
        psv = torch.rand(2, net.num_views, net.num_planes, 3, H, W)
        with torch.no_grad():
            ref = net(psv, mixed_scale=mixed)
            out = graph(psv)
        assert out[0].shape == (2, 3, H, W)
        torch.testing.assert_close(out[0], ref["rgb"], atol=1e-6, rtol=0)
        if net.has_masks:
            assert out[1].shape == (2, net.num_planes, H, W)
            torch.testing.assert_close(out[1], ref["masks"], atol=1e-6, rtol=0)
        else:
            assert len(out) == 1


def _parity(net, path, mixed):
    from fadiv_cli.models.export import export_onnx, verify_onnx

    export_onnx(net, path, mixed_scale=mixed)
    return verify_onnx(net, path, SIZES, mixed_scale=mixed)


@pytest.mark.parametrize("kind,mixed", TINY)
def test_onnxruntime_matches_pytorch_at_two_sizes(tmp_path, kind, mixed):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    net = _tiny(kind)
    rows = _parity(net, tmp_path / "net.onnx", mixed)
    assert [(r["height"], r["width"]) for r in rows] == SIZES
    for r in rows:
        assert r["image_std"] > 0.01  # the images compared are not constant
        assert r["max_abs_image"] < TOL, r
        if net.has_masks:
            assert r["max_abs_masks"] < TOL, r
        else:
            assert r["max_abs_masks"] is None


def test_onnx_file_declares_shapes_and_metadata(tmp_path):
    onnx = pytest.importorskip("onnx")
    from fadiv_cli.models.export import OPSET, export_onnx
    from fadiv_cli.psv import plane_depths

    net = _tiny("fadiv-test-tiny")
    meta = export_onnx(net, tmp_path / "m.onnx")
    model = onnx.load(str(tmp_path / "m.onnx"))
    onnx.checker.check_model(model)
    assert [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] == [OPSET]
    (inp,) = model.graph.input
    dims = [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim]
    assert inp.name == "psv" and dims == ["batch", 2, 4, 3, "height", "width"]
    assert [o.name for o in model.graph.output] == ["image", "masks"]
    props = {p.key: json.loads(p.value) for p in model.metadata_props}
    assert props["fadiv_model"] == "fadiv-test-tiny" and props["num_planes"] == 4
    assert props["plane_depths"] == pytest.approx(plane_depths(1.0, 100.0, 4).tolist())
    assert props == json.loads(json.dumps(meta))


@pytest.mark.slow
@pytest.mark.parametrize("name,mixed", [("fadiv-19", False), ("fadiv-19", True), ("fadiv-19-nosm", False),
                                        ("fadiv-32-nosm", False), ("fadiv-19-3view", False)])
def test_full_variants_match_in_onnxruntime(tmp_path, name, mixed):
    pytest.importorskip("onnxruntime")
    torch.manual_seed(0)
    net = randomise_bn(get_variant(name).build())
    for r in _parity(net, tmp_path / "net.onnx", mixed):
        assert r["max_abs_image"] < TOL and (r["max_abs_masks"] or 0) < TOL, r


def _run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def test_cli_export_writes_a_checked_file_and_refuses_to_overwrite(tmp_path):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    out = tmp_path / "tiny.onnx"
    r = _run("export", "-m", "fadiv-test-tiny", "--allow-untrained", "--onnx", out, "--check", "--json")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["onnx"] == str(out) and out.stat().st_size == summary["bytes"]
    assert all(row["max_abs_image"] < TOL for row in summary["check"])
    before = out.read_bytes()
    r = _run("export", "-m", "fadiv-test-tiny", "--allow-untrained", "--onnx", out)
    assert r.exit_code == 1 and "exists" in r.output and "--overwrite" in r.output
    assert out.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.onnx"]  # no temporary left behind


def test_cli_export_from_a_checkpoint(tmp_path):
    pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    import numpy as np

    from fadiv_cli.checkpoint import save_checkpoint

    net = _tiny("fadiv-test-tiny-nosm")
    ckpt = tmp_path / "c.safetensors"
    save_checkpoint(ckpt, net, variant="fadiv-test-tiny-nosm", config=net.config)
    r = _run("export", "--checkpoint", ckpt, "--onnx", tmp_path / "c.onnx")
    assert r.exit_code == 0, r.output
    psv = torch.rand(1, 2, 4, 3, 40, 56)
    (image,) = ort.InferenceSession(str(tmp_path / "c.onnx"), providers=["CPUExecutionProvider"]).run(
        None, {"psv": psv.numpy()})
    with torch.no_grad():
        ref = net(psv)["rgb"].numpy()
    assert np.abs(image - ref).max() < TOL  # the checkpoint's weights, not a fresh initialisation


@pytest.mark.parametrize("args,code,text", [
    (["-m", "classic"], 1, "no network to export"),
    (["-m", "fadiv-default"], 1, "cannot be exported to ONNX"),
    (["-m", "fadiv-19"], 1, "--allow-untrained"),
    (["-m", "fadiv-test-tiny-nosm", "--allow-untrained", "--mixed-scale"], 2, "no soft masks"),
    ([], 2, "no model given"),
])
def test_cli_export_errors_are_one_line(tmp_path, args, code, text):
    out = tmp_path / "x.onnx"
    r = _run("export", "--onnx", out, *args)
    assert r.exit_code == code, r.output
    assert text in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_cli_export_help_states_the_contract():
    from fadiv_cli.models.export import OPSET

    r = _run("export", "--help")
    assert r.exit_code == 0
    text = " ".join(r.output.split())
    assert f"default: {OPSET}" in text and "(B, V, D, 3, H, W)" in text and "dynamic" in text
    assert "before the gating" in text


def test_masks_info_tells_soft_masks_from_plane_softmax():
    from fadiv_cli.models.masks import masks_info, masks_kind

    soft = get_variant("fadiv-test-tiny").build()
    plane = get_variant("fadiv-default-tiny").build()
    assert masks_kind(soft) == "soft-mask" and masks_kind(plane) == "plane-softmax"
    info = masks_info(soft, [1.0, 2.0, 4.0, 100.0], scene_scale=0.5, weights_source="untrained (random weights)")
    assert info["model"] == "fadiv-test-tiny" and info["num_planes"] == 4
    assert info["plane_depths_scene_units"] == [2.0, 4.0, 8.0, 200.0]
    assert "before the learned gating" in info["meaning"] and info["polarity"].startswith("learned, not fixed")
    pinfo = masks_info(plane, [1.0, 2.0])
    assert "softmax over the D planes" in pinfo["meaning"] and "fixed" in pinfo["polarity"]
    assert json.loads(json.dumps(info)) == info


@pytest.mark.parametrize("model,kind", [("fadiv-test-tiny", "soft-mask"), ("plane-select-tiny", "plane-softmax")])
def test_render_writes_the_masks_companion_json(tmp_path, model, kind):
    import numpy as np

    from conftest import write_tiny_scene

    scene = write_tiny_scene(tmp_path / "scene", depth_range=(2.0, 20.0))
    r = _run("render", scene, "-t", "interpolate", "-n", "2", "-o", f"{tmp_path}/out/", "--model", model,
             "--allow-untrained", "--masks", tmp_path / "masks")
    assert r.exit_code == 0, r.output
    info = json.loads((tmp_path / "masks" / "masks.json").read_text())
    masks = np.load(tmp_path / "masks" / "000000.npy")
    assert info["model"] == model and info["kind"] == kind and info["weights"].startswith("untrained")
    assert info["num_planes"] == masks.shape[0] == len(info["plane_depths"])
    scene_depths = info["plane_depths_scene_units"]
    assert scene_depths[0] == pytest.approx(2.0) and scene_depths == sorted(scene_depths)  # near to far, scene units
    assert scene_depths == pytest.approx([d / info["scene_scale"] for d in info["plane_depths"]])
    if kind == "soft-mask":
        assert "before the learned gating" in info["meaning"] and info["polarity"].startswith("learned")
    else:
        assert "softmax over the D planes" in info["meaning"]
        assert np.allclose(masks.astype(np.float32).sum(0), 1.0, atol=1e-2)  # what the JSON says
