"""`fadiv bench quality --readme`: the README's table is the command's output, spliced between markers."""

from __future__ import annotations

from test_eval import TINY_TASKS, run, scene4, write_definition  # noqa: F401  (scene4 is a fixture)


def test_readme_block_is_replaced_with_the_generated_table(scene4, tmp_path):
    d = write_definition(tmp_path / "q.yaml", scene4, TINY_TASKS)
    readme = tmp_path / "README.md"
    readme.write_text("# x\n\nbefore\n<!-- quality:begin -->\nold numbers\n<!-- quality:end -->\nafter\n")
    out = tmp_path / "quality.md"
    r = run("bench", "quality", "--definition", d, "--models", "nearest", "--out", out, "--readme", readme)
    assert r.exit_code == 0, r.output
    text = readme.read_text()
    assert "old numbers" not in text
    assert text.startswith("# x\n\nbefore\n<!-- quality:begin -->\n")
    assert text.endswith("<!-- quality:end -->\nafter\n")
    assert out.read_text().rstrip() in text


def test_readme_without_markers_is_refused_before_any_work(scene4, tmp_path):
    d = write_definition(tmp_path / "q.yaml", scene4, TINY_TASKS)
    readme = tmp_path / "README.md"
    readme.write_text("# no markers\n")
    r = run("bench", "quality", "--definition", d, "--models", "nearest", "--readme", readme)
    assert r.exit_code == 1
    assert f"Error: {readme} has no <!-- quality:begin --> ... <!-- quality:end --> block" in r.output
    assert readme.read_text() == "# no markers\n"
