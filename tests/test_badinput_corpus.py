"""A second bad-input corpus: hostile inputs to every command, each with its exact one-line error and exit code.

Like tests/test_robustness.py, each case builds its input in a fresh folder from the tiny exact
scene of conftest.py and checks (1) the exit code, (2) exactly one `Error: ...` line, equal to the
expected text ({sc} stands for the scene folder, {out} for the output folder, {tmp} for the
test's folder; a trailing ... for a prefix), (3) no traceback, and (4) that nothing was left in
the output folder or beside the inputs. Cases marked "noperm" run the CLI in a subprocess
without the permission-override capabilities (as root, via setpriv), so that permission bits apply.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from conftest import write_tiny_scene
from fadiv_cli.cli import cli

REPO = Path(__file__).resolve().parents[1]
RENDER = ["render", "{sc}/scene.json", "--views", "v0,v2", "-n", "2", "-o", "{out}/out.mp4"]
TRAIN = ["train", "--variant", "fadiv-test-tiny", "--width", "32", "--height", "32", "--batch-size", "2",
         "-o", "{out}/run"]
FOCAL_FIX = "between 0.005 and 10000 times its size"

BOMB = "".join(f"{a}: &{a} [{', '.join(['*' + p] * 9) if p else ', '.join(['x'] * 9)}]\n"
               for p, a in zip([None] + list("abcdefgh"), "abcdefghi")) + "kind: [*i]\n"


def edit_scene(fn):
    def setup(sc: Path):
        p = sc / "scene.json"
        d = json.loads(p.read_text())
        fn(d)
        p.write_text(json.dumps(d))

    return setup


def view0(**kv):
    return edit_scene(lambda d: d["views"][0].update(kv))


def raw_scene(data: bytes):
    return lambda sc: (sc / "scene.json").write_bytes(data)


def write(name: str, data: bytes | str):
    def setup(sc: Path):
        p = sc / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, str):
            p.write_text(data)
        else:
            p.write_bytes(data)

    return setup


def both(*fns):
    def setup(sc: Path):
        for f in fns:
            f(sc)

    return setup


def scene_latin1(sc: Path):
    p = sc / "scene.json"
    d = json.loads(p.read_text())
    d["description"] = "caf\xe9"
    p.write_bytes(json.dumps(d, ensure_ascii=False).encode("latin-1"))


def width_digits(sc: Path):
    p = sc / "scene.json"
    text = p.read_text().replace('"name": "v0",', '"name": "v0", "width": ' + "9" * 5000 + ', "height": 32,', 1)
    p.write_text(text)


def width_1e400(sc: Path):
    p = sc / "scene.json"
    p.write_text(p.read_text().replace('"name": "v0",', '"name": "v0", "width": 1e400, "height": 32,', 1))


def image_is_folder(sc: Path):
    (sc / "v0.png").unlink()
    (sc / "v0.png").mkdir()


def small_scene(sc: Path):
    shutil.rmtree(sc)
    write_tiny_scene(sc, width=6, height=5)


def chmod(name: str, mode: int):
    return lambda sc: os.chmod(sc / name if name else sc, mode)


def read_only_out(sc: Path):
    pass  # the output folder is made read-only by the test (mode "noperm-out")


def R(*extra, traj=None):
    base = list(RENDER)
    if traj:
        base += ["-t", "{sc}/" + traj]
    return base + list(extra)


# (id, setup(scene folder), argv, env, exit code, message, mode: "" in-process, "noperm" subprocess without DAC override)
CASES = [
    # --- YAML / text decoding
    ("yaml-alias-bomb", write("t.yaml", BOMB), R(traj="t.yaml"), {}, 1,
     "trajectory file {sc}/t.yaml is refused as YAML (more than 64 anchors or aliases (&name / *name)): fix the file", ""),
    ("yaml-python-tag", write("t.yaml", 'kind: !!python/object/apply:os.system ["echo hi"]\n'), R(traj="t.yaml"), {}, 1,
     "trajectory file {sc}/t.yaml is not valid YAML (tag tag:yaml.org,2002:python/object/apply:os.system is not "
     "allowed (plain YAML only: no Python objects) at line 1, column 7): fix the file", ""),
    ("trajectory-latin1", write("t.yaml", "kind: interpolate # caf\xe9\n".encode("latin-1")), R(traj="t.yaml"), {}, 1,
     "trajectory file {sc}/t.yaml is not UTF-8 text (byte 0xe9 on line 1; latin-1 or another encoding?): "
     "save it as UTF-8 (a YAML or JSON file)", ""),
    ("scene-latin1", scene_latin1, RENDER, {}, 1,
     "pose file {sc}/scene.json is not UTF-8 text (byte 0xe9 on line 1; latin-1 or another encoding?): save it as "
     "UTF-8 (a JSON file)", ""),
    ("scene-binary", raw_scene(b"\x00\x01\x02binary" * 10), RENDER, {}, 1,
     "pose file {sc}/scene.json is not a text file (it holds binary data): give a JSON file (UTF-8)", ""),
    ("scene-utf16-bad", raw_scene(b"\xff\xfe{\x00\x00\xd8"), RENDER, {}, 1,
     "pose file {sc}/scene.json starts with a UTF-16 byte-order mark but is not valid UTF-16: save it as UTF-8 "
     "(a JSON file)", ""),
    # --- numbers that overflow or make no camera
    ("width-5000-digits", width_digits, RENDER, {}, 1,
     "pose file {sc}/scene.json is not usable JSON (Exceeds the limit (4300 digits) for integer string conversion: "
     "value has 5000 digits): fix the file (a truncated file ends early)", ""),
    ("width-1e400", width_1e400, RENDER, {}, 1,
     "pose file {sc}/scene.json, view 'v0': 'width' and 'height' must be integers", ""),
    ("width-1e20", view0(width=48 * 10**18, height=32 * 10**18), RENDER, {}, 1,
     "pose file {sc}/scene.json, view 'v0': 'width' and 'height' must be image sizes in pixels (1 to 1000000), "
     "got 48000000000000000000 x 32000000000000000000", ""),
    ("K-rescaled-to-nothing", view0(width=960000, height=640000), RENDER, {}, 1,
     "pose file {sc}/scene.json, view 'v0': focal length fx=48 pixels for an image 960000 pixels across (a field of "
     f"view of 180 degrees) is not a camera: give fx in pixels of the image as used, {FOCAL_FIX}", ""),
    ("fx-1e12", edit_scene(lambda d: d["views"][0]["K"][0].__setitem__(0, 1e12)), RENDER, {}, 1,
     "pose file {sc}/scene.json, view 'v0': focal length fx=1e+12 pixels for an image 48 pixels across (a field of "
     f"view of 2.75e-09 degrees) is not a camera: give fx in pixels of the image as used, {FOCAL_FIX}", ""),
    ("fx-1e300-not-singular", edit_scene(lambda d: (d["views"][0]["K"][0].__setitem__(0, 1e300),
                                                    d["views"][0]["K"][1].__setitem__(1, 1e300))), RENDER, {}, 1,
     "pose file {sc}/scene.json, view 'v0': focal length fx=1e+300 pixels for an image 48 pixels across (a field of "
     f"view of 2.75e-297 degrees) is not a camera: give fx in pixels of the image as used, {FOCAL_FIX}", ""),
    ("spiral-focus-1e-300", write("t.yaml", "kind: spiral\nfocus: 1e-300\n"), R(traj="t.yaml"), {}, 1,
     "trajectory file {sc}/t.yaml: focus 1e-300 is 2.5e-300 baselines in front of the cameras (the inputs are 0.4 "
     "apart): give a focus between 0.1 and 1e6 baselines, e.g. the depth of the main subject", ""),
    ("near-far-absurd", lambda sc: None, R("--near", "1e-300", "--far", "1e308"), {}, 2,
     "--near/--far: depth range [1e-300, 1e+308] is outside [1e-12, 1e+12]: give the depths in the scene's units "
     "(e.g. metres)", ""),
    ("near-far-ratio", lambda sc: None, R("--near", "1e-4", "--far", "1e5"), {}, 2,
     "--near/--far: far (100000) is 1e+09 times near (0.0001): planes cannot cover such a range; give far/near of at "
     "most 1e+06", ""),
    ("scene-depth-range-absurd", edit_scene(lambda d: d.update(depth_range=[1e-300, 1e308])), RENDER, {}, 1,
     "pose file {sc}/scene.json, depth_range: depth range [1e-300, 1e+308] is outside [1e-12, 1e+12]: give the "
     "depths in the scene's units (e.g. metres)", ""),
    # --- frame rates and memory limits
    ("fps-nan", lambda sc: None, R("--fps", "nan"), {}, 2,
     "frame rate 'nan' (from --fps) is out of range: give a frame rate between 0.01 and 1000 frames per second", ""),
    ("fps-inf", lambda sc: None, R("--fps", "inf"), {}, 2,
     "frame rate inf (from --fps) is out of range: give a frame rate between 0.01 and 1000 frames per second", ""),
    ("fps-1e-9", lambda sc: None, R("--fps", "1e-9"), {}, 2,
     "frame rate 1e-09 (from --fps) is out of range: give a frame rate between 0.01 and 1000 frames per second", ""),
    ("trajectory-fps-1e-9", write("t.yaml", "kind: interpolate\nfps: 1e-9\n"), R(traj="t.yaml"), {}, 2,
     "frame rate 1e-09 (from trajectory {sc}/t.yaml) is out of range: give a frame rate between 0.01 and 1000 frames "
     "per second", ""),
    ("memory-limit-negative", lambda sc: None, RENDER, {"FADIV_MEMORY_LIMIT": "-5G"}, 2,
     "FADIV_MEMORY_LIMIT='-5G' is not a usable memory limit: give a size from 1M up, e.g. 8G or 512M, or unset it to "
     "use 80 % of the available memory", ""),
    ("memory-limit-inf", lambda sc: None, RENDER, {"FADIV_MEMORY_LIMIT": "inf"}, 2,
     "FADIV_MEMORY_LIMIT='inf' is not a usable memory limit: give a size from 1M up, e.g. 8G or 512M, or unset it to "
     "use 80 % of the available memory", ""),
    ("memory-limit-zero", lambda sc: None, RENDER, {"FADIV_MEMORY_LIMIT": "0"}, 2,
     "FADIV_MEMORY_LIMIT='0' is not a usable memory limit: give a size from 1M up, e.g. 8G or 512M, or unset it to "
     "use 80 % of the available memory", ""),
    # --- outputs in impossible places
    ("output-under-a-file", write("afile", "x"), ["render", "{sc}/scene.json", "-o", "{sc}/afile/out.mp4"], {}, 1,
     "output folder {sc}/afile cannot be made: {sc}/afile is a file, not a folder: choose another -o", ""),
    ("output-deep-under-a-file", write("afile", "x"), ["render", "{sc}/scene.json", "-o", "{sc}/afile/a/b/"], {}, 1,
     "output folder {sc}/afile/a cannot be made: {sc}/afile is a file, not a folder: choose another -o", ""),
    ("masks-under-a-file", write("afile", "x"),
     R("--model", "fadiv-test-tiny", "--allow-untrained", "--masks", "{sc}/afile/m"), {}, 1,
     "masks folder {sc}/afile is not a folder ({sc}/afile is a file): choose another path", ""),
    ("masks-missing-parent", lambda sc: None,
     R("--model", "fadiv-test-tiny", "--allow-untrained", "--masks", "{out}/no/m"), {}, 1,
     "masks folder {out}/no does not exist: create it first", ""),
    ("image-is-a-folder", image_is_folder, RENDER, {}, 1,
     "pose file {sc}/scene.json, view 'v0': image {sc}/v0.png is a folder, not an image file: fix the 'image' path",
     ""),
    # --- eval
    ("eval-crop-too-large", lambda sc: None,
     ["eval", "{sc}/scene.json", "--inputs", "v0,v2", "--targets", "v1", "--crop", "100"], {}, 2,
     "--crop 100 leaves nothing of the 48x32 target images: give a crop below 16", ""),
    ("eval-crop-below-ssim-window", lambda sc: None,
     ["eval", "{sc}/scene.json", "--inputs", "v0,v2", "--targets", "v1", "--crop", "12"], {}, 2,
     "the 48x32 target images after --crop 12 are smaller than SSIM's 11x11 window: give --crop 10 or less", ""),
    ("eval-images-below-ssim-window", small_scene,
     ["eval", "{sc}/scene.json", "--inputs", "v0,v2", "--targets", "v1"], {}, 2,
     "the 6x5 target images are smaller than SSIM's 11x11 window: use larger images", ""),
    ("eval-save-under-a-file", write("afile", "x"),
     ["eval", "{sc}/scene.json", "--inputs", "v0,v2", "--targets", "v1", "--save", "{sc}/afile/cmp"], {}, 1,
     "--save folder {sc}/afile/cmp cannot be made: {sc}/afile is a file, not a folder: choose another folder", ""),
    # --- train
    ("train-iterations-1e400", write("c.yaml", "iterations: 1e400\n"), TRAIN + ["-c", "{sc}/c.yaml"], {}, 2,
     "invalid training configuration: iterations must be a whole number up to 1e+09, got inf", ""),
    ("train-iterations-inf", write("c.yaml", "iterations: .inf\n"), TRAIN + ["-c", "{sc}/c.yaml"], {}, 2,
     "invalid training configuration: iterations must be a whole number up to 1e+09, got inf", ""),
    ("train-lr-nan", write("c.yaml", "lr: .nan\niterations: 2\n"), TRAIN + ["-c", "{sc}/c.yaml"], {}, 2,
     "invalid training configuration: lr must be a finite number, got nan", ""),
    ("train-latin1-config", write("c.yaml", "lr: 1e-3 # caf\xe9\n".encode("latin-1")), TRAIN + ["-c", "{sc}/c.yaml"],
     {}, 2, "training configuration {sc}/c.yaml is not UTF-8 text (byte 0xe9 on line 1; latin-1 or another "
            "encoding?): save it as UTF-8 (a YAML file)", ""),
    ("train-python-tag", write("c.yaml", "lr: !!python/object/apply:os.getcwd []\n"), TRAIN + ["-c", "{sc}/c.yaml"],
     {}, 2, "training configuration {sc}/c.yaml is not valid YAML (tag tag:yaml.org,2002:python/object/apply:os.getcwd "
            "is not allowed (plain YAML only: no Python objects) at line 1, column 5): fix the file", ""),
    # --- synth and batch
    ("synth-100000", lambda sc: None, ["synth", "{out}/syn", "--width", "100000", "--height", "100000"], {}, 2,
     "Invalid value for '--width': 100000 is not in the range 16<=x<=8192.", ""),
    ("batch-report-under-a-file", write("afile", "x"),
     ["batch", "{sc}", "-o", "{out}/b", "-n", "2", "--report", "{sc}/afile/r.json"], {}, 1,
     "--report folder {sc}/afile is not a folder ({sc}/afile is a file): choose another path", ""),
    ("batch-outdir-under-a-file", write("afile", "x"), ["batch", "{sc}", "-o", "{sc}/afile/b", "-n", "2"], {}, 1,
     "output folder {sc}/afile is not a folder ({sc}/afile is a file): choose another path", ""),
    # --- permissions (permission bits enforced even for root)
    ("image-permission-denied", chmod("v0.png", 0), RENDER, {}, 1,
     "image {sc}/v0.png cannot be read: permission denied: make it readable (chmod a+r) or copy it somewhere you can "
     "read", "noperm"),
    ("scene-file-permission-denied", chmod("scene.json", 0), RENDER, {}, 1,
     "pose file {sc}/scene.json cannot be read: permission denied: make it readable (chmod a+r)", "noperm"),
    ("scene-folder-permission-denied", chmod("", 0), ["render", "{sc}", "-n", "2", "-o", "{out}/out.mp4"], {}, 1,
     "scene {sc}: {sc}/scene.json cannot be read: permission denied: make the scene folder and its files readable "
     "(chmod -R a+rX)", "noperm"),
    ("train-into-read-only-folder", read_only_out, TRAIN, {}, 1,
     "cannot create the run folder {out}/run: Permission denied", "noperm-out"),
]


def _noperm_prefix() -> list[str]:
    if os.geteuid() != 0:
        return []
    exe = shutil.which("setpriv")
    if exe is None:
        pytest.skip("running as root without setpriv: permission bits cannot be enforced")
    return [exe, "--bounding-set", "-dac_override,-dac_read_search"]


def run_cli(argv, env):
    """(exit code, output) of the fadiv command, in-process."""
    result = CliRunner().invoke(cli, argv, env=env)
    return result.exit_code, result.output


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def prepare(case, folder: Path):
    name, setup, argv, env, code, pattern, mode = case
    sc = folder / "scene"
    write_tiny_scene(sc)
    out = folder / "out"
    out.mkdir()
    setup(sc)
    argv = [a.replace("{sc}", str(sc)).replace("{out}", str(out)) for a in argv]
    return sc, out, argv, listing(sc)


def restore_modes(*folders: Path) -> None:
    for f in folders:
        for p in [f, *f.rglob("*")]:
            os.chmod(p, 0o755)


# the cases that need permission bits enforced run together in one subprocess (one start-up, not four)
_RUNNER = """
import json, sys
from click.testing import CliRunner
from fadiv_cli.cli import cli
out = []
for argv in json.loads(sys.argv[1]):
    r = CliRunner().invoke(cli, argv)
    out.append([r.exit_code, r.output])
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def noperm_results(tmp_path_factory):
    cases = [c for c in CASES if c[6].startswith("noperm")]
    prepared = {}
    for c in cases:
        folder = tmp_path_factory.mktemp(c[0])
        sc, out, argv, before = prepare(c, folder)
        if c[6] == "noperm-out":
            os.chmod(out, 0o555)
        prepared[c[0]] = (sc, out, argv, before)
    try:
        proc = subprocess.run(_noperm_prefix() + [sys.executable, "-c", _RUNNER,
                                                  json.dumps([p[2] for p in prepared.values()])],
                              cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
                              timeout=300)
    finally:
        for sc, out, _, _ in prepared.values():
            restore_modes(sc, out)
    assert proc.returncode == 0, proc.stderr
    results = json.loads(proc.stdout.strip().splitlines()[-1])
    return {name: (*prepared[name], code, text) for name, (code, text) in zip(prepared, results)}


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_corpus(tmp_path, request, case):
    name, setup, argv, env, code, pattern, mode = case
    if mode.startswith("noperm"):
        sc, out, argv, before, got_code, text = request.getfixturevalue("noperm_results")[name]
    else:
        sc, out, argv, before = prepare(case, tmp_path)
        got_code, text = run_cli(argv, env)
    assert "Traceback" not in text, text
    lines = [ln for ln in text.splitlines() if ln.startswith("Error: ")]
    assert len(lines) == 1, text
    assert got_code == code, f"{argv}\n{text}"
    got = lines[0][len("Error: "):]
    want = pattern.replace("{sc}", str(sc)).replace("{out}", str(out)).replace("{tmp}", str(tmp_path))
    if want.endswith("..."):
        assert got.startswith(want[:-3]), got
    else:
        assert got == want
    assert list(out.iterdir()) == [], f"left behind: {list(out.iterdir())}"
    assert listing(sc) == before, "files appeared or vanished beside the inputs"


def test_corpus_size():
    assert len(CASES) >= 40



@pytest.mark.parametrize("which", ["scene", "trajectory", "output"])
def test_a_path_longer_than_the_file_system_allows_is_a_one_line_error(tmp_path, which):
    """A path argument the system cannot even look up (ENAMETOOLONG): exit 1 and one line naming it
    shortened, no traceback, nothing written."""
    sc, out = tmp_path / "scene", tmp_path / "out"
    write_tiny_scene(sc)
    out.mkdir()
    long = "9" * 5000
    argv = {"scene": ["render", str(sc / long), "-n", "2", "-o", str(out / "o.mp4")],
            "trajectory": ["render", str(sc / "scene.json"), "-t", long, "-n", "2", "-o", str(out / "o.mp4")],
            "output": ["render", str(sc / "scene.json"), "--views", "v0,v2", "-n", "2", "-o", str(out / (long + ".mp4"))]}
    code, text = run_cli(argv[which], {})
    assert "Traceback" not in text, text
    lines = [ln for ln in text.splitlines() if ln.startswith("Error: ")]
    assert len(lines) == 1 and code == 1, text
    assert lines[0].endswith("is longer than the file system allows (File name too long): give a shorter path")
    assert "99999" in lines[0] and "9..." in lines[0] and len(lines[0]) < 300
    assert list(out.iterdir()) == []
