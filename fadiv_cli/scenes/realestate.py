"""RealEstate10k camera files `<seq>.txt` with their frames in `<seq>/<timestamp>.png|jpg`.

Source format: the first line is the video URL; then one line per frame with 19 numbers:
`timestamp fx fy cx cy 0 0 r11 r12 r13 t1 r21 r22 r23 t2 r31 r32 r33 t3`, intrinsics normalised
by the image width (fx, cx) and height (fy, cy), then the world-to-camera 3x4 matrix [R | t]
row-major, OpenCV axes (as ours). Timestamps are in microseconds.

Pixel origin (the format does not state one; we assume the usual reading of normalised
coordinates): (0, 0) is the top-left corner of the image and (1, 1) the bottom-right corner, so
cx = 0.5 is the image centre. In our convention: fx_px = fx W, fy_px = fy H, cx_px = cx W - 0.5,
cy_px = cy H - 0.5.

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
from fadiv_cli.scenes.validate import check_camera, finish_scene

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

    def camera(self, width: int, height: int) -> Camera:
        """The camera for an image of (width, height) pixels, in the fadiv convention."""
        fx, fy, cx, cy = self.intrinsics
        K = [[fx * width, 0.0, cx * width - 0.5], [0.0, fy * height, cy * height - 0.5], [0.0, 0.0, 1.0]]
        return Camera.from_lists(K, self.R, self.t, width, height)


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


def find_frame(folder: Path, timestamp: str) -> Path | None:
    for suf in FRAME_SUFFIXES:
        p = folder / (timestamp + suf)
        if p.is_file():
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
        img = find_frame(folder, e.timestamp)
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
    return finish_scene(views, None, path, "realestate10k", warnings=warnings, where=f"camera file {path}")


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
