"""Checks every loader runs on what it read, so that a bad pose file fails at load time with a message.

`check_camera` is the one place that decides whether a camera is usable (finite numbers, positive
focal lengths, invertible K, R a rotation); every loader and the explicit trajectory poses call it.
`finish_scene` applies the scene-level checks (unique names, depth range, inputs) and brings views
of different sizes to one size.
"""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import torch

from fadiv_cli.errors import FadivError, SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.textio import shorten

ROTATION_TOLERANCE = 1e-3  # max |R^T R - I| accepted; R is then projected onto the nearest rotation
# focal length in units of the image size: 0.005 = a 179.4 degree field of view, 1e4 = 0.006 degrees
MIN_FOCAL, MAX_FOCAL = 0.005, 1e4
MAX_SIZE = 1_000_000  # pixels, per side


def is_image_file(p: Path, name: str, where: str, fix: str) -> bool:
    """`p.is_file()` for the image a pose file names `name`; a path the system cannot even look up
    (a name longer than the file system allows, say) is a one-line SceneError at `where` ending
    in `fix`, not a traceback."""
    try:
        return p.is_file()
    except OSError as e:
        raise SceneError(f"{where}: image name {shorten(name, 60)} cannot be a file here "
                         f"({e.strerror or type(e).__name__}): {fix}") from None


def check_camera(cam: Camera, where: str, error=SceneError) -> Camera:
    """Validate a camera read from a file and return it with R made exactly orthonormal.

    Args:
        cam: the camera as read (already converted to the fadiv convention).
        where: what to name in a message, e.g. "pose file scene.json, view 'im2'".
        error: the FadivError subclass to raise.
    Raises:
        `error` naming `where` when a number is NaN/inf, a focal length is not positive, K is singular
        or its last row is not [0, 0, 1], R is not a rotation, or the image size is not positive.
    """
    K, R, t = cam.K, cam.R, cam.t
    for name, m in (("K", K), ("R", R), ("t", t)):
        if not torch.isfinite(m).all():
            raise error(f"{where}: {name} contains NaN or inf: fix the pose or remove the view")
    if cam.width <= 0 or cam.height <= 0:
        raise error(f"{where}: image size {cam.width}x{cam.height} is not positive: fix the width and height")
    if cam.width > MAX_SIZE or cam.height > MAX_SIZE:
        raise error(f"{where}: image size {shorten(cam.width, 30)}x{shorten(cam.height, 30)} is larger than "
                    f"{MAX_SIZE} pixels: fix the width and height")
    if not torch.allclose(K[2], torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype), atol=1e-9, rtol=0):
        raise error(f"{where}: the last row of K must be [0, 0, 1], got {fmt_list(K[2])}: "
                    "write K as [[fx, s, cx], [0, fy, cy], [0, 0, 1]] in pixels")
    fx, fy = float(K[0, 0]), float(K[1, 1])
    if fx <= 0 or fy <= 0:
        raise error(f"{where}: focal length must be positive, got fx={fx:g}, fy={fy:g}: "
                    "fix K (fx = K[0][0] and fy = K[1][1], in pixels)")
    for name, f, size in (("fx", fx, cam.width), ("fy", fy, cam.height)):
        if not (MIN_FOCAL * size <= f <= MAX_FOCAL * size):
            fov = 2 * math.degrees(math.atan(size / (2 * f)))
            raise error(f"{where}: focal length {name}={f:.4g} pixels for an image {size} pixels across "
                        f"(a field of view of {fov:.3g} degrees) is not a camera: give {name} in pixels of the "
                        f"image as used, between {MIN_FOCAL:g} and {MAX_FOCAL:g} times its size")
    det_k = float(torch.linalg.det(K))
    if abs(det_k) <= 1e-9 * fx * fy:
        raise error(f"{where}: K is singular (det K = {det_k:.3g}): "
                    "give an invertible K, [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    err = float((R.T @ R - torch.eye(3, dtype=R.dtype)).abs().max())
    if err > ROTATION_TOLERANCE:
        raise error(f"{where}: R is not a rotation (max |R^T R - I| = {err:.3g}, must be below "
                    f"{ROTATION_TOLERANCE:g}): give an orthonormal world-to-camera rotation")
    det_r = float(torch.linalg.det(R))
    if det_r < 0:
        raise error(f"{where}: R is a reflection (det R = {det_r:.3g}), not a rotation: the camera axes "
                    "must be right-handed (x right, y down, z forward); flip the sign of one axis in the source")
    if err > 1e-12:
        U, _, Vh = torch.linalg.svd(R)
        R = U @ Vh
    return Camera(K=K.clone(), R=R.clone(), t=t.clone(), width=int(cam.width), height=int(cam.height))


MAX_POSITION = 1e15  # scene units: beyond it float64 keeps no digit of a baseline of 1 (and norms overflow sooner)


def check_baseline(views: list, where: str = "", error: type[FadivError] = SceneError) -> list:
    """Refuse two views at the same position: with zero baseline there is no parallax to use.

    Args:
        views: objects with `.name` and `.camera` (`View`).
        where: what chose the views ("--views a,b"), the start of the message; "" for none.
        error: the error class to raise (a FadivError).
    Returns:
        The views, as a list.
    """
    for v in views:
        far = float(v.camera.center.abs().max())
        if not far <= MAX_POSITION:
            raise error(f"{where + ': ' if where else ''}view {shorten(v.name, 60)} is {far:.3g} scene units from the origin, "
                        f"beyond any scene ({MAX_POSITION:g} at most): check the pose file's units and values")
    for i in range(len(views)):
        for j in range(i + 1, len(views)):
            ci, cj = views[i].camera.center, views[j].camera.center
            scale = max(1.0, float(ci.norm()), float(cj.norm()))
            if float(torch.linalg.norm(ci - cj)) <= 1e-9 * scale:
                raise error(f"{where + ': ' if where else ''}views {shorten(views[i].name, 60)} and {shorten(views[j].name, 60)} are at the "
                            "same position (zero baseline), so depth cannot be seen: pick views taken from "
                            "different places")
    return list(views)


def check_depth_range(near, far, where: str) -> tuple[float, float]:
    """(near, far) as floats, checked by `fadiv_cli.depth_range.DepthRange` (DepthRangeError naming `where`)."""
    from fadiv_cli.depth_range import DepthRange

    return tuple(DepthRange(near, far, where))


def fit_to_image(cam: Camera, size: tuple[int, int], where: str, image: Path) -> Camera:
    """A camera whose K is stated for one image size, made to fit the image actually found.

    The same aspect ratio (within a pixel of rounding, as for a downsampled folder like LLFF's
    images_8) rescales K with `Camera.scaled`; a different aspect ratio is an error.
    """
    w, h = size
    W, H = cam.width, cam.height
    if (w, h) == (W, H):
        return cam
    if abs(w - W * h / H) <= 1.0 or abs(h - H * w / W) <= 1.0:
        return check_camera(cam.scaled(w, h), f"{where} (K rescaled from {W}x{H} to the image's {w}x{h})")
    raise SceneError(f"{where}: image {image} is {w}x{h} but the pose file gives its camera for {W}x{H}, "
                     "a different aspect ratio: use the images the poses were made for, or fix the stated size")


def fmt_list(x) -> str:
    return "[" + ", ".join(f"{float(v):g}" for v in x) + "]"


def unique_names(paths: list[str]) -> list[str]:
    """View names from image paths: the file stem when the stems are unique, else the path without suffix."""
    stems = [Path(p).stem for p in paths]
    if len(set(stems)) == len(stems):
        return stems
    return [Path(p).with_suffix("").as_posix() for p in paths]


def finish_scene(views, depth_range, source: Path, fmt: str, inputs=None, warnings=None, where=None):
    """Scene-level checks shared by every loader, then the Scene.

    - at least one view, names unique;
    - depth_range (if any) finite with 0 < near < far;
    - `inputs` (if any) name existing views, without repeats;
    - views of different image sizes are brought to the size most views have (ties: the first
      view's), K scaled with `Camera.scaled`, and a warning says which views were resized.
    """
    from fadiv_cli.scenes.base import Scene

    where = where or f"pose file {source}"
    warnings = list(warnings or [])
    if not views:
        raise SceneError(f"{where} holds no views: add at least two posed images")
    counts = Counter(v.name for v in views)
    dup = [n for n, c in counts.items() if c > 1]
    if dup:
        raise SceneError(f"{where}: view name {shorten(dup[0], 60)} appears {counts[dup[0]]} times: give every view a unique name")
    if depth_range is not None:
        depth_range = check_depth_range(depth_range[0], depth_range[1], f"{where}, depth_range")
    if inputs is not None:
        names = [v.name for v in views]
        for n in inputs:
            if n not in names:
                raise SceneError(f"{where}: input {shorten(n, 60)} is not one of its views ({short_list(names)}): "
                                 "fix the 'inputs' list")
        if len(set(inputs)) != len(inputs):
            raise SceneError(f"{where}: 'inputs' names a view twice: list distinct views")
    sizes = [(v.camera.width, v.camera.height) for v in views]
    size_counts = Counter(sizes)
    if len(size_counts) > 1:
        best = max(size_counts.values())
        common = next(s for s in sizes if size_counts[s] == best)
        resized = []
        for v in views:
            if (v.camera.width, v.camera.height) != common:
                resized.append(f"{v.name} ({v.camera.width}x{v.camera.height})")
                v.camera = v.camera.scaled(*common)
                v._image = None
        warnings.append(f"{where}: views of different sizes; resized {', '.join(resized[:5])}"
                        f"{' and others' if len(resized) > 5 else ''} to {common[0]}x{common[1]} with K scaled")
    return Scene(views=list(views), depth_range=depth_range, source=Path(source), format=fmt,
                 inputs=list(inputs) if inputs is not None else None, warnings=warnings)


def short_list(names: list[str], limit: int = 12) -> str:
    """'a, b, c' or 'a, b, ... (40 in all)'."""
    if len(names) <= limit:
        return ", ".join(names)
    return ", ".join(names[:limit]) + f", ... ({len(names)} in all)"
