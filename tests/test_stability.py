"""`fadiv bench stability`: frame-to-frame change of a rendered trajectory, per segment."""

from __future__ import annotations

import json

import pytest
import torch

from fadiv_cli.evaluation import stability
from fadiv_cli.geometry import Camera

from conftest import write_tiny_scene
from test_eval import run


def cam_at(x: float, f: float = 40.0, w: int = 48, h: int = 32) -> Camera:
    K = torch.tensor([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]], dtype=torch.float64)
    return Camera(K=K, R=torch.eye(3, dtype=torch.float64), t=torch.tensor([-x, 0.0, 0.0], dtype=torch.float64),
                  width=w, height=h)


def test_camera_motion_is_focal_times_step_over_depth():
    # a sideways step d moves every point at depth z by f d / z pixels
    assert stability.camera_motion_px(cam_at(0.0), cam_at(0.1), depth=4.0) == pytest.approx(40 * 0.1 / 4.0)
    assert stability.camera_motion_px(cam_at(0.3), cam_at(0.3), depth=4.0) == pytest.approx(0.0, abs=1e-12)


def shifted(base: torch.Tensor, dx: int, w: int) -> torch.Tensor:
    """base (3, h, w + 16) seen through a window of width w, its content moved dx px to the right
    (|dx| <= 8): the frame of a scene that moves rigidly (whole pixels, so exact)."""
    return base[:, :, 8 - dx : 8 - dx + w]


def test_rigid_change_is_the_change_of_the_frame_moved_with_the_middle_plane():
    # a horizontal ramp of 8 grey levels per px moved sideways by s px changes by 8 s; moved
    # vertically it does not change; with no motion there is no figure
    w, h = 48, 32
    ramp = (torch.arange(w, dtype=torch.float64) * 8 / 255).expand(3, h, w)
    assert stability.rigid_change(ramp, cam_at(0.0), cam_at(0.1), depth=4.0) == pytest.approx(8.0, rel=1e-5)  # 1 px
    assert stability.rigid_change(ramp, cam_at(0.0), cam_at(0.2), depth=4.0) == pytest.approx(16.0, rel=1e-5)  # 2 px
    up = Camera(K=cam_at(0.0).K, R=torch.eye(3, dtype=torch.float64), t=torch.tensor([0.0, -0.1, 0.0], dtype=torch.float64),
                width=w, height=h)
    assert stability.rigid_change(ramp, cam_at(0.0), up, depth=4.0) == pytest.approx(0.0, abs=1e-5)
    assert stability.rigid_change(ramp, cam_at(0.0), cam_at(0.0), depth=4.0) is None  # nothing moves
    # the move is the camera's: a step to the right moves the scene 1 px to the left in the image
    tex = torch.rand(3, h, w + 16, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    g, inside = stability.rigid_move(shifted(tex, 0, w), cam_at(0.0), cam_at(0.1), depth=4.0)
    assert inside.float().mean() > 0.9
    assert (g - shifted(tex, -1, w).float()).abs()[:, inside].max() < 1e-5
    assert (g - shifted(tex, 1, w).float()).abs()[:, inside].mean() > 0.1
    # a blurred frame changes less when moved: the figure that makes sharp and blurred renders comparable
    noise = torch.rand(3, h, w, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    blurred = torch.nn.functional.avg_pool2d(noise[None], 5, stride=1, padding=2, count_include_pad=False)[0]
    assert stability.rigid_change(blurred, cam_at(0.0), cam_at(0.1), 4.0) < 0.5 * stability.rigid_change(noise, cam_at(0.0), cam_at(0.1), 4.0)


@pytest.mark.parametrize("step_px", [1, 2, 4])
def test_relative_is_one_for_frames_that_move_rigidly_whatever_the_step_or_sharpness(step_px):
    # frames of a rigidly moving texture, a camera step moving the middle plane (depth 4) by step_px:
    # change and change per px differ with sharpness and step, relative stays near 1
    w, h, f = 48, 32, 40.0
    g = torch.Generator().manual_seed(1)
    sharp = torch.rand(3, h, w + 16, generator=g, dtype=torch.float64)
    soft = torch.nn.functional.avg_pool2d(sharp[None], 5, stride=1, padding=2, count_include_pad=False)[0]
    rel = {}
    for name, base in (("sharp", sharp), ("soft", soft)):
        cams = [cam_at(k * step_px * 4.0 / f) for k in range(3)]  # f x / z = step_px
        stats = stability._FrameStats(cams)
        stats.depth = 4.0
        for k in range(3):
            stats.add(k, shifted(base, -k * step_px, w))  # the camera steps right: the scene moves left
        frames = [stability.FrameFigures(k, "interpolation", stats.change.get(k), float(step_px) if k else None, None,
                                         stats.rigid.get(k)) for k in range(3)]
        rel[name] = stability._means(frames)
    for m in rel.values():
        assert m["relative"] == pytest.approx(1.0, abs=0.03)
    assert rel["sharp"]["change"] > 1.3 * rel["soft"]["change"]  # what change per px alone would count against sharpness


def frames_from(images: list[torch.Tensor], kinds: list[str]) -> list[stability.FrameFigures]:
    stats = stability._FrameStats()
    for i, img in enumerate(images):
        stats.add(i, img)
    return [stability.FrameFigures(i, k, stats.change.get(i), 1.0 if i else None, stats.second.get(i))
            for i, k in enumerate(kinds)]


def test_second_difference_is_zero_for_a_steady_change_and_catches_a_flicker():
    ramp = [torch.full((3, 4, 4), i / 8) for i in range(6)]  # exact in binary
    fr = frames_from(ramp, ["extrapolation"] * 2 + ["interpolation"] * 4)
    assert [f.change for f in fr[1:]] == pytest.approx([255 / 8] * 5)
    assert [f.second_diff for f in fr[1:-1]] == pytest.approx([0.0] * 4, abs=1e-12)
    assert fr[0].change is None and fr[0].second_diff is None and fr[-1].second_diff is None
    flicker = [img.clone() for img in ramp]
    flicker[3] += 1 / 16  # one frame 16 grey levels too bright
    fr = frames_from(flicker, ["interpolation"] * 6)
    assert fr[3].second_diff == pytest.approx(2 * 255 / 16)
    assert fr[2].second_diff == pytest.approx(255 / 16) and fr[4].second_diff == pytest.approx(255 / 16)


def test_segments_are_runs_of_one_kind_with_their_means():
    ramp = [torch.full((3, 4, 4), i / 8) for i in range(6)]  # exact in binary
    segs = stability.segments(frames_from(ramp, ["extrapolation"] * 2 + ["interpolation"] * 3 + ["extrapolation"]))
    assert [(s.kind, s.first, s.last) for s in segs] == [("extrapolation", 0, 1), ("interpolation", 2, 4),
                                                         ("extrapolation", 5, 5)]
    assert segs[1].change == pytest.approx(255 / 8) and segs[1].change_per_px == pytest.approx(255 / 8)
    assert segs[2].second_diff is None  # the last frame has no successor


def test_bench_stability_on_a_tiny_scene(tmp_path):
    scene = write_tiny_scene(tmp_path / "s", views=2)
    r = run("bench", "stability", scene, "-t", "swing", "-n", "12", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["model"] == "classic" and len(out["frames"]) == 12
    kinds = [f["kind"] for f in out["frames"]]
    assert set(kinds) == {"interpolation", "extrapolation"}  # the swing leaves the span of the inputs
    assert sum(s["last"] - s["first"] + 1 for s in out["segments"]) == 12
    assert all(f["change"] > 0 and f["motion_px"] > 0 for f in out["frames"][1:])
    assert all(f["rigid_change"] > 0 for f in out["frames"][1:]) and out["frames"][0]["rigid_change"] is None
    for kind, m in out["by_kind"].items():
        assert 0.2 < m["relative"] < 5  # a render that follows the camera: its change is of the rigid move's order
    # the middle plane of the scene's [2, 20] range in disparity; the camera steps of a swing
    assert out["middle_depth"] == pytest.approx(2 / (1 / 2 + 1 / 20))
    assert set(out["by_kind"]) == {"interpolation", "extrapolation"}
    table = run("bench", "stability", scene, "-t", "swing", "-n", "12")
    assert table.exit_code == 0, table.output
    assert "per segment" in table.stdout and "extrapolation" in table.stdout and "change / px" in table.stdout
    header = next(line for line in table.stdout.splitlines() if "frames" in line and "kind" in line)
    assert "rigid change" in header and "relative" in header


def test_bench_stability_bad_options(tmp_path):
    scene = write_tiny_scene(tmp_path / "s", views=2)
    r = run("bench", "stability", scene, "-t", "swing", "--near", "1")
    assert r.exit_code == 2 and "Error: give both --near and --far, or neither" in r.stderr
    r = run("bench", "stability", scene, "-t", "nowhere.yaml")
    assert r.exit_code == 1 and "Error: trajectory file nowhere.yaml does not exist" in r.stderr
    r = run("bench", "stability", scene, "-t", "swing", "-n", "2")
    assert r.exit_code == 2 and "Invalid value for '-n' / '--num-frames'" in r.stderr


def test_bench_stability_markdown_into_the_readme_block(tmp_path):
    scene = write_tiny_scene(tmp_path / "s", views=2)
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- stability:begin -->\nold\n<!-- stability:end -->\nrest\n")
    out = tmp_path / "stability.md"
    r = run("bench", "stability", scene, "-t", "swing", "-n", "8", "--out", out, "--readme", readme)
    assert r.exit_code == 0, r.output
    md = out.read_text()
    assert md.startswith(f"<!-- generated by `fadiv bench stability {scene} -t swing -n 8 --out {out}`")
    assert "| frames | segment | change | motion (px) | change / px |" in md
    assert "| **interpolation** |" in md and "| **extrapolation** |" in md
    text = readme.read_text()
    assert "old" not in text and md.rstrip() in text and text.endswith("<!-- stability:end -->\nrest\n")
    readme.write_text("# no markers\n")
    r = run("bench", "stability", scene, "-t", "swing", "-n", "8", "--readme", readme)
    assert r.exit_code == 1
    assert f"Error: {readme} has no <!-- stability:begin --> ... <!-- stability:end --> block" in r.stderr


def test_bench_stability_refuses_a_bad_range_before_rendering(tmp_path):
    scene = write_tiny_scene(tmp_path / "s", views=2)
    r = run("bench", "stability", scene, "-t", "swing", "--near", "5", "--far", "2")
    assert r.exit_code == 2 and "Error: --near/--far: near (5) must be less than far (2)" in r.stderr
