"""Poses for photos that have none: structure from motion with pycolmap (COLMAP's bindings), on the CPU.

`estimate_poses(photos, out)` writes a scene every fadiv command reads: the photos in `out/images/`
and a COLMAP binary model in `out/sparse/0/` (cameras, images, triangulated points: the depth
range comes from them). One camera is shared by all photos (they must have one size; EXIF that
names different cameras or focal lengths is refused). The focal length starts from a prior:
`focal` if given, else the photos' EXIF (35 mm equivalent, or the focal length and the sensor's
resolution), else COLMAP's guess of 1.2 x the longer side.

Three or more photos: SIFT features, exhaustive matching and incremental mapping with COLMAP's
defaults; when that leaves a photo out, again relaxed for photos taken close together: the initial
pair's triangulation angle 16 -> 1 degree, a point's 1.5 -> 0.5 degrees, and the focal length held
at its prior (with little parallax the bundle adjustment cannot tell it). Two photos: the two-view path, since incremental
mapping refuses to start from a pair with little parallax: the essential matrix with the shared
camera at the focal prior (RANSAC, OpenCV), the relative pose from it, the inlier matches
triangulated, and a bundle adjustment of poses and points with the intrinsics held (pycolmap).

The units of the result are arbitrary (structure from motion knows no scale). Nothing is left at
`out` unless the whole scene is written (built under a temporary name, then renamed).
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from fadiv_cli.errors import BadOptionError, FadivError, OutputError, SceneError

PHOTO_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
CAMERA_MODELS = ("SIMPLE_RADIAL", "SIMPLE_PINHOLE", "PINHOLE", "RADIAL", "OPENCV")
MISSING = "`fadiv poses` needs pycolmap, which is not installed: pip install 'fadiv-cli[sfm]'"
MIN_INLIERS = 15  # verified matches a photo needs with another one
RELAXED_INIT_ANGLE = 1.0  # degrees: the initial pair's triangulation angle on the second try (COLMAP: 16)
RELAXED_POINT_ANGLE = 0.5  # degrees: a point's triangulation angle on the second try (COLMAP: 1.5)
PRIOR_FACTOR = 1.2  # COLMAP's focal guess: 1.2 x the longer side


class SfmError(SceneError):
    """Photos that structure from motion cannot pose (too few matches, a photo left out)."""


@dataclass
class PosesResult:
    """What `estimate_poses` found (`to_dict()`: `fadiv poses --json`).

    Attributes:
        scene: the scene folder written; model: its sparse/0 folder.
        photos: the photos given (file names); registered: those posed (all of them).
        method: "incremental" (COLMAP's mapper), "incremental, relaxed" or "two-view".
        camera_model: the COLMAP camera model; width, height: the photos' size.
        focal, focal_prior: the focal length found and the one it started from (pixels);
        focal_source: where the prior came from ("--focal", "EXIF", "guess").
        points: triangulated points; reprojection_error: their mean error in pixels.
        depth_range: (near, far) of the points over the photos (1st-99th percentile, 10 % margin).
        seconds: wall time; notes: what was adapted on the way.
    """

    scene: str
    model: str
    photos: list[str]
    registered: list[str]
    method: str
    camera_model: str
    width: int
    height: int
    focal: float
    focal_prior: float
    focal_source: str
    points: int
    reprojection_error: float
    depth_range: tuple[float, float] | None
    seconds: float
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["units"] = "arbitrary (structure from motion knows no scale)"
        return d


def require_pycolmap():
    """The pycolmap module, or a one-line error saying what to install."""
    try:
        import pycolmap
    except ImportError:
        raise FadivError(MISSING) from None
    return pycolmap


def collect_photos(args: list[str | Path]) -> list[Path]:
    """The photos of PHOTOS...: files, or every photo in a folder; sorted by name, names unique."""
    photos: list[Path] = []
    for a in args:
        p = Path(a)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in PHOTO_EXTENSIONS)
            if not found:
                raise SceneError(f"folder {p} holds no photos ({', '.join(PHOTO_EXTENSIONS)}): give the folder of "
                                 "the photos or the photo files")
            photos += found
        elif p.is_file():
            photos.append(p)
        else:
            raise SceneError(f"photo {p} does not exist: give photo files or a folder of photos")
    names = [p.name for p in photos]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SceneError(f"two photos are named {dup[0]}: give photos with different file names")
    if len(photos) < 2:
        raise SceneError(f"{len(photos)} photo given: structure from motion needs at least 2 photos of the scene, "
                         "taken from different places")
    return sorted(photos, key=lambda q: q.name)


def _exif(path: Path) -> dict:
    """{"make", "model", "focal_35mm", "focal_mm", "focal_plane_res" (px per mm)} from a photo's EXIF."""
    from PIL import Image

    out: dict = {}
    try:
        with Image.open(path) as im:
            exif = im.getexif()
            sub = exif.get_ifd(0x8769)
    except (OSError, ValueError, SyntaxError):
        return out
    out["make"], out["model"] = str(exif.get(0x010F, "")).strip(), str(exif.get(0x0110, "")).strip()
    f35, fmm = sub.get(0xA405), sub.get(0x920A)
    if f35:
        out["focal_35mm"] = float(f35)
    if fmm:
        out["focal_mm"] = float(fmm)
    res, unit = sub.get(0xA20E), sub.get(0xA210, 2)
    if res:
        per_mm = {2: 25.4, 3: 10.0, 4: 1.0}.get(int(unit), 0)
        if per_mm:
            out["focal_plane_res"] = float(res) / per_mm
    return out


def check_photos(photos: list[Path]) -> tuple[int, int, float | None, str]:
    """(width, height, EXIF focal prior in pixels or None, what the EXIF says) of one camera's photos;
    SceneError for photos that cannot be read, of different sizes or of different cameras."""
    from fadiv_cli.scenes.base import image_size

    sizes = {p: image_size(p) for p in photos}
    first = photos[0]
    for p in photos[1:]:
        if sizes[p] != sizes[first]:
            raise SceneError(f"photos of different cameras: {first.name} is {sizes[first][0]}x{sizes[first][1]} but "
                             f"{p.name} is {sizes[p][0]}x{sizes[p][1]}: fadiv poses shares one camera between all "
                             "photos: give photos of one camera at one size")
    w, h = sizes[first]
    exifs = {p: _exif(p) for p in photos}
    cams = {(e.get("make", ""), e.get("model", "")) for e in exifs.values() if e.get("model")}
    if len(cams) > 1:
        a, b = sorted(cams)[:2]
        raise SceneError(f"photos of different cameras: the EXIF names {' '.join(a)} and {' '.join(b)}: give the "
                         "photos of one camera")
    focals = set()
    for e in exifs.values():
        if e.get("focal_35mm"):
            focals.add(round(e["focal_35mm"] / 36.0 * max(w, h), 1))
        elif e.get("focal_mm") and e.get("focal_plane_res"):
            focals.add(round(e["focal_mm"] * e["focal_plane_res"], 1))
    if len(focals) > 1:
        raise SceneError(f"the photos were taken at different focal lengths (EXIF: {', '.join(f'{f:g}' for f in sorted(focals))} "
                         "px): fadiv poses shares one camera: give photos taken at one zoom")
    if focals:
        return w, h, focals.pop(), "EXIF"
    return w, h, None, ""


def _copy_photos(photos: list[Path], dest: Path) -> list[str]:
    """Copy the photos into `dest` upright (EXIF orientation applied, so COLMAP and fadiv see the same
    pixels); returns notes."""
    from PIL import Image, ImageOps

    dest.mkdir(parents=True)
    turned = []
    for p in photos:
        with Image.open(p) as im:
            orientation = im.getexif().get(0x0112, 1)
            if orientation in (None, 1):
                shutil.copyfile(p, dest / p.name)
                continue
            up = ImageOps.exif_transpose(im)
            up.save(dest / p.name, quality=95) if p.suffix.lower() in (".jpg", ".jpeg") else up.save(dest / p.name)
            turned.append(p.name)
    return [f"{len(turned)} photo(s) stored upright (EXIF orientation applied): {', '.join(turned[:5])}"] if turned else []


def estimate_poses(photos: list[Path], out: Path, *, camera_model: str = "SIMPLE_RADIAL", focal: float | None = None,
                   overwrite: bool = False, on_step: Callable[[str], None] | None = None) -> PosesResult:
    """Pose `photos` and write the scene folder `out` (see the module doc).

    Raises:
        FadivError without pycolmap; SceneError (SfmError) for photos that cannot be posed;
        OutputError for an `out` that exists (without `overwrite`) or cannot be written.
    """
    t0 = time.perf_counter()
    say = on_step or (lambda s: None)
    out = Path(out)
    if camera_model not in CAMERA_MODELS:
        raise BadOptionError(f"--camera-model {camera_model}: choose one of {', '.join(CAMERA_MODELS)}")
    if focal is not None and not (np.isfinite(focal) and focal > 0):
        raise BadOptionError(f"--focal {focal}: give the focal length in pixels, a positive number")
    _check_out(out, overwrite)
    w, h, exif_focal, _ = check_photos(photos)
    prior, source = ((focal, "--focal") if focal is not None else (exif_focal, "EXIF") if exif_focal is not None
                     else (PRIOR_FACTOR * max(w, h), "guess"))
    pycolmap = require_pycolmap()
    quiet = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 3  # COLMAP's log lines (stderr): what went wrong is said here instead
    try:
        return _estimate(pycolmap, photos, out, camera_model, prior, source, w, h, overwrite, say, t0)
    finally:
        pycolmap.logging.minloglevel = quiet


def _estimate(pycolmap, photos, out, camera_model, prior, source, w, h, overwrite, say, t0) -> PosesResult:
    from fadiv_cli.writers import check_creatable, make_folders

    made = make_folders(check_creatable(out.parent, "scene folder"))
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        notes = _copy_photos(photos, tmp / "images")
        work = tmp / ".sfm"
        work.mkdir()
        say(f"features and matches of {len(photos)} photos")
        _features_and_matches(pycolmap, work / "database.db", tmp / "images", camera_model, prior, w, h)
        _check_matches(pycolmap, work / "database.db", photos)
        rec, method = _reconstruct(pycolmap, work, tmp / "images", photos, prior, say)
        model = tmp / "sparse" / "0"
        model.mkdir(parents=True)
        rec.write(str(model))
        shutil.rmtree(work)
        result = _result(rec, out, photos, method, camera_model, w, h, prior, source, notes)
        _install(tmp, out, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        from fadiv_cli.writers import remove_made_folders

        remove_made_folders(made)
        raise
    result.seconds = round(time.perf_counter() - t0, 2)
    return result


def _check_out(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"scene folder {out} is a file: give a folder for the scene (-o)")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise OutputError(f"scene folder {out} already exists and is not empty: pass --overwrite to replace it, "
                          "or choose another -o")


def _install(tmp: Path, out: Path, overwrite: bool) -> None:
    """Move the finished scene from `tmp` onto `out` (the old one removed only once the new one is in place)."""
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{time.time_ns()}")
        out.rename(old)
    try:
        tmp.rename(out)
    except OSError as e:
        if old is not None:
            old.rename(out)
        raise OutputError(f"could not write the scene folder {out}: {e.strerror or e}") from None
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _features_and_matches(pycolmap, db: Path, images: Path, camera_model: str, prior: float, w: int, h: int) -> None:
    """SIFT features of every photo into `db` (one shared camera starting at the focal prior) and
    exhaustive matching with geometric verification."""
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    n_extra = {"SIMPLE_RADIAL": 1, "SIMPLE_PINHOLE": 0, "PINHOLE": 0, "RADIAL": 2, "OPENCV": 4}[camera_model]
    focal = [prior, prior] if camera_model in ("PINHOLE", "OPENCV") else [prior]
    reader.camera_params = ",".join(f"{v:.6g}" for v in focal + [w / 2, h / 2] + [0.0] * n_extra)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 2
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=extraction, device=pycolmap.Device.cpu)
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = 2
    pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)


def _pair_inliers(pycolmap, db_path: Path) -> tuple[dict[int, str], dict[tuple[int, int], object]]:
    """({image id: name}, {(id1, id2): TwoViewGeometry}) of the verified pairs in the database."""
    db = pycolmap.Database.open(str(db_path))
    try:
        names = {im.image_id: im.name for im in db.read_all_images()}
        pairs, geoms = db.read_two_view_geometries()
        out = {}
        for pid, g in zip(pairs, geoms):
            out[tuple(int(i) for i in pycolmap.pair_id_to_image_pair(pid))] = g
    finally:
        db.close()
    return names, out


def _check_matches(pycolmap, db_path: Path, photos: list[Path]) -> None:
    """Refuse photos that share too few verified matches with every other photo."""
    names, geoms = _pair_inliers(pycolmap, db_path)
    best = {i: 0 for i in names}
    for (a, b), g in geoms.items():
        n = len(g.inlier_matches)
        best[a], best[b] = max(best[a], n), max(best[b], n)
    poor = [names[i] for i in sorted(best, key=lambda i: names[i]) if best[i] < MIN_INLIERS]
    if poor and len(poor) == len(names):
        raise SfmError(f"too few matches: no two of the {len(names)} photos share {MIN_INLIERS} verified feature "
                       f"matches (at most {max(best.values(), default=0)}): give photos of one scene with more "
                       "overlap (taken closer together, with texture in view)")
    if poor:
        shown = ", ".join(f"{n} ({best[i]} matches at most)" for i in best for n in [names[i]] if n in poor[:5])
        raise SfmError(f"too few matches: {shown} {'shares' if len(poor) == 1 else 'share'} fewer than {MIN_INLIERS} "
                       "verified feature matches with any other photo: give photos of the same scene with more "
                       f"overlap (taken closer together, with texture in view), or leave {'it' if len(poor) == 1 else 'them'} "
                       "out")


def _reconstruct(pycolmap, work: Path, images: Path, photos: list[Path], prior: float, say):
    """(the Reconstruction with every photo registered, the method's name)."""
    db = work / "database.db"
    if len(photos) == 2:
        say("two photos: relative pose from the essential matrix, then triangulation")
        return _two_view(pycolmap, db, prior), "two-view"
    best = None
    for relaxed in (False, True):
        say("incremental mapping" + (f" (initial pair's triangulation angle relaxed to {RELAXED_INIT_ANGLE:g} "
                                     "degrees)" if relaxed else ""))
        options = pycolmap.IncrementalPipelineOptions()
        options.num_threads = 2
        if relaxed:  # photos close together: little parallax to start from, to keep points by, and to fix f
            options.mapper.init_min_tri_angle = RELAXED_INIT_ANGLE
            options.mapper.filter_min_tri_angle = options.triangulation.min_angle = RELAXED_POINT_ANGLE
            options.ba_refine_focal_length = False
        sub = work / ("relaxed" if relaxed else "default")
        sub.mkdir()
        recs = pycolmap.incremental_mapping(db, images, sub, options)
        if recs:
            rec = max(recs.values(), key=lambda r: r.num_reg_images())
            if best is None or rec.num_reg_images() > best[0].num_reg_images():
                best = (rec, "incremental, relaxed" if relaxed else "incremental")
            if rec.num_reg_images() == len(photos):
                return best
    if best is None:
        raise SfmError(f"structure from motion built no model from the {len(photos)} photos (no pair with enough "
                       "parallax and matches to start from): take photos further apart (a step sideways between "
                       "them), with more overlap, or give the focal length with --focal PX")
    rec = best[0]
    registered = {im.name for im in rec.images.values() if im.has_pose}
    left = [p.name for p in photos if p.name not in registered]
    raise SfmError(f"{len(left)} of {len(photos)} photos could not be posed with the others: "
                   f"{', '.join(left[:5])}{', ...' if len(left) > 5 else ''}: leave {'it' if len(left) == 1 else 'them'} "
                   f"out, or add photos between {'it' if len(left) == 1 else 'them'} and the others")


def _two_view(pycolmap, db_path: Path, prior: float):
    """Two photos: E at the shared focal prior, the relative pose, triangulation, bundle adjustment."""
    import cv2

    db = pycolmap.Database.open(str(db_path))
    try:
        ims = sorted(db.read_all_images(), key=lambda im: im.image_id)
        cam = db.read_all_cameras()[0]
        keypoints = {im.image_id: db.read_keypoints(im.image_id)[:, :2].astype(np.float64) for im in ims}
        pairs, geoms = db.read_two_view_geometries()
    finally:
        db.close()
    i1, i2 = (int(i) for i in pycolmap.pair_id_to_image_pair(pairs[0]))
    m = np.asarray(geoms[0].inlier_matches)
    x1, x2 = keypoints[i1][m[:, 0]], keypoints[i2][m[:, 1]]
    cx, cy = cam.width / 2, cam.height / 2
    K = np.array([[prior, 0, cx], [0, prior, cy], [0, 0, 1.0]])
    E, inl = cv2.findEssentialMat(x1, x2, K, method=cv2.RANSAC, prob=0.9999, threshold=2.0)
    if E is None or E.shape != (3, 3):
        raise SfmError("the two photos give no essential matrix (their matches fit no camera motion): take them "
                       "from places further apart, of the same scene")
    _, R, t, inl = cv2.recoverPose(E, x1, x2, K, mask=inl)
    t = t.ravel()
    P1, P2 = K @ np.hstack([np.eye(3), np.zeros((3, 1))]), K @ np.hstack([R, t[:, None]])
    X = cv2.triangulatePoints(P1, P2, x1.T, x2.T)
    X = (X[:3] / X[3]).T
    err = np.maximum(_reprojection(P1, X, x1), _reprojection(P2, X, x2))
    ok = (X[:, 2] > 0) & ((X @ R.T + t)[:, 2] > 0) & (err < 4.0) & (inl.ravel() > 0)
    if ok.sum() < MIN_INLIERS:
        raise SfmError(f"the two photos triangulate only {int(ok.sum())} points: take them further apart (more "
                       "parallax), or give the focal length with --focal PX")
    rec = pycolmap.Reconstruction()
    params = list(cam.params)
    params[0] = prior
    if cam.model.name in ("PINHOLE", "OPENCV"):
        params[1] = prior
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model=cam.model.name, width=cam.width, height=cam.height,
                                                    params=params, camera_id=cam.camera_id))
    names = {im.image_id: im.name for im in ims}
    for iid, (Ri, ti) in ((i1, (np.eye(3), np.zeros(3))), (i2, (R, t))):
        image = pycolmap.Image(name=names[iid], keypoints=keypoints[iid], camera_id=cam.camera_id, image_id=iid)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(Ri), ti))
    for k in np.flatnonzero(ok):
        track = pycolmap.Track()
        track.add_element(i1, int(m[k, 0]))
        track.add_element(i2, int(m[k, 1]))
        rec.add_point3D(X[k], track)
    ba = pycolmap.BundleAdjustmentOptions()
    ba.print_summary = False
    ba.refine_focal_length = ba.refine_principal_point = ba.refine_extra_params = False
    with _stderr_silenced():  # the bundle adjuster logs past pycolmap.logging's level
        pycolmap.bundle_adjustment(rec, ba)
    return rec


@contextlib.contextmanager
def _stderr_silenced():
    """File descriptor 2 sent to /dev/null for the block (C++ logging that Python cannot reach)."""
    import os
    import sys

    sys.stderr.flush()
    saved = os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(null)


def _reprojection(P: np.ndarray, X: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(N,) pixel distance between the projections of X (N, 3) by P (3, 4) and x (N, 2)."""
    y = np.hstack([X, np.ones((len(X), 1))]) @ P.T
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.linalg.norm(y[:, :2] / y[:, 2:] - x, axis=1)


def _result(rec, out: Path, photos: list[Path], method: str, camera_model: str, w: int, h: int, prior: float,
            source: str, notes: list[str]) -> PosesResult:
    cam = next(iter(rec.cameras.values()))
    focal = float(cam.params[0])
    images = [im for im in rec.images.values() if im.has_pose]
    pts = np.array([p.xyz for p in rec.points3D.values()]) if rec.num_points3D() else np.zeros((0, 3))
    depth_range = None
    if len(pts) >= 10:
        z = []
        for im in images:
            pose = im.cam_from_world()
            Rm, tv = pose.rotation.matrix(), np.asarray(pose.translation)
            z.append(pts @ Rm[2] + tv[2])
        z = np.concatenate(z)
        z = z[z > 0]
        if z.size >= 10:
            lo, hi = np.percentile(z, [1, 99])
            depth_range = (round(0.9 * float(lo), 6), round(1.1 * float(hi), 6))
    return PosesResult(scene=str(out), model=str(out / "sparse" / "0"), photos=[p.name for p in photos],
                       registered=sorted(im.name for im in images), method=method, camera_model=camera_model,
                       width=w, height=h, focal=round(focal, 2), focal_prior=round(float(prior), 2),
                       focal_source=source, points=int(rec.num_points3D()),
                       reprojection_error=round(float(rec.compute_mean_reprojection_error()), 3),
                       depth_range=depth_range, seconds=0.0, notes=notes)
