"""Writers: uint8 conversion, atomic frames, video finalisation, masks, output checks."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from fadiv_cli.errors import OutputError
from fadiv_cli.writers import FrameWriter, MaskWriter, VideoWriter, check_output, normalise_masks, tile_masks, to_uint8


def test_to_uint8_rounds_and_clamps():
    img = torch.tensor([0.0, 0.5, 1.0, 1.5, -0.2]).view(1, 1, 5).expand(3, 1, 5)
    out = to_uint8(img)
    assert out.shape == (1, 5, 3)
    assert out[0, :, 0].tolist() == [0, 128, 255, 255, 0]


def test_frame_writer_names_and_existing(tmp_path):
    w = FrameWriter(tmp_path / "f", "png").open()
    w.write(0, torch.rand(3, 8, 10))
    w.write(2, torch.rand(3, 8, 10))
    assert sorted(os.listdir(tmp_path / "f")) == ["000000.png", "000002.png"]
    assert w.existing(4) == {0, 2}


def test_video_writer_finalises_partial_video(tmp_path):
    import imageio.v3 as iio

    path = tmp_path / "v.mp4"
    w = VideoWriter(path, fps=10).open()
    for i in range(5):
        w.write(i, torch.full((3, 17, 21), i / 5.0))  # odd size: padded to even
    w.close()
    assert path.is_file() and not list(tmp_path.glob(".*partial*"))
    frames = list(iio.imiter(path))
    assert len(frames) == 5
    assert frames[0].shape[:2] == (18, 22)


def test_video_writer_abort_leaves_nothing(tmp_path):
    path = tmp_path / "v.mp4"
    w = VideoWriter(path).open()
    w.write(0, torch.rand(3, 16, 16))
    w.abort()
    assert list(tmp_path.iterdir()) == []


def test_mask_writer(tmp_path):
    masks = torch.rand(4, 6, 8)
    w = MaskWriter(tmp_path / "m").open()
    w.write(3, masks)
    raw = np.load(tmp_path / "m" / "000003.npy")
    assert raw.dtype == np.float16 and raw.shape == (4, 6, 8)
    np.testing.assert_allclose(raw, masks.numpy(), atol=1e-3)
    assert (tmp_path / "m" / "000003_plane03.png").is_file()


def test_normalise_and_tile_masks():
    m = torch.zeros(5, 2, 3)
    m[1] = 0.25
    n = normalise_masks(m)
    assert torch.allclose(n[1], torch.ones(2, 3)) and n[0].abs().max() == 0
    tiled = tile_masks(m)
    assert tiled.shape == (3, 2 * 2, 3 * 3)


@pytest.mark.parametrize(
    "name, msg",
    [
        ("out.gif", "unsupported extension '.gif'"),
        ("missing/out.mp4", "does not exist: create it first"),
        ("noext", "unsupported extension '(none)'"),
    ],
)
def test_check_output_errors(tmp_path, name, msg):
    with pytest.raises(OutputError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        check_output(tmp_path / name, overwrite=False)


def test_check_output_exists_needs_overwrite(tmp_path):
    p = tmp_path / "a.mp4"
    p.write_bytes(b"x")
    with pytest.raises(OutputError, match="already exists: pass --overwrite"):
        check_output(p, overwrite=False)
    assert check_output(p, overwrite=True) == ("video", p)
    assert check_output(str(tmp_path / "frames") + "/", overwrite=False)[0] == "frames"
