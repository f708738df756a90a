"""The in-memory posed scene every loader produces (camera convention: `fadiv_cli.geometry`)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from fadiv_cli.errors import ImageError
from fadiv_cli.geometry import Camera
from fadiv_cli.textio import read_bytes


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

    def resized(self, width: int, height: int) -> "View":
        """The same view used at width x height: its camera's K scaled (`Camera.scaled`), the image
        read at that size (area filter when shrinking). A view already at that size is returned."""
        import dataclasses

        if (self.camera.width, self.camera.height) == (width, height):
            return self
        image = None
        if self._image is not None:
            import torch.nn.functional as F

            mode = "area" if width < self.camera.width else "bilinear"
            image = F.interpolate(self._image[None], size=(height, width), mode=mode)[0]
        return dataclasses.replace(self, camera=self.camera.scaled(width, height), _image=image)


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


MAX_IMAGE_PIXELS = 150_000_000  # larger inputs are refused (a header-only check, before any decoding)
MAX_IMAGE_BYTES = 1 << 30


def read_image_bytes(path: Path) -> bytes:
    """The bytes of an image file, read by Python (any file name works, whatever the locale).

    Raises ImageError naming the real cause: missing, a folder, permission denied, too large.
    """
    return read_bytes(path, "image", ImageError, MAX_IMAGE_BYTES, advice={
        "folder": "is a folder, not an image file: give the path of the image itself",
        "missing": "does not exist: check the path in the pose file",
        "permission": "cannot be read: permission denied: make it readable (chmod a+r) or copy it somewhere you can read",
        "os": "check the file and the disk",
        "large": f"is larger than {MAX_IMAGE_BYTES >> 20} MiB: downscale it first"})


def _header(path: Path, data: bytes | None = None) -> tuple[int, int, int] | None:
    """(width, height, EXIF orientation 1-8) from the file header, the size as displayed (orientation
    applied), or None if the header cannot be read."""
    import io

    from PIL import Image

    try:
        src = io.BytesIO(data) if data is not None else open(path, "rb")
    except OSError:
        return None
    try:
        with src, Image.open(src) as im:
            w, h = im.size
            try:
                orientation = im.getexif().get(0x0112)
            except Exception:
                orientation = None
    except Image.DecompressionBombError:
        raise ImageError(f"image {path} has more than {MAX_IMAGE_PIXELS // 1_000_000} megapixels: "
                         "downscale it first") from None
    except Exception:
        return None
    if orientation not in range(1, 9):
        orientation = 1
    if orientation in (5, 6, 7, 8):  # rotated by 90 degrees: shown (and decoded) as h x w
        w, h = h, w
    return int(w), int(h), int(orientation)


def _header_size(path: Path, data: bytes | None = None) -> tuple[int, int] | None:
    head = _header(path, data)
    return None if head is None else head[:2]


def apply_orientation(arr: np.ndarray, orientation: int) -> np.ndarray:
    """An (H, W[, C]) image as stored -> as displayed, for EXIF orientation 1-8 (as PIL's exif_transpose)."""
    if orientation == 2:
        return arr[:, ::-1]
    if orientation == 3:
        return arr[::-1, ::-1]
    if orientation == 4:
        return arr[::-1]
    if orientation == 5:
        return arr.swapaxes(0, 1)
    if orientation == 6:
        return np.rot90(arr, -1)
    if orientation == 7:
        return arr[::-1, ::-1].swapaxes(0, 1)
    if orientation == 8:
        return np.rot90(arr, 1)
    return arr


def _check_pixels(path: Path, size: tuple[int, int] | None) -> None:
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise ImageError(f"image {path} is {size[0]}x{size[1]}, more than {MAX_IMAGE_PIXELS // 1_000_000} "
                         "megapixels: downscale it first")


_JPEG_CORRUPT = ("Corrupt JPEG data", "Premature end of JPEG file", "Invalid JPEG file structure",
                 "Bogus", "Unsupported marker")


def _decode_jpeg(path: Path, buf: np.ndarray):
    """cv2.imdecode of JPEG bytes with libjpeg's warnings (written to file descriptor 2) read back: a
    corrupt entropy-coded segment decodes to a half-grey image with only such a warning, so it is an
    ImageError like a truncated file. Other messages go on to stderr as they would have."""
    import sys
    import tempfile

    import cv2

    try:
        saved = os.dup(2)
    except OSError:  # no stderr to listen on (closed): decode as is
        return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    try:
        with tempfile.TemporaryFile() as err:
            try:
                sys.stderr.flush()
            except (OSError, ValueError):
                pass
            os.dup2(err.fileno(), 2)
            try:
                arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
            finally:
                os.dup2(saved, 2)
            err.seek(0)
            text = err.read().decode("utf-8", "replace")
    finally:
        os.close(saved)
    said = next((ln.strip() for ln in text.splitlines() if any(k in ln for k in _JPEG_CORRUPT)), None)
    if said is not None:
        raise ImageError(f"image {path} is corrupt (libjpeg: {said[:120]}): it would decode partly grey: copy or "
                         "export the file again")
    if text:
        os.write(2, text.encode())
    return arr


def decode_image(path: Path, data: bytes) -> np.ndarray:
    """Decode image bytes as cv2.imread with IMREAD_UNCHANGED does (BGR(A) order, depth kept), with the
    EXIF orientation applied; or ImageError."""
    import cv2

    check_complete(path, data)
    head = _header(path, data)
    _check_pixels(path, None if head is None else head[:2])
    buf = np.frombuffer(data, np.uint8)
    if buf.size and data[:2] == b"\xff\xd8":  # a JPEG: libjpeg's corruption warnings are heard, not only printed
        arr = _decode_jpeg(path, buf)
    else:
        arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None  # alpha and depth kept, as stored
    if arr is not None and arr.size and head is not None and head[2] != 1:
        arr = np.ascontiguousarray(apply_orientation(arr, head[2]))
    if arr is None or arr.size == 0:
        try:
            import imageio.v3 as iio

            arr = np.asarray(iio.imread(data, extension=path.suffix.lower() or None))
            if arr.ndim == 3 and arr.shape[2] >= 3:
                arr = arr[..., [2, 1, 0] + list(range(3, arr.shape[2]))]  # to BGR like cv2
        except Exception:
            raise ImageError(f"image {path} cannot be decoded (corrupt or truncated?): replace the file") from None
    return arr


def load_image(path: Path, size: tuple[int, int] | None = None, background=None) -> torch.Tensor:
    """Read an image file as float32 RGB in [0, 1], shape (3, H, W).

    Grayscale is replicated to RGB, alpha is dropped (or, with `background` (r, g, b) in [0, 1],
    the image is composited over it), 16-bit and float images are scaled to [0, 1], the EXIF
    orientation is applied. The file is read by Python and decoded from memory (any file name works).
    With `size=(W, H)` the image is resized to that size (area filter when shrinking).
    """
    import cv2

    path = Path(path)
    arr = decode_image(path, read_image_bytes(path))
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


def check_complete(path: Path, data: bytes | None = None) -> None:
    """Refuse PNG and JPEG files that stop before their end marker (decoders would pad them silently)."""
    suffix = Path(path).suffix.lower()
    if suffix not in (".png", ".jpg", ".jpeg"):
        return
    if data is None:
        data = read_image_bytes(path)
    head, tail = data[:8], data[-4096:]
    if suffix == ".png" and head.startswith(b"\x89PNG") and b"IEND" not in tail[-64:]:
        raise ImageError(f"image {path} is truncated (the PNG has no IEND chunk): copy or export the file again")
    if suffix != ".png" and head.startswith(b"\xff\xd8") and b"\xff\xd9" not in tail:
        raise ImageError(f"image {path} is truncated (the JPEG has no end marker): copy or export the file again")


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file as displayed (EXIF orientation applied), read from its header when possible."""
    path = Path(path)
    try:
        if path.is_dir():
            raise ImageError(f"image {path} is a folder, not an image file: give the path of the image itself")
        with open(path, "rb"):
            pass
    except FileNotFoundError:
        raise ImageError(f"image {path} does not exist: check the path in the pose file") from None
    except PermissionError:
        raise ImageError(f"image {path} cannot be read: permission denied: make it readable "
                         "(chmod a+r) or copy it somewhere you can read") from None
    except OSError as e:
        raise ImageError(f"image {path} cannot be read ({e.strerror or type(e).__name__}): "
                         "check the file and the disk") from None
    size = _header_size(path)
    if size is None:
        arr = decode_image(path, read_image_bytes(path))
        size = int(arr.shape[1]), int(arr.shape[0])
    _check_pixels(path, size)
    return size
