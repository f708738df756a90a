"""`scene.json`, the fadiv scene file.

    {"depth_range": [near, far],                 optional, world units
     "inputs": ["im2", "im6"],                   optional, the views to use as inputs by default
     "views": [{"name": "im2", "image": "im2.png",
                "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
                "R": [[...], [...], [...]], "t": [tx, ty, tz],
                "width": W, "height": H}]}       width/height optional: the size K is given for

Source convention: the fadiv convention itself (`fadiv_cli.geometry`): x ~ K (R X + t), R, t
world-to-camera, OpenCV axes, pixel (0, 0) the centre of the top-left pixel. Image paths are
relative to the file. `name` defaults to the image file name without its extension. Without
width/height, K is for the image as stored; with them, K is rescaled to the image found when the
aspect ratio matches.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.validate import check_camera, finish_scene, fit_to_image, is_image_file
from fadiv_cli.textio import shorten

VIEW_KEYS = {"name", "image", "K", "R", "t", "width", "height"}
TOP_KEYS = {"depth_range", "inputs", "views", "name", "description"}


def read_json(path: Path):
    """Parse a JSON file; a clear SceneError for an empty, truncated or malformed file."""
    from fadiv_cli.textio import parse_json, read_text

    text = read_text(path, "pose file", SceneError, expect="a JSON file")
    if not text.strip():
        raise SceneError(f"pose file {path} is empty: write the scene as JSON (see the scene.json format)")
    return parse_json(text, path, "pose file", SceneError, fix="fix the file (a truncated file ends early)")


def as_tensor(value, shape: tuple[int, ...], where: str, what: str) -> torch.Tensor:
    """A nested list of numbers as a float64 tensor of `shape`, or a SceneError naming `what`."""
    try:
        x = torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError, OverflowError):
        x = None
    if x is None or x.numel() != math.prod(shape):
        dims = "x".join(str(s) for s in shape)
        raise SceneError(f"{where}: {what} must be a {dims} list of numbers, got {shorten(value)}")
    return x.reshape(shape)


def _load_view(v, i: int, path: Path) -> View:
    """View i of a scene.json's "views" list, checked."""
    where = f"pose file {path}, view {i}"
    if not isinstance(v, dict):
        raise SceneError(f"{where}: each view must be an object with image, K, R, t")
    extra = sorted(set(v) - VIEW_KEYS)
    if extra:
        raise SceneError(f"{where}: unknown key {shorten(extra[0], 60)}: the known keys are {', '.join(sorted(VIEW_KEYS))}")
    for key in ("image", "K", "R", "t"):
        if key not in v:
            raise SceneError(f"{where} has no {key!r}: every view needs image, K, R and t")
    if not isinstance(v["image"], str) or not v["image"]:
        raise SceneError(f"{where}: 'image' must be a file name")
    name = v.get("name", Path(v["image"]).stem)
    if not isinstance(name, str) or not name:
        raise SceneError(f"{where}: 'name' must be a non-empty string")
    where = f"pose file {path}, view {shorten(name, 60)}"
    img = path.parent / v["image"]
    found = is_image_file(img, v["image"], where, "fix the 'image' path")
    if not found and img.is_dir():
        raise SceneError(f"{where}: image {img} is a folder, not an image file: fix the 'image' path")
    if not found:
        from fadiv_cli.textio import special_kind

        kind = special_kind(img)
        if kind is not None:
            raise SceneError(f"{where}: image {img} is {kind}, not an image file: give the path of an image file")
        raise SceneError(f"{where}: image {img} does not exist: fix the 'image' path (relative to {path.name})")
    w, h = image_size(img)
    K = as_tensor(v["K"], (3, 3), where, "K")
    R = as_tensor(v["R"], (3, 3), where, "R")
    t = as_tensor(v["t"], (3,), where, "t")
    if ("width" in v) != ("height" in v):
        raise SceneError(f"{where}: give both 'width' and 'height' (the size K is for) or neither")
    if "width" in v:
        try:
            W, H = int(v["width"]), int(v["height"])
        except (TypeError, ValueError, OverflowError):
            raise SceneError(f"{where}: 'width' and 'height' must be integers") from None
        if not (0 < W <= 1_000_000 and 0 < H <= 1_000_000):
            raise SceneError(f"{where}: 'width' and 'height' must be image sizes in pixels (1 to 1000000), "
                             f"got {shorten(v['width'], 40)} x {shorten(v['height'], 40)}")
    else:
        W, H = w, h
    cam = check_camera(Camera(K=K, R=R, t=t, width=W, height=H), where)
    cam = fit_to_image(cam, (w, h), where, img)
    return View(name=name, image_path=img, camera=cam)


def load_scene_json(path: Path) -> Scene:
    """Load a fadiv `scene.json`."""
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, dict) or "views" not in data:
        raise SceneError(f"pose file {path} has no \"views\" list: see the scene.json format "
                         '({"views": [{"name", "image", "K", "R", "t"}, ...]})')
    extra = sorted(set(data) - TOP_KEYS)
    if extra:
        raise SceneError(f"pose file {path}: unknown key {shorten(extra[0], 60)}: the known keys are {', '.join(sorted(TOP_KEYS))}")
    entries = data["views"]
    if not isinstance(entries, list) or not entries:
        raise SceneError(f"pose file {path}: \"views\" must be a non-empty list of views")
    views = [_load_view(v, i, path) for i, v in enumerate(entries)]
    depth_range = data.get("depth_range")
    if depth_range is not None:
        if not isinstance(depth_range, (list, tuple)) or len(depth_range) != 2:
            raise SceneError(f"pose file {path}: depth_range must be [near, far], got {shorten(depth_range)}")
    inputs = data.get("inputs")
    if inputs is not None:
        if not isinstance(inputs, list) or not all(isinstance(n, str) for n in inputs):
            raise SceneError(f"pose file {path}: 'inputs' must be a list of view names")
    return finish_scene(views, depth_range, path, "scene.json", inputs=inputs)
