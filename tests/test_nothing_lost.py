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
    monkeypatch.setenv("FADIV_FFMPEG", str(exe))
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
