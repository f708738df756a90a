"""`fadiv models`: JSON listing and table, through click's CliRunner."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from fadiv_cli.cli import cli
from fadiv_cli.models.registry import list_variants

REQUIRED = {"name", "params", "planes", "views", "soft_masks", "depth_range", "weights"}


def _json():
    result = CliRunner().invoke(cli, ["models", "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_json_lists_every_variant_classic_and_nearest():
    rows = _json()
    assert [r["name"] for r in rows] == ["classic", "nearest"] + [s.name for s in list_variants()]
    for r in rows:
        assert REQUIRED <= set(r), r
    classic = rows[0]
    assert classic["params"] == 0 and classic["soft_masks"] is False and classic["weights"] is None


def test_json_figures_of_the_paper_variants():
    rows = {r["name"]: r for r in _json()}
    f19 = rows["fadiv-19"]
    assert (f19["params"], f19["planes"], f19["views"], f19["soft_masks"]) == (8_707_703, 19, 2, True)
    assert f19["depth_range"] == [1.0, 100.0]
    f13 = rows["fadiv-13-nosm"]
    assert (f13["planes"], f13["soft_masks"], f13["depth_range"]) == (13, False, [0.3, 16.0])
    assert rows["fadiv-19-3view"]["views"] == 3
    assert rows["fadiv-32"]["params"] == 11_447_843
    for r in rows.values():
        assert r["weights"] is None or r["weights"].startswith("weights/")


def test_table_goes_to_stderr_and_names_every_variant():
    result = CliRunner().invoke(cli, ["models"], terminal_width=160)
    assert result.exit_code == 0
    assert result.stdout == ""
    for s in list_variants():
        assert s.name in result.stderr
    assert "8.71M" in result.stderr and "classic" in result.stderr


def test_help():
    result = CliRunner().invoke(cli, ["models", "--help"])
    assert result.exit_code == 0 and "--json" in result.output


@pytest.mark.parametrize("setting,expected", [(None, 1), ("keep", 1), ("system", 0)])
def test_allocator_setting_follows_fadiv_malloc(monkeypatch, setting, expected):
    import fadiv_cli.runtime as runtime

    calls = []
    monkeypatch.setattr(runtime, "keep_freed_memory", lambda: calls.append(1) or True)
    if setting is None:
        monkeypatch.delenv("FADIV_MALLOC", raising=False)
    else:
        monkeypatch.setenv("FADIV_MALLOC", setting)
    result = CliRunner().invoke(cli, ["models", "--json"])
    assert result.exit_code == 0
    assert len(calls) == expected


def test_json_says_what_runs_as_is_and_what_needs_a_checkpoint():
    rows = {r["name"]: r for r in _json()}
    assert (rows["classic"]["runs_as_is"], rows["classic"]["runs"]) == (True, "no weights needed")
    assert (rows["nearest"]["runs_as_is"], rows["nearest"]["runs"]) == (True, "no weights needed")
    assert (rows["plane-select"]["runs_as_is"], rows["plane-select"]["runs"]) == (True, "bundled weights")
    for name in ("fadiv-19", "fadiv-13-nosm", "plane-select-tiny"):
        assert (rows[name]["runs_as_is"], rows[name]["runs"]) == (False, "needs --checkpoint")


def test_json_masks_kind_depth_mapping_and_export():
    rows = {r["name"]: r for r in _json()}
    assert rows["plane-select"]["masks"] == "plane-softmax" and rows["fadiv-19"]["masks"] == "soft-mask"
    assert rows["classic"]["masks"] is None and rows["fadiv-19-nosm"]["masks"] is None
    assert rows["classic"]["depth_units"] == "planes over the scene's own depth range, in its units (no rescale)"
    assert rows["fadiv-19"]["depth_units"].startswith("fixed planes 1-100: the scene is rescaled so its near "
                                                      "depth lands on 1")
    assert rows["nearest"]["depth_units"] == "no planes (no depth plan)"
    assert [n for n, r in rows.items() if r["depth_export"]] == ["classic", "plane-select", "plane-select-tiny"]


def test_table_has_the_runs_column_and_plane_weights_for_plane_select(monkeypatch):
    monkeypatch.setenv("COLUMNS", "120")
    result = CliRunner().invoke(cli, ["models"])
    lines = {ln.split("│")[1].strip(): ln for ln in result.stderr.splitlines() if ln.count("│") > 5}
    assert "planes" in lines["plane-select"] and "as is" in lines["plane-select"]
    assert "soft" in lines["fadiv-19"] and "--checkpoint" in lines["fadiv-19"]
    assert "as is" in lines["classic"] and "scaled" in lines["fadiv-19"]
    assert "exports depth in scene units with: classic, plane-select." in " ".join(result.stderr.split())


def test_advice_names_only_models_that_run():
    from fadiv_cli.models.catalog import models_with

    assert models_with("has_depth") == ["classic", "plane-select"]  # not plane-select-tiny: it needs weights
    assert models_with("has_masks") == ["plane-select"]
