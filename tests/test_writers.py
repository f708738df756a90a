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


def test_two_writers_to_one_video_use_their_own_temporaries(tmp_path):
    import imageio.v3 as iio

    path = tmp_path / "v.mp4"
    a, b = VideoWriter(path, fps=10).open(), VideoWriter(path, fps=10).open()
    assert a.tmp != b.tmp and a.tmp.parent == b.tmp.parent == tmp_path
    for i in range(4):
        a.write(i, torch.full((3, 16, 16), 0.2))
        if i < 2:
            b.write(i, torch.full((3, 16, 16), 0.8))
    a.close()
    b.close()  # the last to finish wins, and the file is whole either way
    assert os.listdir(tmp_path) == ["v.mp4"]
    frames = list(iio.imiter(path))
    assert len(frames) == 2 and abs(float(frames[0].mean()) - 0.8 * 255) < 3


def test_atomic_write_names_and_failures(tmp_path):
    from fadiv_cli.atomic import atomic_write, atomic_write_text, parse_temp_name, temp_path

    t1, t2 = temp_path(tmp_path / "a.png"), temp_path(tmp_path / "a.png")
    assert t1 != t2 and t1.suffix == ".png" and t1.name.startswith(".a.png.")
    assert parse_temp_name(t1.name)[:2] == ("a.png", os.getpid())
    target = tmp_path / "a.txt"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["a.txt"]
    with pytest.raises(OutputError, match=r"could not write .*/nope/b.txt: folder .*/nope does not exist"):
        atomic_write_text(tmp_path / "nope" / "b.txt", "x")


def test_stale_temporaries_of_dead_runs_are_removed_on_open(tmp_path):
    path = tmp_path / "v.mp4"
    dead = tmp_path / ".v.mp4.999999999-0123abcd.partial.mp4"  # a pid above any pid_max
    alive = tmp_path / f".v.mp4.{os.getppid()}-0123abcd.partial.mp4"
    other = tmp_path / ".w.mp4.999999999-0123abcd.partial.mp4"
    for p in (dead, alive, other):
        p.write_bytes(b"x")
    w = VideoWriter(path).open()
    assert w.cleaned == [dead]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([alive.name, other.name])


def test_image_writer_takes_any_file_name(tmp_path):
    from fadiv_cli.scenes.base import load_image
    from fadiv_cli.writers import atomic_write_image

    folder = os.fsencode(tmp_path) + b"/\xff\xfe"
    os.mkdir(folder)
    p = os.fsdecode(folder + b"/f.png")
    atomic_write_image(p, np.full((4, 5, 3), 200, np.uint8))
    assert load_image(p).shape == (3, 4, 5) and os.listdir(folder) == [b"f.png"]


def test_check_output_names_a_file_in_the_way(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match=r"output folder .*/f/sub cannot be made: .*/f is a file, not a folder"):
        check_output(tmp_path / "f" / "sub" / "v.mp4", overwrite=False)
    with pytest.raises(OutputError, match=r"output folder .*/f is a file, not a folder: choose another -o"):
        check_output(str(tmp_path / "f") + "/", overwrite=False)


@pytest.mark.parametrize("fps", ["nan", float("inf"), 1e-9, 0, -3, 5000, "x"])
def test_check_fps_refuses_unusable_rates(fps):
    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.writers import check_fps

    with pytest.raises(BadOptionError, match=r"frame rate .* \(from --fps\) is out of range: give a frame rate between"):
        check_fps(fps)
    assert check_fps("29.97") == 29.97
