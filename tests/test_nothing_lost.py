"""Outputs never replace or count inputs, locks and settings records by the real path, one training
per run folder, one batch per report, and the other cases a hostile user found (one test each)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

import fadiv_cli.cli.batch as batch_cli
from conftest import StandIn, write_tiny_scene
from fadiv_cli.cli import cli
from fadiv_cli.errors import OutputError
from fadiv_cli.jobstate import acquire_lock, lock_path, settings_path
from fadiv_cli.render_job import prepare_render_job, run_render_job


def job_for(scene, out, frames=3, **kw):
    return prepare_render_job(scene=str(scene), trajectory="interpolate", output=str(out), views="v0,v2",
                              num_frames=frames, view_count=2, **kw)


def frame_named_scene(folder: Path) -> Path:
    """The tiny scene with its photos named 000000.png, 000001.png, ... (as many cameras write them)."""
    path = write_tiny_scene(folder)
    data = json.loads(path.read_text())
    for i, v in enumerate(data["views"]):
        new = f"{i:06d}.png"
        (folder / v["image"]).rename(folder / new)
        v["image"] = new
    path.write_text(json.dumps(data))
    return path


# ---------------------------------------------------------------- outputs over inputs, real paths


@pytest.mark.parametrize("flag", [[], ["--overwrite"], ["--resume"]])
def test_frames_into_the_scenes_own_folder_never_touch_its_photos(tmp_path, flag):
    scene = frame_named_scene(tmp_path / "s")
    before = {p.name: p.read_bytes() for p in (tmp_path / "s").iterdir()}
    r = CliRunner().invoke(cli, ["render", str(scene), "-o", f"{tmp_path / 's'}/", "-n", "3", "--views", "0,2",
                                 "-m", "nearest", *flag])
    assert r.exit_code == 1, r.output
    assert r.output.startswith(f"Error: output folder {tmp_path / 's'} holds the scene's input image 000000.png "
                               "and 2 more, named like the files fadiv writes there")
    assert {p.name: p.read_bytes() for p in (tmp_path / "s").iterdir()} == before  # nothing replaced or added


def test_depth_folder_holding_the_photos_is_refused(tmp_path):
    scene = frame_named_scene(tmp_path / "s")
    with pytest.raises(OutputError, match="depth folder .* holds the scene's input image 000000.png"):
        job_for(scene, f"{tmp_path / 'f'}/", depth_dir=tmp_path / "s")
    assert not lock_path(tmp_path / "f").exists()


def test_two_names_of_one_frames_folder_share_its_lock_and_settings(tiny_scene, tmp_path):
    (tmp_path / "f").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "f")
    assert lock_path(tmp_path / "link") == lock_path(tmp_path / "f")
    assert settings_path(tmp_path / "link") == settings_path(tmp_path / "f")
    first = job_for(tiny_scene, f"{tmp_path / 'f'}/")
    with pytest.raises(OutputError, match="is being written by another fadiv render"):
        job_for(tiny_scene, f"{tmp_path / 'link'}/", overwrite=True)
    run_render_job(first, StandIn(), batch_size=1)
    # a render through the other name records its settings where a --resume through either name reads them
    run_render_job(job_for(tiny_scene, f"{tmp_path / 'link'}/", overwrite=True, scale=0.5), StandIn(),
                   batch_size=1)
    from fadiv_cli.jobstate import SettingsMismatchError

    with pytest.raises(SettingsMismatchError, match=r"the frame size \(--scale\) was \[24, 16\], now \[48, 32\]"):
        job_for(tiny_scene, f"{tmp_path / 'f'}/", resume=True)


def test_a_video_through_a_symlink_is_written_where_it_points_and_shares_its_lock(tiny_scene, tmp_path):
    target, link = tmp_path / "target.mp4", tmp_path / "link.mp4"
    link.symlink_to(target)
    first = job_for(tiny_scene, target)
    with pytest.raises(OutputError, match="is being written by another fadiv render"):
        job_for(tiny_scene, link, overwrite=True)
    first.release()
    run_render_job(job_for(tiny_scene, link), StandIn(), batch_size=1)
    assert link.is_symlink() and target.is_file() and target.stat().st_size > 0
    run_render_job(job_for(tiny_scene, link, overwrite=True, frames=2), StandIn(), batch_size=1)
    assert link.is_symlink() and os.readlink(link) == str(target)  # --overwrite replaced the video, not the link
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.mp4", "scene", "target.mp4"]


# ------------------------------------------------------------------- one training, one batch


TRAIN_YAML = ("variant: plane-select-tiny\nwidth: 32\nheight: 24\nbatch_size: 1\niterations: 1\n"
              "val_scenes: 1\nthreads: 1\nprecision: fp32\n")


def test_a_second_training_into_a_run_folder_is_refused(tmp_path):
    yml = tmp_path / "t.yaml"
    yml.write_text(TRAIN_YAML)
    run = tmp_path / "run"
    run.mkdir()
    held = acquire_lock(run, what="fadiv train run")  # another live run holds the folder
    r = CliRunner().invoke(cli, ["train", "-c", str(yml), "-o", str(run)])
    assert r.exit_code == 1, r.output
    assert (f"Error: output {run} is being written by another fadiv train run (process {os.getpid()}"
            in r.output)
    assert "choose another --out" in r.output
    assert sorted(p.name for p in run.iterdir()) == []  # no config.yaml, no log.jsonl of the second run
    held.release()


def test_a_run_that_ended_while_another_waited_is_not_started_over(tmp_path):
    from fadiv_cli.train import lock_run

    ckpt = tmp_path / "run" / "checkpoints"
    ckpt.mkdir(parents=True)
    (ckpt / "last.safetensors").write_bytes(b"x")  # written by the first run after the second passed its check
    with pytest.raises(OutputError, match="already holds a training run"):
        lock_run(tmp_path / "run", None)
    assert not lock_path(tmp_path / "run").exists()


def test_a_second_batch_writing_the_same_report_is_refused_before_any_work(tmp_path, monkeypatch):
    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    write_tiny_scene(tmp_path / "scenes" / "a", seed=1)
    out = tmp_path / "out"
    out.mkdir()
    held = acquire_lock(out / "batch_report.json", what="fadiv batch")
    r = CliRunner().invoke(cli, ["batch", str(tmp_path / "scenes"), "-o", str(out), "-n", "2"])
    assert r.exit_code == 1, r.output
    assert r.output.startswith(f"Error: output {out / 'batch_report.json'} is being written by another fadiv "
                               "batch")
    assert sorted(p.name for p in out.iterdir()) == [".batch_report.json.lock"]  # no scene rendered
    held.release()
    # a shard writes reports of its own: the tasks of a job array share one OUTDIR
    held = acquire_lock(out / "batch_report_1_of_2.json", what="fadiv batch")
    r = CliRunner().invoke(cli, ["batch", str(tmp_path / "scenes"), "-o", str(out), "-n", "2", "--shard", "1/1"])
    assert r.exit_code == 0, r.output
    held.release()
    r = CliRunner().invoke(cli, ["batch", str(tmp_path / "scenes"), "-o", str(out), "-n", "2"])
    assert r.exit_code == 0, r.output  # the locks of the batch before were given back
    assert not any(p.name.endswith(".lock") for p in out.iterdir())


# ----------------------------------------------------------------------------- no traceback


def invoke(*args, env=None):
    return CliRunner().invoke(cli, [str(a) for a in args], env=env)


def test_an_extrapolation_far_beyond_the_inputs_is_refused(tiny_scene, tmp_path):
    traj = tmp_path / "t.yaml"
    traj.write_text("kind: extrapolate\nrange: [0, 1e20]\nframes: 3\n")
    r = invoke("render", tiny_scene, "-t", traj, "-o", tmp_path / "o.mp4", "-m", "nearest")
    assert r.exit_code == 1, r.output
    assert r.output == (f"Error: trajectory file {traj}: range [0, 1e+20] goes 1e+20 baselines from view A, where "
                        "nothing of the inputs can be seen: give values within +-1e+06 baselines (0 = view A, "
                        "1 = view B)\n")


def test_a_long_extrapolation_keeps_a_projective_intrinsic_row(tiny_scene):
    from fadiv_cli.scenes import load_scene
    from fadiv_cli.trajectories import pose_along

    views = load_scene(tiny_scene).views
    cam = pose_along(views[0].camera, views[1].camera, 9e5)
    assert cam.K[2].tolist() == [0.0, 0.0, 1.0]


def test_a_report_into_a_folder_that_cannot_be_written_is_refused_before_rendering(tiny_scene, tmp_path):
    r = invoke("render", tiny_scene, "-o", f"{tmp_path / 'f'}/", "-m", "nearest", "-n", "2", "--report",
               "/sys/r.html", "--json")
    assert r.exit_code == 1, r.output
    assert r.output == "Error: report folder /sys is not writable: choose another folder\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]  # no frame rendered


@pytest.mark.parametrize("device, says", [
    ("cuda", "--device cuda: this torch ({v}) was built without CUDA: use --device cpu, or install a CUDA build of torch"),
    ("cuda:3", "--device cuda:3: this torch ({v}) was built without CUDA"),
    ("gpu", "--device 'gpu' is not a device: use cpu, or cuda (cuda:N) on a machine with an NVIDIA GPU"),
    ("meta", "--device 'meta': fadiv runs on cpu or cuda, not on meta: use --device cpu or --device cuda"),
])
@pytest.mark.parametrize("command", ["render", "eval"])
def test_an_unusable_device_is_one_line_exit_2_nothing_written(tiny_scene, tmp_path, device, says, command):
    import torch

    if torch.version.cuda is not None and device.startswith("cuda"):
        pytest.skip("this torch has CUDA")
    out = ["-o", f"{tmp_path / 'f'}/"] if command == "render" else []
    r = invoke(command, tiny_scene, *out, "--device", device, "-m", "nearest")
    assert r.exit_code == 2, r.output
    assert r.output.startswith("Error: " + says.format(v=torch.__version__)), r.output
    assert len(r.output.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_an_ffmpeg_that_exits_at_once_without_a_word_is_refused_before_rendering(tiny_scene, tmp_path):
    r = invoke("render", tiny_scene, "-o", tmp_path / "v.mp4", "-m", "nearest", "-n", "2",
               env={"FADIV_FFMPEG": "/bin/true"})
    assert r.exit_code == 1, r.output
    assert r.output == ("Error: FADIV_FFMPEG=/bin/true is not a working ffmpeg (-version exited with status 0 "
                        "without a word), so no video can be written: point it at an ffmpeg with libx264 (or unset "
                        "it), or write frames instead with -o DIR/\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_an_encoder_that_stops_without_a_word_mid_video_is_an_error(tmp_path, monkeypatch):
    import torch

    from fadiv_cli.writers import VideoWriter

    exe = tmp_path / "ffmpeg"  # answers -version like ffmpeg, then takes no frame and says nothing
    exe.write_text('#!/bin/sh\nfor a; do last=$a; done\nif [ "$last" = -version ]; then echo "ffmpeg version x"; '
                   "fi\nexit 0\n")
    exe.chmod(0o755)
    import fadiv_cli.writers as writers

    monkeypatch.setattr(writers, "_FFMPEG", str(exe))
    w = VideoWriter(tmp_path / "v.mp4").open()
    with pytest.raises(OutputError, match=f"ffmpeg \\({exe}\\) stopped without a word before taking every frame"):
        for i in range(50):
            w.write(i, torch.rand(3, 64, 64))
        w.close()


def test_reading_a_small_image_under_a_memory_limit_reserves_no_gigabyte(tmp_path):
    import subprocess
    import sys

    img = tmp_path / "a.png"
    img.write_bytes(b"\x89PNG" + b"x" * 23_000)
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (600 << 20, 600 << 20)); "
            "from fadiv_cli.textio import read_bytes; "
            f"print(len(read_bytes({str(img)!r}, 'image', limit=1 << 30)))")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert (r.returncode, r.stdout.strip()) == (0, "23004"), r.stderr[-2000:]


def test_an_image_that_is_a_fifo_or_a_device_is_named_so(tiny_scene, tmp_path):
    from fadiv_cli.errors import ImageError, SceneError
    from fadiv_cli.scenes import load_scene
    from fadiv_cli.scenes.base import read_image_bytes

    fifo = tmp_path / "pipe.png"
    os.mkfifo(fifo)
    with pytest.raises(ImageError, match=f"image {fifo} is a FIFO \\(named pipe\\), not a regular file"):
        read_image_bytes(fifo)
    with pytest.raises(ImageError, match="image /dev/null is a device, not a regular file"):
        read_image_bytes(Path("/dev/null"))
    data = json.loads(tiny_scene.read_text())
    data["views"][1]["image"] = str(fifo)
    tiny_scene.write_text(json.dumps(data))
    with pytest.raises(SceneError, match=f"image {fifo} is a FIFO \\(named pipe\\), not an image file"):
        load_scene(tiny_scene)


def test_a_view_absurdly_far_away_is_not_called_a_zero_baseline(tiny_scene):
    from fadiv_cli.errors import SceneError
    from fadiv_cli.scenes import load_scene

    data = json.loads(tiny_scene.read_text())
    data["views"][1]["t"] = [1e300, 0.0, 0.0]
    tiny_scene.write_text(json.dumps(data))
    with pytest.raises(SceneError) as e:
        from fadiv_cli.scenes import select_views

        select_views(load_scene(tiny_scene), "v0,v1", 2)
    assert "view 'v1' is 1e+300 scene units from the origin, beyond any scene (1e+15 at most)" in str(e.value)
    assert "zero baseline" not in str(e.value)


# ----------------------------------------------------------------------------------- signals


@pytest.fixture
def handlers_restored():
    import signal

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in old.items():
        signal.signal(s, h)


def test_train_answers_sigterm_as_render_does(handlers_restored, monkeypatch, tmp_path):
    import signal

    import fadiv_cli.train as train_mod
    from fadiv_cli.cli.common import stop_on_signals
    from fadiv_cli.errors import Terminated

    stop_on_signals()
    with pytest.raises(Terminated):
        signal.raise_signal(signal.SIGTERM)
    asked = []
    stop_on_signals(ask=asked.append)  # under DDP: a stop request, nothing raised mid-step
    signal.raise_signal(signal.SIGTERM)
    signal.raise_signal(signal.SIGINT)
    assert asked == ["terminated", "interrupted"]

    def stopped(*a, **k):
        signal.raise_signal(signal.SIGTERM)

    monkeypatch.setattr(train_mod, "train", stopped)
    yml = tmp_path / "t.yaml"
    yml.write_text(TRAIN_YAML)
    r = invoke("train", "-c", yml, "-o", tmp_path / "run")
    assert r.exit_code == 143, r.output
    assert r.output.rstrip().endswith("Terminated.")


def test_a_backgrounded_eval_answers_sigint(handlers_restored, tiny_scene):
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # what a shell does to a command it starts with `&`
    r = invoke("eval", tiny_scene)
    assert r.exit_code == 2  # no --inputs: refused, after the handlers are set
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


# -------------------------------------------------------------------------- wrong or misleading


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_a_frame_rate_that_is_not_finite_is_refused_before_any_work(tmp_path, monkeypatch, value):
    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    write_tiny_scene(tmp_path / "scenes" / "a", seed=1)
    r = invoke("batch", tmp_path / "scenes", "-o", tmp_path / "out", "-n", "2", "--video", "--fps", value, "--json")
    assert r.exit_code == 2, r.output
    assert r.output.startswith("Error: frame rate ") and "(from --fps) is out of range" in r.output
    assert not (tmp_path / "out").exists() and model.calls == 0  # refused before any scene
    r = invoke("render", tmp_path / "scenes" / "a" / "scene.json", "-o", f"{tmp_path / 'f'}/", "--fps", value,
               "--json", "-m", "nearest", "-n", "2")
    assert r.exit_code == 2 and "NaN" not in r.output and "Infinity" not in r.output, r.output


def test_a_scale_that_is_not_finite_is_refused(tiny_scene, tmp_path):
    r = invoke("render", tiny_scene, "-o", f"{tmp_path / 'f'}/", "--scale", "nan", "-m", "nearest")
    assert r.exit_code == 2 and "Invalid value for '--scale': nan is not a finite number" in r.output


def nan_checkpoint(path: Path) -> Path:
    import torch

    from fadiv_cli.checkpoint import save_checkpoint
    from fadiv_cli.models.registry import get_variant

    spec = get_variant("fadiv-test-tiny")
    model = spec.build().eval()
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    save_checkpoint(path, model, "fadiv-test-tiny", spec.config)
    return path


def test_a_checkpoint_with_nan_weights_is_refused_naming_it(tiny_scene, tmp_path):
    ckpt = nan_checkpoint(tmp_path / "nan.safetensors")
    r = invoke("render", tiny_scene, "-o", f"{tmp_path / 'f'}/", "--checkpoint", ckpt, "-n", "2", "--views", "v0,v2")
    assert r.exit_code == 1, r.output
    assert f"Error: checkpoint {ckpt} holds NaN or inf weights (" in r.output
    assert not (tmp_path / "f").exists()


def test_a_render_whose_output_is_not_finite_fails_and_writes_no_black_frame(tiny_scene, tmp_path):
    from fadiv_cli.errors import ModelError

    class NanModel(StandIn):
        def forward(self, volume, valid):
            out = super().forward(volume, valid)
            return {"rgb": out["rgb"] * float("nan"), "masks": None}

    job = job_for(tiny_scene, f"{tmp_path / 'f'}/")
    with pytest.raises(ModelError, match="model stand-in .* gave NaN or inf pixels in frame 0"):
        run_render_job(job, NanModel(), batch_size=1)
    assert not any(p.suffix == ".png" for p in (tmp_path / "f").iterdir())


def test_a_pickle_given_as_checkpoint_is_called_a_pickle(tmp_path):
    import torch

    from fadiv_cli.checkpoint import read_checkpoint
    from fadiv_cli.errors import CheckpointError

    torch.save({"w": torch.zeros(2)}, tmp_path / "m.pt")
    with pytest.raises(CheckpointError, match="is a PyTorch pickle .* not a safetensors file; fadiv never unpickles"):
        read_checkpoint(tmp_path / "m.pt")


def test_an_unknown_malloc_setting_is_refused(tiny_scene, tmp_path):
    r = invoke("models", env={"FADIV_MALLOC": "sytem"})
    assert r.exit_code == 2
    assert r.output == ("Error: FADIV_MALLOC='sytem' is not a setting: use FADIV_MALLOC=system (the C library's own "
                        "malloc) or keep (the default), or unset it\n")
    assert invoke("models", env={"FADIV_MALLOC": "system"}).exit_code == 0


def test_a_file_size_limit_is_said_so_and_the_frames_are_kept(tiny_scene, tmp_path):
    import errno

    from fadiv_cli.atomic import write_error

    e = write_error(tmp_path / "v.mp4", OSError(errno.EFBIG, "File too large"), "video")
    assert "the file size limit is reached (ulimit -f" in str(e) and "disk is full" not in str(e)
    import subprocess
    import sys

    # a render under `ulimit -f`: no SIGXFSZ death; an Error line, the finished frames kept
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_FSIZE, (12_000, 12_000)); "
            "from fadiv_cli.cli import main; sys.argv = ['fadiv'] + sys.argv[1:]; main()")
    r = subprocess.run([sys.executable, "-c", code, "render", str(tiny_scene), "-o", f"{tmp_path / 'f'}/", "-n", "8",
                        "--views", "v0,v2", "-m", "nearest", "--scale", "4"], capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode == 1, r.stderr[-2000:]
    assert "the file size limit is reached" in " ".join(r.stderr.split())


def test_too_few_file_descriptors_are_not_blamed_on_the_installation(tmp_path, monkeypatch):
    import errno
    import subprocess

    import torch

    from fadiv_cli.errors import ResourceError
    from fadiv_cli.writers import VideoWriter

    def no_fds(*a, **k):
        raise OSError(errno.EMFILE, "Too many open files")

    w = VideoWriter(tmp_path / "v.mp4").open()
    monkeypatch.setattr(subprocess, "Popen", no_fds)
    with pytest.raises(ResourceError) as e:
        w.write(0, torch.rand(3, 16, 16))
    assert "ulimit -n" in str(e.value) and "reinstall" not in str(e.value)


def test_a_corrupt_jpeg_that_still_ends_with_its_marker_is_refused(tmp_path):
    import cv2
    import numpy as np

    from fadiv_cli.errors import ImageError
    from fadiv_cli.scenes.base import load_image

    img = (np.random.default_rng(0).random((64, 96, 3)) * 255).astype(np.uint8)
    data = bytearray(cv2.imencode(".jpg", img)[1].tobytes())
    for i in range(len(data) // 2, len(data) // 2 + 40):
        data[i] = 0xFF if i % 2 == 0 else 0xD3
    assert data[-2:] == b"\xff\xd9"
    (tmp_path / "bad.jpg").write_bytes(bytes(data))
    with pytest.raises(ImageError, match="is corrupt \\(libjpeg: Corrupt JPEG data: premature end of data segment\\)"):
        load_image(tmp_path / "bad.jpg")
    (tmp_path / "good.jpg").write_bytes(cv2.imencode(".jpg", img)[1].tobytes())
    assert load_image(tmp_path / "good.jpg").shape == (3, 64, 96)


@pytest.mark.parametrize("text, says", [
    ("a: 1\nb: 2\na: 3\n", "gives the key 'a' twice (lines 1 and 3; YAML keeps only the last): keep one"),
    ("kind: spiral\nradius: {x: 1, x: 2}\n", "gives the key 'x' twice (lines 2 and 2;"),
])
def test_duplicate_keys_in_yaml_are_refused(tmp_path, text, says):
    from fadiv_cli.textio import parse_yaml

    with pytest.raises(Exception, match=re_escape(says)):
        parse_yaml(text, tmp_path / "t.yaml")
    assert parse_yaml("base: &b {x: 1}\nd:\n  <<: *b\n  y: 2\n", "t.yaml") == {"base": {"x": 1},
                                                                               "d": {"x": 1, "y": 2}}


def re_escape(s):
    import re

    return re.escape(s)


def test_duplicate_keys_in_a_scene_json_are_refused(tiny_scene):
    from fadiv_cli.errors import SceneError
    from fadiv_cli.scenes import load_scene

    text = tiny_scene.read_text()
    tiny_scene.write_text(text.replace('"views":', '"depth_range": [1, 2], "depth_range": [2, 20], "views":', 1))
    with pytest.raises(SceneError, match="gives the key 'depth_range' twice in one object \\(JSON keeps only the last\\)"):
        load_scene(tiny_scene)


def test_realestate_rows_of_the_wrong_width_are_named_so(tmp_path):
    from fadiv_cli.errors import SceneError
    from fadiv_cli.scenes import load_scene

    p = tmp_path / "seq.txt"
    p.write_text("\n".join(f"{1000000 + i} " + " ".join(["0.5"] * 17) for i in range(3)) + "\n")
    with pytest.raises(SceneError, match="looks like a RealEstate10k camera file, but line 1 has 18 numbers, not 19"):
        load_scene(p)


def test_an_empty_colmap_cameras_txt_is_named(tmp_path):
    from fadiv_cli.errors import SceneError
    from fadiv_cli.scenes import load_scene

    model = tmp_path / "scene" / "sparse" / "0"
    model.mkdir(parents=True)
    (model / "cameras.txt").write_text("# Camera list with one line of data per camera:\n")
    (model / "images.txt").write_text("# Image list\n1 1 0 0 0 0 0 0 1 a.png\n\n")
    for arg in (tmp_path / "scene", model / "cameras.txt"):
        with pytest.raises(SceneError, match=f"COLMAP model {model}: cameras.txt holds no camera"):
            load_scene(arg)


def test_an_empty_shard_succeeds_with_a_note(tmp_path, monkeypatch):
    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    for name in "abc":
        write_tiny_scene(tmp_path / "scenes" / name, seed=1)
    r = invoke("batch", tmp_path / "scenes", "-o", tmp_path / "out", "-n", "2", "--shard", "4/4", "--json")
    assert r.exit_code == 0, r.output
    assert ("Note: shard 4/4 has no scene: " in r.output and "holds 3 scene(s), so shards 4 to 4 are empty"
            in r.output)
    report = json.loads((tmp_path / "out" / "batch_report_4_of_4.json").read_text())
    assert (report["scenes"], report["failed"], report["shard"]) == ([], 0, "4/4")
    assert model.calls == 0
    r = invoke("batch", tmp_path / "empty_root_missing", "-o", tmp_path / "out2")
    assert r.exit_code == 1  # no scenes at all is still an error


def test_a_batch_stopped_while_drawing_a_preview_reports_and_draws_it_on_the_rerun(tmp_path, monkeypatch):
    import fadiv_cli.report as report_mod
    from fadiv_cli.errors import Terminated

    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    write_tiny_scene(tmp_path / "scenes" / "a", seed=1)
    drawn = report_mod.batch_preview

    def stopped(*a, **k):
        raise Terminated()

    monkeypatch.setattr(report_mod, "batch_preview", stopped)
    out = tmp_path / "out"
    r = invoke("batch", tmp_path / "scenes", "-o", out, "-n", "2", "--json")
    assert r.exit_code == 143, r.output
    rep = json.loads((out / "batch_report.json").read_text())
    assert (rep["scenes"][0]["status"], rep["scenes"][0]["error"], rep["failed"]) == ("interrupted", "terminated", 0)
    assert '"interrupted": 1' in r.output  # the report on stdout too
    assert sorted(p.name for p in (out / "a" / "frames").iterdir()) == ["000000.png", "000001.png"]
    monkeypatch.setattr(report_mod, "batch_preview", drawn)
    r = invoke("batch", tmp_path / "scenes", "-o", out, "-n", "2", "--json")
    assert r.exit_code == 0, r.output
    scene = json.loads((out / "batch_report.json").read_text())["scenes"][0]
    assert (scene["status"], scene["rendered"]) == ("done", 0)  # its frames kept, its preview drawn now
    assert (out / "a" / "preview.png").is_file()


def test_eval_save_into_the_scenes_folder_never_replaces_a_photo(tiny_scene, tmp_path):
    folder = tiny_scene.parent
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    r = invoke("eval", tiny_scene, "--inputs", "v0,v2", "--targets", "v1", "--save", folder, "-m", "nearest")
    assert r.exit_code == 1, r.output
    assert r.output == (f"Error: --save {folder}: the comparison v1.png would replace the scene's image "
                        f"{folder / 'v1.png'}: give --save a folder of its own\n")
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def test_a_bad_memory_limit_stops_a_batch_before_any_scene(tmp_path, monkeypatch):
    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    write_tiny_scene(tmp_path / "scenes" / "a", seed=1)
    r = invoke("batch", tmp_path / "scenes", "-o", tmp_path / "out", "-n", "2", env={"FADIV_MEMORY_LIMIT": "lots"})
    assert r.exit_code == 2, r.output
    assert r.output == "Error: FADIV_MEMORY_LIMIT='lots' is not a size: use e.g. 8G or 512M\n"
    assert model.calls == 0 and not (tmp_path / "out").exists()


def test_a_batch_into_its_own_root_is_refused_before_any_work(tmp_path, monkeypatch):
    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    write_tiny_scene(tmp_path / "scenes" / "a", seed=1)
    before = sorted(p.name for p in (tmp_path / "scenes" / "a").iterdir())
    r = invoke("batch", tmp_path / "scenes", "-o", tmp_path / "scenes", "-n", "2")
    assert r.exit_code == 1, r.output
    assert r.output == (f"Error: output folder {tmp_path / 'scenes'} would put the outputs of scene "
                        f"{tmp_path / 'scenes' / 'a'} into its own folder {tmp_path / 'scenes' / 'a'}: give -o a "
                        f"folder outside {tmp_path / 'scenes'}\n")
    assert sorted(p.name for p in (tmp_path / "scenes" / "a").iterdir()) == before and model.calls == 0
