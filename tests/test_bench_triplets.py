"""`fadiv bench quality` with RealEstate10k triplet sets (--triplets/--split, `triplets:` in the
definition), how it finds its definition, and its former-name note."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from fadiv_cli.cli import cli
from test_eval import TINY_TASKS, scene4, write_definition  # noqa: F401  (scene4 is a fixture)
from tests.test_presets import write_re10k

REPO = Path(__file__).resolve().parents[1]


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture
def split(tmp_path):
    """A RealEstate10k test split of two sequences and a triplet list drawn from it."""
    root = write_re10k(tmp_path / "re10k" / "test", ["a", "b"], n=24, w=40, h=30)
    r = invoke("triplets", root, "-o", tmp_path / "triplets.txt", "--count", 2)
    assert r.exit_code == 0, r.output
    return root, tmp_path / "triplets.txt"


def eval_tasks(root, triplets, model):
    r = invoke("eval", root, "--triplets", triplets, "--model", model, "--json")
    assert r.exit_code == 0, r.output
    return json.loads(r.stdout)["tasks"]


def test_bench_quality_runs_a_triplet_list_as_fadiv_eval_does(split, tmp_path):
    root, triplets = split
    out = tmp_path / "q.md"
    r = invoke("bench", "quality", "--triplets", triplets, "--split", root, "--models", "nearest,classic", "--out", out)
    assert r.exit_code == 0, r.output
    md = out.read_text()
    assert "**RealEstate10k protocol**" in md and "| set | task | triplets | nearest | classic |" in md
    for model, col in (("nearest", 0), ("classic", 1)):
        tasks = eval_tasks(root, triplets, model)
        for task, m in tasks.items():
            row = next(ln for ln in md.splitlines() if ln.startswith(f"| test | {task} | 2 |"))
            assert row.split(" | ")[3 + col].strip(" |") == f"{m['psnr']:.2f} / {m['ssim']:.3f}"
    assert "held-out real views" not in md.lower()  # no scene definition was run

    r = invoke("bench", "quality", "--triplets", triplets, "--split", root, "--models", "classic", "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["definition"] is None and data["triplet_sets"][0]["key"] == "test"
    got = data["runs"][0]["triplets"][0]
    assert got["key"] == "test" and got["skipped"] is None
    assert got["tasks"]["interpolation"]["psnr"] == pytest.approx(eval_tasks(root, triplets, "classic")
                                                                  ["interpolation"]["psnr"])


def test_definition_triplets_entry_beside_its_scenes(split, scene4, tmp_path):
    root, triplets = split
    (tmp_path / "def").mkdir()
    d = write_definition(tmp_path / "def" / "q.yaml", scene4, TINY_TASKS[:2],
                         triplets={"synthetic": {"split": str(root), "list": "../triplets.txt"}})
    r = invoke("bench", "quality", "--definition", d, "--models", "nearest", "--no-loose")
    assert r.exit_code == 0, r.output
    assert "| tiny | interpolation | 1 |" in r.stdout and "| synthetic | extrapolation | 2 |" in r.stdout

    bad = tmp_path / "def" / "bad.yaml"
    bad.write_text(yaml.safe_dump({"data": str(tmp_path), "triplets": {"x": {"split": "re10k/test"}}}))
    r = invoke("bench", "quality", "--definition", bad, "--models", "nearest")
    assert r.exit_code == 1 and f"Error: benchmark definition {bad}, triplets x: needs `split:`" in r.output
    gone = tmp_path / "def" / "gone.yaml"
    gone.write_text(yaml.safe_dump({"data": str(tmp_path), "triplets": {"x": {"split": "nope", "list": "t.txt"}}}))
    r = invoke("bench", "quality", "--definition", gone, "--models", "nearest")
    assert r.exit_code == 1 and f"split folder {tmp_path / 'nope'} does not exist" in r.output


def test_triplets_and_split_go_together(split):
    root, triplets = split
    for args in (["--triplets", triplets], ["--split", root]):
        r = invoke("bench", "quality", *args, "--models", "nearest")
        assert r.exit_code == 2 and "--triplets FILE and --split DIR go together" in r.output


def test_definition_is_found_in_the_source_tree_or_named_in_the_error(tmp_path, monkeypatch):
    import fadiv_cli
    from fadiv_cli.evaluation.definition import definition_file
    from fadiv_cli.evaluation.definition import BenchmarkDefinitionError

    monkeypatch.chdir(tmp_path)
    assert definition_file(None) == REPO / "benchmarks" / "quality.yaml"
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "benchmarks" / "quality.yaml").write_text("scenes: {}\n")
    assert definition_file(None) == Path("benchmarks/quality.yaml")  # the current folder's comes first
    (tmp_path / "benchmarks" / "quality.yaml").unlink()
    monkeypatch.setattr(fadiv_cli, "__file__", str(tmp_path / "site" / "fadiv_cli" / "__init__.py"))
    with pytest.raises(BenchmarkDefinitionError, match="pass --definition FILE .* or --triplets FILE --split DIR"):
        definition_file(None)


def test_definition_yaml_errors_are_one_line(tmp_path):
    bad = tmp_path / "q.yaml"
    bad.write_text("scenes: {a: [1, 2}\n")
    r = invoke("bench", "quality", "--definition", bad, "--models", "nearest")
    assert r.exit_code == 1 and r.output.startswith(f"Error: benchmark definition {bad} is not valid YAML (")
    assert "line 1" in r.output and len(r.output.strip().splitlines()) == 1
    bad.write_bytes(b"\xff\xfe\x00\x00garbage\x00\x00")
    r = invoke("bench", "quality", "--definition", bad, "--models", "nearest")
    assert r.exit_code == 1 and f"benchmark definition {bad}" in r.output and "Traceback" not in r.output


def test_bench_notes_a_former_model_name(split):
    root, triplets = split
    r = invoke("bench", "quality", "--triplets", triplets, "--split", root, "--models", "fadiv-default-tiny")
    assert r.stderr.splitlines()[0] == ("Note: model 'fadiv-default-tiny' is now called 'plane-select-tiny'; "
                                        "the old name still works")
    r = invoke("bench", "speed", "--variants", "fadiv-default-tiny", "--e2e", "", "--resolution", "32x24", "--planes",
               "4", "--batches", "1", "--repeats", "1", "--frames", "2", "--matmul-size", "64", "--json")
    assert r.exit_code == 0, r.output
    assert r.stderr.splitlines()[0].startswith("Note: model 'fadiv-default-tiny' is now called 'plane-select-tiny'")
    assert [f["model"] for f in json.loads(r.stdout)["forward"]] == ["plane-select-tiny"]


def test_a_three_view_model_skips_the_triplet_sets_with_a_note(split):
    from conftest import StandIn
    from fadiv_cli.evaluation.definition import Definition, TripletSet
    from fadiv_cli.evaluation.report import markdown_table
    from fadiv_cli.evaluation.runner import run_benchmark

    root, triplets = split
    definition = Definition(source=None, data=root, crop=0, scenes=[],
                            triplet_sets=[TripletSet("test", root, triplets)])
    two, three = StandIn(views=2, depth_range=(1.0, 100.0), name="two"), StandIn(views=3, name="three")
    runs = run_benchmark(definition, [("two", two), ("three", three)])
    assert runs[1].triplets[0].skipped == "takes 3 views, triplets have 2 sources" and three.calls == 0
    assert set(runs[0].triplets[0].tasks) == {"interpolation", "extrapolation"} and two.calls == 4
    md = markdown_table(definition, runs, {}, "fadiv bench quality")
    assert "| test | interpolation | 2 | " in md and md.count(" n/a |") == 2
    assert "- `three` did not run triplet set `test`: takes 3 views, triplets have 2 sources" in md
