"""The bad-input corpus: every case gets its exact error, its exit code, and leaves nothing behind.

Each case builds its broken input in a fresh folder from the tiny exact scene of conftest.py, runs
the CLI through click's CliRunner, and checks (1) the exit code, (2) the one-line `Error: ...`
message (a regular expression over the whole line), (3) no traceback, and (4) that the output
folder holds nothing new (no partial file, no temporary file).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
from click.testing import CliRunner

from conftest import write_tiny_scene
from fadiv_cli.cli import cli


def scene_json(folder: Path) -> dict:
    return json.loads((folder / "scene.json").read_text())


def put_scene(folder: Path, data: dict) -> None:
    (folder / "scene.json").write_text(json.dumps(data))


def edit_view(key, value, view=0):
    def f(d):
        d["views"][view][key] = value
        return d

    return f


def mutate(fn):
    def setup(sc: Path):
        put_scene(sc, fn(scene_json(sc)))
        return []

    return setup


def raw_scene(text: str):
    def setup(sc: Path):
        (sc / "scene.json").write_text(text)
        return []

    return setup


def replace_image(content: bytes | None = None, truncate: bool = False):
    def setup(sc: Path):
        p = sc / "v0.png"
        if truncate:
            data = p.read_bytes()
            p.write_bytes(data[: len(data) // 3])
        elif content is None:
            p.unlink()
        else:
            p.write_bytes(content)
        return []

    return setup


def big_image(sc: Path):
    import cv2
    import numpy as np

    cv2.imwrite(str(sc / "v0.png"), np.zeros((64, 64, 3), np.uint8))  # square, but K is stated for 48x32
    d = scene_json(sc)
    d["views"][0].update(width=48, height=32)
    put_scene(sc, d)
    return []


def write_file(name: str, text: str, extra: list[str]):
    def setup(sc: Path):
        (sc / name).write_text(text)
        return [a.replace("{sc}", str(sc)) for a in extra]

    return setup


def args(*extra):
    return lambda sc: [a.replace("{sc}", str(sc)) for a in extra]


def corrupt_checkpoint(sc: Path):
    (sc / "bad.safetensors").write_bytes(b"\x00garbage" * 10)
    return ["--checkpoint", str(sc / "bad.safetensors")]


def wrong_variant_checkpoint(sc: Path):
    from fadiv_cli.checkpoint import save_checkpoint
    from fadiv_cli.models.registry import build_variant, get_variant

    spec = get_variant("fadiv-test-tiny")
    save_checkpoint(sc / "tiny.safetensors", build_variant("fadiv-test-tiny"), "fadiv-test-tiny", spec.config)
    return ["--checkpoint", str(sc / "tiny.safetensors"), "--model", "fadiv-19"]


RENDER = ["render", "{sc}/scene.json", "--views", "v0,v2", "-n", "2", "-o", "{out}/out.mp4"]

# (case id, setup(scene folder) -> extra args, base args or None for RENDER, env, exit code, message regex)
CASES = [
    ("missing-scene", args(), ["render", "{sc}/nope.json", "-o", "{out}/out.mp4"], {}, 1,
     r"scene .*nope\.json does not exist: .*"),
    ("missing-image", replace_image(None), None, {}, 1,
     r"pose file .*scene\.json, view 'v0': image .*v0\.png does not exist: fix the 'image' path \(relative to scene\.json\)"),
    ("corrupt-image", replace_image(b"this is not a png" * 20), None, {}, 1,
     r"image .*v0\.png cannot be (decoded|read).*"),
    ("truncated-image", replace_image(truncate=True), None, {}, 1, r"image .*v0\.png .*(corrupt|truncated).*"),
    ("image-size-vs-K", big_image, None, {}, 1, r".*v0\.png.*64x64.*"),
    ("empty-pose-file", raw_scene(""), None, {}, 1, r".*scene\.json is empty.*"),
    ("truncated-pose-file", raw_scene('{"views": [{"name": "v0", "image": "v0.png", "K": [[48, 0'), None, {}, 1,
     r".*scene\.json is not valid JSON.*"),
    ("nan-in-pose", mutate(edit_view("t", [float("nan"), 0, 0])), None, {}, 1, r".*scene\.json.*(NaN|finite).*"),
    ("inf-in-pose", mutate(edit_view("t", [1e999, 0, 0])), None, {}, 1, r".*scene\.json.*(inf|finite).*"),
    ("R-not-rotation", mutate(edit_view("R", [[1, 0, 0], [0, 2, 0], [0, 0, 1]])), None, {}, 1,
     r".*scene\.json.*not a rotation.*"),
    ("R-reflection", mutate(edit_view("R", [[-1, 0, 0], [0, 1, 0], [0, 0, 1]])), None, {}, 1,
     r".*scene\.json.*(det|reflection|not a rotation).*"),
    ("negative-focal", mutate(edit_view("K", [[-48, 0, 23.5], [0, 48, 15.5], [0, 0, 1]])), None, {}, 1,
     r".*scene\.json.*focal.*"),
    ("singular-K", mutate(edit_view("K", [[48, 0, 23.5], [0, 0, 15.5], [0, 0, 1]])), None, {}, 1,
     r".*scene\.json.*(focal|singular).*"),
    ("duplicate-view-names", mutate(edit_view("name", "v1")), None, {}, 1,
     r"pose file .*scene\.json: view name 'v1' appears 2 times: give every view a unique name"),
    ("unknown-view-name", args(), ["render", "{sc}/scene.json", "--views", "v0,zz", "-o", "{out}/out.mp4"], {}, 1,
     r"--views v0,zz: view 'zz' is not in scene .*: the views are v0, v1, v2.*"),
    ("view-index-out-of-range", args(), ["render", "{sc}/scene.json", "--views", "0,7", "-o", "{out}/out.mp4"], {}, 1,
     r".*view index 7 is out of range.*"),
    ("zero-baseline", mutate(edit_view("t", [-0.4, 0.0, 0.0], view=0)), None, {}, 1,
     r".*'v0' and 'v2' .*same position.*"),
    ("near-not-positive", args("--near", "0", "--far", "5"), None, {}, 1, r".*near must be > 0.*"),
    ("near-above-far", args("--near", "6", "--far", "5"), None, {}, 1, r".*near \(6\.0\) must be smaller than far \(5\.0\).*"),
    ("only-near", args("--near", "1"), None, {}, 2, r"give both --near and --far, or neither"),
    ("scene-bad-depth-range", mutate(lambda d: {**d, "depth_range": [5, 1]}), None, {}, 1, r".*scene\.json.*near.*far.*"),
    ("zero-frames", args(), ["render", "{sc}/scene.json", "--views", "v0,v2", "-n", "0", "-o", "{out}/out.mp4"], {}, 1,
     r".*0 frames.*"),
    ("zero-frames-file", write_file("t.yaml", "kind: interpolate\nframes: 0\n", []),
     ["render", "{sc}/scene.json", "--views", "v0,v2", "-t", "{sc}/t.yaml", "-o", "{out}/out.mp4"], {}, 1, r".*t\.yaml.*0 frames.*"),
    ("unknown-trajectory-kind", write_file("t.yaml", "kind: zigzag\n", []),
     ["render", "{sc}/scene.json", "--views", "v0,v2", "-t", "{sc}/t.yaml", "-o", "{out}/out.mp4"], {}, 1,
     r".*unknown kind 'zigzag': the known kinds are .*"),
    ("unknown-trajectory-name", args(), ["render", "{sc}/scene.json", "-t", "loopdeloop", "-o", "{out}/out.mp4"], {}, 1,
     r"unknown trajectory 'loopdeloop'.*"),
    ("output-folder-missing", args(), ["render", "{sc}/scene.json", "-o", "{out}/no/such/dir/out.mp4"], {}, 1,
     r"output folder .*no/such/dir does not exist: create it first"),
    ("output-folder-read-only", args(), ["render", "{sc}/scene.json", "-o", "/sys/fadiv-out.mp4"], {}, 1,
     r"output folder /sys is not writable: choose another -o"),
    ("output-exists", lambda sc: [], ["render", "{sc}/scene.json", "-o", "{sc}/v0.png.mp4"], {}, 1,
     r"output .*v0\.png\.mp4 already exists: pass --overwrite to replace it"),
    ("frames-exist", lambda sc: [], ["render", "{sc}/scene.json", "--views", "v0,v2", "-n", "2", "-o", "{sc}/frames/"], {}, 1,
     r"output folder .*frames already holds 1 of 2 frames: pass --resume .*"),
    ("unsupported-extension", args(), ["render", "{sc}/scene.json", "-o", "{out}/out.gif"], {}, 1,
     r"output .*out\.gif has unsupported extension '\.gif'.*"),
    ("resume-with-video", args("--resume"), None, {}, 2, r"--resume works with a frames folder.*"),
    ("corrupt-checkpoint", corrupt_checkpoint, None, {}, 1, r".*bad\.safetensors.*"),
    ("checkpoint-wrong-variant", wrong_variant_checkpoint, None, {}, 1, r".*fadiv-test-tiny.*fadiv-19.*|.*fadiv-19.*fadiv-test-tiny.*"),
    ("two-views-to-3view-model", args("--model", "fadiv-19-3view", "--allow-untrained"), None, {}, 2,
     r"model fadiv-19-3view takes 3 input views, but --views names 2"),
    ("masks-of-nosm", args("--model", "fadiv-19-nosm", "--allow-untrained", "--masks", "{out}/m"), None, {}, 2,
     r"model fadiv-19-nosm has no soft masks to export.*"),
    ("masks-of-classic", args("--masks", "{out}/m"), None, {}, 2, r"model classic has no soft masks to export.*"),
    ("untrained-variant", args("--model", "fadiv-19"), None, {}, 1, r".*fadiv-19.*(--allow-untrained).*"),
    ("unknown-model", args("--model", "fadiv-99"), None, {}, 1, r".*fadiv-99.*"),
    ("ffmpeg-missing", args(), None, {"FADIV_FFMPEG": "/nonexistent/ffmpeg"}, 1, r"ffmpeg was not found.*-o DIR/"),
    ("too-large-for-memory", args(), None, {"FADIV_MEMORY_LIMIT": "1M"}, 1,
     r"rendering 48x32 with \d+ planes needs about .* GiB per frame, but only .* is available: pass --scale 0\.\d\d.*"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input(tmp_path, monkeypatch, case):
    name, setup, base, env, code, pattern = case
    sc = tmp_path / "scene"
    write_tiny_scene(sc)
    out = tmp_path / "out"
    out.mkdir()
    if name == "output-exists":
        (sc / "v0.png.mp4").write_bytes(b"old")
    if name == "frames-exist":
        (sc / "frames").mkdir()
        import shutil

        shutil.copy(sc / "v0.png", sc / "frames" / "000000.png")
    extra = setup(sc)
    base_args = base if base is not None else RENDER
    argv = [a.replace("{sc}", str(sc)).replace("{out}", str(out)) for a in base_args] + [
        a.replace("{out}", str(out)) for a in extra
    ]
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    before = sorted(p.name for p in sc.rglob("*"))
    result = CliRunner().invoke(cli, argv)
    text = (result.stderr or result.output).strip()
    assert result.exit_code == code, f"{argv}\n{result.output}"
    assert "Traceback" not in result.output
    lines = [ln for ln in text.splitlines() if ln.startswith("Error: ")]
    assert len(lines) == 1, text
    assert re.fullmatch(pattern, lines[0][len("Error: "):]), lines[0]
    assert list(out.iterdir()) == [], f"left behind: {list(out.iterdir())}"
    assert sorted(p.name for p in sc.rglob("*")) == before


def test_corpus_is_large_enough():
    assert len(CASES) >= 25
