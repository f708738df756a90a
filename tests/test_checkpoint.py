"""Checkpoints: round trips, training state, fp16 storage, and every kind of bad file."""

from __future__ import annotations

import json
import struct

import pytest
import torch

from fadiv_cli.checkpoint import FORMAT_VERSION, save_checkpoint
from fadiv_cli.errors import CheckpointError
from fadiv_cli.models.loading import build_from_checkpoint, load_checkpoint
from fadiv_cli.models.registry import get_variant

TINY = "fadiv-test-tiny"


def _inputs(spec, h=32, w=48, seed=0):
    g = torch.Generator().manual_seed(seed)
    D, V = spec.num_planes, spec.num_views
    volume = torch.rand(1, V, D, 3, h, w, generator=g)
    valid = torch.ones(1, V, D, 1, h, w)
    return volume, valid


def _trained_tiny(steps=2):
    """A tiny model after a few optimizer steps (so BN statistics and Adam state are non-trivial)."""
    torch.manual_seed(0)
    spec = get_variant(TINY)
    model = spec.build().train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.4, 0.9))
    volume, valid = _inputs(spec)
    for _ in range(steps):
        opt.zero_grad()
        model(volume, valid)["rgb"].mean().backward()
        opt.step()
    return spec, model.eval(), opt


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    spec, model, opt = _trained_tiny()
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    save_checkpoint(path, model, TINY, spec.config, step=7, optimizer=opt, extra={"lr": 1e-3}, save_rng=True)
    return spec, model, opt, path


def test_round_trip_reproduces_outputs_exactly(saved):
    spec, model, _, path = saved
    volume, valid = _inputs(spec, seed=1)
    with torch.no_grad():
        expected = model(volume, valid)
    rebuilt = build_from_checkpoint(path, expect_variant=TINY)
    assert not rebuilt.training
    with torch.no_grad():
        got = rebuilt(volume, valid)
    assert torch.equal(got["rgb"], expected["rgb"])
    assert torch.equal(got["masks"], expected["masks"])
    assert rebuilt.name == TINY and rebuilt.config == spec.config


def test_header_describes_the_model(saved):
    spec, _, _, path = saved
    ckpt = load_checkpoint(path)
    assert ckpt.variant == TINY
    assert ckpt.step == 7
    assert ckpt.config == spec.config
    assert ckpt.meta["format_version"] == FORMAT_VERSION
    assert ckpt.meta["num_planes"] == spec.num_planes
    assert ckpt.meta["depth_range"] == list(spec.config.depth_range)
    assert ckpt.meta["extra"] == {"lr": 1e-3}
    assert ckpt.rng_state is not None and torch.equal(ckpt.rng_state.to(torch.uint8), ckpt.rng_state)


def test_optimizer_state_restores(saved):
    _, model, opt, path = saved
    ckpt = load_checkpoint(path)
    fresh = build_from_checkpoint(path)
    opt2 = torch.optim.Adam(fresh.parameters(), lr=0.5)
    opt2.load_state_dict(ckpt.optimizer_state)
    a, b = opt.state_dict(), opt2.state_dict()
    assert a["param_groups"][0]["lr"] == b["param_groups"][0]["lr"] == 1e-3
    assert tuple(b["param_groups"][0]["betas"]) == (0.4, 0.9)
    assert a["state"].keys() == b["state"].keys()
    for pid, st in a["state"].items():
        for key, value in st.items():
            assert torch.equal(torch.as_tensor(value), torch.as_tensor(b["state"][pid][key])), (pid, key)


def test_fp16_weights_load_into_float32_model(tmp_path):
    spec, model, _ = _trained_tiny(steps=1)
    path = save_checkpoint(tmp_path / "half.safetensors", model, TINY, spec.config, weights_dtype=torch.float16)
    ckpt = load_checkpoint(path)
    assert ckpt.meta["weights_dtype"] == "float16"
    assert all(t.dtype == torch.float16 for t in ckpt.state_dict.values() if t.is_floating_point())
    rebuilt = build_from_checkpoint(path)
    w = dict(rebuilt.named_parameters())
    for k, p in model.named_parameters():
        assert w[k].dtype == torch.float32
        torch.testing.assert_close(w[k], p.half().float(), rtol=0, atol=0)


def test_save_is_atomic_and_leaves_no_temp_files(tmp_path):
    spec, model, _ = _trained_tiny(steps=0)
    path = tmp_path / "a.safetensors"
    save_checkpoint(path, model, TINY, spec.config)
    save_checkpoint(path, model, TINY, spec.config, step=3)  # overwrite in place
    assert [p.name for p in tmp_path.iterdir()] == ["a.safetensors"]
    assert load_checkpoint(path).step == 3


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.safetensors")


def test_truncated_file(saved, tmp_path):
    data = saved[3].read_bytes()
    bad = tmp_path / "cut.safetensors"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_checkpoint(bad)


def test_flipped_weight_byte_is_detected(saved, tmp_path):
    data = bytearray(saved[3].read_bytes())
    data[-5] ^= 0xFF  # inside the last tensor, the header still parses
    bad = tmp_path / "flip.safetensors"
    bad.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        load_checkpoint(bad)


def test_garbage_file(tmp_path):
    bad = tmp_path / "junk.safetensors"
    bad.write_bytes(b"this is not a checkpoint at all")
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        build_from_checkpoint(bad)


def test_plain_safetensors_without_metadata(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(2)}, str(path))
    with pytest.raises(CheckpointError, match="not a fadiv checkpoint"):
        load_checkpoint(path)


def _rewrite_header(src, dst, edit):
    """Copy a safetensors file with its JSON metadata changed by `edit(meta)`."""
    data = src.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8 : 8 + n])
    meta = json.loads(header["__metadata__"]["fadiv"])
    edit(meta)
    header["__metadata__"]["fadiv"] = json.dumps(meta)
    raw = json.dumps(header).encode()
    raw += b" " * (-len(raw) % 8)
    dst.write_bytes(struct.pack("<Q", len(raw)) + raw + data[8 + n :])


def test_newer_format_version_is_refused(saved, tmp_path):
    bad = tmp_path / "future.safetensors"
    _rewrite_header(saved[3], bad, lambda m: m.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(CheckpointError, match="update fadiv"):
        load_checkpoint(bad)


def test_invalid_stored_config(saved, tmp_path):
    bad = tmp_path / "badcfg.safetensors"
    _rewrite_header(saved[3], bad, lambda m: m["config"].update(num_planes=-3))
    with pytest.raises(CheckpointError, match="unusable config"):
        load_checkpoint(bad)


def test_weights_not_fitting_config(saved, tmp_path):
    bad = tmp_path / "mismatch.safetensors"
    _rewrite_header(saved[3], bad, lambda m: m["config"].update(num_planes=5))
    with pytest.raises(CheckpointError, match="do not fit"):
        build_from_checkpoint(bad)


def test_wrong_variant(saved):
    with pytest.raises(CheckpointError, match="holds variant 'fadiv-test-tiny', not the asked 'fadiv-19'"):
        build_from_checkpoint(saved[3], expect_variant="fadiv-19")


def test_split_checkpoint_files_stay_under_the_limit_and_load_as_one(tmp_path):
    from fadiv_cli.checkpoint import checkpoint_files, save_checkpoint
    from fadiv_cli.models.registry import get_variant

    torch.manual_seed(0)
    net = get_variant("fadiv-test-tiny").build().eval()
    path = tmp_path / "w.safetensors"
    save_checkpoint(path, net, "fadiv-test-tiny", net.config, weights_dtype=torch.float16, max_file_bytes=30_000)
    files = checkpoint_files(path)
    assert len(files) >= 3 and all(f.stat().st_size < 30_000 + 16_384 for f in files)
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(f.name for f in files)  # no temporaries
    ck = load_checkpoint(path)
    assert ck.meta["parts"] == [f.name for f in files[1:]] and len(ck.state_dict) == len(net.state_dict())
    loaded = build_from_checkpoint(path)
    for k, v in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v.half().to(v.dtype)), k
    # a missing part is named; a damaged one is detected
    files[1].rename(tmp_path / "away")
    with pytest.raises(CheckpointError, match=f"part {files[1].name} is missing"):
        load_checkpoint(path)
    (tmp_path / "away").rename(files[1])
    data = bytearray(files[2].read_bytes())
    data[-3] ^= 0xFF
    files[2].write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        load_checkpoint(path)


def test_unsplit_checkpoints_have_no_parts(tmp_path):
    from fadiv_cli.checkpoint import checkpoint_files, save_checkpoint
    from fadiv_cli.models.registry import get_variant

    net = get_variant("fadiv-test-tiny").build()
    path = save_checkpoint(tmp_path / "w.safetensors", net, "fadiv-test-tiny", net.config, max_file_bytes=10**9)
    assert checkpoint_files(path) == [path]
    assert "parts" not in load_checkpoint(path).meta


def test_user_weight_files_that_are_missing_or_not_state_dicts_get_their_callers_message(tmp_path):
    """VGG-19 (training) and LPIPS (evaluation) weights are read by one reader, each with its own advice."""
    from fadiv_cli.errors import CheckpointError
    from fadiv_cli.losses import load_vgg19
    from fadiv_cli.metrics import LpipsWeightError, _load_state

    with pytest.raises(CheckpointError, match=r"VGG-19 weights .*none.pth do not exist: pass a torchvision vgg19"):
        load_vgg19(tmp_path / "none.pth")
    junk = tmp_path / "{odd}.pth"  # braces in a path stay as they are in the message
    junk.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match=r"VGG-19 weights .*\{odd\}.pth cannot be read \(not a PyTorch weights "
                       r"file, or one holding objects other than tensors\): pass a torchvision vgg19 state dict$"):
        load_vgg19(junk)
    with pytest.raises(LpipsWeightError, match=r"weight file .*none.pth does not exist$"):
        _load_state(tmp_path / "none.pth")
    with pytest.raises(LpipsWeightError, match=r"\{odd\}.pth cannot be read as a state dict \(not a PyTorch weights file"):
        _load_state(junk)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x08" + b"\0" * 7 + b"{}")  # a header that says 8 bytes, then too few
    with pytest.raises(LpipsWeightError, match=r"bad.safetensors cannot be read as a state dict \([^\n]+\)$"):
        _load_state(bad)
