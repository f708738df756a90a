"""Every rendered frame's camera as a file: `fadiv render --cameras FILE`.

Three formats, the same cameras:

- "fadiv" (FILE.json): the fadiv convention written out, `{"convention": ..., "frames": [{"index",
  "width", "height", "K", "R", "t", "file"}, ...]}` with R, t world-to-camera in the scene's world
  and K in pixels of the frame, pixel (0, 0) the centre of the top-left pixel.
- "colmap" (a folder): a COLMAP text model, cameras.txt (PINHOLE, one camera per distinct
  intrinsics), images.txt (one image per frame, named like the frame file) and an empty
  points3D.txt. COLMAP puts the pixel origin at the image's corner: cx = cx_fadiv + 0.5.
- "nerfstudio" (FILE.json, a `transforms.json`): per frame fl_x, fl_y, cx, cy, w, h and the
  camera-to-world `transform_matrix` in OpenGL camera axes (x right, y up, z backwards); file
  paths relative to the file; the pixel origin at the corner as in COLMAP.

Each file is written atomically (temporary name, then rename).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fadiv_cli.errors import BadOptionError, OutputError
from fadiv_cli.geometry import Camera
from fadiv_cli.writers import frame_file, frame_stem

FORMATS = ("fadiv", "colmap", "nerfstudio")
CONVENTION = ("fadiv: OpenCV camera axes (x right, y down, z forward); a world point X projects to the pixel "
              "x ~ K (R X + t): R (3x3), t (3) map the scene's world to the camera, K (3x3) is in pixels of the "
              "frame (width x height) with pixel (0, 0) the centre of the top-left pixel (COLMAP and nerfstudio "
              "put it at (0.5, 0.5): add 0.5 to cx and cy); the camera centre is C = -R^T t")
GL_FROM_CV = np.diag([1.0, -1.0, -1.0])  # flips y and z: OpenCV camera axes <-> OpenGL's
COLMAP_FILES = ("cameras.txt", "images.txt", "points3D.txt")


@dataclass(frozen=True)
class FrameFiles:
    """Where a render's frames are: `folder` with NNNNNN.`ext` (a frames output), or `video` (a
    video output: the frame files do not exist; they are named as `ffmpeg -i VIDEO -start_number 0
    DIR/%06d.png` would write them); `depth`: the --depth folder (NNNNNN.npy), or None."""

    folder: Path | None = None
    ext: str = "png"
    video: Path | None = None
    depth: Path | None = None

    def name(self, i: int) -> str:
        return f"{frame_stem(i)}.{self.ext if self.folder is not None else 'png'}"

    def path(self, i: int) -> Path:
        base = self.folder if self.folder is not None else self.video.with_suffix("")
        return base / self.name(i)


def check_cameras_output(path, fmt: str, overwrite: bool) -> Path:
    """Check --cameras PATH for format `fmt` before any work (a missing folder above it is made later).

    "fadiv" and "nerfstudio" write a .json file; "colmap" a folder of a text model.
    """
    from fadiv_cli.writers import check_creatable

    if fmt not in FORMATS:
        raise BadOptionError(f"--cameras-format {fmt}: choose one of {', '.join(FORMATS)}")
    p = Path(path)
    if fmt == "colmap":
        if p.exists() and not p.is_dir():
            raise OutputError(f"--cameras {p} is a file: a COLMAP model is a folder (cameras.txt, images.txt, "
                              "points3D.txt): give a folder, e.g. OUT/sparse/0")
        held = [n for n in COLMAP_FILES if (p / n).exists()]
        if held and not overwrite:
            raise OutputError(f"--cameras {p} already holds a COLMAP model ({', '.join(held)}): pass --overwrite "
                              "to replace it")
        check_creatable(p, "--cameras folder")
        return p
    if p.suffix.lower() != ".json":
        raise OutputError(f"--cameras {p} must be a .json file for --cameras-format {fmt}: e.g. --cameras "
                          f"{p.with_suffix('.json') if p.suffix else p / 'cameras.json'}")
    if p.is_dir():
        raise OutputError(f"--cameras {p} is a folder: give a .json file name")
    if p.exists() and not overwrite:
        raise OutputError(f"--cameras {p} already exists: pass --overwrite to replace it")
    check_creatable(p.parent, "--cameras folder")
    return p


def _rel(target: Path, base: Path) -> str:
    """`target` relative to the folder `base` (posix separators), or absolute where no relative path exists."""
    try:
        return Path(os.path.relpath(Path(target).resolve(), Path(base).resolve())).as_posix()
    except ValueError:  # another drive
        return Path(target).resolve().as_posix()


def fadiv_cameras(cameras: list[Camera], files: FrameFiles, base: Path, scene: str = "") -> dict:
    """The "fadiv" format's content; file paths relative to the folder `base`."""
    frames = []
    for i, c in enumerate(cameras):
        fr = {"index": i, "width": int(c.width), "height": int(c.height), "K": c.K.tolist(), "R": c.R.tolist(),
              "t": c.t.tolist(), "file": _rel(files.path(i), base)}
        if files.depth is not None:
            fr["depth_file"] = _rel(frame_file(files.depth, i, "npy"), base)
        frames.append(fr)
    out = {"convention": CONVENTION, "scene": scene, "frames": frames}
    if files.video is not None:
        out["video"] = _rel(files.video, base)
        out["file_note"] = ("the frames are in the video: `file` names them as `ffmpeg -i VIDEO -start_number 0 "
                            "DIR/%06d.png` writes them")
    return out


def nerfstudio_transforms(cameras: list[Camera], files: FrameFiles, base: Path) -> dict:
    """The "nerfstudio" format's content (a transforms.json); file paths relative to the folder `base`."""
    frames = []
    for i, c in enumerate(cameras):
        K, R, t = c.K.numpy(), c.R.numpy(), c.t.numpy()
        c2w = np.eye(4)
        c2w[:3, :3] = R.T @ GL_FROM_CV
        c2w[:3, 3] = -R.T @ t
        fr = {"file_path": _rel(files.path(i), base), "transform_matrix": c2w.tolist(),
              "fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]), "cx": float(K[0, 2]) + 0.5,
              "cy": float(K[1, 2]) + 0.5, "w": int(c.width), "h": int(c.height)}
        if files.depth is not None:
            fr["depth_file_path"] = _rel(frame_file(files.depth, i, "npy"), base)
        frames.append(fr)
    return {"camera_model": "OPENCV", "frames": frames}


def _quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation (3, 3) -> unit quaternion (w, x, y, z), w >= 0."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return tuple(float(v) for v in (q if q[0] >= 0 else -q))


def colmap_image_name(files: FrameFiles, i: int, model_dir: Path) -> str:
    """Frame i's NAME in images.txt: its path relative to the first folder the COLMAP loader looks
    in (`fadiv_cli.scenes.colmap.image_folders`) that holds it, else its file name."""
    from fadiv_cli.scenes.colmap import image_folders

    frame = files.path(i).resolve()
    for base in image_folders(Path(model_dir).resolve()):
        if base in frame.parents:
            return frame.relative_to(base).as_posix()
    return files.name(i)


def colmap_text(cameras: list[Camera], files: FrameFiles, model_dir: Path) -> dict[str, str]:
    """{file name: text} of the "colmap" format (cameras.txt, images.txt, points3D.txt) in `model_dir`."""
    cam_ids: dict[tuple, int] = {}
    cam_lines, img_lines = [], []
    for i, c in enumerate(cameras):
        K = c.K.numpy()
        key = (int(c.width), int(c.height), *(round(float(v), 9) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2])))
        if key not in cam_ids:
            cam_ids[key] = len(cam_ids) + 1
            w, h, fx, fy, cx, cy = key
            cam_lines.append(f"{cam_ids[key]} PINHOLE {w} {h} {fx!r} {fy!r} {cx + 0.5!r} {cy + 0.5!r}")
        q = _quat(c.R.numpy())
        t = [float(v) for v in c.t.tolist()]
        img_lines.append(" ".join([str(i + 1), *(repr(v) for v in q), *(repr(v) for v in t), str(cam_ids[key]),
                                   colmap_image_name(files, i, model_dir)]))
        img_lines.append("")  # no 2D points
    head = "# written by fadiv render --cameras-format colmap\n"
    return {
        "cameras.txt": head + "# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n" + "\n".join(cam_lines) + "\n",
        "images.txt": head + "# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n# POINTS2D[] (none)\n"
                      + "\n".join(img_lines) + "\n",
        "points3D.txt": head + "# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] (none)\n",
    }


def write_cameras(path, fmt: str, cameras: list[Camera], files: FrameFiles, scene: str = "") -> list[Path]:
    """Write the cameras of every frame to `path` in `fmt` (see the module doc); returns the files written.
    A missing folder above `path` is made."""
    from fadiv_cli.atomic import atomic_write_text
    from fadiv_cli.writers import make_folder

    p = Path(path)
    if fmt == "colmap":
        make_folder(p, "--cameras folder")
        return [atomic_write_text(p / name, text, what="the cameras ")
                for name, text in colmap_text(cameras, files, p).items()]
    make_folder(p.parent, "--cameras folder")
    data = (fadiv_cameras(cameras, files, p.parent, scene) if fmt == "fadiv"
            else nerfstudio_transforms(cameras, files, p.parent))
    return [atomic_write_text(p, json.dumps(data, indent=1), what="the cameras ")]


def write_job_cameras(job, path, fmt: str) -> list[Path]:
    """`write_cameras` for a render job (`fadiv_cli.render_job.RenderJob`): its target cameras, its
    frames (or video) and depth folder."""
    files = FrameFiles(folder=Path(job.out) if job.kind == "frames" else None, ext=job.frame_format,
                       video=Path(job.out) if job.kind == "video" else None, depth=job.depth_dir)
    return write_cameras(path, fmt, job.targets, files, scene=str(job.scene_arg))


def read_cameras(path) -> list[Camera]:
    """The cameras of a "fadiv" format file (OutputError if it is not one)."""
    try:
        data = json.loads(Path(path).read_text())
        return [Camera.from_lists(f["K"], f["R"], f["t"], f["width"], f["height"]) for f in data["frames"]]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise OutputError(f"{path} is not a fadiv cameras file ({e}): write one with fadiv render --cameras") from None
