"""The RealEstate10k protocol at the paper's resolutions and with three sources: `fadiv eval --size
WxH` (and `size:` of a benchmark triplet set) resizes frames and intrinsics before the sweep;
`fadiv triplets --views 3` draws the third source by the training sampler's rule, and
`fadiv eval --triplets` runs fadiv-19-3view on such a list."""

from __future__ import annotations

import json

import pytest
import torch
from click.testing import CliRunner

from fadiv_cli.cli import cli
from fadiv_cli.data import THIRD_SOURCE_GAP
from fadiv_cli.errors import SceneError
from fadiv_cli.evaluation import targets as targets_mod
from fadiv_cli.evaluation.definition import BenchmarkDefinitionError, load_definition
from fadiv_cli.evaluation.triplets import draw_triplets, evaluate_triplets, read_triplets
from fadiv_cli.scenes.realestate import load_realestate, read_realestate
from tests.test_presets import write_re10k


def _index(root):
    return {txt.stem: [f.timestamp for f in read_realestate(txt)[1]] for txt in root.glob("*.txt")}


def test_three_source_triplets_follow_the_training_rule(tmp_path):
    root = write_re10k(tmp_path / "test", ["a", "b"], n=40)
    out = tmp_path / "t3.txt"
    r = CliRunner().invoke(cli, ["triplets", str(root), "-o", str(out), "--count", "25", "--views", "3"])
    assert r.exit_code == 0, r.output
    assert "--views 3" in out.read_text().splitlines()[0]
    tri = read_triplets(out)
    stamps = _index(root)
    lo, hi = THIRD_SOURCE_GAP
    sides = set()
    for t in tri:
        assert len(t.sources) == 3 and len(t.line().split()) == 6
        s = [stamps[t.sequence].index(x) for x in t.sources]
        tg = stamps[t.sequence].index(t.target)
        assert tg not in s and len(set(s)) == 3
        order = sorted(s)
        if t.task == "interpolation":  # the target between two sources 4-13 frames away, the third outside
            left, right = max(x for x in s if x < tg), min(x for x in s if x > tg)
            assert 4 <= tg - left <= 13 and 4 <= right - tg <= 13
            third = next(x for x in s if x not in (left, right))
            assert lo <= min(abs(third - left), abs(third - right)) <= hi
            sides.add("before" if third < left else "after")
        else:  # extrapolation: the third on the side away from the target
            near_first = abs(order[-1] - tg) < abs(order[0] - tg)
            far, mid, close = order if near_first else order[::-1]
            assert 5 <= abs(tg - close) <= 7 and 3 <= abs(close - mid) <= 5 and lo <= abs(mid - far) <= hi
    assert sides == {"before", "after"}
    fixed = draw_triplets(root, 10, seed=1, tasks=("interpolation",), interp_gap=5, num_sources=3)
    for t in fixed:
        s = sorted(stamps[t.sequence].index(x) for x in t.sources)
        tg = stamps[t.sequence].index(t.target)
        gaps = sorted(abs(x - tg) for x in s)
        assert gaps[:2] == [5, 5] and lo <= gaps[2] - 5 <= hi
    # two sources: the list drawn as before three existed (same seed key, same sampler calls)
    two = draw_triplets(root, 5, seed=3)
    assert all(len(t.sources) == 2 for t in two) and two == draw_triplets(root, 5, seed=3, num_sources=2)


def test_eval_triplets_runs_the_3view_variant(tmp_path):
    root = write_re10k(tmp_path / "test", ["a"], n=40)
    lst3, lst2 = tmp_path / "t3.txt", tmp_path / "t2.txt"
    for lst, views in ((lst3, "3"), (lst2, "2")):
        r = CliRunner().invoke(cli, ["triplets", str(root), "-o", str(lst), "--count", "1", "--views", views])
        assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["eval", str(root), "--triplets", str(lst3), "--model", "fadiv-19-3view",
                                 "--allow-untrained", "--json", "--size", "48x32"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert res["size"] == "48x32" and res["model"] == "fadiv-19-3view"
    assert {m["count"] for m in res["tasks"].values()} == {1} and set(res["tasks"]) == {"interpolation",
                                                                                       "extrapolation"}
    r = CliRunner().invoke(cli, ["eval", str(root), "--triplets", str(lst2), "--model", "fadiv-19-3view",
                                 "--allow-untrained"])
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "fadiv-19-3view takes 3 input views, but the triplets have 2 sources: draw a list with " \
           "`fadiv triplets --views 3`" in r.output


def test_size_resizes_frames_and_intrinsics_before_the_sweep(tmp_path, monkeypatch):
    root = write_re10k(tmp_path / "test", ["a"], n=40, w=40, h=30)
    lst = tmp_path / "t.txt"
    assert CliRunner().invoke(cli, ["triplets", str(root), "-o", str(lst), "--count", "1",
                                    "--task", "interpolation"]).exit_code == 0
    seen = []
    real = targets_mod.evaluate_views

    def spy(inputs, targets, model, **kw):
        seen.append([(v.camera.width, v.camera.height, tuple(v.image().shape), v.camera.K.clone())
                     for v in inputs + targets])
        return real(inputs, targets, model, **kw)

    monkeypatch.setattr(targets_mod, "evaluate_views", spy)
    tri = read_triplets(lst)
    evaluate_triplets(root, tri, "nearest", size=(80, 45))
    evaluate_triplets(root, tri, "nearest")
    resized, native = seen
    assert all(w == 80 and h == 45 and shape == (3, 45, 80) for w, h, shape, _ in resized)
    assert all(w == 40 and h == 30 and shape == (3, 30, 40) for w, h, shape, _ in native)
    K2, K1 = resized[0][3], native[0][3]
    assert torch.allclose(K2[0, 0], K1[0, 0] * 2) and torch.allclose(K2[1, 1], K1[1, 1] * 1.5)
    assert torch.allclose(K2[0, 2], 2 * (K1[0, 2] + 0.5) - 0.5)  # pixel centres kept
    view = load_realestate(root / "a.txt").views[0]
    assert view.resized(40, 30) is view  # already that size


def test_bad_sizes_and_mixed_lists_are_clear_errors(tmp_path):
    root = write_re10k(tmp_path / "test", ["a"], n=30)
    lst = tmp_path / "t.txt"
    assert CliRunner().invoke(cli, ["triplets", str(root), "-o", str(lst), "--count", "1"]).exit_code == 0
    for bad in ("512", "8x8", "axb"):
        r = CliRunner().invoke(cli, ["eval", str(root), "--triplets", str(lst), "--model", "nearest", "--size", bad])
        assert r.exit_code == 2 and "WIDTHxHEIGHT" in r.output, bad
    lines = lst.read_text().splitlines()
    first = next(ln for ln in lines if not ln.startswith("#")).split()
    mixed = tmp_path / "mixed.txt"
    mixed.write_text(" ".join(first) + "\n" + " ".join(first[:3] + first[2:]) + "\n")
    with pytest.raises(SceneError, match="line 2: 3 sources, while the lines above have 2"):
        read_triplets(mixed)
    r = CliRunner().invoke(cli, ["triplets", str(root), "-o", str(tmp_path / "x.txt"), "--views", "4"])
    assert r.exit_code == 2


def test_definition_triplet_sets_take_a_size(tmp_path):
    (tmp_path / "data" / "split").mkdir(parents=True)
    d = tmp_path / "bench.yaml"
    d.write_text("data: data\ntriplets:\n  t288: {split: split, list: t.txt, size: 512x288}\n"
                 "  native: {split: split, list: t.txt}\n")
    sets = {ts.key: ts for ts in load_definition(d).triplet_sets}
    assert sets["t288"].size == (512, 288) and sets["native"].size is None
    d.write_text("data: data\ntriplets:\n  t: {split: split, list: t.txt, size: big}\n")
    with pytest.raises(BenchmarkDefinitionError, match="triplets t: `size:` must be WIDTHxHEIGHT"):
        load_definition(d)


def test_eval_of_a_scene_takes_a_size_too(tmp_path):
    import cv2
    from conftest import write_tiny_scene

    scene = write_tiny_scene(tmp_path / "scene", width=48, height=32, views=3)
    save = tmp_path / "cmp"
    r = CliRunner().invoke(cli, ["eval", str(scene), "--inputs", "v0,v2", "--targets", "v1", "--model", "classic",
                                 "--size", "96x64", "--save", str(save), "--json"])
    assert r.exit_code == 0, r.output
    shots = sorted(save.glob("*.png"))
    assert len(shots) == 1 and cv2.imread(str(shots[0])).shape[0] == 64  # compared at the asked size
    assert json.loads(r.stdout)["size"] == "96x64"  # the result says the size it was scored at
    r = CliRunner().invoke(cli, ["eval", str(scene), "--inputs", "v0,v2", "--targets", "v1", "--model", "classic",
                                 "--size", "96x64"])
    assert r.exit_code == 0 and "frames resized to 96x64" in r.stdout, r.output
