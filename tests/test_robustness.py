"""The bad-input corpus: every case gets its exact error, its exit code, and leaves nothing behind.

Each case builds its broken input in a fresh folder from the tiny exact scene of conftest.py, runs
the CLI through click's CliRunner, and checks (1) the exit code, (2) the one-line `Error: ...`
message, exactly ({tmp} stands for the test's folder; a trailing ... for a prefix), (3) no traceback, and (4) that the output
folder holds nothing new (no partial file, no temporary file).
"""

from __future__ import annotations

import json
import os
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
    from fadiv_cli.models.registry import build_model, get_variant

    spec = get_variant("fadiv-test-tiny")
    save_checkpoint(sc / "tiny.safetensors", build_model(spec.config, "fadiv-test-tiny"), "fadiv-test-tiny", spec.config)
    return ["--checkpoint", str(sc / "tiny.safetensors"), "--model", "fadiv-19"]


RENDER = ["render", "{sc}/scene.json", "--views", "v0,v2", "-n", "2", "-o", "{out}/out.mp4"]

# (case id, setup(scene folder) -> extra args, base args or None for RENDER, env, exit code, message)
CASES = [
    ("missing-scene", args(), ["render", "{sc}/nope.json", "-o", "{out}/out.mp4"], {}, 1,
     "scene {tmp}/scene/nope.json does not exist: give a scene folder or pose file (scene.json, transforms.json, poses_bounds.npy, a COLMAP text model (cameras.txt + images.txt, or sparse/0/), Middlebury cameras.txt / cameras_pseudo.txt / *_par.txt / calib.txt, or a RealEstate10k <sequence>.txt)"),
    ("missing-image", replace_image(None), None, {}, 1,
     "pose file {tmp}/scene/scene.json, view 'v0': image {tmp}/scene/v0.png does not exist: fix the 'image' path (relative to scene.json)"),
    ("corrupt-image", replace_image(b"this is not a png" * 20), None, {}, 1,
     "image {tmp}/scene/v0.png cannot be decoded (corrupt or truncated?): replace the file"),
    ("truncated-image", replace_image(truncate=True), None, {}, 1, "image {tmp}/scene/v0.png is truncated (the PNG has no IEND chunk): copy or export the file again"),
    ("image-size-vs-K", big_image, None, {}, 1, "pose file {tmp}/scene/scene.json, view 'v0': image {tmp}/scene/v0.png is 64x64 but the pose file gives its camera for 48x32, a different aspect ratio: use the images the poses were made for, or fix the stated size"),
    ("empty-pose-file", raw_scene(""), None, {}, 1, "pose file {tmp}/scene/scene.json is empty: write the scene as JSON (see the scene.json format)"),
    ("truncated-pose-file", raw_scene('{"views": [{"name": "v0", "image": "v0.png", "K": [[48, 0'), None, {}, 1,
     "pose file {tmp}/scene/scene.json is not valid JSON (line 1, column 58: Expecting ',' delimiter): fix the file (a truncated file ends early)"),
    ("nan-in-pose", mutate(edit_view("t", [float("nan"), 0, 0])), None, {}, 1, "pose file {tmp}/scene/scene.json, view 'v0': t contains NaN or inf: fix the pose or remove the view"),
    ("inf-in-pose", mutate(edit_view("t", [1e999, 0, 0])), None, {}, 1, "pose file {tmp}/scene/scene.json, view 'v0': t contains NaN or inf: fix the pose or remove the view"),
    ("R-not-rotation", mutate(edit_view("R", [[1, 0, 0], [0, 2, 0], [0, 0, 1]])), None, {}, 1,
     "pose file {tmp}/scene/scene.json, view 'v0': R is not a rotation (max |R^T R - I| = 3, must be below 0.001): give an orthonormal world-to-camera rotation"),
    ("R-reflection", mutate(edit_view("R", [[-1, 0, 0], [0, 1, 0], [0, 0, 1]])), None, {}, 1,
     "pose file {tmp}/scene/scene.json, view 'v0': R is a reflection (det R = -1), not a rotation: the camera axes must be right-handed (x right, y down, z forward); flip the sign of one axis in the source"),
    ("negative-focal", mutate(edit_view("K", [[-48, 0, 23.5], [0, 48, 15.5], [0, 0, 1]])), None, {}, 1,
     "pose file {tmp}/scene/scene.json, view 'v0': focal length must be positive, got fx=-48, fy=48: fix K (fx = K[0][0] and fy = K[1][1], in pixels)"),
    ("singular-K", mutate(edit_view("K", [[48, 0, 23.5], [0, 0, 15.5], [0, 0, 1]])), None, {}, 1,
     "pose file {tmp}/scene/scene.json, view 'v0': focal length must be positive, got fx=48, fy=0: fix K (fx = K[0][0] and fy = K[1][1], in pixels)"),
    ("duplicate-view-names", mutate(edit_view("name", "v1")), None, {}, 1,
     "pose file {tmp}/scene/scene.json: view name 'v1' appears 2 times: give every view a unique name"),
    ("unknown-view-name", args(), ["render", "{sc}/scene.json", "--views", "v0,zz", "-o", "{out}/out.mp4"], {}, 1,
     "--views v0,zz: view 'zz' is not in scene {tmp}/scene/scene.json: the views are v0, v1, v2 (or 0-based indices 0-2)"),
    ("view-index-out-of-range", args(), ["render", "{sc}/scene.json", "--views", "0,7", "-o", "{out}/out.mp4"], {}, 1,
     "--views 0,7: view index 7 is out of range: scene {tmp}/scene/scene.json has 3 views (indices 0-2)"),
    ("zero-baseline", mutate(edit_view("t", [-0.4, 0.0, 0.0], view=0)), None, {}, 1,
     "--views v0,v2: views 'v0' and 'v2' are at the same position (zero baseline), so depth cannot be seen: pick views taken from different places"),
    ("near-not-positive", args("--near", "0", "--far", "5"), None, {}, 2, "--near/--far: near must be positive, got near=0: give 0 < near < far"),
    ("near-above-far", args("--near", "6", "--far", "5"), None, {}, 2, "--near/--far: near (6) must be less than far (5): give 0 < near < far"),
    ("only-near", args("--near", "1"), None, {}, 2, "give both --near and --far, or neither"),
    ("scene-bad-depth-range", mutate(lambda d: {**d, "depth_range": [5, 1]}), None, {}, 1, "pose file {tmp}/scene/scene.json, depth_range: near (5) must be less than far (1): give 0 < near < far"),
    ("zero-frames", args(), ["render", "{sc}/scene.json", "--views", "v0,v2", "-n", "0", "-o", "{out}/out.mp4"], {}, 1,
     "trajectory interpolate has 0 frames: give at least 1 (frames: N in the file, or -n/--num-frames)"),
    ("zero-frames-file", write_file("t.yaml", "kind: interpolate\nframes: 0\n", []),
     ["render", "{sc}/scene.json", "--views", "v0,v2", "-t", "{sc}/t.yaml", "-o", "{out}/out.mp4"], {}, 1, "trajectory file {tmp}/scene/t.yaml has 0 frames: give at least 1 (frames: N in the file, or -n/--num-frames)"),
    ("unknown-trajectory-kind", write_file("t.yaml", "kind: zigzag\n", []),
     ["render", "{sc}/scene.json", "--views", "v0,v2", "-t", "{sc}/t.yaml", "-o", "{out}/out.mp4"], {}, 1,
     "trajectory file {tmp}/scene/t.yaml: unknown kind 'zigzag': the known kinds are interpolate, extrapolate, spiral, swing, poses"),
    ("unknown-trajectory-name", args(), ["render", "{sc}/scene.json", "-t", "loopdeloop", "-o", "{out}/out.mp4"], {}, 1,
     "unknown trajectory 'loopdeloop': give a trajectory file (YAML/JSON, nerfstudio camera_path.json, RealEstate10k .txt) or a built-in name (interpolate, extrapolate, spiral, swing)"),
    ("output-folder-read-only", args(), ["render", "{sc}/scene.json", "-o", "/sys/fadiv-out.mp4"], {}, 1,
     "output folder /sys is not writable: choose another -o"),
    ("output-exists", lambda sc: [], ["render", "{sc}/scene.json", "-o", "{sc}/v0.png.mp4"], {}, 1,
     "output {tmp}/scene/v0.png.mp4 already exists: pass --overwrite to replace it"),
    ("frames-exist", lambda sc: [], ["render", "{sc}/scene.json", "--views", "v0,v2", "-n", "2", "-o", "{sc}/frames/"], {}, 1,
     "output folder {tmp}/scene/frames already holds 1 of 2 frames: pass --resume to keep them and render the rest, or --overwrite to render all again"),
    ("unsupported-extension", args(), ["render", "{sc}/scene.json", "-o", "{out}/out.gif"], {}, 1,
     "output {tmp}/out/out.gif has unsupported extension '.gif': use .mp4 for a video, or end the path with / to write frames"),
    ("resume-with-video", args("--resume"), None, {}, 2, "--resume works with a frames folder (-o DIR/), not with a video file"),
    ("corrupt-checkpoint", corrupt_checkpoint, None, {}, 1, "checkpoint {tmp}/scene/bad.safetensors is corrupt or truncated (SafetensorError: Error while deserializing header: header too large); re-save or re-download it"),
    ("checkpoint-wrong-variant", wrong_variant_checkpoint, None, {}, 1, "checkpoint {tmp}/scene/tiny.safetensors holds variant 'fadiv-test-tiny', not the asked 'fadiv-19': ask for --model fadiv-test-tiny or pass a checkpoint of fadiv-19"),
    ("two-views-to-3view-model", args("--model", "fadiv-19-3view", "--allow-untrained"), None, {}, 2,
     "model fadiv-19-3view takes 3 input views, but --views names 2"),
    ("masks-of-nosm", args("--model", "fadiv-19-nosm", "--allow-untrained", "--masks", "{out}/m"), None, {}, 2,
     "model fadiv-19-nosm has no soft masks to export: drop --masks/--mask-video, or use a soft-mask variant such as fadiv-19 with --checkpoint PATH (or plane-select, which runs as is: its masks are per-plane weights)"),
    ("masks-of-classic", args("--masks", "{out}/m"), None, {}, 2, "model classic has no soft masks to export: drop --masks/--mask-video, or use a soft-mask variant such as fadiv-19 with --checkpoint PATH (or plane-select, which runs as is: its masks are per-plane weights)"),
    ("untrained-variant", args("--model", "fadiv-19"), None, {}, 1, "variant fadiv-19 has no trained weights: pass --checkpoint PATH or --allow-untrained to run it with random weights"),
    ("unknown-model", args("--model", "fadiv-99"), None, {}, 1, "unknown model 'fadiv-99'; known models: classic,..."),
    ("ffmpeg-missing", args(), None, {"FADIV_FFMPEG": "/nonexistent/ffmpeg"}, 1, "ffmpeg was not found, so no video can be written: reinstall imageio-ffmpeg (pip install imageio-ffmpeg), or write frames instead with -o DIR/"),
    ("too-large-for-memory", args("--model", "fadiv-test-tiny", "--allow-untrained"), None, {"FADIV_MEMORY_LIMIT": "1M"}, 1,
     "rendering 48x32 with 4 planes needs about 3.3 MiB per frame, but only 1.0 MiB is available: pass --scale 0.49 (or smaller)"),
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
    got = lines[0][len("Error: "):]
    want = pattern.replace("{tmp}", str(tmp_path))
    if want.endswith("..."):
        assert got.startswith(want[:-3]), got
    else:
        assert got == want
    assert list(out.iterdir()) == [], f"left behind: {list(out.iterdir())}"
    assert sorted(p.name for p in sc.rglob("*")) == before


def test_corpus_is_large_enough():
    assert len(CASES) >= 25


# ---------------------------------------------------------------- inputs that used to crash or mislead, now read


def test_exif_orientation_is_applied_like_a_viewer(tmp_path):
    """Every EXIF orientation: load_image and image_size give the image as displayed (as cv2.imread shows it)."""
    import cv2
    import numpy as np
    from PIL import Image

    from fadiv_cli.scenes.base import image_size, load_image

    rng = np.random.default_rng(0)
    stored = (rng.random((20, 40, 3)) * 255).astype(np.uint8)
    stored[:5, :8] = 255  # an asymmetric mark
    for orientation in range(1, 9):
        p = tmp_path / f"o{orientation}.jpg"
        im = Image.fromarray(stored)
        exif = im.getexif()
        exif[0x0112] = orientation
        im.save(p, exif=exif.tobytes(), quality=95)
        shown = cv2.imread(str(p), cv2.IMREAD_COLOR)[..., ::-1]  # cv2 applies the orientation
        img = load_image(p)
        assert tuple(img.shape[1:]) == shown.shape[:2], orientation
        assert image_size(p) == (shown.shape[1], shown.shape[0]), orientation
        got = (img.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        assert np.abs(got.astype(int) - shown.astype(int)).max() <= 1, orientation


def test_exif_rotated_photo_refused_against_a_landscape_camera(tmp_path):
    """A portrait-tagged JPEG whose K was stated for the stored (landscape) size: a clear aspect-ratio error."""
    from PIL import Image

    sc = tmp_path / "scene"
    write_tiny_scene(sc)
    im = Image.open(sc / "v0.png").convert("RGB")
    exif = im.getexif()
    exif[0x0112] = 6
    im.save(sc / "v0.jpg", exif=exif.tobytes())
    d = scene_json(sc)
    d["views"][0].update(image="v0.jpg", width=48, height=32)  # K stated for the stored size
    put_scene(sc, d)
    r = CliRunner().invoke(cli, ["render", str(sc / "scene.json"), "--views", "v0,v2", "-n", "2",
                                 "-o", str(tmp_path / "o.mp4")])
    assert r.exit_code == 1
    assert f"image {sc}/v0.jpg is 32x48 but the pose file gives its camera for 48x32, a different aspect ratio" \
        in r.output


def test_text_encodings_accepted(tmp_path):
    """A BOM (UTF-8 or UTF-16) in a Middlebury file, a scene.json and a trajectory is read as text."""
    import codecs

    from fadiv_cli.scenes import load_scene
    from fadiv_cli.trajectories import load_trajectory
    from scene_writers import known_cameras, write_middlebury

    p = write_middlebury(tmp_path / "mb", known_cameras(2))
    p.write_bytes(codecs.BOM_UTF8 + p.read_bytes())
    assert len(load_scene(p).views) == 2
    sc = write_tiny_scene(tmp_path / "s")
    sc.write_bytes(codecs.BOM_UTF8 + sc.read_bytes())
    scene = load_scene(sc)
    t = tmp_path / "t.yaml"
    t.write_bytes("kind: interpolate\nframes: 3\n".encode("utf-16"))
    assert len(load_trajectory(str(t), scene.views[:2]).cameras) == 3


def test_yaml_numbers_without_a_dot_are_numbers():
    from fadiv_cli.errors import FadivError
    from fadiv_cli.textio import parse_yaml

    doc = parse_yaml("a: 1e-300\nb: 1E5\nc: -2e3\nd: 12\ne: 1.5\nf: 1e\ng: .inf\nh: 1_000\ni: 1.2.3\n", "t.yaml")
    assert doc == {"a": 1e-300, "b": 1e5, "c": -2000.0, "d": 12, "e": 1.5, "f": "1e", "g": float("inf"),
                   "h": 1000, "i": "1.2.3"}
    assert isinstance(doc["a"], float) and isinstance(doc["d"], int)
    with pytest.raises(FadivError, match=r"^file f\.yaml is refused as YAML \(lists or mappings nested more than 64"):
        parse_yaml("[" * 100 + "]" * 100, "f.yaml", what="file")


def test_bounded_messages():
    from fadiv_cli.textio import shorten

    assert shorten(10**5000) == "an integer of about 5000 digits"
    assert len(shorten(list(range(10**6)))) <= 80
    assert shorten("x" * 10**6).endswith("...") and len(shorten("x" * 10**6)) == 80


_RUN_ALL = """
import json, sys
from click.testing import CliRunner
from fadiv_cli.cli import cli
print(json.dumps([[r.exit_code, r.output] for r in (CliRunner().invoke(cli, a) for a in json.loads(sys.argv[1]))]))
"""


def test_any_file_name_renders_whatever_the_locale(tmp_path):
    """Non-UTF-8 bytes in the scene's path, and UTF-8 names under LC_ALL=C (cv2.imread used to crash on both)."""
    import shutil
    import subprocess
    import sys

    write_tiny_scene(tmp_path / "s")
    weird = os.fsencode(tmp_path) + b"/\xff\xfe"
    shutil.copytree(os.fsencode(tmp_path / "s"), weird)
    shutil.copytree(tmp_path / "s", tmp_path / "\u00e9t\u00e9")
    runs = []
    for folder in (os.fsdecode(weird), str(tmp_path / "\u00e9t\u00e9")):
        runs.append(["render", f"{folder}/scene.json", "--views", "v0,v2", "-n", "2", "-o", f"{folder}/out.mp4"])
    repo = Path(__file__).resolve().parents[1]
    env = {**os.environ, "LC_ALL": "C", "LANG": "C", "PYTHONPATH": str(repo)}
    proc = subprocess.run([sys.executable, "-c", _RUN_ALL, json.dumps(runs)], cwd=repo, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for (code, output), argv in zip(json.loads(proc.stdout.strip().splitlines()[-1]), runs):
        assert code == 0, output
        assert os.path.getsize(os.fsencode(argv[-1])) > 0
