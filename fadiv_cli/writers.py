"""Video, frame and soft-mask writers: the only place that turns float images into uint8.

Every file is written under a temporary name in its destination folder and renamed when complete,
so an interrupted run leaves only whole files. A video is encoded to a temporary file and renamed
when it is closed, including on interruption (then it is a valid, shorter video).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import torch

from fadiv_cli.errors import OutputError, ResourceError

VIDEO_EXTENSIONS = (".mp4", ".mkv", ".mov", ".avi")
FRAME_FORMATS = ("png", "jpg")


def to_uint8(img: torch.Tensor) -> np.ndarray:
    """(3, H, W) float in [0, 1] -> (H, W, 3) uint8, rounded."""
    arr = img.detach().float().clamp(0, 1).mul(255.0).round().to(torch.uint8)
    return arr.permute(1, 2, 0).contiguous().numpy()


def atomic_write_image(path: Path, rgb: np.ndarray, quality: int = 95) -> None:
    """Write an (H, W, 3) or (H, W) uint8 image to `path` via a temporary name and rename."""
    import cv2

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    bgr = rgb[..., ::-1] if rgb.ndim == 3 else rgb
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if path.suffix.lower() in (".jpg", ".jpeg") else []
    if not cv2.imwrite(str(tmp), np.ascontiguousarray(bgr), params):
        raise OutputError(f"could not write {path}: check the folder is writable and the disk is not full")
    os.replace(tmp, path)


def atomic_save_npy(path: Path, arr: np.ndarray) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp.npy")
    np.save(tmp, arr)
    os.replace(tmp, path)


def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary imageio-ffmpeg ships (or FADIV_FFMPEG / IMAGEIO_FFMPEG_EXE)."""
    exe = os.environ.get("FADIV_FFMPEG") or os.environ.get("IMAGEIO_FFMPEG_EXE")
    if exe is None:
        try:
            import imageio_ffmpeg

            exe = imageio_ffmpeg.get_ffmpeg_exe()
        except Exception:
            exe = None
    if not exe or not Path(exe).is_file() or not os.access(exe, os.X_OK):
        raise ResourceError(
            "ffmpeg was not found, so no video can be written: reinstall imageio-ffmpeg "
            "(pip install imageio-ffmpeg), or write frames instead with -o DIR/"
        )
    return exe


class FrameWriter:
    """Writes frames `000000.png`, `000001.png`, ... into a folder."""

    def __init__(self, folder: Path, fmt: str = "png", quality: int = 95):
        self.folder = Path(folder)
        self.fmt = fmt
        self.quality = int(quality)  # JPEG quality
        self.written: list[Path] = []

    def path(self, i: int) -> Path:
        return self.folder / f"{i:06d}.{self.fmt}"

    def existing(self, n: int) -> set[int]:
        """Indices among 0..n-1 whose frame file is already complete on disk."""
        return {i for i in range(n) if self.path(i).is_file() and self.path(i).stat().st_size > 0}

    def open(self) -> "FrameWriter":
        self.folder.mkdir(parents=True, exist_ok=True)
        return self

    def write(self, i: int, rgb: torch.Tensor) -> None:
        p = self.path(i)
        atomic_write_image(p, to_uint8(rgb), quality=self.quality)
        self.written.append(p)

    def close(self) -> None:
        pass

    def outputs(self) -> list[str]:
        return [str(p) for p in self.written]


class VideoWriter:
    """H.264 MP4 through imageio-ffmpeg; frames must arrive in order."""

    def __init__(self, path: Path, fps: float = 30.0, crf: int = 18):
        self.path = Path(path)
        self.fps = float(fps)
        self.crf = int(crf)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        self._gen = None
        self.count = 0
        self.size: tuple[int, int] | None = None

    def open(self) -> "VideoWriter":
        ffmpeg_exe()
        return self

    def write(self, i: int, rgb: torch.Tensor) -> None:
        frame = to_uint8(rgb)
        h, w = frame.shape[:2]
        if self._gen is None:
            import imageio_ffmpeg

            # H.264 with yuv420p needs even sizes: pad by one pixel (edge) where needed.
            self.size = (w + (w % 2), h + (h % 2))
            self._gen = imageio_ffmpeg.write_frames(
                str(self.tmp),
                self.size,
                fps=self.fps,
                codec="libx264",
                pix_fmt_out="yuv420p",
                output_params=["-crf", str(self.crf), "-preset", "medium", "-movflags", "+faststart"],
                macro_block_size=1,
                ffmpeg_log_level="error",
            )
            self._gen.send(None)
        if (w + w % 2, h + h % 2) != self.size:
            raise OutputError(f"frame {i} is {w}x{h}, but the video {self.path} is {self.size[0]}x{self.size[1]}")
        if (w, h) != self.size:
            frame = np.pad(frame, ((0, self.size[1] - h), (0, self.size[0] - w), (0, 0)), mode="edge")
        self._gen.send(np.ascontiguousarray(frame))
        self.count += 1

    def close(self) -> None:
        """Finalise the file (also after an interruption) and move it to its final name."""
        if self._gen is None:
            return
        gen, self._gen = self._gen, None
        gen.close()
        if self.count > 0 and self.tmp.is_file():
            os.replace(self.tmp, self.path)
        elif self.tmp.exists():
            self.tmp.unlink()

    def abort(self) -> None:
        """Drop the partial file."""
        if self._gen is not None:
            try:
                self._gen.close()
            except Exception:
                pass
            self._gen = None
        if self.tmp.exists():
            self.tmp.unlink()

    def outputs(self) -> list[str]:
        return [str(self.path)] if self.path.is_file() else []


def normalise_masks(masks: torch.Tensor) -> torch.Tensor:
    """Per-plane normalisation for viewing (as the paper's Fig. 6): each plane scaled by its own max.

    Args:
        masks: (D, H, W) soft masks.
    Returns:
        (D, H, W) in [0, 1].
    """
    peak = masks.flatten(1).amax(dim=1).clamp(min=1e-8)  # (D,)
    return (masks / peak[:, None, None]).clamp(0, 1)


def tile_masks(masks: torch.Tensor) -> torch.Tensor:
    """(D, H, W) -> one grayscale mosaic (3, rows*H, cols*W), planes row-major, near plane first."""
    d, h, w = masks.shape
    cols = math.isqrt(d - 1) + 1 if d > 1 else 1  # ceil(sqrt(d))
    rows = -(-d // cols)
    norm = normalise_masks(masks)
    canvas = torch.zeros(rows * h, cols * w)
    for k in range(d):
        r, c = divmod(k, cols)
        canvas[r * h : (r + 1) * h, c * w : (c + 1) * w] = norm[k]
    return canvas.unsqueeze(0).expand(3, -1, -1)


class MaskWriter:
    """Per frame: one PNG per plane (`000000_plane00.png`, normalised) and `000000.npy` (float16, (D, H, W))."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.written: list[Path] = []

    def open(self) -> "MaskWriter":
        self.folder.mkdir(parents=True, exist_ok=True)
        return self

    def write(self, i: int, masks: torch.Tensor) -> None:
        norm = normalise_masks(masks.float())
        for k in range(masks.shape[0]):
            p = self.folder / f"{i:06d}_plane{k:02d}.png"
            atomic_write_image(p, norm[k].mul(255).round().to(torch.uint8).numpy())
        p = self.folder / f"{i:06d}.npy"
        atomic_save_npy(p, masks.float().numpy().astype(np.float16))
        self.written.append(p)

    def write_info(self, info: dict) -> Path:
        """`masks.json` beside the masks: what they are (`fadiv_cli.models.masks.masks_info`)."""
        import json

        p = self.folder / "masks.json"
        tmp = p.with_name(f".{p.name}.tmp")
        tmp.write_text(json.dumps(info, indent=1) + "\n")
        os.replace(tmp, p)
        return p

    def close(self) -> None:
        pass

    def outputs(self) -> list[str]:
        return [str(self.folder)] if self.written else []


def folder_writable(folder: Path) -> bool:
    """Whether a file can really be created in `folder` (permission bits alone mislead root)."""
    import tempfile

    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".fadiv-probe-"):
            return True
    except OSError:
        return False


def check_output(path: str | Path, overwrite: bool) -> tuple[str, Path]:
    """Classify and check an output path before any work.

    Returns ("video", path) or ("frames", folder; a trailing slash or an existing folder). Raises
    OutputError for a missing or read-only parent folder, an existing video without --overwrite,
    or an unsupported extension. Existing frames are checked by the caller, which knows the count.
    """
    raw = str(path)
    path = Path(path)
    is_dir = raw.endswith(("/", os.sep)) or path.is_dir()
    if is_dir:
        parent = path if path.exists() else path.parent
        if not parent.exists():
            raise OutputError(f"output folder {path.parent} does not exist: create it first")
        if not folder_writable(parent):
            raise OutputError(f"output folder {parent} is not writable: choose another -o")
        return "frames", path
    ext = path.suffix.lower()
    if ext not in VIDEO_EXTENSIONS:
        raise OutputError(
            f"output {path} has unsupported extension {ext or '(none)'!r}: use .mp4 for a video, "
            "or end the path with / to write frames"
        )
    if not path.parent.exists():
        raise OutputError(f"output folder {path.parent} does not exist: create it first")
    if not folder_writable(path.parent):
        raise OutputError(f"output folder {path.parent} is not writable: choose another -o")
    if path.exists() and not overwrite:
        raise OutputError(f"output {path} already exists: pass --overwrite to replace it")
    return "video", path
