"""Procedural posed scenes with exact ground truth: textured, alpha-matted planar layers.

A scene is a set of planar layers (a background plane, optionally a floor or wall spanning the whole
depth range, and several tilted foreground cut-outs with irregular alpha) and a set of cameras. Every
view is rendered exactly: each target pixel is mapped onto each layer by the plane's homography, the
layers are ordered per pixel by their depth along the ray and composited front to back with their
alpha. Occlusions and disocclusions are therefore real, and re-rendering a pose reproduces its image.

Textures are crops of the photographs that ship with scikit-image (never the evaluation data) mixed
with procedural noise, stripes and checkers, with colour and lighting jitter.

Camera motion comes in three kinds, as users bring them: "re10k" (forward and sideways walk with small
rotations, like RealEstate10k), "stereo" (a rectified rig: pure sideways translation) and "orbit"
(rotation about a point in the scene, up to about 10 degrees between neighbouring views). The motion
is scaled so that the disparity between the nearest and the farthest content, between neighbouring
source views, is a chosen number of pixels (real scenes here sweep about 6 to 45 px).

Camera convention: `fadiv_cli.geometry` (OpenCV axes, x ~ K (R X + t), R, t world-to-camera).
Everything is deterministic given the seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from fadiv_cli.geometry import Camera
from fadiv_cli.geometry.rotations import rotation_about
from fadiv_cli.geometry.warp import pixel_grid, sample_pixels

MOTIONS = ("re10k", "stereo", "orbit")

# Photos of scikit-image used as textures. The Middlebury motorcycle pair is left out on purpose:
# the same scene is part of the evaluation data.
_PHOTO_NAMES = (
    "astronaut.png", "chelsea.png", "coffee.png", "rocket.jpg", "brick.png", "grass.png", "gravel.png",
    "color.png", "hubble_deep_field.jpg", "retina.jpg", "camera.png", "coins.png", "moon.png",
    "page.png", "text.png", "horse.png", "ihc.png", "cell.png", "microaneurysms.png", "clock_motion.png",
    "logo.png", "chessboard_RGB.png",
)


@dataclass(frozen=True)
class SynthConfig:
    """How scenes are drawn.

    Attributes:
        width, height: image size in pixels.
        min_layers, max_layers: number of foreground cut-out layers (the background comes on top).
        sweep_px: range of the near-to-far disparity, in pixels, between neighbouring source views.
        focal_range: focal length as a fraction of the width.
        motion_probs: probabilities of "re10k", "stereo", "orbit".
        extrapolation_prob: share of extrapolation triplets (the paper trains with 80 %).
        num_inputs: source views per sample (2 or 3).
        max_orbit_deg: largest rotation between neighbouring views of an orbit.
        noise_std: sensor noise added to every rendered view.
        range_slack: the depth range handed to the model is widened by up to this factor in disparity.
    """

    width: int = 160
    height: int = 120
    min_layers: int = 2
    max_layers: int = 6
    sweep_px: tuple[float, float] = (6.0, 45.0)
    focal_range: tuple[float, float] = (0.75, 1.3)
    motion_probs: tuple[float, float, float] = (0.5, 0.25, 0.25)
    extrapolation_prob: float = 0.8
    num_inputs: int = 2
    max_orbit_deg: float = 10.0
    noise_std: float = 0.004
    range_slack: float = 0.15

    def __post_init__(self):
        if self.width < 8 or self.height < 8:
            raise ValueError(f"image size must be at least 8x8, got {self.width}x{self.height}")
        if not (1 <= self.min_layers <= self.max_layers):
            raise ValueError(f"need 1 <= min_layers <= max_layers, got {self.min_layers}, {self.max_layers}")
        if not (0 < self.sweep_px[0] <= self.sweep_px[1]):
            raise ValueError(f"sweep_px must be an increasing positive pair, got {self.sweep_px}")
        if self.num_inputs not in (2, 3):
            raise ValueError(f"num_inputs must be 2 or 3, got {self.num_inputs}")
        if not (0.0 <= self.extrapolation_prob <= 1.0):
            raise ValueError(f"extrapolation_prob must be in [0, 1], got {self.extrapolation_prob}")
        if abs(sum(self.motion_probs) - 1.0) > 1e-6 or len(self.motion_probs) != 3:
            raise ValueError(f"motion_probs must be 3 numbers summing to 1, got {self.motion_probs}")


@dataclass
class Layer:
    """A textured planar rectangle in the world.

    The texture pixel (u, v) (pixel centres at integers) lies at X = origin + u * axis_u + v * axis_v.

    Attributes:
        rgba: (4, Th, Tw) float32, straight (not premultiplied) colour and alpha in [0, 1].
        origin, axis_u, axis_v: (3,) float64 world vectors.
    """

    rgba: torch.Tensor
    origin: torch.Tensor
    axis_u: torch.Tensor
    axis_v: torch.Tensor

    def homography(self, cam: Camera) -> torch.Tensor:
        """(3, 3) float64 map from texture pixels (u, v, 1) to image pixels of `cam` (homogeneous)."""
        M = torch.stack([cam.R @ self.axis_u, cam.R @ self.axis_v, cam.R @ self.origin + cam.t], dim=1)
        return cam.K @ M


@dataclass
class SyntheticScene:
    """A procedural scene and its cameras.

    Attributes:
        layers: the layers; layer 0 is the background.
        cameras: all cameras (sources and targets), in path order.
        inputs: indices of the source views in `cameras`.
        targets: indices of the target views.
        depth_range: (near, far) the model should sweep, in world units.
        task: "interpolation" or "extrapolation".
        motion: "re10k", "stereo" or "orbit".
        sweep_px: the near-to-far disparity between neighbouring sources the motion was scaled to.
        content_range: (near, far) of the content itself (`depth_range` is it loosened).
    """

    layers: list[Layer]
    cameras: list[Camera]
    inputs: list[int]
    targets: list[int]
    depth_range: tuple[float, float]
    task: str
    motion: str
    sweep_px: float
    content_range: tuple[float, float] | None = None
    _images: dict = field(default_factory=dict, repr=False)

    def image(self, i: int) -> torch.Tensor:
        """View i rendered (cached), (3, H, W) float32."""
        if i not in self._images:
            self._images[i] = render_view(self.layers, self.cameras[i])[0]
        return self._images[i]


# ----------------------------------------------------------------------------------------- rendering


def render_layers(layers: list[Layer], cam: Camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Each layer seen by `cam`, before compositing.

    Returns:
        rgba (L, 4, H, W) float32 (alpha 0 where the layer is not seen or lies behind the camera),
        depth (L, H, W) float32 camera z of the layer's plane at each pixel (inf where not seen).
    """
    W, H = cam.width, cam.height
    pix = pixel_grid(W, H, dtype=torch.float64)  # (3, H*W)
    out, depths = [], []
    for layer in layers:
        G = torch.linalg.inv(layer.homography(cam))  # image -> texture
        q = G @ pix  # (3, H*W); q = (u, v, 1) / z
        front = q[2] > 1e-12
        w = torch.where(front, q[2], torch.ones_like(q[2]))
        uv = (q[:2] / w).T.reshape(1, H, W, 2).to(torch.float32)  # (1, H, W, 2)
        uv = torch.nan_to_num(uv, nan=-1e6, posinf=-1e6, neginf=-1e6).clamp(-1e6, 1e6)
        rgba = sample_pixels(layer.rgba[None], uv)[0]  # (4, H, W), zero outside the texture
        front_hw = front.reshape(H, W)
        rgba = rgba * front_hw.to(rgba.dtype)
        z = torch.where(front, 1.0 / w, torch.full_like(w, math.inf)).reshape(H, W).to(torch.float32)
        z = torch.where(rgba[3] > 0, z, torch.full_like(z, math.inf))
        out.append(rgba)
        depths.append(z)
    return torch.stack(out), torch.stack(depths)


def composite(rgba: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Front-to-back "over" compositing of layers ordered per pixel by depth.

    Args:
        rgba: (L, 4, H, W) straight colour and alpha.
        depth: (L, H, W) depth of each layer at each pixel (inf where absent).
    Returns:
        rgb (3, H, W) and the depth (H, W) of the frontmost layer with alpha >= 0.5 (inf if none).
    """
    order = torch.argsort(depth, dim=0)  # (L, H, W), nearest first
    a = torch.gather(rgba[:, 3], 0, order)  # (L, H, W)
    c = torch.gather(rgba[:, :3], 0, order[:, None].expand(-1, 3, -1, -1))  # (L, 3, H, W)
    d = torch.gather(depth, 0, order)
    trans = torch.cumprod(torch.cat([torch.ones_like(a[:1]), 1.0 - a[:-1]], dim=0), dim=0)  # (L, H, W)
    rgb = (c * (a * trans)[:, None]).sum(0)
    solid = a >= 0.5
    first = torch.where(solid, d, torch.full_like(d, math.inf)).min(0).values
    return rgb, first


def render_view(layers: list[Layer], cam: Camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Render the layers exactly from `cam`: rgb (3, H, W) in [0, 1] and depth (H, W)."""
    rgba, depth = render_layers(layers, cam)
    rgb, d = composite(rgba, depth)
    return rgb.clamp(0.0, 1.0), d


# ----------------------------------------------------------------------------------------- textures


@lru_cache(maxsize=1)
def _photos() -> tuple[np.ndarray, ...]:
    """The scikit-image photos as float32 RGB arrays (H, W, 3) in [0, 1]."""
    import cv2
    import skimage

    folder = Path(skimage.__file__).parent / "data"
    photos = []
    for name in _PHOTO_NAMES:
        p = folder / name
        if not p.is_file():
            continue
        arr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if arr is None or min(arr.shape[:2]) < 64:
            continue
        photos.append(arr[..., ::-1].astype(np.float32) / 255.0)
    return tuple(photos)


def _value_noise(rng: np.random.Generator, h: int, w: int, octaves: int = 4) -> np.ndarray:
    """Multi-octave value noise (h, w) in [0, 1]."""
    import cv2

    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    cells = int(rng.integers(2, 6))
    for _ in range(octaves):
        g = rng.random((cells + 1, cells + 1)).astype(np.float32)
        out += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= float(rng.uniform(0.4, 0.7))
        cells *= 2
    out /= total
    lo, hi = out.min(), out.max()
    return (out - lo) / max(hi - lo, 1e-6)


def _procedural(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A procedural colour texture (h, w, 3): coloured noise, stripes or checkers."""
    kind = rng.integers(0, 3)
    c0, c1 = rng.random(3).astype(np.float32), rng.random(3).astype(np.float32)
    if kind == 0:
        t = _value_noise(rng, h, w)
    elif kind == 1:
        period = float(rng.uniform(4, 40))
        ang = float(rng.uniform(0, math.pi))
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        t = 0.5 + 0.5 * np.sin(2 * math.pi * (xx * math.cos(ang) + yy * math.sin(ang)) / period)
        t = t * 0.8 + 0.2 * _value_noise(rng, h, w)
    else:
        s = int(rng.integers(4, 32))
        yy, xx = np.mgrid[0:h, 0:w]
        t = (((xx // s) + (yy // s)) % 2).astype(np.float32) * 0.85 + 0.15 * _value_noise(rng, h, w)
    return c0[None, None] * (1 - t[..., None]) + c1[None, None] * t[..., None]


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A colour texture (h, w, 3) in [0, 1]: a jittered photo crop (70 %) or a procedural one."""
    import cv2

    photos = _photos()
    if photos and rng.random() < 0.7:
        img = photos[int(rng.integers(0, len(photos)))]
        ph, pw = img.shape[:2]
        scale = float(rng.uniform(0.3, 1.0))
        ch, cw = max(16, int(ph * scale)), max(16, int(pw * scale))
        ch, cw = min(ch, ph), min(cw, pw)
        y0, x0 = int(rng.integers(0, ph - ch + 1)), int(rng.integers(0, pw - cw + 1))
        crop = img[y0 : y0 + ch, x0 : x0 + cw]
        if rng.random() < 0.5:
            crop = crop[:, ::-1]
        tex = cv2.resize(np.ascontiguousarray(crop), (w, h), interpolation=cv2.INTER_AREA)
        if rng.random() < 0.3:  # blend in procedural structure
            tex = 0.7 * tex + 0.3 * _procedural(rng, h, w)
    else:
        tex = _procedural(rng, h, w)
    # colour jitter: channel mixing close to identity, gain, gamma
    mix = np.eye(3, dtype=np.float32) + rng.normal(0, 0.12, (3, 3)).astype(np.float32)
    tex = tex @ mix.T
    tex = tex * float(rng.uniform(0.6, 1.3)) + float(rng.uniform(-0.1, 0.1))
    tex = np.clip(tex, 0, 1) ** float(rng.uniform(0.7, 1.4))
    # lighting: a smooth shading field across the layer
    shade = 1.0 + float(rng.uniform(0, 0.5)) * (_value_noise(rng, h, w, octaves=2) - 0.5)
    tex = tex * shade[..., None]
    return np.clip(tex, 0, 1).astype(np.float32)


def _alpha(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """An irregular alpha matte (h, w) in [0, 1]: a blob, a rectangle, thresholded noise or thin bars."""
    import cv2

    kind = rng.choice(4, p=[0.4, 0.25, 0.2, 0.15])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == 0:  # star-shaped blob with a wobbly outline
        cy, cx = h / 2, w / 2
        ang = np.arctan2(yy - cy, xx - cx)
        r = np.hypot((yy - cy) / (h / 2), (xx - cx) / (w / 2))
        rad = np.full_like(ang, 0.75)
        for k in range(1, 7):
            rad += float(rng.normal(0, 0.12 / k)) * np.cos(k * ang + float(rng.uniform(0, 2 * math.pi)))
        a = (r < rad).astype(np.float32)
    elif kind == 1:  # rectangle (frames, furniture, doors), maybe with a hole
        a = np.zeros((h, w), np.float32)
        m = int(min(h, w) * 0.05)
        a[m : h - m, m : w - m] = 1
        if rng.random() < 0.3:
            hy, hx = int(h * rng.uniform(0.2, 0.4)), int(w * rng.uniform(0.2, 0.4))
            a[h // 2 - hy : h // 2 + hy, w // 2 - hx : w // 2 + hx] = 0
    elif kind == 2:  # thresholded noise: foliage-like, several holes
        n = _value_noise(rng, h, w, octaves=3)
        edge = np.minimum.reduce([xx, yy, w - 1 - xx, h - 1 - yy]) / (0.15 * min(h, w))
        a = ((n * np.clip(edge, 0, 1)) > float(rng.uniform(0.3, 0.5))).astype(np.float32)
    else:  # thin bars: poles, twigs, railings
        a = np.zeros((h, w), np.float32)
        for _ in range(int(rng.integers(1, 5))):
            thick = float(rng.uniform(1.0, max(2.0, 0.06 * w)))
            ang = float(rng.uniform(-0.5, 0.5)) + (math.pi / 2 if rng.random() < 0.6 else 0.0)
            x0, y0 = float(rng.uniform(0, w)), float(rng.uniform(0, h))
            dist = np.abs((xx - x0) * math.sin(ang) - (yy - y0) * math.cos(ang))
            a = np.maximum(a, (dist < thick / 2).astype(np.float32))
    sigma = float(rng.uniform(0.4, 1.2))
    a = cv2.GaussianBlur(a, (0, 0), sigma)
    return np.clip(a, 0, 1)


# ----------------------------------------------------------------------------------------- geometry


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) for `angle` radians about `axis`, as numpy."""
    return rotation_about(axis, angle).numpy()


def _camera(K: np.ndarray, R_wc: np.ndarray, C: np.ndarray, w: int, h: int) -> Camera:
    """Camera from camera-to-world rotation R_wc and centre C."""
    R = R_wc.T
    t = -R @ C
    return Camera.from_lists(K, R, t, w, h)


def _path(motion: str, rng: np.random.Generator, centre_depth: float):
    """A camera path: a function (s, magnitude) -> (R_wc (3, 3) camera-to-world, C (3,) centre).

    s is the position along the path in steps (sources at 0, 1, ...); the magnitude (length of a
    step, or its angle in radians for an orbit) is chosen by the caller to reach the wanted sweep.
    """
    if motion == "stereo":
        direction = np.array([1.0, 0.0, 0.0]) * (1 if rng.random() < 0.5 else -1)

        def pose(s, mag):
            return np.eye(3), direction * s * mag

    elif motion == "re10k":
        fwd = float(rng.uniform(-1, 1))
        side = float(rng.uniform(-1, 1))
        up = float(rng.uniform(-0.2, 0.2))
        d = np.array([side, up, fwd])
        d /= np.linalg.norm(d) + 1e-12
        w_axis = rng.normal(0, 1, 3)
        w_rate = float(rng.uniform(0, 1.5)) * math.pi / 180  # degrees per step, at unit magnitude
        curve = rng.normal(0, 0.1, 3)

        def pose(s, mag):
            R = _rot(w_axis, w_rate * s * min(mag, 2.0))
            return R, d * s * mag + curve * (s * mag) ** 2 * 0.05

    elif motion == "orbit":
        axis = np.array([float(rng.normal(0, 0.3)), 1.0, float(rng.normal(0, 0.3))])
        pivot = np.array([0.0, 0.0, centre_depth])

        def pose(s, mag):  # mag = radians per step
            Rr = _rot(axis, s * mag)
            return Rr, pivot - Rr @ pivot

    else:
        raise ValueError(f"unknown motion {motion!r}, expected one of {MOTIONS}")
    return pose


def _sweep(K: np.ndarray, pose_a, pose_b, near: float, far: float, w: int, h: int) -> float:
    """Largest near-to-far disparity difference (px) between two cameras over the image centre region."""
    (Ra, Ca), (Rb, Cb) = pose_a, pose_b
    Kinv = np.linalg.inv(K)
    xs, ys = np.meshgrid(np.linspace(0.2 * w, 0.8 * w, 5), np.linspace(0.2 * h, 0.8 * h, 5))
    pix = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    rays = Ra @ (Kinv @ pix)  # world directions of camera-a rays, z component in camera a = 1
    proj = []
    for depth in (near, far):
        X = Ca[:, None] + rays * depth  # (3, N)
        xb = K @ (Rb.T @ (X - Cb[:, None]))
        proj.append(xb[:2] / xb[2:3])
    return float(np.max(np.linalg.norm(proj[0] - proj[1], axis=0)))


def sample_scene(seed: int, config: SynthConfig = SynthConfig(), task: str | None = None,
                 motion: str | None = None, num_views: int | None = None, span: float = 1.0) -> SyntheticScene:
    """Draw one scene with its source and target cameras, deterministically from `seed`.

    Args:
        seed: integer seed; the same seed gives the same scene and cameras.
        config: how to draw.
        task: force "interpolation" or "extrapolation" (default: drawn with config.extrapolation_prob).
        motion: force one of MOTIONS (default: drawn with config.motion_probs).
        num_views: if given, `num_views` evenly spaced views from the first to the last position
            (`span` steps apart; a step has `sweep_px` of disparity) instead of a training triplet
            (`fadiv synth`).
        span: with `num_views`, the path's length in steps (a longer path moves less per step, so
            that the cameras never drive through the near content; see `_step_size`).
    """
    rng = np.random.default_rng(seed)
    W, H = config.width, config.height
    f = float(rng.uniform(*config.focal_range)) * W
    K = np.array([[f, 0, (W - 1) / 2 + rng.normal(0, 0.01 * W)], [0, f, (H - 1) / 2 + rng.normal(0, 0.01 * H)],
                  [0, 0, 1]])
    if task is None:
        task = "extrapolation" if rng.random() < config.extrapolation_prob else "interpolation"
    if motion is None:
        motion = MOTIONS[int(rng.choice(3, p=config.motion_probs))]

    # depths: near content at 1..3 units, far content up to ~20x farther (or nearly flat scenes)
    near = float(rng.uniform(1.0, 3.0))
    ratio = float(np.exp(rng.uniform(np.log(1.5), np.log(25.0))))
    far = near * ratio

    positions, inputs, targets = _positions(rng, task, config.num_inputs, num_views, span)
    pose = _path(motion, rng, centre_depth=float(np.sqrt(near * far)))
    sweep = float(rng.uniform(*config.sweep_px))
    mag = _step_size(motion, pose, K, near, far, sweep, config, span if num_views is not None else 1.0)
    poses = [pose(s, mag) for s in positions]
    # small extra rotation jitter on every camera (users rarely move exactly along a path)
    jit = [(_rot(rng.normal(0, 1, 3), math.radians(float(rng.uniform(0, 0.5)))) if motion != "stereo" else np.eye(3))
           for _ in positions]
    cams = [_camera(K, Rw @ J, C, W, H) for (Rw, C), J in zip(poses, jit)]
    actual_sweep = _sweep(K, poses[0], poses[1], near, far, W, H)

    layers = _draw_layers(rng, config, K, cams, near, far)

    # the range handed to the model: the content's range, loosened by a random slack in disparity
    s1, s2 = rng.uniform(0, config.range_slack, 2)
    d_near, d_far = 1.0 / near, 1.0 / far
    span = d_near - d_far
    depth_range = (1.0 / (d_near + s1 * span), 1.0 / max(d_far - s2 * span, 0.25 * d_far))
    return SyntheticScene(layers=layers, cameras=cams, inputs=inputs, targets=targets,
                          depth_range=depth_range, task=task, motion=motion, sweep_px=actual_sweep,
                          content_range=(near, far))


def _positions(rng: np.random.Generator, task: str, n_src: int, num_views: int | None, span: float = 1.0):
    """Camera positions along the path in steps (sources at 0, 1[, 2]), and the input and target indices.

    With `num_views`, evenly spaced views from the first to the last position (`span` steps) and no
    targets; else the sources and one target between them (interpolation) or beyond (extrapolation).
    """
    if num_views is not None:
        return [span * i / (num_views - 1) for i in range(num_views)], list(range(num_views)), []
    positions = [0.0, 1.0] if n_src == 2 else [0.0, 1.0, 2.0]
    if task == "interpolation":
        positions.append(float(rng.uniform(0.15, 0.85)) + (float(rng.integers(0, n_src - 1))))
    else:
        ext = float(rng.uniform(1.0, 2.3))  # paper: sources 3-5 frames apart, target 5-7 beyond
        positions.append((n_src - 1) + ext if rng.random() < 0.7 else -ext)
    return positions, list(range(n_src)), [n_src]


def _step_size(motion: str, pose, K: np.ndarray, near: float, far: float, sweep: float, config: SynthConfig,
               span: float = 1.0) -> float:
    """The path magnitude whose step gives `sweep` px of near-to-far disparity (radians for an orbit,
    at most `config.max_orbit_deg` per step and 2 x that over a path of `span` steps; a length
    otherwise, at most 0.3 near over the whole path so as not to drive through the near content)."""
    probe = 1e-3 if motion == "orbit" else 1.0
    unit = _sweep(K, pose(0.0, probe), pose(1.0, probe), near, far, config.width, config.height)
    if motion == "orbit":
        return min(1e-3 * sweep / max(unit, 1e-9), math.radians(config.max_orbit_deg) * min(1.0, 2.0 / span))
    return min(sweep / max(unit, 1e-9), 0.3 * near / max(1.0, span))


def _fit_rect(cams: list[Camera], depth: float, margin: float = 1.3):
    """World rectangle at camera-0 depth `depth`, fronto-parallel to camera 0, covering every view."""
    R0, C0 = cams[0].R.numpy().T, cams[0].center.numpy()
    n = R0[:, 2]
    pts = []
    for cam in cams:
        Kinv = np.linalg.inv(cam.K.numpy())
        Rwc, C = cam.R.numpy().T, cam.center.numpy()
        for x, y in ((-0.5, -0.5), (cam.width - 0.5, -0.5), (-0.5, cam.height - 0.5), (cam.width - 0.5, cam.height - 0.5)):
            ray = Rwc @ (Kinv @ np.array([x, y, 1.0]))
            denom = ray @ n
            lam = (depth - (C - C0) @ n) / denom if denom > 1e-9 else depth * 10
            pts.append(C + lam * ray)
    P = np.array(pts) - C0
    u, v = P @ R0[:, 0], P @ R0[:, 1]
    cu, cv_ = (u.max() + u.min()) / 2, (v.max() + v.min()) / 2
    hu, hv = (u.max() - u.min()) / 2 * margin, (v.max() - v.min()) / 2 * margin
    return C0 + depth * n + cu * R0[:, 0] + cv_ * R0[:, 1], hu, hv, R0


def _make_layer(rgb: np.ndarray, alpha: np.ndarray, centre: np.ndarray, eu: np.ndarray, ev: np.ndarray,
                half_u: float, half_v: float) -> Layer:
    """Layer of texture (h, w) spanning centre +- half_u eu +- half_v ev."""
    h, w = alpha.shape
    rgba = torch.from_numpy(np.concatenate([rgb, alpha[..., None]], axis=2)).permute(2, 0, 1).contiguous()
    du = eu * (2 * half_u / w)
    dv = ev * (2 * half_v / h)
    origin = centre - half_u * eu - half_v * ev + 0.5 * du + 0.5 * dv
    f64 = torch.float64
    return Layer(rgba=rgba.float(), origin=torch.tensor(origin, dtype=f64), axis_u=torch.tensor(du, dtype=f64),
                 axis_v=torch.tensor(dv, dtype=f64))


def _draw_layers(rng: np.random.Generator, config: SynthConfig, K: np.ndarray, cams: list[Camera],
                 near: float, far: float) -> list[Layer]:
    W, H = config.width, config.height
    f = K[0, 0]
    layers = []
    # background: fronto-parallel to camera 0 at the far depth, covering every view
    centre, hu, hv, R0 = _fit_rect(cams, far)
    th = int(np.clip(2 * hv * f / far * 1.2, 32, 4 * H))
    tw = int(np.clip(2 * hu * f / far * 1.2, 32, 4 * W))
    bg_tilt = _rot(rng.normal(0, 1, 3), math.radians(float(rng.uniform(0, 15))))
    eu, ev = bg_tilt @ R0[:, 0], bg_tilt @ R0[:, 1]
    layers.append(_make_layer(_texture(rng, th, tw), np.ones((th, tw), np.float32), centre, eu, ev, hu, hv))
    # a floor, ceiling or side wall spanning the depth range (RealEstate-like rooms), half of the time
    if rng.random() < 0.5:
        side = int(rng.integers(0, 4))  # 0 floor, 1 ceiling, 2 left wall, 3 right wall
        z0, z1 = near * float(rng.uniform(1.0, 1.5)), far
        zc, hz = (z0 + z1) / 2, (z1 - z0) / 2
        ex_world = R0[:, 0] if side < 2 else R0[:, 1]
        ez = R0[:, 2]
        off = float(rng.uniform(0.3, 0.8)) * z0 * (H / f if side < 2 else W / f) * 0.5
        offset_dir = (R0[:, 1] if side == 0 else -R0[:, 1]) if side < 2 else (-R0[:, 0] if side == 2 else R0[:, 0])
        cen = cams[0].center.numpy() + zc * ez + off * offset_dir
        half_x = zc * (W if side < 2 else H) / f * 1.5
        tz = int(np.clip(4 * H, 64, 512))
        tx = int(np.clip(2 * W, 64, 512))
        layers.append(_make_layer(_texture(rng, tz, tx), np.ones((tz, tx), np.float32), cen, ex_world, ez,
                                  half_x, hz))
    # foreground cut-outs at depths uniform in disparity
    n = int(rng.integers(config.min_layers, config.max_layers + 1))
    for _ in range(n):
        disp = float(rng.uniform(1.0 / far, 1.0 / near))
        depth = 1.0 / disp
        if rng.random() < 0.25:
            depth = near * float(rng.uniform(1.0, 1.1))  # something close to the near limit
        size_px = float(rng.uniform(0.15, 0.7)) * min(W, H) * (1 if rng.random() < 0.8 else 2)
        half = size_px / f * depth / 2
        aspect = float(np.exp(rng.uniform(-0.7, 0.7)))
        hu_, hv_ = half * aspect, half / aspect
        # position: anywhere in camera 0's view (with some overlap of the border)
        px, py = float(rng.uniform(-0.1, 1.1)) * W, float(rng.uniform(-0.1, 1.1)) * H
        ray = R0 @ (np.linalg.inv(K) @ np.array([px, py, 1.0]))
        cen = cams[0].center.numpy() + ray * depth
        tilt = _rot(rng.normal(0, 1, 3), math.radians(float(rng.uniform(0, 50))))
        eu, ev = tilt @ R0[:, 0], tilt @ R0[:, 1]
        # keep tilted planes in front of the cameras: limit the depth change across the layer
        dz = abs(eu @ R0[:, 2]) * hu_ + abs(ev @ R0[:, 2]) * hv_
        if dz > 0.6 * depth:
            s = 0.6 * depth / dz
            hu_, hv_ = hu_ * s, hv_ * s
        th = int(np.clip(2 * hv_ * f / depth * 1.3, 16, 3 * H))
        tw = int(np.clip(2 * hu_ * f / depth * 1.3, 16, 3 * W))
        layers.append(_make_layer(_texture(rng, th, tw), _alpha(rng, th, tw), cen, eu, ev, hu_, hv_))
    return layers


# ----------------------------------------------------------------------------------------- samples


@dataclass
class Sample:
    """One training sample.

    Attributes:
        images: (V, 3, H, W) source images.
        sources: V cameras; target: the target camera.
        target_image: (3, H, W).
        depth_range: (near, far).
        task: "interpolation" or "extrapolation".
    """

    images: torch.Tensor
    sources: list[Camera]
    target: Camera
    target_image: torch.Tensor
    depth_range: tuple[float, float]
    task: str


def make_sample(seed: int, config: SynthConfig = SynthConfig(), task: str | None = None) -> Sample:
    """Render one training sample (sources, target) from `seed`; noise is part of the seed too."""
    scene = sample_scene(seed, config, task=task)
    gen = torch.Generator().manual_seed(int(seed) & 0x7FFFFFFF)
    imgs = []
    for i in scene.inputs + scene.targets:
        img = scene.image(i)
        if config.noise_std > 0:
            img = (img + config.noise_std * torch.randn(img.shape, generator=gen)).clamp(0, 1)
        imgs.append(img)
    return Sample(images=torch.stack(imgs[: len(scene.inputs)]), sources=[scene.cameras[i] for i in scene.inputs],
                  target=scene.cameras[scene.targets[0]], target_image=imgs[-1], depth_range=scene.depth_range,
                  task=scene.task)


def scene_json(scene: SyntheticScene, image_names: list[str]) -> dict:
    """The scene.json object of a synthetic scene whose view i is saved as `image_names[i]`.

    Format: {"depth_range": [near, far], "inputs": [names], "views": [{"name", "image", "K", "R", "t",
    "width", "height"}]}, with the views in path order and image paths relative to the file.
    """
    views = []
    for cam, img in zip(scene.cameras, image_names):
        views.append({"name": Path(img).stem, "image": img, "K": cam.K.tolist(), "R": cam.R.tolist(),
                      "t": cam.t.tolist(), "width": cam.width, "height": cam.height})
    return {"depth_range": [float(scene.depth_range[0]), float(scene.depth_range[1])],
            "inputs": [Path(image_names[i]).stem for i in scene.inputs], "views": views,
            "description": f"fadiv synthetic scene: {scene.motion} motion, {len(scene.layers)} layers, "
                           f"{scene.sweep_px:.1f} px near-far disparity between neighbouring views"}


def synth_scene(seed: int, config: SynthConfig = SynthConfig(), num_views: int = 5,
                motion: str | None = None) -> SyntheticScene:
    """A scene with `num_views` evenly spaced views along its camera path (for `fadiv synth`).

    The first and the last view are the suggested inputs; the others are held-out ground truth
    for interpolation.
    """
    if num_views < 2:
        raise ValueError(f"num_views must be >= 2, got {num_views}")
    scene = sample_scene(seed, config, motion=motion, num_views=num_views)
    scene.inputs = [0, num_views - 1] if num_views > 2 else [0, 1]
    scene.targets = [i for i in range(num_views) if i not in scene.inputs]
    return scene


def synth_sequence(seed: int, config: SynthConfig = SynthConfig(), num_frames: int = 30, frames_per_step: float = 10.0,
                   motion: str | None = None) -> SyntheticScene:
    """A video-like sequence of `num_frames` cameras along one camera path (for `fadiv synth --format re10k`).

    Neighbouring frames are 1 / `frames_per_step` of a step apart: frames `frames_per_step` apart
    have `config.sweep_px` of near-to-far disparity (less on a long path, which is held to the
    limits of `_step_size`). Every frame is a view; `inputs` and `targets` are empty (triplets are
    drawn from the frames, as from RealEstate10k).
    """
    if num_frames < 2:
        raise ValueError(f"num_frames must be >= 2, got {num_frames}")
    if frames_per_step <= 0:
        raise ValueError(f"frames_per_step must be > 0, got {frames_per_step}")
    scene = sample_scene(seed, config, motion=motion, num_views=num_frames,
                         span=(num_frames - 1) / float(frames_per_step))
    scene.inputs, scene.targets = [], []
    return scene


def realestate_lines(scene: SyntheticScene, timestamps: list[str], url: str) -> list[str]:
    """The lines of a RealEstate10k camera file for the scene's cameras (read by
    `fadiv_cli.scenes.realestate`): `url`, then per frame its timestamp, the intrinsics normalised by
    the image size with the corner origin (fx / W, fy / H, (cx + 0.5) / W, (cy + 0.5) / H), two zeros
    and the world-to-camera [R | t] row-major."""
    lines = [url]
    for cam, ts in zip(scene.cameras, timestamps):
        K, W, H = cam.K.tolist(), cam.width, cam.height
        intr = [K[0][0] / W, K[1][1] / H, (K[0][2] + 0.5) / W, (K[1][2] + 0.5) / H]
        pose = torch.cat([cam.R, cam.t.reshape(3, 1)], dim=1).reshape(-1).tolist()
        lines.append(" ".join([ts] + [f"{v:.12g}" for v in intr] + ["0", "0"] + [f"{v:.12g}" for v in pose]))
    return lines
