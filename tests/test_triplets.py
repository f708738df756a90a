"""RealEstate10k evaluation protocol: `fadiv triplets` draws a fixed list, `fadiv eval --triplets` scores it per task."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from fadiv_cli.cli import cli
from fadiv_cli.errors import SceneError
from fadiv_cli.evaluation.triplets import Triplet, draw_triplets, read_triplets
from fadiv_cli.scenes.realestate import read_realestate
from tests.test_presets import write_re10k


def _index(root):
    return {txt.stem: [f.timestamp for f in read_realestate(txt)[1]] for txt in root.glob("*.txt")}


def test_the_same_seed_draws_the_same_list_with_the_paper_gaps(tmp_path):
    root = write_re10k(tmp_path / "test", ["a", "b", "c"], n=30)
    out1, out2, out3 = (tmp_path / f"t{i}.txt" for i in range(3))
    for out, seed in ((out1, 7), (out2, 7), (out3, 8)):
        r = CliRunner().invoke(cli, ["triplets", str(root), "-o", str(out), "--count", "20", "--seed", str(seed)])
        assert r.exit_code == 0, r.output
    assert out1.read_text() == out2.read_text() and out1.read_text() != out3.read_text()
    tri = read_triplets(out1)
    assert [t.task for t in tri] == ["interpolation"] * 20 + ["extrapolation"] * 20
    stamps = _index(root)
    for t in tri:
        s0, s1, tg = (stamps[t.sequence].index(x) for x in (*t.sources, t.target))
        if t.task == "interpolation":
            assert min(s0, s1) < tg < max(s0, s1) and all(4 <= abs(tg - s) <= 13 for s in (s0, s1))
        else:
            assert 3 <= abs(s1 - s0) <= 5 and 5 <= abs(tg - s1) <= 7 and abs(tg - s0) > abs(tg - s1)
    fixed = draw_triplets(root, 10, seed=1, tasks=("interpolation",), interp_gap=5)
    for t in fixed:
        s0, s1, tg = (stamps[t.sequence].index(x) for x in (*t.sources, t.target))
        assert (tg - s0, s1 - tg) == (5, 5)


def test_eval_triplets_reports_metrics_per_task(tmp_path):
    root = write_re10k(tmp_path / "test", ["a", "b"], n=30)
    lst = tmp_path / "t.txt"
    assert CliRunner().invoke(cli, ["triplets", str(root), "-o", str(lst), "--count", "2"]).exit_code == 0
    r = CliRunner().invoke(cli, ["eval", str(root), "--triplets", str(lst), "--model", "fadiv-test-tiny",
                                 "--allow-untrained", "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.stdout)
    assert set(res["tasks"]) == {"interpolation", "extrapolation"}
    for m in res["tasks"].values():
        assert m["count"] == 2 and 0 < m["psnr"] < 60 and 0 < m["ssim"] <= 1 and m["lpips"] is None
    r = CliRunner().invoke(cli, ["eval", str(root), "--triplets", str(lst), "--model", "nearest"])
    assert r.exit_code == 0, r.output
    assert "interpolation: 2 triplets, PSNR" in r.output and "extrapolation: 2 triplets" in r.output


def test_bad_triplet_lists_are_clear_errors(tmp_path):
    root = write_re10k(tmp_path / "test", ["a"], n=30)
    bad = tmp_path / "bad.txt"
    bad.write_text("# x\na sideways 1 2 3\n")
    with pytest.raises(SceneError, match="line 2: task must be"):
        read_triplets(bad)
    bad.write_text("a interpolation 1000000 1033366\n")
    with pytest.raises(SceneError, match="line 1: expected 5 fields"):
        read_triplets(bad)
    missing = tmp_path / "m.txt"
    missing.write_text(Triplet("nope", "interpolation", ("1", "2"), "3").line() + "\n")
    r = CliRunner().invoke(cli, ["eval", str(root), "--triplets", str(missing), "--model", "nearest"])
    assert r.exit_code == 1 and "sequence nope" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(cli, ["eval", str(root), "--triplets", str(missing), "--inputs", "0,1", "--model", "nearest"])
    assert r.exit_code == 2
    r = CliRunner().invoke(cli, ["triplets", str(root), "-o", str(tmp_path / "x.txt"), "--interp-gap", "20"])
    assert r.exit_code == 1 and "41 frames" in r.output
