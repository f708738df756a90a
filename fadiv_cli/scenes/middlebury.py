"""Middlebury multi-view `cameras.txt` / `*_par.txt`: a count line, then `name K(9) R(9) t(3)` per view.

Source convention: x ~ K (R X + t), R, t world-to-camera, OpenCV axes, pixel (0, 0) the centre of
the top-left pixel, which is the fadiv convention: no conversion.
"""

from __future__ import annotations

from pathlib import Path

from fadiv_cli.errors import SceneError
from fadiv_cli.geometry import Camera
from fadiv_cli.scenes.base import Scene, View, image_size


def find_image(folder: Path, name: str) -> Path:
    """The image file for a view name, looked up beside the pose file and in `images/`."""
    for base in (folder, folder / "images"):
        p = base / name
        if p.is_file():
            return p
        for ext in (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".JPG", ".PNG"):
            if (base / (name + ext)).is_file():
                return base / (name + ext)
    raise SceneError(f"image {name!r} named in the pose file was not found in {folder} or {folder / 'images'}")


def load_middlebury(path: Path) -> Scene:
    """Load a Middlebury camera file (`cameras.txt`, `cameras_pseudo.txt`, `*_par.txt`)."""
    path = Path(path)
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    if not lines:
        raise SceneError(f"pose file {path} is empty: expected a count line and one line per view")
    try:
        n = int(lines[0][0])
    except ValueError:
        raise SceneError(f"pose file {path}: first line must be the number of views, got {lines[0][0]!r}") from None
    rows = lines[1:]
    if len(rows) < n:
        raise SceneError(f"pose file {path} is truncated: it announces {n} views but has {len(rows)}")
    views = []
    for i, row in enumerate(rows[:n]):
        if len(row) != 22:
            raise SceneError(f"pose file {path}, view line {i + 1}: expected name + 21 numbers, got {len(row)} fields")
        try:
            nums = [float(v) for v in row[1:]]
        except ValueError:
            raise SceneError(f"pose file {path}, view line {i + 1}: a field is not a number") from None
        img = find_image(path.parent, row[0])
        w, h = image_size(img)
        cam = Camera.from_lists(nums[0:9], nums[9:18], nums[18:21], w, h)
        name = Path(row[0]).stem if Path(row[0]).suffix else row[0]
        views.append(View(name=name, image_path=img, camera=cam))
    return Scene(views=views, depth_range=None, source=path, format="middlebury")
