"""`fadiv eval`, the evaluation library and `fadiv bench quality` on tiny scenes made here."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from click.testing import CliRunner

from fadiv_cli import metrics
from fadiv_cli.evaluation import cameras, definition, targets
from fadiv_cli.cli import cli
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import View

from conftest import write_tiny_scene

REPO = Path(__file__).resolve().parents[1]


def run(*args):
    result = CliRunner().invoke(cli, [str(a) for a in args])
    if result.exception and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result


def load_image(path: Path) -> torch.Tensor:
    from fadiv_cli.scenes.base import load_image as li

    return li(path)


@pytest.fixture
def scene4(tmp_path) -> Path:
    """4 views, camera centres at x = 0, 0.2, 0.4, 0.6, facing a textured plane at depth 4."""
    return write_tiny_scene(tmp_path / "scene", width=48, height=32, views=4)


# ---------------------------------------------------------------------------------------------
# library


def cam(center, yaw_deg=0.0) -> Camera:
    a = math.radians(yaw_deg)
    R = torch.tensor([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    C = torch.tensor(center, dtype=torch.float64)
    return Camera(K=torch.eye(3, dtype=torch.float64), R=R, t=-R @ C, width=8, height=8)


def view(name, camera) -> View:
    return View(name=name, image_path=Path(f"{name}.png"), camera=camera, _image=torch.zeros(3, 8, 8))


def test_nearest_input_by_centre_then_direction_then_order():
    target = cam([0.0, 0, 0])
    a, b, c = view("a", cam([1.0, 0, 0])), view("b", cam([0.5, 0, 0])), view("c", cam([-2.0, 0, 0]))
    assert cameras.nearest_input([a.camera, b.camera, c.camera], target) == 1
    # equal distance: the smaller angle between optical axes wins, whatever the order
    turned, straight = view("t", cam([-0.5, 0, 0], yaw_deg=20)), view("s", cam([0.5, 0, 0], yaw_deg=5))
    assert cameras.nearest_input([turned.camera, straight.camera], target) == 1
    assert cameras.nearest_input([straight.camera, turned.camera], target) == 0
    # equal distance and direction: input order
    left, right = view("l", cam([-0.5, 0, 0])), view("r", cam([0.5, 0, 0]))
    assert cameras.nearest_input([left.camera, right.camera], target) == 0
    assert cameras.nearest_input([right.camera, left.camera], target) == 0


def test_classify_interpolation_and_extrapolation():
    ins = [cam([0.0, 0, 0]), cam([1.0, 0, 0])]
    assert cameras.classify(ins, cam([0.5, 0.1, 0])) == "interpolation"
    assert cameras.classify(ins, cam([1.5, 0, 0])) == "extrapolation"
    assert cameras.classify(ins, cam([-0.3, 0, 0])) == "extrapolation"
    three = [cam([0.0, 0, 0]), cam([1.0, 0, 0]), cam([2.0, 0, 0])]
    assert cameras.classify(three, cam([1.5, 0, 0])) == "interpolation"
    assert cameras.classify(three, cam([2.5, 0, 0])) == "extrapolation"


def test_nearest_baseline_scores_the_nearest_input_image(scene4):
    from fadiv_cli.scenes import load_scene

    sc = load_scene(scene4)
    ins = targets.find_views(sc, ["v0", "v3"], "input")
    tg = targets.find_views(sc, ["v1", "2"], "target")
    res = targets.evaluate_views(ins, tg, targets.NEAREST)
    assert [t.source for t in res.targets] == ["v0", "v3"]
    folder = scene4.parent
    want = [
        metrics.psnr(load_image(folder / "v0.png"), load_image(folder / "v1.png"))[0],
        metrics.psnr(load_image(folder / "v3.png"), load_image(folder / "v2.png"))[0],
    ]
    assert [t.psnr for t in res.targets] == pytest.approx(want, abs=1e-9)
    assert res.mean_psnr == pytest.approx(sum(want) / 2)


# ---------------------------------------------------------------------------------------------
# fadiv eval


def test_eval_nearest_json(scene4):
    r = run("eval", scene4, "--inputs", "v0,v2", "--targets", "v1,v3", "--model", "nearest", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["model"] == "nearest" and out["inputs"] == ["v0", "v2"]
    assert [t["target"] for t in out["targets"]] == ["v1", "v3"]
    assert [t["source"] for t in out["targets"]] == ["v0", "v2"]
    for t in out["targets"]:
        assert 5 < t["psnr"] < 40 and not t["psnr_infinite"] and 0 < t["ssim"] < 1
    assert out["mean"]["psnr"] == pytest.approx((out["targets"][0]["psnr"] + out["targets"][1]["psnr"]) / 2)


def test_eval_identical_target_reports_infinite_psnr(scene4):
    shutil.copy(scene4.parent / "v0.png", scene4.parent / "v1.png")  # v1's photo = v0's
    r = run("eval", scene4, "--inputs", "v0,v2", "--targets", "v1", "--model", "nearest", "--json")
    assert r.exit_code == 0, r.output
    t = json.loads(r.stdout)["targets"][0]
    assert t["psnr"] is None and t["psnr_infinite"] is True and t["ssim"] == pytest.approx(1.0)
    table = run("eval", scene4, "--inputs", "v0,v2", "--targets", "v1", "--model", "nearest")
    assert table.exit_code == 0
    assert "inf" in table.stdout and "1.0000" in table.stdout


def test_eval_table_on_stdout_and_save(scene4, tmp_path):
    save = tmp_path / "cmp"
    r = run("eval", scene4, "--inputs", "0,2", "--targets", "v1", "--model", "nearest", "--save", save, "--crop", "2")
    assert r.exit_code == 0, r.output
    assert "v1" in r.stdout and "mean" in r.stdout and "crop 2 px" in r.stdout
    files = sorted(p.name for p in save.iterdir())
    assert files == ["v1.png"]  # no temporary file left behind
    img = load_image(save / "v1.png")
    assert img.shape == (3, 32, 3 * 48)
    gt = load_image(scene4.parent / "v1.png")
    pred = load_image(scene4.parent / "v0.png")
    assert torch.allclose(img[:, :, :48], pred, atol=1 / 255)
    assert torch.allclose(img[:, :, 48:96], gt, atol=1 / 255)
    assert torch.allclose(img[:, :, 96:], metrics.error_image(pred, gt), atol=1.5 / 255)


@pytest.mark.parametrize(
    "args, code, message",
    [
        (["--inputs", "v0,v2", "--targets", "nope"], 1,
         "Error: target view 'nope' is not in scene {scene}: the views are v0, v1, v2, v3 (or 0-based indices 0-3)"),
        (["--inputs", "v0,v2", "--targets", "7"], 1,
         "Error: target view index 7 is out of range: scene {scene} has 4 views (indices 0-3)"),
        (["--inputs", "v0,vx", "--targets", "v1"], 1, "Error: input view 'vx' is not in scene {scene}"),
        (["--inputs", "v0,v2", "--targets", "v2"], 2,
         "Error: view 'v2' is both an input and a target: a target must be held out"),
        (["--inputs", "v0,v2", "--targets", "v1,v1"], 2, "Error: target view 'v1' is named twice"),
        (["--inputs", "v0", "--targets", "v1"], 2, "Error: --inputs needs at least 2 views, got 1"),
        (["--inputs", "v0,v2", "--targets", ","], 2, "Error: --targets needs at least 1 view"),
        (["--inputs", "v0,v2", "--targets", "v1", "--near", "1"], 2, "Error: give both --near and --far, or neither"),
        (["--inputs", "v0,v2", "--targets", "v1", "--near", "5", "--far", "2"], 2,
         "Error: --near/--far: near (5) must be less than far (2): give 0 < near < far"),
        (["--inputs", "v0,v2", "--targets", "v1", "--lpips-weights", "x.pth"], 2,
         "Error: LPIPS needs both --lpips-weights (VGG16) and --lpips-lin (linear layers), or neither"),
        (["--inputs", "v0,v2", "--targets", "v1", "--checkpoint", "x.ckpt"], 2,
         "Error: --model nearest takes no --checkpoint: drop one of them"),
    ],
)
def test_eval_bad_input(scene4, args, code, message):
    r = run("eval", scene4, *args, "--model", "nearest")
    assert r.exit_code == code, r.output
    assert message.format(scene=scene4) in r.stderr
    assert r.stdout == ""
    assert "Traceback" not in r.output


def test_eval_missing_scene_and_bad_save(scene4, tmp_path):
    r = run("eval", tmp_path / "nowhere", "--inputs", "0,1", "--targets", "2", "--model", "nearest")
    assert r.exit_code == 1
    assert f"Error: scene {tmp_path / 'nowhere'} does not exist" in r.stderr
    a_file = tmp_path / "file.txt"
    a_file.write_text("x")
    r = run("eval", scene4, "--inputs", "0,1", "--targets", "2", "--model", "nearest", "--save", a_file)
    assert r.exit_code == 2  # click refuses a file for a folder option, with usage
    assert f"Invalid value for '--save': Directory '{a_file}' is a file." in r.stderr
    r = run("eval", scene4, "--inputs", "0,1", "--targets", "2", "--model", "nearest",
            "--save", tmp_path / "no" / "such")
    assert r.exit_code == 1
    assert f"Error: --save folder's parent {tmp_path / 'no'} does not exist: create it first" in r.stderr


def test_eval_lpips_weight_file_errors(scene4, tmp_path):
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"nope")
    r = run("eval", scene4, "--inputs", "0,1", "--targets", "2", "--model", "nearest",
            "--lpips-weights", junk, "--lpips-lin", junk)
    assert r.exit_code == 1
    assert f"Error: weight file {junk} cannot be read as a state dict" in r.stderr


def test_eval_help():
    r = run("eval", "--help")
    assert r.exit_code == 0 and "--targets" in r.stdout and "--lpips-weights" in r.stdout


# ---------------------------------------------------------------------------------------------
# fadiv bench quality


def write_definition(path: Path, scene: Path, tasks, **extra) -> Path:
    doc = {"version": 1, "data": str(scene.parent.parent), "crop": 0,
           "scenes": {"tiny": {"path": f"{scene.parent.name}/{scene.name}", "depth_range": [2.0, 20.0],
                               "tasks": tasks}}}
    doc.update(extra)
    path.write_text(yaml.safe_dump(doc))
    return path


TINY_TASKS = [
    {"inputs": ["v0", "v2"], "targets": ["v1"], "kind": "interpolation"},
    {"inputs": ["v1", "v2"], "targets": ["v3"], "kind": "extrapolation"},
    {"inputs": ["v0", "v1", "v3"], "targets": ["v2"], "kind": "interpolation"},
]


def test_bench_quality_nearest_markdown_and_json(scene4, tmp_path):
    d = write_definition(tmp_path / "q.yaml", scene4, TINY_TASKS,
                         skipped={"other": "two views only"})
    out = tmp_path / "quality.md"
    r = run("bench", "quality", "--definition", d, "--models", "nearest", "--out", out)
    assert r.exit_code == 0, r.output
    md = out.read_text()
    folder = scene4.parent
    p_int = metrics.psnr(load_image(folder / "v0.png"), load_image(folder / "v1.png"))[0]
    s_int = metrics.ssim(load_image(folder / "v0.png"), load_image(folder / "v1.png"))[0]
    p_ext = metrics.psnr(load_image(folder / "v2.png"), load_image(folder / "v3.png"))[0]
    assert f"| tiny | interpolation | 1 | {p_int:.2f} / {s_int:.3f} |" in md
    assert f"| tiny | extrapolation | 1 | {p_ext:.2f} / " in md
    assert f"| **mean** | all | 2 | {(p_int + p_ext) / 2:.2f} / " in md
    assert "**2 input views**" in md and "**3 input views**" in md
    assert "scene `other` not benchmarked: two views only" in md
    assert md.startswith("<!-- generated by `fadiv bench quality --definition")
    assert r.stdout == ""  # the table went to the file

    r = run("bench", "quality", "--definition", d, "--models", "nearest", "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["models"] == ["nearest"]
    row = next(s for s in data["summary"] if s["scene"] == "tiny" and s["kind"] == "interpolation" and s["views"] == 2)
    assert row["results"]["nearest"]["psnr"] == pytest.approx(p_int)
    assert len(data["runs"][0]["tasks"]) == 3


def test_bench_quality_definition_errors(scene4, tmp_path):
    r = run("bench", "quality", "--definition", tmp_path / "none.yaml", "--models", "nearest")
    assert r.exit_code == 1
    assert f"Error: benchmark definition {tmp_path / 'none.yaml'} does not exist" in r.stderr

    wrong_kind = [{"inputs": ["v0", "v1"], "targets": ["v2"], "kind": "interpolation"}]
    d = write_definition(tmp_path / "k.yaml", scene4, wrong_kind)
    r = run("bench", "quality", "--definition", d, "--models", "nearest")
    assert r.exit_code == 1
    assert ("Error: benchmark task ['v0', 'v1'] -> v2 in scene tiny is declared interpolation, "
            "but its cameras make it extrapolation: fix its `kind`") in r.stderr

    bad = [{"inputs": ["v0", "v1"], "targets": ["v2"], "kind": "sideways"}]
    d = write_definition(tmp_path / "b.yaml", scene4, bad)
    r = run("bench", "quality", "--definition", d, "--models", "nearest")
    assert r.exit_code == 1
    assert f"Error: benchmark definition {d}, scene tiny, task 1: `kind` must be one of interpolation, extrapolation" in r.stderr

    unknown = [{"inputs": ["v0", "v1"], "targets": ["v9"], "kind": "extrapolation"}]
    d = write_definition(tmp_path / "u.yaml", scene4, unknown)
    r = run("bench", "quality", "--definition", d, "--models", "nearest")
    assert r.exit_code == 1
    assert "Error: target view 'v9' is not in scene" in r.stderr

    d = write_definition(tmp_path / "m.yaml", scene4, TINY_TASKS)
    r = run("bench", "quality", "--definition", d, "--data", tmp_path / "elsewhere", "--models", "nearest")
    assert r.exit_code == 1
    assert f"Error: benchmark scene tiny: {tmp_path / 'elsewhere' / 'scene' / 'scene.json'} does not exist" in r.stderr


def test_repository_definition_is_valid():
    d = definition.load_definition(REPO / "benchmarks" / "quality.yaml")
    keys = [s.key for s in d.scenes]
    assert keys == ["middlebury_temple_ring", "llff_fern", "middlebury2003_cones", "tsukuba_row3"]
    assert "stereo_middeval3_motorcycle" in d.skipped
    for s in d.scenes:
        kinds = {t.kind for t in s.tasks}
        assert kinds == {"interpolation", "extrapolation"}, s.key
        assert s.depth_range is not None
    assert {t.views for t in d.tasks} == {2, 3}


def test_repository_definition_matches_the_real_cameras(shared_data):
    from fadiv_cli.scenes import load_scene

    d = definition.load_definition(REPO / "benchmarks" / "quality.yaml", data=shared_data)
    for s in d.scenes:
        sc = load_scene(s.path)
        definition.check_task_kinds(sc, s.tasks)  # raises on an unknown view or a wrong kind
        for t in s.tasks:
            assert len(targets.find_views(sc, t.targets, "target")) == len(t.targets)


# ---------------------------------------------------------------------------------------------
# with real renderers (classic, the registered variants)


def test_eval_classic_beats_nearest_on_an_exact_plane(scene4):
    # the views are exact renders of one textured plane at depth 4 inside the scene's [2, 20]
    args = ["eval", scene4, "--inputs", "v0,v2", "--targets", "v1", "--json"]
    near = json.loads(run(*args, "--model", "nearest").stdout)["targets"][0]
    r = run(*args, "--model", "classic")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    classic = out["targets"][0]
    assert out["model"] == "classic" and out["planes"] and "depth range" in out["depth"]
    assert classic["psnr"] > near["psnr"] + 5, (classic, near)
    assert classic["ssim"] > near["ssim"]


def test_eval_model_view_count_checked_before_work(scene4):
    r = run("eval", scene4, "--inputs", "v0,v1", "--targets", "v2", "--model", "fadiv-19-3view")
    assert r.exit_code == 2
    assert "Error: model fadiv-19-3view takes 3 input views, but --inputs names 2" in r.stderr
    r = run("eval", scene4, "--inputs", "v0,v1", "--targets", "v2", "--model", "no-such-model")
    assert r.exit_code == 1
    assert "Error: unknown model 'no-such-model'" in r.stderr


def test_bench_quality_default_models_run_or_are_listed_as_skipped(scene4, tmp_path):
    from fadiv_cli.models.registry import list_variants

    d = write_definition(tmp_path / "q.yaml", scene4, TINY_TASKS[:2])
    r = run("bench", "quality", "--definition", d, "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["models"][:2] == ["nearest", "classic"]
    for v in list_variants():
        if v.test_only:  # the tiny test variants are neither run nor listed
            assert v.name not in data["models"] and v.name not in data["skipped_models"], v.name
            continue
        assert (v.name in data["models"]) != (v.name in data["skipped_models"]), v.name
        if v.weights_path is None:
            assert v.name in data["skipped_models"]
    assert any(v.test_only for v in list_variants())
    row = next(s for s in data["summary"] if s["scene"] == "tiny" and s["kind"] == "interpolation")
    assert row["results"]["classic"]["psnr"] > row["results"]["nearest"]["psnr"]


def test_bench_speed_quick_run_reports_every_stage():
    r = run("bench", "speed", "--resolution", "32x32", "--variants", "classic,fadiv-test-tiny", "--planes", "4",
            "--batches", "1,2", "--repeats", "1", "--frames", "2", "--e2e", "classic", "--matmul-size", "256",
            "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert set(out["peak_gflops"]) == {"fp32", "bf16"} and all(v > 0 for v in out["peak_gflops"].values())
    assert [(p["planes"], p["ms_per_frame"] > 0) for p in out["psv"]] == [(4, True)]
    fwd = {f["model"]: f for f in out["forward"]}
    assert set(fwd) == {"classic", "fadiv-test-tiny"}
    tiny = fwd["fadiv-test-tiny"]
    assert tiny["best_batch"] in (1, 2) and set(tiny["ms_by_batch"]) == {"1", "2"}
    assert tiny["gflop_per_frame"] > 0 and tiny["gflops"] > 0 and tiny["peak_fraction"] > 0
    assert fwd["classic"]["gflops"] is None  # no FLOP count for the classic renderer
    assert [m["model"] for m in out["mixed_scale"]] == ["fadiv-test-tiny"]  # the soft-mask one
    assert out["video"][0]["ms_per_frame"] > 0
    assert out["end_to_end"][0]["model"] == "classic" and out["end_to_end"][0]["frames_per_second"] > 0


def test_bench_speed_bad_options():
    r = run("bench", "speed", "--resolution", "12x7")
    assert r.exit_code == 2 and "Error: --resolution 12x7: need at least 16x16" in r.stderr
    r = run("bench", "speed", "--resolution", "wide")
    assert r.exit_code == 2 and "Error: --resolution must look like WxH, e.g. 512x288; got 'wide'" in r.stderr
    r = run("bench", "speed", "--variants", "nope", "--repeats", "1")
    assert r.exit_code == 1 and "Error: unknown model 'nope'" in r.stderr
    r = run("bench", "speed", "--batches", "0")
    assert r.exit_code == 2 and "Error: --batches must be >= 1" in r.stderr
