"""Plane depths and plane sweep volumes (PSV).

Planes are fronto-parallel in the target camera, spaced linearly in disparity over [near, far];
plane 0 is the nearest. Every input view is warped into every target camera on every plane.

Convention (shared by both backends, see `fadiv_cli.geometry`):
    The plane z = d of the target camera induces the homography `src_homo_tgt` (3, 3) that maps a
    target pixel (x, y, 1) to the source pixel where the same 3D point is seen. Pixel (0, 0) is the
    centre of the top-left pixel in both images. A target pixel is valid for a source view when its
    source location lies inside the source image, x in [-0.5, W_in - 0.5] and y in
    [-0.5, H_in - 0.5], and in front of the source camera. Colours within half a pixel of the
    border repeat the border pixel; invalid pixels are zero.

Backends:
    "cv2": `cv2.warpPerspective` with `WARP_INVERSE_MAP` (which samples src at M @ (x, y, 1) with
    integer pixel centres: the convention above), bilinear, one float32 channel at a time straight
    into the output (no uint8 round trip, so no quantisation: float32 warps measured as fast as
    uint8 ones once the layout change a uint8 HWC warp needs is counted); the mask is a
    nearest-neighbour warp of an all-ones image (rounding to the nearest pixel, so it tests the
    [-0.5, W_in - 0.5] interval). Fast; not differentiable. Matches "torch" to ~1e-5.
    "torch": `grid_sample` through `fadiv_cli.geometry.warp.sample_pixels`; differentiable with
    respect to the images and the camera tensors, runs on any device and dtype.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch

from fadiv_cli.depth_range import DepthRange
from fadiv_cli.errors import BadOptionError
from fadiv_cli.geometry import Camera, stack_cameras
from fadiv_cli.geometry.warp import pixel_grid, plane_homography_terms, sample_pixels

BACKENDS = ("auto", "cv2", "torch")


def plane_depths(near: float, far: float, num_planes: int) -> torch.Tensor:
    """Depths (D,) float64, linear in disparity from near (index 0) to far (index D-1).

    Raises DepthRangeError unless 0 < near < far < inf, BadOptionError for no planes.
    """
    near, far = DepthRange(near, far, "depth range of the planes")
    if num_planes < 1:
        raise BadOptionError(f"need at least one depth plane, got {num_planes}")
    if num_planes == 1:
        return torch.tensor([2.0 / (1.0 / near + 1.0 / far)], dtype=torch.float64)
    disp = torch.linspace(1.0 / near, 1.0 / far, num_planes, dtype=torch.float64)
    return 1.0 / disp


@dataclass
class PlaneSweepVolume:
    """Warped inputs.

    Attributes:
        volume: (B, V, D, 3, H, W) float32 RGB in [0, 1]; zero where invalid.
        valid: (B, V, D, 1, H, W) float32, 1 where the input view sees the target pixel.
        depths: (D,) float64 plane depths.
    """

    volume: torch.Tensor
    valid: torch.Tensor
    depths: torch.Tensor


def plane_homographies(sources: list[Camera], targets: list[Camera], depths: torch.Tensor) -> torch.Tensor:
    """Homographies `src_homo_tgt` of every (target, source, plane), shape (B, V, D, 3, 3), float64.

    Not normalised: the third row applied to a target pixel (x, y, 1) gives the point's depth in the
    source camera divided by the plane depth, so its sign tells whether the point is in front.
    """
    Ks, Rs, ts = stack_cameras(sources)  # (V, 3, 3), (V, 3, 3), (V, 3)
    Kt, Rt, tt = stack_cameras(targets)  # (B, 3, 3), (B, 3, 3), (B, 3)
    Hm, b = plane_homography_terms(
        Ks[None], Rs[None], ts[None], Kt[:, None], Rt[:, None], tt[:, None]
    )  # (B, V, 3, 3), (B, V, 3)
    inv_d = 1.0 / depths.to(torch.float64)  # (D,)
    Hd = Hm[:, :, None].repeat(1, 1, inv_d.shape[0], 1, 1)  # (B, V, D, 3, 3)
    Hd[..., :, 2] = Hd[..., :, 2] + inv_d[None, None, :, None] * b[:, :, None, :]
    return Hd


def _check_inputs(images, sources, targets, depths) -> None:
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be (V, 3, H, W), got {tuple(images.shape)}")
    if len(sources) != images.shape[0]:
        raise ValueError(f"{images.shape[0]} images but {len(sources)} source cameras")
    h_in, w_in = images.shape[-2:]
    for i, c in enumerate(sources):
        if (c.width, c.height) != (w_in, h_in):
            raise ValueError(f"source camera {i} is for {c.width}x{c.height} but its image is {w_in}x{h_in}")
    if not targets:
        raise ValueError("no target cameras")
    W, H = targets[0].width, targets[0].height
    for i, c in enumerate(targets):
        if (c.width, c.height) != (W, H):
            raise ValueError(f"target cameras differ in size: {W}x{H} and {c.width}x{c.height} (target {i})")
    if depths.ndim != 1 or depths.shape[0] < 1:
        raise ValueError(f"depths must be (D,) with D >= 1, got {tuple(depths.shape)}")


def plane_sweep(
    images: torch.Tensor,
    sources: list[Camera],
    targets: list[Camera],
    depths: torch.Tensor,
    *,
    backend: str = "auto",
) -> PlaneSweepVolume:
    """Build the PSV of `images` seen from `sources`, for every target camera.

    Args:
        images: (V, 3, H_in, W_in) RGB in [0, 1], one per source camera (float32 for "cv2").
        sources: V cameras (their K for H_in x W_in).
        targets: B cameras, all of the same size (W, H).
        depths: (D,) plane depths in the target camera.
        backend: "cv2", "torch", or "auto" (torch when a gradient is needed or the images are not
            on the CPU, else cv2). Both follow the convention in the module docstring.
    Returns:
        PlaneSweepVolume with volume (B, V, D, 3, H, W) and valid (B, V, D, 1, H, W).
    """
    _check_inputs(images, sources, targets, depths)
    if backend not in BACKENDS:
        raise ValueError(f"unknown PSV backend {backend!r}; choose one of {BACKENDS}")
    if backend == "auto":
        needs_grad = images.requires_grad or any(
            x.requires_grad for c in list(sources) + list(targets) for x in (c.K, c.R, c.t)
        )
        backend = "torch" if needs_grad or images.device.type != "cpu" else "cv2"
    homs = plane_homographies(sources, targets, depths)  # (B, V, D, 3, 3)
    W, H = targets[0].width, targets[0].height
    if backend == "cv2":
        volume, valid = _sweep_cv2(images, homs, W, H)
    else:
        volume, valid = _sweep_torch(images, homs, W, H)
    return PlaneSweepVolume(volume=volume, valid=valid, depths=depths)


def _behind_planes(homs: torch.Tensor, W: int, H: int) -> torch.Tensor:
    """(B, V, D) bool: planes where some target pixel lies behind the source camera.

    The third row of `src_homo_tgt` gives the source depth (over the plane depth) of a target
    pixel; it is linear in (x, y), so it is positive everywhere when it is positive at the corners.
    """
    corners = torch.tensor(
        [[0, W - 1, 0, W - 1], [0, 0, H - 1, H - 1], [1, 1, 1, 1]], dtype=homs.dtype
    )  # (3, 4)
    z = homs[..., 2, :] @ corners  # (B, V, D, 4)
    return (z <= 1e-9).any(dim=-1)


def _front_mask(M: np.ndarray, W: int, H: int) -> np.ndarray:
    """(H, W) float32 mask of target pixels in front of the source camera of `src_homo_tgt` M."""
    xs = np.arange(W, dtype=np.float64)[None, :]
    ys = np.arange(H, dtype=np.float64)[:, None]
    return ((M[2, 0] * xs + M[2, 1] * ys + M[2, 2]) > 1e-9).astype(np.float32)


class PlaneWarper:
    """The cv2 warps of the PSV, plane by plane, into buffers the caller owns.

    A renderer that consumes the PSV a few planes at a time (`fadiv_cli.models.classic`) never
    needs all of it: filling small reused buffers skips writing (and page-faulting) the whole
    volume. `warp(d0, d1, volume, valid)` gives exactly the planes d0..d1-1 of `plane_sweep`'s
    "cv2" backend. cv2 runs single-threaded inside `warp`'s caller's thread (see `_sweep_cv2`).

    Args:
        images: (V, 3, H_in, W_in) RGB in [0, 1] on the CPU, one per source camera.
        homs: (B, V, D, 3, 3) `plane_homographies` of B targets of size (W, H).
        layout: the images' `SourceLayout` (kept for every target of a render), or None: made here.
    """

    def __init__(self, images: torch.Tensor, homs: torch.Tensor, W: int, H: int, layout: "SourceLayout | None" = None):
        self.homs, self.W, self.H = homs, W, H
        self.ones = np.ones(images.shape[-2:], np.float32)
        # One border pixel repeated around each channel: inside the valid interval the samples then
        # match BORDER_REPLICATE exactly, while cv2 takes its fast path (BORDER_CONSTANT) for the
        # pixels that fall outside; BORDER_REPLICATE itself is several times slower there.
        # the layouts made on first use: `padded` for `warp_channel`, `rgba` for `warp_rgba` (a
        # caller of one never pays for the other)
        self._layout = layout if layout is not None else SourceLayout(images)
        self.Ms = self.homs.numpy()
        self.behind = _behind_planes(self.homs, self.W, self.H).numpy()

    @property
    def padded(self) -> np.ndarray:
        """(V, 3, H_in + 2, W_in + 2): the channels with their border pixel repeated once around."""
        return self._layout.padded

    def warp_mask(self, b: int, v: int, d: int, mask: np.ndarray) -> None:
        """Validity (H, W) float32 of plane d of view v (of target b of `self.homs`) into `mask`."""
        import cv2

        M = self.Ms[b, v, d]
        cv2.warpPerspective(self.ones, M, (self.W, self.H), dst=mask, flags=_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        if self.behind[b, v, d]:
            mask *= _front_mask(M, self.W, self.H)

    def warp_channel(self, b: int, v: int, d: int, c: int, out: np.ndarray) -> None:
        """Colour channel c (H, W) float32 of plane d of view v into `out`, not yet masked."""
        import cv2

        Mp = _PADDED_FROM_SRC @ self.Ms[b, v, d]  # padded_homo_tgt
        cv2.warpPerspective(self.padded[v, c], Mp, (self.W, self.H), dst=out, flags=_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    def warp_plane(self, b: int, v: int, d: int, rgb: np.ndarray, mask: np.ndarray) -> None:
        """Plane d of view v (of target b of `self.homs`) into rgb (3, H, W) and mask (H, W), float32."""
        self.warp_mask(b, v, d, mask)
        for c in range(3):
            self.warp_channel(b, v, d, c, rgb[c])
        np.multiply(rgb, mask, out=rgb)  # (3, H, W) * (H, W): zero where invalid

    def warp(self, d0: int, d1: int, volume: torch.Tensor, valid: torch.Tensor, b: int = 0) -> None:
        """Planes d0..d1-1 of every view of target b into volume (V, n, 3, H, W) and valid
        (V, n, 1, H, W), float32 contiguous, n >= d1 - d0: `warp_plane` of each, in another order."""
        vol, val = volume.numpy(), valid.numpy()
        planes = list(enumerate(range(d0, d1)))
        for v in range(vol.shape[0]):
            # channel by channel over the planes: each source channel is read from cache n times
            for i, d in planes:
                self.warp_mask(b, v, d, val[v, i, 0])
            for c in range(3):
                for i, d in planes:
                    self.warp_channel(b, v, d, c, vol[v, i, c])
            for i, _ in planes:
                np.multiply(vol[v, i], val[v, i, 0], out=vol[v, i])

    def rgba_layout(self) -> np.ndarray:
        """(V, H_in + 2, W_in + 2, 4): the padded channels and a mask, for `warp_rgba` (made on first use)."""
        return self._layout.rgba

    def warp_rgba(self, d0: int, d1: int, out: np.ndarray, b: int = 0, soft: bool = False,
                  zero_invalid: bool = True) -> None:
        """Planes d0..d1-1 of every view of target b into out (V, n, 4, H, W) float32, n >= d1 - d0:
        the colours (channels 0-2) and the validity (channel 3) from one cv2 call per (view, plane)
        of all four channels at once, instead of four.

        The colours are `warp`'s; the validity is a bilinear warp of a mask that is 1 on the input
        and 0 on its one-pixel border: thresholded at 1/2 (the default) it is along the input's edges
        exactly `warp`'s [-0.5, W_in - 0.5] test (within half a pixel of its corners a little
        stricter), and the colours are zero where it is 0 (with `zero_invalid` False they are left
        as warped there, finite: for a caller that multiplies them by the validity anyway). With
        `soft` it is left as it is, ramping from 1 to 0 over the pixel beyond that interval, and the
        colours there are not zeroed (finite: the border pixel blended with zero), for a caller
        that weighs them by it.
        """
        import cv2

        rgba = self.rgba_layout()
        tmp = np.empty((self.H, self.W, 4), np.float32)
        for v in range(out.shape[0]):
            for i, d in enumerate(range(d0, d1)):
                M = self.Ms[b, v, d]
                cv2.warpPerspective(rgba[v], _PADDED_FROM_SRC @ M, (self.W, self.H), dst=tmp,
                                   flags=_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                alpha = out[v, i, 3]
                cv2.mixChannels([tmp], [out[v, i, 0], out[v, i, 1], out[v, i, 2], alpha], [0, 0, 1, 1, 2, 2, 3, 3])
                if not soft:  # alpha >= 1/2 -> 1, else 0 (cv2: > the float32 just below 1/2)
                    cv2.threshold(alpha, _BELOW_HALF, 1.0, cv2.THRESH_BINARY, dst=alpha)
                if self.behind[b, v, d]:
                    alpha *= _front_mask(M, self.W, self.H)
        if not soft and zero_invalid:
            t = torch.from_numpy(out[:, : d1 - d0])
            t[:, :, :3].mul_(t[:, :, 3:])


def plane_warper(images: torch.Tensor, sources: list[Camera], target: Camera, depths: torch.Tensor,
                 scale: int = 1, layouts: "SourceLayouts | None" = None) -> PlaneWarper:
    """The `PlaneWarper` of one target camera (arguments as `plane_sweep`'s, images on the CPU).

    With `scale` s > 1 the warps are those of the images and the target shrunk s times (area
    average; sizes rounded up, cameras `Camera.scaled`): the planes of a PSV at 1/s resolution for
    s^2 times less work than shrinking the full-resolution warps. `layouts`: these images'
    `SourceLayouts`, made once for all the targets of a render (else made here).
    """
    _check_inputs(images, sources, [target], depths)
    layouts = SourceLayouts(images, sources) if layouts is None else layouts.check(images, sources)
    images, sources, layout = layouts.at(scale)
    if scale > 1:
        target = target.scaled(-(-target.width // scale), -(-target.height // scale))
    return PlaneWarper(images, plane_homographies(sources, [target], depths), target.width, target.height, layout)


class SourceLayout:
    """The input images (V, 3, H, W) float32 on the CPU laid out for the cv2 warps, each made on
    first use: `padded` (V, 3, H + 2, W + 2), the channels with their border pixel repeated once
    around; `rgba` (V, H + 2, W + 2, 4), those channels interleaved with a mask that is 1 on the
    image and 0 on that border (`padded_rgba`). The same for every target camera."""

    def __init__(self, images: torch.Tensor):
        self._src = images.detach().to(torch.float32).contiguous().cpu().numpy()  # (may share the images' memory)
        self._padded = self._rgba = None
        self._locks = threading.Lock(), threading.Lock()  # one each: the sampler's thread takes rgba

    @property
    def padded(self) -> np.ndarray:
        with self._locks[0]:
            if self._padded is None:
                self._padded = _read_only(np.pad(self._src, ((0, 0), (0, 0), (1, 1), (1, 1)), mode="edge"))
            return self._padded

    @property
    def rgba(self) -> np.ndarray:
        with self._locks[1]:
            if self._rgba is None:
                self._rgba = _read_only(padded_rgba(self._src))
            return self._rgba


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)  # shared by every frame of a render: none may write into it
    return a


class SourceLayouts:
    """What the warps of any target need of the input images (V, 3, H, W) seen by `sources`, made
    once per render instead of once per frame: at each scale s the images shrunk s times
    (`shrink_views`), their cameras and their `SourceLayout` (`at(s)`), each made on first use.

    `matches(images, sources)`: whether these are the layouts of `images` (the same tensor, not
    written in place since: its version counter; writes through a numpy view of it or `.data` are
    not counted, and an inference tensor, which has no counter, never matches) and of cameras
    equal to `sources` (their values as they were when these were made), the test a caller that
    keeps them across calls makes before each use."""

    def __init__(self, images: torch.Tensor, sources: list[Camera]):
        self.images, self.sources, self.version = images, list(sources), _version(images)
        self._poses = [_camera_values(c) for c in sources]
        self._at: dict[int, tuple] = {}
        self._lock = threading.Lock()  # the frame's sampler takes its layout on a thread of its own

    def matches(self, images: torch.Tensor, sources: list[Camera]) -> bool:
        return (images is self.images and self.version is not None and _version(images) == self.version
                and len(sources) == len(self._poses)
                and all(_same_camera(c, p) for c, p in zip(sources, self._poses)))

    def at(self, scale: int) -> tuple[torch.Tensor, list[Camera], SourceLayout]:
        """(images (V, 3, h, w) shrunk `scale` times, their cameras, their `SourceLayout`)."""
        with self._lock:
            if scale in self._at:
                return self._at[scale]
        made = ((self.images, self.sources) if scale <= 1 else shrink_views(self.images, self.sources, scale))
        with self._lock:  # made outside the lock (the sampler's thread may want another scale meanwhile)
            return self._at.setdefault(scale, (*made, SourceLayout(made[0])))

    def check(self, images: torch.Tensor, sources: list[Camera]) -> "SourceLayouts":
        """self, or ValueError unless these are the layouts of `images` and `sources` (`matches`)."""
        if not self.matches(images, sources):
            raise ValueError("these source layouts were made for other images or cameras: make them for these")
        return self


def _camera_values(c: Camera) -> tuple:
    return c.K.clone(), c.R.clone(), c.t.clone(), c.width, c.height


def _same_camera(c: Camera, values: tuple) -> bool:
    K, R, t, w, h = values
    return c.width == w and c.height == h and torch.equal(c.K, K) and torch.equal(c.R, R) and torch.equal(c.t, t)


def _version(t: torch.Tensor) -> int | None:
    """The tensor's version counter (it counts in-place writes), None for one that has none (an
    inference tensor)."""
    try:
        return t._version
    except RuntimeError:
        return None


def shrink_views(images: torch.Tensor, sources: list[Camera], scale: int) -> tuple[torch.Tensor, list[Camera]]:
    """Images (V, 3, H, W) shrunk `scale` times (cv2 area average, sizes rounded up) and their cameras."""
    import cv2

    h_in, w_in = images.shape[-2:]
    w, h = -(-w_in // scale), -(-h_in // scale)
    src = images.detach().to(torch.float32).cpu().numpy()
    small = np.stack([[cv2.resize(ch, (w, h), interpolation=cv2.INTER_AREA) for ch in im] for im in src])
    return torch.from_numpy(small), [c.scaled(w, h) for c in sources]


class PixelPlaneSampler:
    """Colours of the input views at a plane chosen per target pixel (not one plane for the frame).

    The plane z = d maps target pixel p to the source pixel of Hm p + b / d (`plane_homography_terms`),
    so with the terms Hm p precomputed per pixel, a per-pixel inverse depth costs a few operations
    per pixel and one `cv2.remap`. Bilinear, border pixels repeated within half a pixel, valid as in
    the module docstring: the samples of `warp_plane` at that plane (to cv2's 1/32 px rounding).

    Args:
        images: (V, 3, H_in, W_in) on the CPU; sources: their cameras; target: the target camera;
        layouts: these images' `SourceLayouts` (made once per render), or None.
    """

    def __init__(self, images: torch.Tensor, sources: list[Camera], target: Camera,
                 layouts: SourceLayouts | None = None):
        Ks, Rs, ts = stack_cameras(sources)
        Kt, Rt, tt = stack_cameras([target])
        Hm, b = plane_homography_terms(Ks, Rs, ts, Kt, Rt, tt)  # (V, 3, 3), (V, 3)
        self.W, self.H = target.width, target.height
        self.h_in, self.w_in = images.shape[-2:]
        xs = torch.arange(self.W, dtype=torch.float64)[None, None, :]
        ys = torch.arange(self.H, dtype=torch.float64)[None, :, None]
        self.base = torch.empty(Hm.shape[0], 3, self.H, self.W)  # (V, 3, H, W), written in place (no stack copy)
        for r in range(3):
            torch.add((Hm[:, r, 0, None, None] * xs + Hm[:, r, 2, None, None]).float(),
                      (Hm[:, r, 1, None, None] * ys).float(), out=self.base[:, r])
        self.b = b.float()  # (V, 3)
        # the channels with one border pixel repeated, and a mask, 1 on the image and 0 on that
        # border: bilinear samples of it are 1/2 or more exactly in the valid interval (along the
        # edges; within half a pixel of the corners a little less), as in `PlaneWarper.warp_rgba`
        self.rgba = (SourceLayout(images) if layouts is None else layouts.check(images, sources).at(1)[2]).rgba

    def sample(self, v: int, inv_depth: torch.Tensor, rows: slice, out: np.ndarray,
               valid: np.ndarray | None = None) -> torch.Tensor:
        """View v's colours at target rows `rows` on the planes of inverse depths inv_depth (h, W)
        into out (3, h, W) float32, and their validity (h, W) float32 (0 or 1), returned (written
        into `valid` (h, W) float32, contiguous, when given). The colours are not zeroed where they
        are invalid (finite there: a caller weighs them by it)."""
        import cv2

        q = torch.addcmul(self.base[v, :, rows], self.b[v][:, None, None], inv_depth)  # (3, h, W)
        z = q[2]
        front = None if bool(z.min() > 1e-9) else z > 1e-9
        if front is not None:
            z = torch.where(front, z, torch.ones_like(z))
        x, y = q[0].div_(z).add_(1.0), q[1].div_(z).add_(1.0)  # in the padded image
        tmp = np.empty(x.shape + (4,), np.float32)  # per call: callers sample on several threads
        cv2.remap(self.rgba[v], x.numpy(), y.numpy(), cv2.INTER_LINEAR, dst=tmp, borderMode=cv2.BORDER_CONSTANT)
        alpha = np.empty(x.shape, np.float32) if valid is None else valid
        cv2.mixChannels([tmp], [out[0], out[1], out[2], alpha], [0, 0, 1, 1, 2, 2, 3, 3])
        cv2.threshold(alpha, _BELOW_HALF, 1.0, cv2.THRESH_BINARY, dst=alpha)  # >= 1/2: 1, else 0
        valid = torch.from_numpy(alpha)
        if front is not None:
            valid.mul_(front)
        return valid


def padded_rgba(src: np.ndarray) -> np.ndarray:
    """(V, H + 2, W + 2, 4) float32: the channels of src (V, 3, H, W) float32 with their border
    pixel repeated once around, interleaved, and a mask that is 1 on the image and 0 on that
    border. Through cv2 (copyMakeBorder, merge): 68 -> 41 ms at 1920x1080 against numpy's pad and
    strided copies."""
    import cv2

    V, _, h, w = src.shape
    rgba = np.empty((V, h + 2, w + 2, 4), np.float32)
    alpha = np.zeros((h + 2, w + 2), np.float32)
    alpha[1:-1, 1:-1] = 1.0
    for v in range(V):
        planes = [cv2.copyMakeBorder(np.ascontiguousarray(c), 1, 1, 1, 1, cv2.BORDER_REPLICATE) for c in src[v]]
        rgba[v] = cv2.merge(planes + [alpha])
    return rgba


_BELOW_HALF = float(np.nextafter(np.float32(0.5), np.float32(0.0)))
_PADDED_FROM_SRC = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
_LINEAR = 1 | 16  # cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
_NEAREST = 0 | 16  # cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP


def _sweep_cv2(images: torch.Tensor, homs: torch.Tensor, W: int, H: int, workers: int | None = None):
    """cv2 backend: (B, V, D, 3, H, W) volume and (B, V, D, 1, H, W) mask, float32.

    Each channel is warped on its own straight into the output (no layout change afterwards);
    the mask multiplies each plane while it is still in cache. The (b, v, d) planes are spread
    over `workers` threads (default: torch's thread count), each running single-threaded cv2
    calls: one plane is too small a job to split across threads (measured 2-4x slower), and cv2
    releases the GIL, so whole planes per thread use the cores fully.
    """
    import cv2

    B, V, D = homs.shape[:3]
    warper = PlaneWarper(images, homs, W, H)
    # numpy allocates large arrays with transparent huge pages, which cuts the page-fault cost
    # of touching a fresh output of ~100 MB to about half of that of torch.empty
    volume = np.empty((B, V, D, 3, H, W), np.float32)
    valid = np.empty((B, V, D, 1, H, W), np.float32)

    def warp(jobs):
        for b, v, d in jobs:
            warper.warp_plane(b, v, d, volume[b, v, d], valid[b, v, d, 0])

    jobs = [(b, v, d) for b in range(B) for v in range(V) for d in range(D)]
    workers = max(1, min(workers or torch.get_num_threads(), len(jobs)))
    prev = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        if workers == 1:
            warp(jobs)
        else:
            with ThreadPoolExecutor(workers) as pool:
                list(pool.map(warp, [jobs[i::workers] for i in range(workers)]))
    finally:
        cv2.setNumThreads(prev)
    return torch.from_numpy(volume), torch.from_numpy(valid)


def _sweep_torch(images: torch.Tensor, homs: torch.Tensor, W: int, H: int):
    """torch backend (differentiable): (B, V, D, 3, H, W) volume and (B, V, D, 1, H, W) mask."""
    B, V, D = homs.shape[:3]
    h_in, w_in = images.shape[-2:]
    dtype = images.dtype if images.dtype in (torch.float32, torch.float64) else torch.float32
    pix = pixel_grid(W, H, dtype=torch.float64, device=homs.device)  # (3, H*W)
    p = homs @ pix  # (B, V, D, 3, H*W)
    z = p[:, :, :, 2]  # (B, V, D, H*W)
    front = z > 1e-9
    xy = p[:, :, :, :2] / torch.where(front, z, torch.ones_like(z)).unsqueeze(3)  # (B, V, D, 2, H*W)
    x, y = xy[:, :, :, 0], xy[:, :, :, 1]
    inside = (x >= -0.5) & (x <= w_in - 0.5) & (y >= -0.5) & (y <= h_in - 0.5)
    valid = (front & inside).to(dtype).reshape(B, V, D, 1, H, W)  # (B, V, D, 1, H, W)
    # within half a pixel of the border, repeat the border pixel (like cv2.BORDER_REPLICATE)
    xy = torch.stack([x.clamp(0, w_in - 1), y.clamp(0, h_in - 1)], dim=-1)  # (B, V, D, H*W, 2), float64
    grid = xy.permute(1, 0, 2, 3, 4).reshape(V, B * D * H * W, 1, 2)  # (V, B*D*H*W, 1, 2)
    warped = sample_pixels(images.to(dtype), grid.to(images.device))  # (V, 3, B*D*H*W, 1)
    warped = warped.reshape(V, 3, B, D, H, W).permute(2, 0, 3, 1, 4, 5)  # (B, V, D, 3, H, W)
    valid = valid.to(images.device)
    return (warped * valid).contiguous(), valid
