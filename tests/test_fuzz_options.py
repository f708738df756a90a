"""Property: `fadiv render` and `fadiv batch` given odd values for the options and environment variables
the README documents (numbers that are nan, inf, huge, negative, words; unknown devices; broken
FADIV_* settings) either succeed with a strict JSON summary or stop with one `Error: ...` line and exit
1 or 2, having rendered nothing when they refuse; never a traceback, never NaN/Infinity on stdout.

`make test` runs FAST examples with a fixed seed (derandomized); `-m slow` runs SLOW examples, random.
"""

from __future__ import annotations

import itertools
import json

import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fadiv_cli.cli.batch as batch_cli
from conftest import StandIn, write_tiny_scene
from fadiv_cli.cli import cli

FAST, SLOW = 40, 400

NUMBERS = ["nan", "-nan", "inf", "-inf", "0", "-0", "-1", "1e400", "1e-400", "1e308", "1e-300", "3.5", "1", "2",
           "1e20", "abc", "", "0x10", "9" * 60, " 1", "1e", "0.5", "4", "4.0001"]
WHOLE = ["0", "1", "2", "-1", "3", "100001", "1e3", "2.5", "nan", "x", "9" * 40, ""]

# option -> values; flags appear alone
RENDER_OPTIONS = {
    "--fps": NUMBERS, "--scale": NUMBERS, "--near": NUMBERS, "--far": NUMBERS, "--crf": WHOLE,
    "--jpeg-quality": WHOLE, "--batch-size": WHOLE, "-n": WHOLE,
    "--background": ["white", "black", "1,2,3", "256,0,0", "nan,0,0", "inf,1,1", "x", "", "0.5,0.5,0.5"],
    "--views": ["v0,v2", "v0,v0", "0,1", "v9,v0", "", ",", "v0", "-1,0", "9" * 30 + ",0"],
    "--device": ["cpu", "cuda", "cuda:0", "cuda:-1", "meta", "mps", "gpu", "", "cpu:0", "xla"],
    "--format": ["png", "jpg", "jpeg", "gif"], "-t": ["interpolate", "spiral", "swing", "extrapolate", "nope"],
    "--precision": ["auto", "fp32", "bf16", "fp64"],
}
FLAGS = ["--resume", "--overwrite", "--no-undistort", "--mask-video", "--depth-video"]
ENV = {
    "FADIV_MALLOC": ["keep", "system", "", "sytem", "SYSTEM"],
    "FADIV_MEMORY_LIMIT": ["8G", "512M", "1K", "0", "nan", "inf", "1e400", "-1G", "abc", "", "1T", "9" * 40],
    "FADIV_FFMPEG": ["/bin/true", "/nonexistent/ffmpeg", "/dev/null", "/bin/false"],
}

settings_ = settings(max_examples=FAST, deadline=None, database=None, derandomize=True,
                     suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
slow_settings = settings(max_examples=SLOW, deadline=None, database=None, derandomize=False,
                         suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@st.composite
def command_lines(draw, options=RENDER_OPTIONS):
    names = draw(st.lists(st.sampled_from(sorted(options)), min_size=1, max_size=3, unique=True))
    args = []
    for name in names:
        args += [name, draw(st.sampled_from(options[name]))]
    args += draw(st.lists(st.sampled_from(FLAGS), max_size=1))
    env = {k: draw(st.sampled_from(v)) for k, v in ENV.items() if draw(st.booleans())}
    video = draw(st.booleans())
    return args, env, video


def strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"not JSON: {name} on stdout")

    return json.loads(text, parse_constant=refuse)


def check(r, wrote_nothing_on_refusal: bool, out) -> None:
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    assert r.exit_code in (0, 1, 2), (r.exit_code, r.output[-2000:])
    if r.exit_code == 0:
        strict_json(r.stdout[r.stdout.index("{"):])
        return
    errors = [ln for ln in r.output.splitlines() if ln.startswith("Error: ")]
    assert len(errors) == 1, r.output[-2000:]
    assert len(errors[0]) < 600
    if wrote_nothing_on_refusal and r.exit_code == 2:
        assert not out.exists() or not any(out.iterdir()), sorted(p.name for p in out.iterdir())


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return write_tiny_scene(tmp_path_factory.mktemp("fuzz_options") / "scene")


def _fuzz_render(scene, tmp_path, case, counter):
    args, env, video = case
    i = next(counter)
    out = tmp_path / (f"v{i}.mp4" if video else f"f{i}")
    target = str(out) if video else f"{out}/"
    r = CliRunner().invoke(cli, ["render", str(scene), "-o", target, "-m", "nearest", "-n", "2", "--json", *args],
                           env=env)
    check(r, wrote_nothing_on_refusal=not video, out=out)


@settings_
@given(case=command_lines())
def test_render_options_and_environment_give_a_result_or_one_error_line(scene, tmp_path, case):
    _fuzz_render(scene, tmp_path, case, _COUNTER)


@pytest.mark.slow
@slow_settings
@given(case=command_lines())
def test_render_options_and_environment_random(scene, tmp_path, case):
    _fuzz_render(scene, tmp_path, case, _COUNTER)


_COUNTER = itertools.count()

BATCH_OPTIONS = {k: RENDER_OPTIONS[k] for k in ("--fps", "--scale", "--near", "--far", "--crf", "--batch-size",
                                                 "-n", "--views", "--device")}
BATCH_OPTIONS["--shard"] = ["1/1", "2/1", "0/1", "1/0", "3/3", "x", "1/2/3", "-1/2", "9" * 30 + "/1"]


@settings(max_examples=FAST // 2, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=command_lines(BATCH_OPTIONS))
def test_batch_options_give_a_report_or_one_error_line_before_any_work(scene, tmp_path, case, monkeypatch):
    args, env, video = case
    args = [a for a in args if a not in ("--mask-video", "--depth-video", "--no-undistort")]
    model = StandIn(name="mean")
    monkeypatch.setattr(batch_cli, "load_model", lambda *a, **k: model)
    root = scene.parent.parent
    out = tmp_path / f"b{next(_COUNTER)}"
    r = CliRunner().invoke(cli, ["batch", str(root), "-o", str(out), "-n", "2", "--no-preview", "--json", *args,
                                 *(["--video"] if video else [])], env=env)
    if r.exit_code == 1 and "Error: " not in r.output:  # one scene failed: reported, not a refusal
        strict_json(r.stdout[r.stdout.index("{"):])
        return
    check(r, wrote_nothing_on_refusal=True, out=out)
    if r.exit_code == 2:
        assert model.calls == 0  # refused before any scene was rendered


TRAIN_OPTIONS = {
    "--lr": NUMBERS, "--max-hours": NUMBERS, "--synthetic-fraction": NUMBERS, "--extrapolation-prob": NUMBERS,
    "--loss-l1": NUMBERS, "--loss-ssim": NUMBERS, "--width": WHOLE, "--height": WHOLE, "--batch-size": WHOLE,
    "--global-batch-size": WHOLE, "--iterations": WHOLE, "--checkpoint-every": WHOLE, "--seed": WHOLE,
    "--threads": WHOLE, "--device": ["auto", "cpu", "cuda", "gpu"], "--precision": ["auto", "fp32", "fp64"],
    "--variant": ["plane-select-tiny", "fadiv-default", "nope", ""],
}
TRAIN_ENV = {"WORLD_SIZE": ["1", "2", "0", "-1", "x", ""], "RANK": ["0", "1", "5", "-1", "x"]}


@settings(max_examples=FAST, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(names=st.lists(st.sampled_from(sorted(TRAIN_OPTIONS)), min_size=1, max_size=3, unique=True),
       data=st.data())
def test_train_options_and_process_variables_give_settings_or_one_error_line(names, data):
    args = []
    for name in names:
        args += [name, data.draw(st.sampled_from(TRAIN_OPTIONS[name]))]
    env = {k: data.draw(st.sampled_from(v)) for k, v in TRAIN_ENV.items() if data.draw(st.booleans())}
    r = CliRunner().invoke(cli, ["train", "--print-config", *args], env=env)
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert r.exit_code in (0, 1, 2), (r.exit_code, r.output[-2000:])
    if r.exit_code:
        assert len([ln for ln in r.output.splitlines() if ln.startswith("Error: ")]) == 1, r.output[-2000:]
