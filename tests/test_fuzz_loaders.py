"""Property: every pose-file loader and the trajectory loader, fed random or mutated documents, either
return a valid scene / trajectory or raise one one-line FadivError; never another exception.

Each loader gets a valid seed document (written by tests/scene_writers.py) and hypothesis draws
(a) random bytes, (b) byte-level mutations of the seed (flips, insertions, deletions, truncation),
(c) token-level mutations (numbers replaced by NaN, inf, 1e400, 5000-digit integers, negative
values, words; lines dropped or repeated), and for JSON/YAML documents (d) structural mutations (a
random value put at a random place, keys dropped). `make test` runs FAST examples per loader with a
fixed seed (derandomized, so the suite is reproducible); `-m slow` runs SLOW examples each, random.
"""

from __future__ import annotations

import copy
import json
import math
import shutil

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import write_tiny_scene
from scene_writers import (known_cameras, write_colmap, write_llff, write_middlebury, write_nerfstudio,
                           write_realestate)
from fadiv_cli.errors import FadivError, SceneError
from fadiv_cli.scenes import load_scene
from fadiv_cli.trajectories import load_trajectory

FAST, SLOW = 200, 2000

SPECIAL_TOKENS = ["nan", "NaN", "inf", "-inf", "1e400", "-1e400", "1e-400", "0", "-0", "-1", "1e308", "1e-300",
                  "9" * 5000, "1" * 400, "x", "", "0x10", "1e", "--1", "3.5", "-7", "2147483648", "1e12", "1e-12",
                  "\u00e9", "\ufeff", "\x00", "[", "{", "}", "]", ",", ":", "#", "&a", "*a", "!!python/none"]
SPECIAL_VALUES = [float("nan"), float("inf"), -float("inf"), 0, -1, 1e308, 1e-300, 10**400,
                  "", "x", None, True, [], {}, [1, 2], [[1, 2, 3]] * 3, -0.0, 1e12, 2**63, "1e400"]


# ------------------------------------------------------------------------------------ strategies

def json_values(max_leaves: int = 6):
    leaf = st.one_of(st.sampled_from(SPECIAL_VALUES).map(copy.deepcopy), st.none(), st.booleans(), st.integers(-10**6, 10**6),
                     st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12))
    return st.recursive(leaf, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                      st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                        max_leaves=max_leaves)


def _paths(obj, prefix=()):
    """Every path (tuple of keys/indices) into a JSON-like object, the root included."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


def _set(obj, path, value, delete=False):
    if not path:
        return value
    parent = obj
    for k in path[:-1]:
        parent = parent[k]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return obj


@st.composite
def structural(draw, seed_obj):
    """The seed document with a few values replaced, deleted, or given a new key."""
    obj = json.loads(json.dumps(seed_obj))
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(obj))
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if op == "delete" and path:
            obj = _set(obj, path, None, delete=True)
        elif op == "add":
            target = obj
            for k in path:
                target = target[k]
            if isinstance(target, dict):
                target[draw(st.text(max_size=8))] = draw(json_values())
            elif isinstance(target, list):
                target.append(draw(json_values()))
            else:
                obj = _set(obj, path, draw(json_values()))
        else:
            obj = _set(obj, path, draw(json_values()))
    return obj


@st.composite
def byte_mutations(draw, seed: bytes):
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "insert", "delete", "truncate", "duplicate"]))
        i = draw(st.integers(0, max(0, len(data) - 1)))
        if op == "flip" and data:
            data[i] = draw(st.integers(0, 255))
        elif op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "delete":
            del data[i:i + draw(st.integers(1, 16))]
        elif op == "truncate":
            del data[i:]
        elif op == "duplicate":
            data[i:i] = data[i:i + draw(st.integers(1, 64))]
    return bytes(data)


@st.composite
def token_mutations(draw, seed: bytes):
    lines = seed.decode().splitlines()
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["token", "token", "token", "drop", "repeat", "split"]))
        if op == "token":
            toks = lines[i].split(" ")
            j = draw(st.integers(0, len(toks) - 1))
            toks[j] = draw(st.one_of(st.sampled_from(SPECIAL_TOKENS), st.text(max_size=6),
                                     st.floats().map(repr), st.integers().map(str)))
            lines[i] = " ".join(toks)
        elif op == "drop":
            del lines[i]
        elif op == "repeat":
            lines.insert(i, lines[i])
        else:
            toks = lines[i].split(" ")
            cut = draw(st.integers(0, len(toks)))
            lines[i:i + 1] = [" ".join(toks[:cut]), " ".join(toks[cut:])]
    return ("\n".join(lines) + draw(st.sampled_from(["\n", "", "\r\n"]))).encode("utf-8", "surrogatepass")


def documents(seed: bytes, seed_obj=None, dump=None):
    options = [st.binary(max_size=600), byte_mutations(seed)]
    try:
        seed.decode("utf-8")
        options.append(token_mutations(seed))
    except UnicodeDecodeError:
        pass
    if seed_obj is not None:
        options.append(structural(seed_obj).map(dump))
    return st.one_of(*options)


def dump_json(obj) -> bytes:
    return json.dumps(obj).encode()


def dump_yaml(obj) -> bytes:
    return yaml.safe_dump(obj, allow_unicode=True).encode()


# ------------------------------------------------------------------------------------ checks

def assert_valid_scene(scene):
    assert scene.views
    for v in scene.views:
        c = v.camera
        assert c.width > 0 and c.height > 0
        assert all(math.isfinite(float(x)) for x in list(c.K.flatten()) + list(c.R.flatten()) + list(c.t))
        assert float(c.K[0, 0]) > 0 and float(c.K[1, 1]) > 0
    if scene.depth_range is not None:
        near, far = scene.depth_range
        assert 0 < near < far and math.isfinite(far)


def outcome(fn) -> str:
    """'ok' or 'error' (a one-line FadivError); any other exception fails the test."""
    try:
        result = fn()
    except FadivError as e:
        msg = str(e)
        assert msg and "\n" not in msg and "\r" not in msg, repr(msg)
        assert len(msg) < 2000, f"message of {len(msg)} characters"
        return "error"
    return result


def load_and_check(path):
    def run():
        assert_valid_scene(load_scene(path))
        return "ok"

    return outcome(run)


# ------------------------------------------------------------------------------------ fixtures

@pytest.fixture(scope="module")
def formats(tmp_path_factory):
    """name -> (file to mutate, seed bytes, seed object or None, dump, path to load)."""
    root = tmp_path_factory.mktemp("fuzz")
    cams = known_cameras(3)
    out = {}
    p = write_tiny_scene(root / "scene_json")
    out["scene.json"] = (p, p.read_bytes(), json.loads(p.read_text()), dump_json, p)
    p = write_nerfstudio(root / "nerfstudio", cams)
    out["nerfstudio"] = (p, p.read_bytes(), json.loads(p.read_text()), dump_json, p)
    p = write_middlebury(root / "middlebury", cams)
    out["middlebury"] = (p, p.read_bytes(), None, None, p)
    model = write_colmap(root / "colmap", cams)
    for name in ("cameras.txt", "images.txt"):
        q = model / name
        out[f"colmap-{name}"] = (q, q.read_bytes(), None, None, root / "colmap")
    p = write_realestate(root / "re10k", "seq", cams, [1000, 2000, 3000])
    out["realestate10k"] = (p, p.read_bytes(), None, None, p)
    calib_dir = root / "middlebury2014"
    calib_dir.mkdir()
    for i in range(2):
        shutil.copy(root / "middlebury" / f"view{i}.png", calib_dir / f"im{i}.png")
    calib = (calib_dir / "calib.txt")
    calib.write_text("cam0=[52 0 19.5; 0 52 14.5; 0 0 1]\ncam1=[52 0 21.5; 0 52 14.5; 0 0 1]\ndoffs=2\n"
                     "baseline=193.0\nwidth=40\nheight=30\nndisp=70\nvmin=3\nvmax=60\n")
    out["middlebury2014"] = (calib, calib.read_bytes(), None, None, calib)
    p = write_llff(root / "llff", known_cameras(3, centred=True))
    out["llff"] = (p, p.read_bytes(), None, None, p)
    # sanity: every seed loads
    for name, (_, _, _, _, target) in out.items():
        assert load_and_check(target) == "ok", name
    return out


@pytest.fixture(scope="module")
def traj_views(tmp_path_factory):
    sc = load_scene(write_tiny_scene(tmp_path_factory.mktemp("fuzz_traj") / "s"))
    return [sc.views[0], sc.views[2]], sc.depth_range


TRAJ_SEEDS = {
    "yaml": ({"kind": "spiral", "frames": 4, "fps": 24, "radius": [0.5, 0.3], "turns": 1.5, "focus": 4.0}, dump_yaml),
    "yaml-poses": ({"kind": "poses", "fps": 10, "poses": [
        {"K": [[48, 0, 23.5], [0, 48, 15.5], [0, 0, 1]], "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [-0.1, 0, 0]},
        {"R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [-0.3, 0, 0]}]}, dump_yaml),
    "json": ({"kind": "extrapolate", "frames": 3, "range": [-0.5, 1.5]}, dump_json),
    "camera_path": ({"render_height": 32, "render_width": 48, "seconds": 1.0, "camera_path": [
        {"camera_to_world": [1, 0, 0, 0.1, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "fov": 50.0, "aspect": 1.5},
        {"camera_to_world": [1, 0, 0, 0.3, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "fov": 50.0, "aspect": 1.5}]},
        dump_json),
}


def _fuzz_settings(n, slow):
    return settings(max_examples=n, deadline=None, database=None, derandomize=not slow,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                           HealthCheck.data_too_large, HealthCheck.filter_too_much])


LOADERS = ["scene.json", "nerfstudio", "middlebury", "middlebury2014", "colmap-cameras.txt", "colmap-images.txt",
           "realestate10k", "llff"]


def _pose_file_property(formats, name, data):
    path, seed, obj, dump, target = formats[name]
    if name == "llff":
        doc = data.draw(st.one_of(documents(seed), llff_arrays(seed)), label="document")
    else:
        doc = data.draw(documents(seed, obj, dump), label="document")
    try:
        path.write_bytes(doc)
        load_and_check(target)
    finally:
        path.write_bytes(seed)


@st.composite
def llff_arrays(draw, seed: bytes):
    """poses_bounds.npy arrays: the seed's values with some replaced, or random shapes."""
    import io

    arr = np.load(io.BytesIO(seed))
    if draw(st.booleans()):
        rows = draw(st.integers(0, 4))
        cols = draw(st.sampled_from([0, 1, 15, 16, 17, 20]))
        arr = np.asarray(draw(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=rows * cols,
                                       max_size=rows * cols)), dtype=np.float64).reshape(rows, cols)
    else:
        arr = arr.copy()
        for _ in range(draw(st.integers(1, 4))):
            i, j = draw(st.integers(0, arr.shape[0] - 1)), draw(st.integers(0, arr.shape[1] - 1))
            arr[i, j] = draw(st.one_of(st.sampled_from([float(v) for v in (0, -1, 1e308, 1e-300, 1e12)]
                                                       + [float("nan"), float("inf")]), st.floats()))
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


LONG = "9" * 5000  # longer than a file name may be (ENAMETOOLONG): the slow fuzz found it in images.txt


@pytest.mark.parametrize("name", ["scene.json", "nerfstudio", "colmap-images.txt", "realestate10k"])
def test_an_image_name_too_long_for_the_file_system_is_a_one_line_error(formats, name):
    """An image name (or frame timestamp) read from the pose file that the system cannot even look
    up: a one-line SceneError naming it shortened, not an OSError traceback."""
    path, seed, obj, dump, target = formats[name]
    if name == "scene.json":
        doc = dump({**obj, "views": [{**obj["views"][0], "image": LONG}] + obj["views"][1:]})
    elif name == "nerfstudio":
        doc = dump({**obj, "frames": [{**obj["frames"][0], "file_path": LONG}] + obj["frames"][1:]})
    elif name == "colmap-images.txt":
        assert b"img01.jpg" in seed
        doc = seed.replace(b"img01.jpg", LONG.encode(), 1)
    else:
        assert b"\n1000 " in seed
        doc = seed.replace(b"\n1000 ", f"\n{LONG} ".encode(), 1)
    try:
        path.write_bytes(doc)
        with pytest.raises(SceneError) as e:
            load_scene(target)
        assert outcome(lambda: load_scene(target)) == "error"
    finally:
        path.write_bytes(seed)
    assert "File name too long" in str(e.value) and "9999...9999" not in str(e.value)
    assert len(str(e.value)) < 600, str(e.value)


def test_a_ply_file_path_too_long_for_the_file_system_is_a_warning(formats):
    """nerfstudio's ply_file_path the system cannot look up: the scene loads, without a depth range
    from it, and says so in one shortened line."""
    path, seed, obj, dump, target = formats["nerfstudio"]
    try:
        path.write_bytes(dump({**obj, "ply_file_path": LONG}))
        scene = load_scene(target)
    finally:
        path.write_bytes(seed)
    notes = [w for w in scene.warnings if "ply_file_path" in w]
    assert len(notes) == 1 and "does not exist" in notes[0] and len(notes[0]) < 400, notes


@pytest.mark.parametrize("name", LOADERS)
@_fuzz_settings(FAST, slow=False)
@given(data=st.data())
def test_pose_file_loaders_fail_only_with_one_line_errors(formats, name, data):
    _pose_file_property(formats, name, data)


@pytest.mark.slow
@pytest.mark.parametrize("name", LOADERS)
@_fuzz_settings(SLOW, slow=True)
@given(data=st.data())
def test_pose_file_loaders_fail_only_with_one_line_errors_long(formats, name, data):
    _pose_file_property(formats, name, data)


def _trajectory_property(tmp_path_factory, traj_views, kind, data):
    seed_obj, dump = TRAJ_SEEDS[kind]
    seed = dump(seed_obj)
    doc = data.draw(documents(seed, seed_obj, dump), label="document")
    suffix = ".yaml" if dump is dump_yaml else ".json"
    folder = tmp_path_factory.getbasetemp() / "fuzz_traj_files"
    folder.mkdir(exist_ok=True)
    path = folder / f"t{suffix}"
    path.write_bytes(doc)
    views, depth_range = traj_views

    def run():
        traj = load_trajectory(str(path), views, depth_range=depth_range)
        assert 1 <= len(traj.cameras) <= 100_000
        for c in traj.cameras:
            assert all(math.isfinite(float(x)) for x in list(c.K.flatten()) + list(c.R.flatten()) + list(c.t))
            assert c.width > 0 and c.height > 0
        assert traj.fps is None or (math.isfinite(traj.fps) and traj.fps > 0)
        return "ok"

    outcome(run)


@pytest.mark.parametrize("kind", list(TRAJ_SEEDS))
@_fuzz_settings(FAST, slow=False)
@given(data=st.data())
def test_trajectory_loader_fails_only_with_one_line_errors(tmp_path_factory, traj_views, kind, data):
    _trajectory_property(tmp_path_factory, traj_views, kind, data)


@pytest.mark.slow
@pytest.mark.parametrize("kind", list(TRAJ_SEEDS))
@_fuzz_settings(SLOW, slow=True)
@given(data=st.data())
def test_trajectory_loader_fails_only_with_one_line_errors_long(tmp_path_factory, traj_views, kind, data):
    _trajectory_property(tmp_path_factory, traj_views, kind, data)
