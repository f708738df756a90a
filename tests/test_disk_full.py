"""A full disk while writing: exit 1 with the reason and the frames-folder advice, an old video intact,
nothing partial left; ffmpeg failures and cut files are errors, never a silent exit 0.

The disk is a tmpfs of a few KiB mounted for the test (skipped where mounting is not allowed).
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from conftest import write_tiny_scene
from fadiv_cli.cli import cli
from fadiv_cli.errors import OutputError
from fadiv_cli import writers
from fadiv_cli.writers import VideoWriter, video_file_problem

ADVICE = ("free some space or choose another output, or write frames instead (-o DIR/), which keeps every finished "
          "frame and can --resume")


@pytest.fixture
def small_disk(tmp_path):
    """small_disk(size) -> a tmpfs of that size (e.g. "8k") mounted under tmp_path, unmounted after the test."""
    mounted = []

    def mount(size: str) -> Path:
        d = tmp_path / f"disk{len(mounted)}"
        d.mkdir()
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)], capture_output=True,
                           text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.strip() or r.returncode}")
        mounted.append(d)
        return d

    try:
        yield mount
    finally:
        for d in mounted:
            subprocess.run(["umount", "-l", str(d)], capture_output=True)


@pytest.fixture
def tiny_disk(small_disk):
    """An 8 KiB tmpfs (two pages): too small for the test's 30-frame video."""
    return small_disk("8k")


@pytest.fixture
def scene(tmp_path):
    return write_tiny_scene(tmp_path / "scene", width=96, height=64)


def render(scene, out, *extra):
    argv = ["render", str(scene), "--views", "v0,v2", "-n", "30", "-o", str(out), *extra]
    r = CliRunner().invoke(cli, argv)
    return r.exit_code, r.output


def error_line(text):
    lines = [ln for ln in text.splitlines() if ln.startswith("Error: ")]
    assert len(lines) == 1, text
    return lines[0][len("Error: "):]


def test_full_disk_video_is_an_error_and_leaves_nothing(tiny_disk, scene):
    out = tiny_disk / "v.mp4"
    code, text = render(scene, out)
    assert code == 1, text
    assert "Traceback" not in text
    assert error_line(text) == (f"could not write video {out}: the disk is full (ffmpeg: No space left on device): "
                                f"{ADVICE}")
    assert os.listdir(tiny_disk) == []  # no cut file, no temporary


def test_full_disk_keeps_the_old_video_with_overwrite(tiny_disk, scene):
    out = tiny_disk / "v.mp4"
    old = os.urandom(3000)
    out.write_bytes(old)
    code, text = render(scene, out, "--overwrite")
    assert code == 1, text
    assert error_line(text) == (f"could not write video {out}: the disk is full (ffmpeg: No space left on device); "
                                f"the existing v.mp4 was left as it was: {ADVICE}")
    assert os.listdir(tiny_disk) == ["v.mp4"] and out.read_bytes() == old


def test_full_disk_frames_keep_only_whole_frames(small_disk, scene):
    from fadiv_cli.scenes.base import load_image

    out = small_disk("300k") / "frames"  # enough for the up-front estimate, too little for the frames
    code, text = render(scene, str(out) + "/")
    assert code == 1, text
    msg = error_line(text)
    assert msg.startswith(f"could not write {out}/") and msg.endswith(
        ": the disk is full (no space left on device): free some space or write to another disk"), msg
    names = sorted(os.listdir(out))
    assert names and all(n.endswith(".png") and not n.startswith(".") for n in names)  # no temporaries
    for n in names:
        assert load_image(out / n).shape == (3, 64, 96)
    assert f"{len(names)} of 30 frames are complete in {out}" in " ".join(text.split())


def fake_ffmpeg(tmp_path: Path, body: str) -> str:
    exe = tmp_path / "ffmpeg"
    exe.write_text("#!/bin/sh\nfor a; do last=$a; done\n"
                   'if [ "$last" = -version ]; then echo "ffmpeg version fake"; exit 0; fi\n'  # it passes as ffmpeg
                   "cat > /dev/null\n" + body)
    exe.chmod(0o755)
    return str(exe)


def test_ffmpeg_failure_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setattr(writers, "_FFMPEG", fake_ffmpeg(tmp_path, "echo 'Unknown encoder libx264' >&2\nexit 1\n"))
    out = tmp_path / "v.mp4"
    w = VideoWriter(out).open()
    w.write(0, torch.rand(3, 16, 16))
    with pytest.raises(OutputError) as e:
        w.close()
    assert str(e.value) == (f"could not write video {out}: ffmpeg failed (exit status 1: Unknown encoder libx264): "
                            f"{ADVICE}")
    assert sorted(os.listdir(tmp_path)) == ["ffmpeg"]


def test_cut_file_with_exit_status_0_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setattr(writers, "_FFMPEG", fake_ffmpeg(tmp_path, 'head -c 100 /dev/zero > "$last"\n'))
    out = tmp_path / "v.mp4"
    out.write_bytes(b"old video")
    w = VideoWriter(out).open()
    w.write(0, torch.rand(3, 16, 16))
    with pytest.raises(OutputError, match=r"the file ffmpeg wrote is not whole \(it has no 'moov' index\); "
                                          r"the existing v.mp4 was left as it was"):
        w.close()
    assert out.read_bytes() == b"old video" and sorted(os.listdir(tmp_path)) == ["ffmpeg", "v.mp4"]


def test_video_file_problem_finds_cut_files(tmp_path):
    path = tmp_path / "v.mp4"
    w = VideoWriter(path, fps=10).open()
    for i in range(3):
        w.write(i, torch.rand(3, 16, 16))
    w.close()
    assert video_file_problem(path) is None
    data = path.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: len(data) - 10])
    assert "runs past the end of the file" in video_file_problem(cut)
