"""Image quality metrics: PSNR, SSIM and (with local weight files) LPIPS-VGG.

All functions take float RGB images in [0, 1], shape (3, H, W) or (B, 3, H, W), and compute in
float64 (LPIPS in float32). Nothing here reads files except `LpipsVGG.from_files`, which loads two
weight files the caller names; nothing is ever downloaded.

Definitions (the ones the benchmark tables use):
- PSNR = 10 log10(1 / MSE) with the MSE over every pixel and channel of one image. Identical
  images give `math.inf`; JSON writers report that as null with a flag (see `json_number`).
- SSIM is `skimage.metrics.structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
  use_sample_covariance=False, data_range=1, channel_axis=-1)`: Gaussian window of 11 taps
  (truncate 3.5), C1 = 0.01^2, C2 = 0.03^2, the SSIM map averaged over the pixels at least 5 px
  from the border, then over channels. (The training loss has its own differentiable SSIM,
  `fadiv_cli.losses.ssim`.)
- `crop` removes that many pixels from every side before any metric.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5  # scipy.ndimage.gaussian_filter default, which scikit-image uses
SSIM_K1, SSIM_K2 = 0.01, 0.03


def _as_batch(img: torch.Tensor, name: str) -> torch.Tensor:
    """(3, H, W) or (B, 3, H, W) -> (B, 3, H, W)."""
    if img.dim() == 3:
        img = img.unsqueeze(0)  # (1, C, H, W)
    if img.dim() != 4:
        raise ValueError(f"{name}: expected (C, H, W) or (B, C, H, W), got shape {tuple(img.shape)}")
    return img


def _pair(pred: torch.Tensor, target: torch.Tensor, crop: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Checked, cropped float64 copies of both images, (B, C, H, W)."""
    pred, target = _as_batch(pred, "pred"), _as_batch(target, "target")
    if pred.shape != target.shape:
        raise ValueError(f"pred and target differ in shape: {tuple(pred.shape)} vs {tuple(target.shape)}")
    return crop_border(pred, crop).double(), crop_border(target, crop).double()


def crop_border(img: torch.Tensor, crop: int) -> torch.Tensor:
    """Remove `crop` pixels from every side of (..., H, W)."""
    if crop < 0:
        raise ValueError(f"crop must be >= 0, got {crop}")
    if crop == 0:
        return img
    h, w = img.shape[-2:]
    if 2 * crop >= h or 2 * crop >= w:
        raise ValueError(f"crop {crop} px leaves nothing of a {w}x{h} image")
    return img[..., crop : h - crop, crop : w - crop]


def mse(pred: torch.Tensor, target: torch.Tensor, crop: int = 0) -> torch.Tensor:
    """Mean squared error per image, shape (B,) float64."""
    p, t = _pair(pred, target, crop)
    return ((p - t) ** 2).flatten(1).mean(dim=1)


def psnr(pred: torch.Tensor, target: torch.Tensor, crop: int = 0) -> list[float]:
    """PSNR in dB per image for images on [0, 1] (data range 1); `math.inf` where they are identical.

    Args:
        pred, target: (3, H, W) or (B, 3, H, W).
    Returns:
        B floats.
    """
    out = []
    for m in mse(pred, target, crop).tolist():
        out.append(math.inf if m == 0.0 else 10.0 * math.log10(1.0 / m))
    return out


def ssim(pred: torch.Tensor, target: torch.Tensor, crop: int = 0) -> list[float]:
    """Mean SSIM per image, B floats; 1.0 for identical images.

    scikit-image's `structural_similarity` with the parameters in the module doc, computed in
    float64 on (H, W, 3) arrays.

    Args:
        pred, target: (3, H, W) or (B, 3, H, W) on [0, 1].
    Raises:
        ValueError: images smaller than the 11x11 window after cropping.
    """
    from skimage.metrics import structural_similarity

    p, t = _pair(pred, target, crop)
    k = 2 * int(SSIM_TRUNCATE * SSIM_SIGMA + 0.5) + 1  # the Gaussian window's taps (11)
    H, W = p.shape[-2:]
    if H < k or W < k:
        raise ValueError(f"SSIM needs images of at least {k}x{k} px after cropping, got {W}x{H}")
    pn = p.permute(0, 2, 3, 1).numpy()  # (B, H, W, 3)
    tn = t.permute(0, 2, 3, 1).numpy()  # (B, H, W, 3)
    return [
        float(structural_similarity(a, b, gaussian_weights=True, sigma=SSIM_SIGMA, use_sample_covariance=False,
                                    data_range=1.0, channel_axis=-1, K1=SSIM_K1, K2=SSIM_K2))
        for a, b in zip(pn, tn)
    ]


def error_image(pred: torch.Tensor, target: torch.Tensor, gain: float = 4.0) -> torch.Tensor:
    """Absolute difference averaged over channels, times `gain`, clipped to [0, 1], as gray RGB (3, H, W)."""
    if pred.shape != target.shape or pred.dim() != 3:
        raise ValueError(f"expected two (3, H, W) images of equal shape, got {tuple(pred.shape)}, {tuple(target.shape)}")
    err = (pred.float() - target.float()).abs().mean(dim=0, keepdim=True)  # (1, H, W)
    return (err * gain).clamp(0, 1).expand(3, -1, -1).contiguous()  # (3, H, W)


def json_number(value: float) -> float | None:
    """A float for JSON: finite values as they are, inf/nan as None (the caller adds a flag)."""
    return value if math.isfinite(value) else None


def mean(values: list[float]) -> float:
    """Arithmetic mean; inf if any value is inf (an identical image has infinite PSNR), nan if empty."""
    if not values:
        return math.nan
    return math.fsum(values) / len(values) if all(math.isfinite(v) for v in values) else math.inf


# ---------------------------------------------------------------------------------------------
# LPIPS (Zhang et al. 2018), VGG16 backbone, version 0.1 linear layers.

# torchvision vgg16().features indices: conv layers (with a ReLU after each) and max pools.
_VGG16_CONVS = [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28]
_VGG16_CHANNELS = [64, 64, 128, 128, 256, 256, 256, 512, 512, 512, 512, 512, 512]
_VGG16_POOL_AFTER = {2, 7, 14, 21}  # pool follows these conv indices (their ReLU first)
_LPIPS_TAPS = {2, 7, 14, 21, 28}  # relu1_2, relu2_2, relu3_3, relu4_3, relu5_3 (after these convs)
_LPIPS_SHIFT = (-0.030, -0.088, -0.188)
_LPIPS_SCALE = (0.458, 0.448, 0.450)
_LPIPS_CHANNELS = (64, 128, 256, 512, 512)


class LpipsWeightError(ValueError):
    """A VGG16 or LPIPS weight file with missing or mis-shaped tensors (the caller names the file)."""


@dataclass
class LpipsVGG:
    """LPIPS with a VGG16 trunk: sum over 5 ReLU taps of the spatial mean of
    w_l . (f_l(a) / |f_l(a)| - f_l(b) / |f_l(b)|)^2, images scaled to [-1, 1] then by the LPIPS
    shift/scale. Lower is more similar; identical images give 0.

    Attributes:
        convs: 13 (weight (C_out, C_in, 3, 3), bias (C_out,)) pairs of VGG16 `features`.
        lins: 5 weights (1, C_l, 1, 1) of the LPIPS linear layers (`lin0` ... `lin4`).
    """

    convs: list[tuple[torch.Tensor, torch.Tensor]]
    lins: list[torch.Tensor]

    @staticmethod
    def from_state_dicts(vgg: dict[str, torch.Tensor], lin: dict[str, torch.Tensor]) -> "LpipsVGG":
        """Build from a torchvision VGG16 state dict (`features.N.weight`, optionally without the
        `features.` prefix) and the LPIPS linear-layer dict (`lin0.model.1.weight` ... or `lin0.weight`)."""
        convs = []
        for idx, c_out, c_in in zip(_VGG16_CONVS, _VGG16_CHANNELS, [3] + _VGG16_CHANNELS[:-1]):
            w = _find(vgg, [f"features.{idx}.weight", f"{idx}.weight"], (c_out, c_in, 3, 3), "VGG16")
            b = _find(vgg, [f"features.{idx}.bias", f"{idx}.bias"], (c_out,), "VGG16")
            convs.append((w.float(), b.float()))
        lins = []
        for i, c in enumerate(_LPIPS_CHANNELS):
            lins.append(_find(lin, [f"lin{i}.model.1.weight", f"lin{i}.weight"], (1, c, 1, 1), "LPIPS linear").float())
        return LpipsVGG(convs=convs, lins=lins)

    @staticmethod
    def from_files(vgg_path: Path, lin_path: Path) -> "LpipsVGG":
        """Load both weight files (torch `.pth` state dicts or `.safetensors`). Raises LpipsWeightError
        (with the file named) for files that are not such state dicts."""
        return LpipsVGG.from_state_dicts(_load_state(Path(vgg_path)), _load_state(Path(lin_path)))

    def features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The 5 tapped activations of (B, 3, H, W) images in [0, 1]."""
        shift = x.new_tensor(_LPIPS_SHIFT).view(1, 3, 1, 1)
        scale = x.new_tensor(_LPIPS_SCALE).view(1, 3, 1, 1)
        h = ((x * 2 - 1) - shift) / scale
        taps = []
        for idx, (w, b) in zip(_VGG16_CONVS, self.convs):
            h = F.relu(F.conv2d(h, w, b, padding=1))
            if idx in _LPIPS_TAPS:
                taps.append(h)
            if idx in _VGG16_POOL_AFTER:
                h = F.max_pool2d(h, kernel_size=2, stride=2)
        return taps

    @torch.inference_mode()
    def __call__(self, pred: torch.Tensor, target: torch.Tensor, crop: int = 0) -> list[float]:
        """LPIPS per image, B floats. Args: (3, H, W) or (B, 3, H, W) in [0, 1]."""
        p, t = _pair(pred, target, crop)
        p, t = p.float(), t.float()
        total = torch.zeros(p.shape[0], dtype=torch.float64)
        for fp, ft, w in zip(self.features(p), self.features(t), self.lins):
            fp = fp / (fp.pow(2).sum(dim=1, keepdim=True).sqrt() + 1e-10)
            ft = ft / (ft.pow(2).sum(dim=1, keepdim=True).sqrt() + 1e-10)
            d = F.conv2d((fp - ft) ** 2, w)  # (B, 1, h, w)
            total += d.mean(dim=(1, 2, 3)).double()
        return total.tolist()


def _find(sd: dict, keys: list[str], shape: tuple[int, ...], what: str) -> torch.Tensor:
    for k in keys:
        if k in sd:
            v = sd[k]
            if not isinstance(v, torch.Tensor) or tuple(v.shape) != shape:
                got = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
                raise LpipsWeightError(f"{what} weights: {k} has shape {got}, expected {shape}")
            return v
    raise LpipsWeightError(f"{what} weights: no tensor named {keys[0]} (is this the right file?)")


def _load_state(path: Path) -> dict[str, torch.Tensor]:
    from fadiv_cli.checkpoint import read_weights

    sd = read_weights(path, LpipsWeightError, f"weight file {path} does not exist",
                      lambda cause: f"weight file {path} cannot be read as a state dict ({cause})")
    if isinstance(sd, dict) and "state_dict" in sd and isinstance(sd["state_dict"], dict):
        sd = sd["state_dict"]
    if not isinstance(sd, dict):
        raise LpipsWeightError(f"weight file {path} holds a {type(sd).__name__}, not a state dict")
    return sd
