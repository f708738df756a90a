"""Device-keyed defaults (fadiv_cli.models.device_defaults): the gating layout each device type
runs, the two layouts computing the same function, and the file the GPU run writes."""

from __future__ import annotations

import json

import pytest
import torch
from conftest import randomise_bn

from fadiv_cli.models import device_defaults as dd
from fadiv_cli.models.blocks import PackedPlaneGating, PlaneGating
from fadiv_cli.models.inference import prepare
from fadiv_cli.models.registry import get_variant


def test_every_device_type_of_the_file_has_a_known_layout():
    data = dd.load_defaults()
    assert set(data["gating_layout"]) >= {"cpu", "cuda"}
    for kind, value in data["gating_layout"].items():
        assert value in dd.GATING_LAYOUTS, kind
        assert kind in data["measured"]["gating_layout"]  # says where the value came from (null: not yet)
    assert dd.device_default("gating_layout", "cpu") == data["gating_layout"]["cpu"]
    assert dd.device_default("gating_layout", "cuda:0") == data["gating_layout"]["cuda"]
    assert dd.device_default("gating_layout", "meta") == dd.FALLBACK["gating_layout"]  # no entry: the fallback


def test_with_measured_changes_a_copy():
    before = json.dumps(dd.load_defaults())
    new = dd.with_measured("gating_layout", "cuda", "grouped", "H100 fp16: grouped 1.0 ms, packed 2.0 ms")
    assert new["gating_layout"]["cuda"] == "grouped" and new["gating_layout"]["cpu"] == "packed"
    assert new["measured"]["gating_layout"]["cuda"].startswith("H100")
    assert json.dumps(dd.load_defaults()) == before


@pytest.mark.parametrize("name", ["fadiv-test-tiny", "fadiv-test-tiny-nosm"])
def test_grouped_and_packed_layouts_compute_the_same(name):
    spec = get_variant(name)
    torch.manual_seed(0)
    net = spec.build()
    randomise_bn(net)
    state = net.state_dict()
    g = torch.Generator().manual_seed(1)
    V, D = spec.num_views, spec.num_planes
    volume = torch.rand(1, V, D, 3, 40, 56, generator=g)
    valid = torch.ones(1, V, D, 1, 40, 56)
    outs = {}
    for layout in dd.GATING_LAYOUTS:
        fresh = spec.build()
        fresh.load_state_dict(state)
        model = prepare(fresh, precision="fp32", device="cpu", gating_layout=layout)
        kind = PackedPlaneGating if layout == "packed" else PlaneGating
        assert isinstance(model.net.gating, kind) and model.plan.gating_layout == layout
        outs[layout] = model(volume, valid)
    assert float(outs["packed"]["rgb"].std()) > 1e-3
    for key in ("rgb", "masks"):
        if outs["packed"][key] is not None:
            assert torch.allclose(outs["packed"][key], outs["grouped"][key], atol=1e-5), key


def test_default_layout_comes_from_the_file(monkeypatch):
    spec = get_variant("fadiv-test-tiny")
    monkeypatch.setattr(dd, "load_defaults", lambda: {"gating_layout": {"cpu": "grouped"}})
    assert isinstance(prepare(spec.build(), precision="fp32").net.gating, PlaneGating)
    monkeypatch.setattr(dd, "load_defaults", lambda: {"gating_layout": {"cpu": "sideways"}})
    with pytest.raises(ValueError, match="sideways"):
        prepare(spec.build(), precision="fp32")
