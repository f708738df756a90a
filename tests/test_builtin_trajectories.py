"""Trajectory files shipped in the package: found by name from any folder and from a built wheel."""

from __future__ import annotations

import fnmatch
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import torch

from fadiv_cli.errors import TrajectoryError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import View
from fadiv_cli.trajectories import builtin_trajectory_files, load_trajectory
from scene_writers import known_cameras

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "fadiv_cli" / "trajectories_data"


def make_views():
    return [View(name=f"v{i}", image_path=Path(f"v{i}.png"), camera=Camera.from_lists(K, R, t, w, h))
            for i, (K, R, t, w, h) in enumerate(known_cameras(2))]


def same_cameras(a, b):
    return len(a) == len(b) and all(
        torch.allclose(x.R, y.R) and torch.allclose(x.t, y.t) and torch.allclose(x.K, y.K) for x, y in zip(a, b))


def test_shipped_files_are_listed_by_name():
    files = builtin_trajectory_files()
    assert {"demo", "spiral", "swing", "poses_motorcycle"} <= set(files)
    for name, path in files.items():
        assert path.is_file() and path.stem == name
        assert path.parent.resolve() == DATA.resolve()


def test_name_resolves_from_another_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no trajectories/ folder here
    views = make_views()
    t = load_trajectory("demo", views)
    assert (t.kind, len(t.cameras), t.fps) == ("swing", 72, 24.0)
    by_path = load_trajectory(str(DATA / "demo.yaml"), views)
    assert same_cameras(t.cameras, by_path.cameras)
    assert len(load_trajectory("demo", views, frames=5).cameras) == 5


def test_kind_names_keep_their_defaults():
    # `-t swing` is the swing kind with its defaults (90 frames, range [0, 1]), not swing.yaml's [-0.25, 1.25]
    views = make_views()
    kind = load_trajectory("swing", views)
    assert len(kind.cameras) == 90
    assert not same_cameras(kind.cameras, load_trajectory(str(DATA / "swing.yaml"), views).cameras)


def test_a_path_in_the_current_folder_wins_over_a_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("demo").mkdir()
    with pytest.raises(TrajectoryError, match="trajectory demo is a folder"):
        load_trajectory("demo", make_views())


def test_repo_folder_is_the_shipped_folder():
    # README and Makefile use trajectories/demo.yaml: the repository folder is the packaged one
    assert (REPO / "trajectories").resolve() == DATA.resolve()
    assert sorted(p.name for p in (REPO / "trajectories").glob("*.yaml")) == sorted(p.name for p in DATA.glob("*.yaml"))


def test_package_data_covers_every_shipped_file():
    cfg = tomllib.loads((REPO / "pyproject.toml").read_text())
    globs = cfg["tool"]["setuptools"]["package-data"]["fadiv_cli"]
    for p in DATA.iterdir():
        rel = p.relative_to(REPO / "fadiv_cli").as_posix()
        assert any(fnmatch.fnmatch(rel, g) for g in globs), f"{rel} is not shipped by package-data {globs}"


@pytest.mark.slow
def test_names_work_from_an_installed_wheel(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, src / name)
    shutil.copytree(REPO / "fadiv_cli", src / "fadiv_cli", ignore=shutil.ignore_patterns("__pycache__", "training"))
    pip = [sys.executable, "-m", "pip"]
    subprocess.run(pip + ["wheel", str(src), "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path / "whl")],
                   check=True, capture_output=True)
    wheel = next((tmp_path / "whl").glob("*.whl"))
    target = tmp_path / "site"
    subprocess.run(pip + ["install", "--no-deps", "-q", "--target", str(target), str(wheel)], check=True,
                   capture_output=True)
    code = ("import fadiv_cli, sys; from fadiv_cli.trajectories import builtin_trajectory_files as f; "
            "print(fadiv_cli.__file__); print(sorted(f()))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(target)}).stdout.splitlines()
    assert out[0].startswith(str(target))
    assert {"demo", "spiral", "swing"} <= set(eval(out[1]))
