"""The in-memory posed scene every loader produces (camera convention: `fadiv_cli.geometry`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from fadiv_cli.errors import ImageError
from fadiv_cli.geometry import Camera


@dataclass
class View:
    """One posed photo.

    Attributes:
        name: the name the source format gives the view (image file name, RealEstate10k timestamp).
        image_path: where the image lives; read lazily by `image()`.
        camera: its camera in the fadiv convention, K for the size the image is used at.
        distortion: OpenCV lens distortion coefficients the image is undistorted with on reading
            (to the pinhole `camera`), or None.
        background: RGB in [0, 1] that transparent pixels are composited over, or None (alpha dropped).
    """

    name: str
    image_path: Path
    camera: Camera
    _image: torch.Tensor | None = field(default=None, repr=False)
    distortion: tuple[float, ...] | None = None
    background: tuple[float, float, float] | None = None

    def image(self) -> torch.Tensor:
        """The image as float32 RGB in [0, 1], shape (3, H, W) with (W, H) = camera size."""
        if self._image is None:
            img = load_image(self.image_path, size=(self.camera.width, self.camera.height), background=self.background)
            if self.distortion:
                from fadiv_cli.scenes.distortion import undistort_image

                img = undistort_image(img, self.camera.K, self.distortion)
            self._image = img
        return self._image


# Datasets whose poses come in units of their own, the ones training on them uses, and the plane
# range (near, far) their samples carry in those units: RealEstate10k is scaled so that the near
# geometry lies at about 1.25 (the paper's 19/32-plane models sweep [1, 100] there).
DATASET_RANGES = {"realestate10k": (1.0, 100.0)}


@dataclass
class Scene:
    """A set of posed views.

    Attributes:
        views: the views, in the order of the source format.
        depth_range: (near, far) in world units if the source gives one, else None.
        source: where it was loaded from (file or folder).
        format: name of the loader that read it ("scene.json", "middlebury", "llff", ...).
        inputs: view names the source suggests as inputs (scene.json `inputs`), or None.
        warnings: things the loader could not honour exactly (ignored lens distortion, resized
            views, skipped frames), one sentence each; the loader never prints them itself.
        units: the dataset whose units the poses are in (a key of DATASET_RANGES, e.g.
            "realestate10k"), or None for arbitrary units. A model trained on that dataset sweeps
            its own plane range there without rescaling the world (`fadiv_cli.render.plan_depth`).
    """

    views: list[View]
    depth_range: tuple[float, float] | None
    source: Path
    format: str
    inputs: list[str] | None = None
    warnings: list[str] = field(default_factory=list)
    units: str | None = None

    @property
    def names(self) -> list[str]:
        return [v.name for v in self.views]

    def view(self, name: str) -> View:
        """The view called `name` (KeyError if there is none)."""
        for v in self.views:
            if v.name == name:
                return v
        raise KeyError(name)


def load_image(path: Path, size: tuple[int, int] | None = None, background=None) -> torch.Tensor:
    """Read an image file as float32 RGB in [0, 1], shape (3, H, W).

    Grayscale is replicated to RGB, alpha is dropped (or, with `background` (r, g, b) in [0, 1],
    the image is composited over it), 16-bit and float images are scaled to [0, 1].
    With `size=(W, H)` the image is resized to that size (area filter when shrinking).
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise ImageError(f"image {path} does not exist: check the path in the pose file")
    check_complete(path)
    arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if arr is None or arr.size == 0:
        try:
            import imageio.v3 as iio

            arr = np.asarray(iio.imread(path))
            if arr.ndim == 3 and arr.shape[2] >= 3:
                arr = arr[..., [2, 1, 0] + list(range(3, arr.shape[2]))]  # to BGR like cv2
        except Exception:
            raise ImageError(f"image {path} cannot be decoded (corrupt or truncated?): replace the file") from None
    if arr.dtype == np.uint8:
        scale = 255.0
    elif arr.dtype == np.uint16:
        scale = 65535.0
    elif np.issubdtype(arr.dtype, np.floating):
        scale = 1.0
    else:
        raise ImageError(f"image {path} has unsupported pixel type {arr.dtype}: save it as 8- or 16-bit PNG/JPEG")
    img = arr.astype(np.float32) / scale
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    elif img.shape[2] == 2:  # gray + alpha
        img = np.concatenate([np.repeat(img[..., :1], 3, axis=2), img[..., 1:]], axis=2)
    else:
        img = np.concatenate([img[..., 2::-1], img[..., 3:4]], axis=2)  # BGR(A) -> RGB(A)
    if img.shape[2] == 4:
        alpha = np.clip(img[..., 3:], 0.0, 1.0)
        img = img[..., :3] if background is None else img[..., :3] * alpha + np.asarray(background, np.float32) * (1 - alpha)
    if not np.isfinite(img).all():
        raise ImageError(f"image {path} contains NaN or inf pixels: replace the file")
    img = np.clip(img, 0.0, 1.0)
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        interp = cv2.INTER_AREA if size[0] < img.shape[1] else cv2.INTER_LINEAR
        img = cv2.resize(np.ascontiguousarray(img), tuple(size), interpolation=interp)
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).contiguous()


def check_complete(path: Path) -> None:
    """Refuse PNG and JPEG files that stop before their end marker (decoders would pad them silently)."""
    suffix = path.suffix.lower()
    if suffix not in (".png", ".jpg", ".jpeg"):
        return
    with open(path, "rb") as f:
        head = f.read(8)
        f.seek(0, 2)
        size = f.tell()
        f.seek(max(0, size - 4096))
        tail = f.read()
    if suffix == ".png" and head.startswith(b"\x89PNG") and b"IEND" not in tail[-64:]:
        raise ImageError(f"image {path} is truncated (the PNG has no IEND chunk): copy or export the file again")
    if suffix != ".png" and head.startswith(b"\xff\xd8") and b"\xff\xd9" not in tail:
        raise ImageError(f"image {path} is truncated (the JPEG has no end marker): copy or export the file again")


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file, read from its header when possible."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise ImageError(f"image {path} does not exist: check the path in the pose file")
    try:
        import imageio.v3 as iio

        props = iio.improps(path, plugin="pillow")
        h, w = props.shape[:2]
        return int(w), int(h)
    except Exception:
        arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise ImageError(f"image {path} cannot be decoded (corrupt or truncated?): replace the file") from None
        return int(arr.shape[1]), int(arr.shape[0])
