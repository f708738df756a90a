"""RealEstate10k camera files `<seq>.txt` with their frames in `<seq>/<timestamp>.png|jpg`.

Source format: the first line is the video URL; then one line per frame with 19 numbers:
`timestamp fx fy cx cy 0 0 r11 r12 r13 t1 r21 r22 r23 t2 r31 r32 r33 t3`, intrinsics normalised
by the image width (fx, cx) and height (fy, cy), then the world-to-camera 3x4 matrix [R | t]
row-major, OpenCV axes (as ours). Timestamps are in microseconds.

Pixel origin (the format does not state one; we assume the usual reading of normalised
coordinates): (0, 0) is the top-left corner of the image and (1, 1) the bottom-right corner, so
cx = 0.5 is the image centre. In our convention: fx_px = fx W, fy_px = fy H, cx_px = cx W - 0.5,
cy_px = cy H - 0.5.

Used as a trajectory on images of another aspect ratio (the normalised intrinsics at the target
size would make pixels non-square), the focal length in pixels becomes max(fx W, fy H) for both
axes: square pixels, and a field of view no wider than the file's in either direction (the target
shows the middle of what the file's camera saw); the principal point keeps its relative position.

Units: the file's, which are the dataset's (`Scene.units` = "realestate10k"): a model sweeps the
planes it was trained with and the world is not rescaled, as in training (`fadiv_cli.data`).

Views are named by their timestamp (as written in the file). A frame whose image is missing is
skipped with a warning (RealEstate10k users often extract only some frames); no frame at all is an
error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size
from fadiv_cli.scenes.middlebury import read_text
from fadiv_cli.scenes.validate import check_camera, finish_scene, is_image_file

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg", ".PNG", ".JPG", ".JPEG")


@dataclass
class RealEstateFrame:
    """One line of a RealEstate10k camera file.

    Attributes:
        timestamp: as written (microseconds).
        intrinsics: (fx, fy, cx, cy) normalised by width / height, corner origin.
        R: (3, 3) world-to-camera rotation. t: (3,) world-to-camera translation.
        lineno: line in the file.
    """

    timestamp: str
    intrinsics: tuple[float, float, float, float]
    R: np.ndarray
    t: np.ndarray
    lineno: int

    def camera(self, width: int, height: int, square: bool = False) -> Camera:
        """The camera for an image of (width, height) pixels, in the fadiv convention.

        With `square`, one focal length max(fx W, fy H) for both axes (see the module docstring).
        """
        fx, fy, cx, cy = self.intrinsics
        fx_px, fy_px = fx * width, fy * height
        if square:
            fx_px = fy_px = max(fx_px, fy_px)
        K = [[fx_px, 0.0, cx * width - 0.5], [0.0, fy_px, cy * height - 0.5], [0.0, 0.0, 1.0]]
        return Camera.from_lists(K, self.R, self.t, width, height)


PIXEL_ASPECT_TOLERANCE = 0.1  # |fx / fy - 1| beyond this at the target size: the file is for another aspect ratio


def square_pixel_fit(entries: list[RealEstateFrame], width: int, height: int, where: str) -> tuple[bool, str | None]:
    """(whether to give the frames square pixels at width x height, a note saying what was done or None).

    The file's intrinsics are normalised by its own video's size; at another aspect ratio they
    would give pixels of aspect fx W / (fy H) (the median over the frames) instead of 1.
    """
    ratios = sorted(e.intrinsics[0] * width / (e.intrinsics[1] * height) for e in entries)
    r = ratios[len(ratios) // 2]
    if abs(r - 1.0) <= PIXEL_ASPECT_TOLERANCE:
        return False, None
    fx, fy = entries[0].intrinsics[:2]
    src = fy / fx  # the file's width / height, for square pixels there
    f = max(fx * width, fy * height)
    crop = "top and bottom" if fx * width > fy * height else "the sides"
    return True, (f"{where} is for images of aspect {src:.3g}:1 but the render is {width}x{height} "
                  f"({width / height:.3g}:1): its intrinsics would make pixels {r:.3g}x wider than tall, so they "
                  f"keep square pixels (focal {f:.4g} px for both axes), showing less of the file's view at "
                  f"{crop}")


def read_realestate(path: Path, error=SceneError) -> tuple[str, list[RealEstateFrame]]:
    """Parse a RealEstate10k camera file -> (url, frames)."""
    path = Path(path)
    lines = read_text(path).splitlines()
    if not lines or not any(ln.strip() for ln in lines):
        raise error(f"camera file {path} is empty: expected the video URL, then one line of 19 numbers per frame")
    url = lines[0].strip()
    frames = []
    for i, ln in enumerate(lines[1:], start=2):
        tok = ln.split()
        if not tok:
            continue
        where = f"camera file {path}, line {i}"
        if len(tok) != 19:
            raise error(f"{where}: expected 19 numbers (timestamp, fx fy cx cy, 2 unused, 3x4 pose), "
                        f"got {len(tok)} (a truncated line?)")
        try:
            nums = np.array([float(x) for x in tok[1:]])
            float(tok[0])
        except ValueError:
            raise error(f"{where}: a field is not a number") from None
        P = nums[6:18].reshape(3, 4)  # world-to-camera [R | t], row-major
        frames.append(RealEstateFrame(tok[0], tuple(float(x) for x in nums[0:4]), P[:, :3], P[:, 3], i))
    if not frames:
        raise error(f"camera file {path} has no frame lines after the URL: expected one line of 19 numbers per frame")
    return url, frames


def find_frame(folder: Path, timestamp: str, where: str = "the camera file") -> Path | None:
    for suf in FRAME_SUFFIXES:
        p = folder / (timestamp + suf)
        if is_image_file(p, timestamp, where, "fix the frame's timestamp"):
            return p
    return None


def load_realestate(path: Path, frames: Path | None = None) -> Scene:
    """Load a RealEstate10k camera file with its frames (default folder: the file's name without .txt)."""
    path = Path(path)
    _, entries = read_realestate(path)
    folder = Path(frames) if frames is not None else path.with_suffix("")
    if not folder.is_dir():
        raise SceneError(f"frames folder {folder} for camera file {path} does not exist: extract the frames "
                         f"as {folder}/<timestamp>.png (or .jpg), or give their folder with --frames")
    views, missing = [], []
    for e in entries:
        img = find_frame(folder, e.timestamp, f"camera file {path}, line {e.lineno}")
        if img is None:
            missing.append(e.timestamp)
            continue
        w, h = image_size(img)
        where = f"camera file {path}, line {e.lineno} (frame {e.timestamp})"
        views.append(View(name=e.timestamp, image_path=img, camera=check_camera(e.camera(w, h), where)))
    if not views:
        raise SceneError(f"frames folder {folder} holds none of the {len(entries)} frames of {path}: "
                         f"expected files named <timestamp>.png or .jpg, e.g. {entries[0].timestamp}.png")
    warnings = []
    if missing:
        warnings.append(f"camera file {path}: {len(missing)} of {len(entries)} frames have no image in {folder} "
                        f"and were skipped (first: {missing[0]})")
    scene = finish_scene(views, None, path, "realestate10k", warnings=warnings, where=f"camera file {path}")
    scene.units = "realestate10k"  # the dataset's units: swept as training sweeps it (no rescale)
    return scene


def realestate_columns_problem(path: Path) -> str | None:
    """For a .txt that `is_realestate` refuses: what is wrong when its lines are rows of numbers that
    start with a timestamp (a whole number of 6 digits or more) as RealEstate10k's do, but do not
    have 19 columns (e.g. "line 2 has 18 numbers, not 19"); None when it does not look like one."""
    try:
        with open(path, "r", errors="replace") as f:
            lines = [f.readline().split() for _ in range(3)]
    except OSError:
        return None
    rows = [(i + 1, tok) for i, tok in enumerate(lines) if tok]
    if rows and len(rows[0][1]) == 1 and not rows[0][1][0].lstrip("-").replace(".", "", 1).isdigit():
        rows = rows[1:]  # the video URL (or another one-word first line)
    if not rows:
        return None
    for _, tok in rows:
        try:
            [float(x) for x in tok]
        except ValueError:
            return None
        if not (tok[0].isdigit() and len(tok[0]) >= 6 and len(tok) >= 10):
            return None
    line, tok = next(((i, t) for i, t in rows if len(t) != 19), rows[0])
    return f"line {line} has {len(tok)} numbers, not 19" if len(tok) != 19 else None


def is_realestate(path: Path) -> bool:
    """Whether a .txt file looks like a RealEstate10k camera file: a first line that is a URL, or
    that is not a number and is followed by a line of 19 numbers."""
    try:
        with open(path, "r", errors="replace") as f:
            first = f.readline().split()
            second = f.readline().split()
    except OSError:
        return False
    if first and first[0].startswith(("http://", "https://")):
        return True
    if len(second) != 19:
        return False
    try:
        [float(x) for x in second]
    except ValueError:
        return False
    return not (len(first) == 1 and first[0].lstrip("-").isdigit())
