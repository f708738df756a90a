"""Posed scenes: one loader per pose format, each converting to the fadiv camera convention at load time.

Convention (stated in `fadiv_cli.geometry`): OpenCV axes, x ~ K (R X + t), R, t world-to-camera,
K in pixels of the image as used, pixel (0, 0) the centre of the top-left pixel.

Formats (`load_scene` tells them apart; each module's docstring gives the source convention and
the conversion):

| format | what to pass | module |
|---|---|---|
| fadiv scene.json | the file or its folder | `scene_json` |
| Middlebury multi-view `cameras.txt`, `cameras_pseudo.txt`, `*_par.txt` | the file or its folder | `middlebury` |
| Middlebury 2014 stereo `calib.txt` + im0/im1 | the file or its folder | `middlebury` |
| LLFF `poses_bounds.npy` + images_N/ | the file or its folder | `llff` |
| COLMAP model, text (`cameras.txt` + `images.txt`) or binary (`cameras.bin` + `images.bin`) | the model folder, its images file, or the project folder with `sparse/0` | `colmap` |
| RealEstate10k `<seq>.txt` + `<seq>/<timestamp>.png` | the .txt (frames folder via `frames=`) | `realestate` |
| nerfstudio / NeRF `transforms.json` | the file or its folder | `nerfstudio` |
| Blender (NeRF synthetic) `transforms_train.json` (+ `_val`, `_test`) | the folder or one of the files | `nerfstudio` |
| built-in `skimage:motorcycle` | the string | `builtin` |
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from fadiv_cli.errors import BadOptionError, SceneError
from fadiv_cli.scenes.base import Scene, View, image_size, load_image
from fadiv_cli.scenes.validate import check_baseline, check_camera, check_depth_range, short_list

__all__ = ["Scene", "View", "load_scene", "select_views", "input_views", "ViewChoice", "resolve_view", "load_image", "image_size", "check_camera",
           "check_baseline", "check_depth_range", "detect_format", "FORMATS"]

FORMATS = ("scene.json", "middlebury", "middlebury2014", "llff", "colmap", "realestate10k", "nerfstudio", "blender",
           "skimage")

FOLDER_HINT = ("scene.json, transforms.json, poses_bounds.npy, a COLMAP text model (cameras.txt + images.txt, "
               "or sparse/0/), Middlebury cameras.txt / cameras_pseudo.txt / *_par.txt / calib.txt, "
               "or a RealEstate10k <sequence>.txt")
FORMAT_HINT = ("scene.json, transforms.json (or Blender transforms_train.json), poses_bounds.npy, a COLMAP model "
               "(cameras.txt + images.txt, cameras.bin + images.bin, or sparse/0/), Middlebury cameras.txt / "
               "cameras_pseudo.txt / *_par.txt / calib.txt, or a RealEstate10k <sequence>.txt")


def detect_format(path: Path) -> tuple[str, Path]:
    """(format, file or model folder to load) for a scene path, without loading it.

    Raises:
        SceneError when the path does not exist or holds no scene this package can read.
    """
    path = Path(path)
    if not path.exists():
        raise SceneError(f"scene {path} does not exist: give a scene folder or pose file ({FOLDER_HINT})")
    return _detect_in_folder(path) if path.is_dir() else _detect_file(path)


def _detect_in_folder(path: Path) -> tuple[str, Path]:
    """detect_format for a folder: the pose file or model it holds."""
    from fadiv_cli.scenes.colmap import is_colmap_model, pick_model
    from fadiv_cli.scenes.nerfstudio import BLENDER_SPLITS
    from fadiv_cli.scenes.realestate import is_realestate

    for name, fmt in (("scene.json", "scene.json"), ("transforms.json", "nerfstudio"),
                      ("poses_bounds.npy", "llff")):
        if (path / name).is_file():
            return fmt, path / name
    if any((path / f"transforms_{split}.json").is_file() for split in BLENDER_SPLITS):
        return "blender", path
    if is_colmap_model(path):
        return "colmap", path
    for folder in (path, path / "sparse", path / "colmap" / "sparse"):  # numbered models: the largest
        best, _ = pick_model(folder)
        if best is not None:
            return "colmap", best
    if is_colmap_model(path / "sparse"):
        return "colmap", path / "sparse"
    for model in (path, path / "sparse" / "0", path / "sparse", path / "colmap" / "sparse" / "0"):
        _refuse_empty_colmap_cameras(model)
    for name in ("cameras.txt", "cameras_pseudo.txt"):
        if (path / name).is_file():
            return "middlebury", path / name
    par = sorted(path.glob("*_par.txt"))
    if par:
        return "middlebury", par[0]
    if (path / "calib.txt").is_file():
        return "middlebury2014", path / "calib.txt"
    re10k = [p for p in sorted(path.glob("*.txt")) if is_realestate(p)]
    if len(re10k) == 1:
        return "realestate10k", re10k[0]
    if len(re10k) > 1:
        raise SceneError(f"folder {path} holds {len(re10k)} RealEstate10k camera files: give one of them "
                         f"({short_list([p.name for p in re10k], 5)})")
    photos = [p for p in path.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")]
    if photos:
        raise SceneError(f"no scene found in folder {path}: expected {FORMAT_HINT}; it holds {len(photos)} photo(s) "
                         f"without poses: estimate them with `fadiv poses {path} -o SCENE` (pip install "
                         "'fadiv-cli[sfm]'), then render SCENE")
    raise SceneError(f"no scene found in folder {path}: expected {FORMAT_HINT}")


def _refuse_empty_colmap_cameras(model: Path) -> None:
    """SceneError for a COLMAP text model whose cameras.txt holds no camera."""
    from fadiv_cli.scenes.colmap import empty_colmap_cameras

    cam = empty_colmap_cameras(model)
    if cam is not None:
        raise SceneError(f"COLMAP model {model}: {cam.name} holds no camera (it is empty or only comments), so no view "
                         "of images.txt can be used: export the model again (colmap model_converter --output_type TXT)")


def _detect_file(path: Path) -> tuple[str, Path]:
    """detect_format for a file: by its name, suffix and (for .txt and cameras files) its first lines."""
    from fadiv_cli.scenes.colmap import is_colmap_cameras, is_colmap_model
    from fadiv_cli.scenes.nerfstudio import BLENDER_SPLITS
    from fadiv_cli.scenes.realestate import is_realestate, realestate_columns_problem

    name, suffix = path.name, path.suffix.lower()
    if suffix == ".json" and name.startswith("transforms_") and name[11:-5] in BLENDER_SPLITS:
        return "blender", path.parent
    if suffix == ".json":
        return "json", path  # scene.json or transforms.json: decided on the parsed content
    if suffix == ".npy":
        return "llff", path
    if name == "calib.txt":
        return "middlebury2014", path
    if name in ("images.txt", "cameras.txt") and (path.parent / "images.txt").is_file() \
            and (path.parent / "cameras.txt").is_file() and is_colmap_cameras(path.parent / "cameras.txt"):
        return "colmap", path.parent
    if name in ("images.bin", "cameras.bin", "points3D.bin"):
        if is_colmap_model(path.parent):
            return "colmap", path.parent
        other = "images.bin" if name != "images.bin" else "cameras.bin"
        raise SceneError(f"{path} is part of a COLMAP binary model but {path.parent / other} is missing: give the "
                         "whole model folder as COLMAP writes it (cameras.bin, images.bin, points3D.bin)")
    if name in ("images.txt", "cameras.txt"):
        _refuse_empty_colmap_cameras(path.parent)
    if name == "cameras.txt" and is_colmap_cameras(path):
        raise SceneError(f"{path} is a COLMAP cameras.txt but {path.parent / 'images.txt'} is missing: "
                         "export the whole model as text (colmap model_converter --output_type TXT)")
    if suffix == ".txt":
        if is_realestate(path):
            return "realestate10k", path
        problem = realestate_columns_problem(path)
        if problem:
            raise SceneError(f"{path} looks like a RealEstate10k camera file, but {problem}: each line is timestamp "
                             "fx fy cx cy 0 0 and the 3x4 pose (19 numbers), after a first line with the video URL")
        return "middlebury", path
    raise SceneError(f"cannot tell the scene format of {path}: give {FORMAT_HINT}")


def load_scene(path: Path | str, frames: Path | None = None, *, undistort: bool = True,
               background: tuple[float, float, float] | None = None) -> Scene:
    """Load a posed scene (see `_load_scene`); a file or folder that cannot be read is a SceneError."""
    try:
        return _load_scene(path, frames, undistort=undistort, background=background)
    except PermissionError as e:
        what = f"scene {path}" if str(e.filename or path) == str(path) else f"scene {path}: {e.filename}"
        raise SceneError(f"{what} cannot be read: permission denied: "
                         "make the scene folder and its files readable (chmod -R a+rX)") from None


def _load_scene(path: Path | str, frames: Path | None = None, *, undistort: bool = True,
                background: tuple[float, float, float] | None = None) -> Scene:
    """Load a posed scene from a folder, a pose file, or a built-in name, auto-detecting the format.

    Args:
        path: a folder or pose file (see the table in this module's docstring), or
            `skimage:motorcycle`.
        frames: the image folder for RealEstate10k (default `<seq>/` beside `<seq>.txt`), LLFF
            (default the smallest `images_N/`) or COLMAP scenes.
        undistort: undistort the images of COLMAP cameras with a noticeable lens distortion (see
            `fadiv_cli.scenes.colmap`); False ignores it, with a warning.
        background: RGB in [0, 1] that transparent (RGBA) images are composited over; default
            white for Blender scenes (as that data is meant), else the alpha channel is dropped.
    Returns:
        The Scene, every camera in the fadiv convention, all views of one image size.
    Raises:
        SceneError (or ImageError) naming the file and the fix; BadOptionError for `frames` with
        a format that has no use for it.
    """
    if str(path).startswith("skimage:"):
        from fadiv_cli.scenes.builtin import load_builtin

        if frames is not None:
            raise BadOptionError(f"--frames does not apply to the built-in scene {path}")
        return load_builtin(str(path))
    fmt, target = detect_format(Path(path))
    scene = _load(fmt, target, frames, undistort)
    if fmt == "colmap" and target != Path(path) and target.name.isdigit():
        from fadiv_cli.scenes.colmap import pick_model

        note = pick_model(target.parent)[1]
        if note:
            scene.warnings.insert(0, note)
    if fmt == "blender" and background is None:
        background = (1.0, 1.0, 1.0)
    if background is not None:
        for v in scene.views:
            v.background = tuple(float(c) for c in background)
            v._image = None
    return scene


def _load(fmt: str, target: Path, frames: Path | None, undistort: bool) -> Scene:
    if frames is not None and fmt not in ("realestate10k", "llff", "colmap"):
        raise BadOptionError(f"--frames applies to RealEstate10k, LLFF and COLMAP scenes, not to "
                             f"{target.name if fmt == 'json' else fmt} ({target})")
    if frames is not None and not Path(frames).is_dir():
        raise SceneError(f"frames folder {frames} does not exist: give the folder that holds the images")
    if fmt == "json":
        from fadiv_cli.scenes.nerfstudio import is_nerfstudio, load_nerfstudio
        from fadiv_cli.scenes.scene_json import load_scene_json, read_json

        data = read_json(target)
        if isinstance(data, dict) and "views" in data:
            return load_scene_json(target)
        if is_nerfstudio(data):
            return load_nerfstudio(target, data, undistort=undistort)
        if isinstance(data, dict) and "camera_path" in data:
            raise SceneError(f"{target} is a nerfstudio camera path, not a scene: pass it as the trajectory (-t)")
        raise SceneError(f"pose file {target} is neither a fadiv scene.json (a \"views\" list) nor a "
                         "nerfstudio transforms.json (a \"frames\" list)")
    if fmt == "scene.json":
        from fadiv_cli.scenes.scene_json import load_scene_json

        return load_scene_json(target)
    if fmt == "nerfstudio":
        from fadiv_cli.scenes.nerfstudio import load_nerfstudio

        return load_nerfstudio(target, undistort=undistort)
    if fmt == "blender":
        from fadiv_cli.scenes.nerfstudio import load_blender

        return load_blender(target)
    if fmt == "llff":
        from fadiv_cli.scenes.llff import load_llff

        return load_llff(target, images=frames)
    if fmt == "colmap":
        from fadiv_cli.scenes.colmap import load_colmap

        return load_colmap(target, images=frames, undistort=undistort)
    if fmt == "middlebury":
        from fadiv_cli.scenes.middlebury import load_middlebury

        return load_middlebury(target)
    if fmt == "middlebury2014":
        from fadiv_cli.scenes.middlebury import load_middlebury2014

        return load_middlebury2014(target)
    from fadiv_cli.scenes.realestate import load_realestate

    return load_realestate(target, frames=frames)


IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".tif", ".tiff", ".bmp", ".exr")


def _strip_image_ext(name: str) -> str:
    """'image000.png' -> 'image000'; names without an image extension stay as they are."""
    suffix = Path(name).suffix
    return name[: -len(suffix)] if suffix.lower() in IMAGE_EXTENSIONS else name


def resolve_view(scene: Scene, token: str, label: str) -> View:
    """The view of `scene` that `token` names: the one rule of --views, --inputs and --targets.

    A token is, in this order of precedence, a view name, an image file name, a view name without
    its image extension (either side), or a 0-based index. `label` starts each error message
    ("--views 0,7:", "target").

    Raises:
        SceneError naming the scene and its views for an unknown name or an index out of range.
    """
    token = token.strip()
    stem = _strip_image_ext(token)
    for match in (lambda v: v.name == token, lambda v: v.image_path.name == token,
                  lambda v: _strip_image_ext(v.name) == stem):
        for v in scene.views:
            if match(v):
                return v
    n = len(scene.views)
    if token.isdigit():
        i = int(token)
        if i < n:
            return scene.views[i]
        raise SceneError(f"{label} view index {i} is out of range: scene {scene.source} has {n} views "
                         f"(indices 0-{n - 1})")
    raise SceneError(f"{label} view {token!r} is not in scene {scene.source}: the views are "
                     f"{short_list(scene.names)} (or 0-based indices 0-{n - 1})")


def select_views(scene: Scene, spec: str | None, count: int) -> list[View]:
    """The input views chosen by `spec`, "A,B[,C]": view names (or image file names) or 0-based indices.

    Args:
        scene: the loaded scene.
        spec: comma-separated names or indices; None or "" = the scene's `inputs`, else the first views.
        count: how many views the model takes; 0 = any number from 2 up.
    Raises:
        SceneError for an unknown name or index, or two views at the same position (zero baseline);
        BadOptionError for a repeated view or the wrong number of views.
    """
    if spec is None or not spec.strip():
        if scene.inputs:
            source = f"the 'inputs' of {scene.source}"
            tokens = list(scene.inputs)
            if count and len(tokens) > count:
                tokens = tokens[:count]
        else:
            want = count or 2
            if len(scene.views) < want:
                raise SceneError(f"scene {scene.source} has {len(scene.views)} view(s) but {want} inputs are needed: "
                                 "add views to the scene")
            return check_baseline(scene.views[:want], f"scene {scene.source}")
    else:
        source = f"--views {spec}"
        tokens = [s.strip() for s in spec.split(",")]
        if any(not s for s in tokens):
            raise BadOptionError(f"--views {spec!r} has an empty entry: give view names or 0-based indices "
                                 "separated by commas, e.g. --views 0,1")
    views = [resolve_view(scene, tok, f"{source}:") for tok in tokens]
    seen: dict[str, str] = {}
    for tok, v in zip(tokens, views):
        if v.name in seen:
            raise BadOptionError(f"{source}: view {v.name!r} is given twice ({seen[v.name]!r} and {tok!r}): "
                                 "pick distinct views")
        seen[v.name] = tok
    if count and len(views) != count:
        raise BadOptionError(f"{source}: {len(views)} view(s) given but the model takes {count}: "
                             f"give exactly {count}, e.g. --views {','.join(str(i) for i in range(count))}")
    if not count and len(views) < 2:
        raise BadOptionError(f"{source}: {len(views)} view given, at least 2 are needed: e.g. --views 0,1")
    return check_baseline(views, source)


@dataclass
class ViewChoice:
    """The input views of a render (`input_views`) and why they were taken.

    Attributes:
        views: the views, in order (their images not read yet).
        reason: a sentence saying which and why.
        fitted: True when they were chosen among many views to fit the trajectory (the reason is
            then worth a note), False when named, the scene's `inputs` or its first views.
    """

    views: list[View]
    reason: str
    fitted: bool = False


def input_views(scene: Scene, spec: str | None, count: int | None = None,
                trajectory_for: Callable | None = None) -> ViewChoice:
    """The one rule for a render's input views: `spec` ("A,B[,C]", `select_views`) when given; else
    the scene's `inputs`; else the first views of a scene of up to `choose.FEW_VIEWS` views; else the
    set `choose.choose_views` picks, nearest to the trajectory `trajectory_for(views)` gives for a
    provisional choice (when it is in world coordinates).

    Args:
        count: how many views the model takes; None or 0: as many as the scene's `inputs`, else 2.
    """
    from fadiv_cli.scenes.choose import FEW_VIEWS, WORLD_KINDS, choose_views

    count = count or (len(scene.inputs) if scene.inputs else 2)
    if spec is not None:
        return ViewChoice(select_views(scene, spec, count), f"--views {spec}")
    if scene.inputs:
        return ViewChoice(select_views(scene, ",".join(scene.inputs[:count]), count), "the scene file's inputs")
    chosen = select_views(scene, None, count)
    if len(scene.views) <= FEW_VIEWS:
        first = "two" if count == 2 else str(count)
        return ViewChoice(chosen, f"the first {first} of the scene's {len(scene.views)} views")
    targets = None
    if trajectory_for is not None:
        provisional = trajectory_for(chosen)
        targets = provisional.cameras if provisional.kind in WORLD_KINDS else None
    idx, why = choose_views(scene.views, count, targets)
    return ViewChoice(select_views(scene, ",".join(str(i) for i in idx), count), why, fitted=True)
