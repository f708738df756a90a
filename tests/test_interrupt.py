"""Ctrl-C or a crash at any frame keeps every finished frame; a video is finalised shorter; --resume continues."""

from __future__ import annotations

import pytest

from conftest import StandIn
from fadiv_cli.render_job import prepare_render_job, run_render_job


def StopAt(at, exc):
    """The stand-in renderer, raising `exc` on forward call number `at` (0-based)."""
    return StandIn(name="stopper", stop_at=at, exc=exc)


def job_for(scene, out, resume=False, frames=6):
    return prepare_render_job(scene=str(scene), trajectory="interpolate", output=str(out), views="v0,v2",
                              num_frames=frames, resume=resume, view_count=2)


@pytest.mark.parametrize("exc", [KeyboardInterrupt(), RuntimeError("disk on fire")], ids=["ctrl-c", "crash"])
def test_frames_before_the_failure_are_kept_and_resume_finishes(tiny_scene, tmp_path, exc):
    out = str(tmp_path / "frames") + "/"
    notes = []
    with pytest.raises(type(exc)):
        run_render_job(job_for(tiny_scene, out), StopAt(3, exc), batch_size=1, on_stop=notes.append)
    status = "interrupted" if isinstance(exc, KeyboardInterrupt) else "failed"
    assert notes == [f"Stopped ({status}) after 3 frame(s): 3 of 6 frames are complete in {tmp_path / 'frames'}; "
                     "re-run the same command with --resume to render the rest"]
    names = sorted(p.name for p in (tmp_path / "frames").iterdir())
    assert names == ["000000.png", "000001.png", "000002.png"]  # whole files only, no temporaries
    from fadiv_cli.scenes.base import load_image

    for n in names:
        assert load_image(tmp_path / "frames" / n).shape == (3, 32, 48)
    job = job_for(tiny_scene, out, resume=True)
    assert job.skip == {0, 1, 2}
    model = StopAt(-1, None)
    s = run_render_job(job, model, batch_size=1)
    assert (s.rendered, s.skipped) == (3, 3) and model.calls == 3
    assert len(list((tmp_path / "frames").iterdir())) == 6


def test_interrupted_video_is_a_valid_shorter_video(tiny_scene, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "v.mp4"
    notes = []
    with pytest.raises(KeyboardInterrupt):
        run_render_job(job_for(tiny_scene, out), StopAt(4, KeyboardInterrupt()), batch_size=1, on_stop=notes.append)
    assert notes == [f"Stopped (interrupted) after 4 frame(s): {out} was finalised as a valid video of 4 of 6 "
                     "frames; re-run with --overwrite to render it whole, or write frames (-o DIR/) to resume later"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene", "v.mp4"]  # no partial file left
    assert len(list(iio.imiter(out))) == 4


def test_ctrl_c_during_overwrite_keeps_the_complete_video(tiny_scene, tmp_path):
    import imageio.v3 as iio

    out = tmp_path / "v.mp4"
    run_render_job(job_for(tiny_scene, out), StopAt(-1, None), batch_size=1)
    complete = out.read_bytes()
    assert len(list(iio.imiter(out))) == 6
    job = prepare_render_job(scene=str(tiny_scene), trajectory="interpolate", output=str(out), views="v0,v2",
                             num_frames=6, overwrite=True, view_count=2)
    notes = []
    with pytest.raises(KeyboardInterrupt):
        run_render_job(job, StopAt(2, KeyboardInterrupt()), batch_size=1, on_stop=notes.append)
    assert out.read_bytes() == complete  # not replaced by the 2-frame video
    assert notes == [f"Stopped (interrupted) after 2 frame(s): the existing {out} was left as it was (not replaced "
                     "by a shorter video)"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene", "v.mp4"]
