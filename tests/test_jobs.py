"""Render jobs that a second run can trust: output locks, signals, dead runs' leftovers, frames
folders' recorded settings, --masks collisions, frame-count limits, batch done markers."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import fadiv_cli.cli.batch as batch_cli
from conftest import StandIn, write_tiny_scene
from fadiv_cli.cli import cli
from fadiv_cli.errors import BadOptionError, OutputError
from fadiv_cli.jobstate import SettingsMismatchError, lock_path, settings_path
from fadiv_cli.render_job import prepare_render_job, run_render_job

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


def job_for(scene, out, frames=4, **kw):
    return prepare_render_job(scene=str(scene), trajectory="interpolate", output=str(out), views="v0,v2",
                              num_frames=frames, view_count=2, **kw)


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


# ------------------------------------------------------------------------------------------------ locks


@pytest.mark.parametrize("out", ["v.mp4", "frames/"])
def test_a_second_render_into_a_held_output_is_refused(tiny_scene, tmp_path, out):
    out = f"{tmp_path}/{out}"
    first = job_for(tiny_scene, out)
    name = Path(out.rstrip("/")).name
    assert lock_path(Path(out.rstrip("/"))).is_file()
    with pytest.raises(OutputError, match=f"output .*{name} is being written by another fadiv render "
                                          rf"\(process {os.getpid()}, started .*\): wait for it to finish"):
        job_for(tiny_scene, out, overwrite=True)
    run_render_job(first, StandIn(), batch_size=1)
    assert not lock_path(Path(out.rstrip("/"))).exists()  # released when the render ends
    job_for(tiny_scene, out, overwrite=True).release()


def test_two_renders_into_one_masks_folder(tiny_scene, tmp_path):
    first = job_for(tiny_scene, tmp_path / "a.mp4", masks_dir=tmp_path / "m")
    with pytest.raises(OutputError, match=f"output {tmp_path / 'm'} is being written by another fadiv render"):
        job_for(tiny_scene, tmp_path / "b.mp4", masks_dir=tmp_path / "m")
    assert not lock_path(tmp_path / "b.mp4").exists()  # the output's lock given back
    first.release()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_a_lock_of_a_live_process_refuses_and_of_a_dead_one_is_taken_over(tiny_scene, tmp_path):
    out = tmp_path / "v.mp4"
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock_path(out).write_text(json.dumps({"pid": live.pid}))
        with pytest.raises(OutputError, match=f"being written by another fadiv render \\(process {live.pid}"):
            job_for(tiny_scene, out)
    finally:
        live.kill()
        live.wait()
    pid = dead_pid()
    lock_path(out).write_text(json.dumps({"pid": pid}))
    job = job_for(tiny_scene, out)
    assert job.output_notes == [f"took over the lock .v.mp4.lock of a fadiv render that is gone (process {pid}); "
                                "its output is checked before it is used"]
    assert json.loads(lock_path(out).read_text())["pid"] == os.getpid()
    job.release()
    assert not lock_path(out).exists()


def test_a_failed_prepare_releases_the_lock(tmp_path):
    scene = write_tiny_scene(tmp_path / "s")
    (tmp_path / "s" / "v2.png").write_bytes(b"broken")
    with pytest.raises(Exception):
        job_for(scene, tmp_path / "v.mp4")
    assert not lock_path(tmp_path / "v.mp4").exists()


# ------------------------------------------------------------------------------------- --masks collisions


@pytest.mark.parametrize("out,masks", [("v.mp4", "v.mp4"), ("v.mp4", "v.mp4/m"), ("v.mp4", "v_masks.mp4"),
                                        ("f/", "f"), ("f/", "f/masks"), ("f/", ".")],
                         ids=["video-itself", "inside-video", "mask-video", "frames-itself", "inside-frames",
                              "holds-frames"])
def test_masks_colliding_with_the_output_are_refused_before_any_work(tiny_scene, tmp_path, out, masks, monkeypatch):
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(BadOptionError, match=f"--masks {masks} collides with the output .*: give --masks a folder "
                                             "of its own, beside the output"):
        job_for(tiny_scene, f"{tmp_path}/{out}", masks_dir=masks)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing made, no lock left


def test_masks_collision_on_the_command_line(tiny_scene, tmp_path):
    r = CliRunner().invoke(cli, ["render", str(tiny_scene), "-o", str(tmp_path / "v.mp4"), "--masks",
                                 str(tmp_path / "v.mp4"), "-m", "fadiv-test-tiny", "--allow-untrained", "-n", "2"])
    assert r.exit_code == 2
    assert r.output.startswith(f"Error: --masks {tmp_path / 'v.mp4'} collides with the output")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


# --------------------------------------------------------------------------------- frame-count limits


def test_a_billion_frames_is_refused_at_once_with_the_estimate(tiny_scene, tmp_path):
    t0 = time.perf_counter()
    r = CliRunner().invoke(cli, ["render", str(tiny_scene), "-o", str(tmp_path / "f") + "/", "-n", "1000000000",
                                 "-m", "nearest"])
    assert time.perf_counter() - t0 < 5
    assert r.exit_code == 2
    assert r.output == ("Error: -n 1000000000 asks for 1,000,000,000 frames (9,259 hours of video at 30 fps; at 1 "
                        "frame per second 11,574.1 days of rendering): fadiv renders at most 100,000 frames in one "
                        "run: give a smaller -n, or render it in parts\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_frames_that_cannot_fit_the_disk_are_refused(tiny_scene, tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10**6, 10**6 - 5000, 5000))
    with pytest.raises(OutputError, match=r"^40 frames of 48x32 need about .* in .*, but only .* is free there: "
                                          "give a smaller -n or --scale, or write to another disk$"):
        job_for(tiny_scene, f"{tmp_path / 'f'}/", frames=40)
    assert not lock_path(tmp_path / "f").exists()


# ----------------------------------------------------------------------------------- frames settings


def frames_in(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def test_resume_with_other_settings_is_refused_naming_the_setting(tiny_scene, tmp_path):
    out = f"{tmp_path / 'f'}/"
    run_render_job(job_for(tiny_scene, out), StandIn(), batch_size=1)
    stored = json.loads(settings_path(tmp_path / "f").read_text())["settings"]
    assert stored["views"] == ["v0", "v2"] and stored["frames"] == 4 and stored["size"] == [48, 32]
    with pytest.raises(SettingsMismatchError, match=r"rendered with other settings: the frame size \(--scale\) was "
                                                    r"\[48, 32\], now \[24, 16\]: re-run with the same options"):
        job_for(tiny_scene, out, resume=True, scale=0.5)
    with pytest.raises(SettingsMismatchError, match=r"the number of frames \(-n\) was 4, now 6"):
        job_for(tiny_scene, out, resume=True, frames=6)
    g = f"{tmp_path / 'g'}/"
    run_render_job(job_for(tiny_scene, g, settings={"model": "a"}), StandIn(), batch_size=1)
    with pytest.raises(SettingsMismatchError, match=r"the model \(-m\) was \"a\", now \"b\""):
        job_for(tiny_scene, g, resume=True, settings={"model": "b"})
    with pytest.raises(SettingsMismatchError, match=r"the trajectory \(-t, -n\) gives other cameras than before"):
        prepare_render_job(scene=str(tiny_scene), trajectory="swing", output=out, views="v0,v2", num_frames=4,
                           view_count=2, resume=True)
    job = job_for(tiny_scene, out, resume=True)  # the same settings resume
    assert job.skip == {0, 1, 2, 3}
    job.release()


def test_overwrite_removes_the_frames_it_does_not_rewrite(tiny_scene, tmp_path):
    out = f"{tmp_path / 'f'}/"
    run_render_job(job_for(tiny_scene, out, frames=6), StandIn(), batch_size=1)
    assert len(frames_in(tmp_path / "f")) == 6
    job = job_for(tiny_scene, out, frames=2, overwrite=True)
    assert job.output_notes == [f"--overwrite: the 6 frame(s) of the previous render in {tmp_path / 'f'} are "
                                "removed before the first new frame is written"]
    run_render_job(job, StandIn(), batch_size=1)
    assert frames_in(tmp_path / "f") == ["000000.png", "000001.png"]
    job = job_for(tiny_scene, out, frames=2, resume=True)
    assert job.skip == {0, 1}
    job.release()


def test_resume_renders_damaged_frames_again(tiny_scene, tmp_path):
    out = f"{tmp_path / 'f'}/"
    run_render_job(job_for(tiny_scene, out), StandIn(), batch_size=1)
    f1, f2 = tmp_path / "f" / "000001.png", tmp_path / "f" / "000002.png"
    whole = f1.read_bytes()
    f1.write_bytes(whole[: len(whole) // 2])  # truncated
    import cv2
    import numpy as np

    cv2.imwrite(str(f2), np.zeros((10, 10, 3), np.uint8))  # whole, but another size
    job = job_for(tiny_scene, out, resume=True)
    assert job.skip == {0, 3}
    assert job.output_notes == ["2 kept frame(s) are damaged and are rendered again: 000001.png (truncated), "
                                "000002.png (10x10, not 48x32)"]
    model = StandIn()
    s = run_render_job(job, model, batch_size=1)
    assert (s.rendered, s.skipped, model.calls) == (2, 2, 2)
    assert f1.read_bytes() == whole
    assert cv2.imread(str(f2)).shape == (32, 48, 3)


# ------------------------------------------------------------------------------- signals, dead runs

RUNNER = """
import sys
sys.path.insert(0, {tests!r})
from conftest import StandIn
import fadiv_cli.cli.render as r
r.load_model = lambda *a, **k: StandIn(cost=lambda b: 0.4)
from fadiv_cli.cli import main
sys.argv = ["fadiv"] + sys.argv[1:]
main()
"""


def start_render(tmp_path, scene, out, *extra, ignore_sigint=False):
    script = tmp_path / "run_fadiv.py"
    script.write_text(RUNNER.format(tests=str(TESTS)))
    env = dict(os.environ, PYTHONPATH=str(ROOT), COLUMNS="200")

    def pre():
        if ignore_sigint:  # what a shell does to a command it starts in the background (`cmd &`)
            signal.signal(signal.SIGINT, signal.SIG_IGN)

    return subprocess.Popen([sys.executable, str(script), "render", str(scene), "-o", str(out), "--views", "v0,v2",
                             "-n", "40", *extra], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=pre)


def wait_for(cond, proc, timeout=90):
    t0 = time.monotonic()
    while not cond():
        if proc.poll() is not None:
            raise AssertionError(f"render ended early ({proc.returncode}): {proc.communicate()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError("render did not start in time")
        time.sleep(0.05)


def whole_frames(folder: Path) -> int:
    return len([p for p in folder.glob("0*.png")])


# Each signal test starts a fadiv process (10-12 s, most of it imports): the SIGTERM of a frames render
# runs by default, the other three with -m slow.
@pytest.mark.parametrize("sig,code,status", [(signal.SIGTERM, 143, "terminated"),
                                             pytest.param(signal.SIGINT, 130, "interrupted", marks=pytest.mark.slow)],
                         ids=["sigterm", "kill-int-in-background"])
def test_signals_stop_a_frames_render_like_ctrl_c(tiny_scene, tmp_path, sig, code, status):
    out = tmp_path / "f"
    proc = start_render(tmp_path, tiny_scene, f"{out}/", ignore_sigint=True)
    wait_for(lambda: out.is_dir() and whole_frames(out) >= 2, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    n = whole_frames(out)
    assert 2 <= n < 40
    assert f"Stopped ({status}) after {n} frame(s): {n} of 40 frames are complete in {out}; re-run the same " \
           "command with --resume to render the rest" in " ".join(err.split())
    assert frames_in(out) == [f"{i:06d}.png" for i in range(n)]  # whole frames only
    assert not lock_path(out).exists()
    job = job_for(tiny_scene, f"{out}/", frames=40, resume=True)
    assert job.skip == set(range(n))
    job.release()


@pytest.mark.slow
def test_sigterm_finalises_a_shorter_video(tiny_scene, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "v.mp4"
    proc = start_render(tmp_path, tiny_scene, out)
    wait_for(lambda: any(p.name.endswith(".partial.mp4") for p in tmp_path.iterdir()), proc)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Stopped (terminated)" in err and "was finalised as a valid video of" in " ".join(err.split())
    frames = len(list(iio.imiter(out)))
    assert 1 <= frames < 40
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_fadiv.py", "scene", "v.mp4"]


@pytest.mark.slow
def test_a_killed_video_render_is_reported_and_cleaned_by_the_next_run(tiny_scene, tmp_path):
    out = tmp_path / "v.mp4"
    proc = start_render(tmp_path, tiny_scene, out)
    wait_for(lambda: any(p.name.endswith(".partial.mp4") for p in tmp_path.iterdir()), proc)
    proc.kill()
    proc.wait()
    partial = next(p for p in tmp_path.iterdir() if p.name.endswith(".partial.mp4"))
    assert lock_path(out).exists() and not out.exists()
    job = job_for(tiny_scene, out)
    assert job.output_notes[0].startswith(f"took over the lock .v.mp4.lock of a fadiv render that is gone "
                                          f"(process {proc.pid})")
    assert job.output_notes[1].startswith(f"removed {partial} (")
    assert job.output_notes[1].endswith("bytes), a partial video left by a fadiv render that was killed; it could "
                                        "not be finished")
    assert not partial.exists()
    run_render_job(job, StandIn(), batch_size=1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run_fadiv.py", "scene", "v.mp4"]


def test_a_killed_frames_render_leaves_its_temporaries_to_the_next_run(tiny_scene, tmp_path):
    out = tmp_path / "f"
    run_render_job(job_for(tiny_scene, f"{out}/"), StandIn(), batch_size=1)
    (out / ".000002.tmp.png").write_bytes(b"half")  # as a kill -9 in the middle of a frame leaves it
    lock_path(out).write_text(json.dumps({"pid": dead_pid()}))
    job = job_for(tiny_scene, f"{out}/", resume=True)
    assert job.output_notes[1] == (f"removed {out / '.000002.tmp.png'} (4 bytes), a half-written frame left by a "
                                   "fadiv render that was killed; it could not be finished")
    assert job.skip == {0, 1, 2, 3}
    job.release()
    assert frames_in(out) == [f"{i:06d}.png" for i in range(4)]


# ------------------------------------------------------------------------------------------------ batch


@pytest.fixture
def batch_root(tmp_path, monkeypatch):
    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    write_tiny_scene(tmp_path / "scenes" / "a", seed=1)
    return tmp_path / "scenes"


def batch(root, out, *extra):
    r = CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "3", "--json", *extra])
    assert r.exit_code == 0, r.output
    return json.loads(r.output[r.output.index("{"):])["scenes"][0]


def test_batch_rerun_renders_again_when_an_output_changing_option_changes(batch_root, tmp_path):
    import cv2

    out = tmp_path / "out"
    assert batch(batch_root, out)["status"] == "done"
    assert batch(batch_root, out)["status"] == "skipped"
    res = batch(batch_root, out, "--video")  # a new output: rendered (frames kept, video encoded)
    assert (res["status"], res["rendered"]) == ("done", 0)
    assert (out / "a" / "video.mp4").is_file()
    assert batch(batch_root, out, "--video")["status"] == "skipped"
    (out / "a" / "video.mp4").unlink()  # a missing output is made again
    assert batch(batch_root, out, "--video")["status"] == "done"
    assert (out / "a" / "video.mp4").is_file()
    res = batch(batch_root, out, "--video", "--scale", "0.5")  # other pixels: every frame rendered again
    assert (res["status"], res["rendered"]) == ("done", 3)
    assert cv2.imread(str(out / "a" / "frames" / "000000.png")).shape == (16, 24, 3)
    assert batch(batch_root, out, "--video", "--scale", "0.5")["status"] == "skipped"


def test_batch_reports_what_a_killed_run_left(batch_root, tmp_path):
    out = tmp_path / "out"
    batch(batch_root, out)
    frames = out / "a" / "frames"
    (frames / "000002.png").unlink()
    (frames / ".000002.tmp.png").write_bytes(b"half")
    pid = dead_pid()
    lock_path(frames).write_text(json.dumps({"pid": pid}))
    (out / "a" / "done.json").unlink()
    r = CliRunner().invoke(cli, ["batch", str(batch_root), "-o", str(out), "-n", "3"])
    assert r.exit_code == 0, r.output
    text = "".join(r.output.split())  # rich wraps long lines anywhere
    for line in (f"Note: {frames}: took over the lock .frames.lock of a fadiv render that is gone (process {pid})",
                 f"Note: {frames}: removed {frames / '.000002.tmp.png'} (4 bytes), a half-written frame"):
        assert "".join(line.split()) in text
    assert frames_in(frames) == ["000000.png", "000001.png", "000002.png"]
    assert not lock_path(frames).exists()


def test_a_signal_during_a_frame_write_waits_for_the_frame(tiny_scene, tmp_path, monkeypatch):
    from fadiv_cli.writers import FrameWriter

    write = FrameWriter.write

    def write_and_signal(self, i, rgb):  # the signal arrives while frame 1 is being written
        if i == 1:
            os.kill(os.getpid(), signal.SIGINT)
        write(self, i, rgb)

    monkeypatch.setattr(FrameWriter, "write", write_and_signal)
    notes = []
    with pytest.raises(KeyboardInterrupt):
        run_render_job(job_for(tiny_scene, f"{tmp_path / 'f'}/"), StandIn(), batch_size=1, on_stop=notes.append)
    assert frames_in(tmp_path / "f") == ["000000.png", "000001.png"]
    assert notes[0].startswith("Stopped (interrupted) after 2 frame(s): 2 of 4 frames are complete")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
