"""Training losses: L1 plus the VGG-19 perceptual loss of the paper (eq. 6), or L1 plus SSIM.

The VGG-19 feature layers are built here in plain torch with the layer names of torchvision's
`vgg19().features`, so a torchvision-format state dict (`features.0.weight`, ...) loads directly.
Nothing is downloaded: without a weights file the perceptual term is replaced by an SSIM term and
the user is told so once (the trainer reports a note when it has no weights file).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from fadiv_cli.errors import CheckpointError

# torchvision's vgg19 "E" configuration; "M" is max pooling
_VGG19 = (64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M", 512, 512, 512, 512, "M")
# ReLU outputs used by the perceptual loss (relu1_2, relu2_2, relu3_4, relu4_4, relu5_4), index in `features`
_LAYERS = (3, 8, 17, 26, 35)
_LAYER_WEIGHTS = (1.0 / 2.6, 1.0 / 4.8, 1.0 / 3.7, 1.0 / 5.6, 10.0 / 1.5)
# the paper names neither the layers nor their weights w_l (fadiv_cli.presets.open_settings)
VGG_LAYER_NAMES = ("relu1_2", "relu2_2", "relu3_4", "relu4_4", "relu5_4")
VGG_LAYER_WEIGHTS = _LAYER_WEIGHTS
_MEAN = (0.485, 0.456, 0.406)
_STD = (0.229, 0.224, 0.225)


class VGG19Features(nn.Module):
    """VGG-19 convolutional layers named like torchvision's `vgg19().features` (up to relu5_4)."""

    def __init__(self):
        super().__init__()
        layers: list[nn.Module] = []
        cin = 3
        for v in _VGG19:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers += [nn.Conv2d(cin, v, 3, padding=1), nn.ReLU(inplace=False)]
                cin = v
        self.features = nn.Sequential(*layers[: _LAYERS[-1] + 1])
        self.register_buffer("mean", torch.tensor(_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Activations at the loss layers for images x (B, 3, H, W) in [0, 1]."""
        x = (x - self.mean) / self.std
        out = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in _LAYERS:
                out.append(x)
        return out


def load_vgg19(path: Path) -> VGG19Features:
    """VGG-19 features from a torchvision-format state dict file (.pth or .safetensors), frozen."""
    from fadiv_cli.checkpoint import read_weights

    state = read_weights(path, CheckpointError,
                         f"VGG-19 weights {path} do not exist: pass a torchvision vgg19 state dict file",
                         lambda cause: f"VGG-19 weights {path} cannot be read ({cause}): pass a torchvision vgg19 state dict")
    net = VGG19Features()
    wanted = {k for k in net.state_dict()}
    feats = {k: v for k, v in state.items() if k in wanted}
    missing = wanted - set(feats)
    if missing:
        raise CheckpointError(
            f"VGG-19 weights {path} lack {len(missing)} tensors (e.g. {sorted(missing)[0]}): "
            "expected torchvision's vgg19 layout (features.0.weight, ...)"
        )
    net.load_state_dict(feats)
    for p in net.parameters():
        p.requires_grad_(False)
    return net.eval()


def ssim(x: torch.Tensor, y: torch.Tensor, window: int = 7) -> torch.Tensor:
    """Mean SSIM of images (B, 3, H, W) in [0, 1] with a box window (differentiable)."""
    c1, c2 = 0.01**2, 0.03**2
    pad = window // 2
    mu_x = F.avg_pool2d(x, window, 1, pad, count_include_pad=False)
    mu_y = F.avg_pool2d(y, window, 1, pad, count_include_pad=False)
    sxx = F.avg_pool2d(x * x, window, 1, pad, count_include_pad=False) - mu_x**2
    syy = F.avg_pool2d(y * y, window, 1, pad, count_include_pad=False) - mu_y**2
    sxy = F.avg_pool2d(x * y, window, 1, pad, count_include_pad=False) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * sxy + c2)
    den = (mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2)
    return (num / den).mean()


@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms: lambda_1 (L1), lambda_p (perceptual), and SSIM (used without VGG)."""

    l1: float = 1.0
    perceptual: float = 0.1
    ssim: float = 0.2


class ViewSynthesisLoss(nn.Module):
    """lambda_1 L1 + lambda_p perceptual (eq. 6), or lambda_1 L1 + w_ssim (1 - SSIM) without VGG weights."""

    def __init__(self, weights: LossWeights = LossWeights(), vgg: VGG19Features | None = None):
        super().__init__()
        self.weights = weights
        self.vgg = vgg

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        """Loss of pred (B, 3, H, W) against target (B, 3, H, W); returns (loss, per-term floats)."""
        pred, target = pred.float(), target.float()
        l1 = (pred - target).abs().mean()
        terms = {"l1": float(l1.detach())}
        loss = self.weights.l1 * l1
        if self.vgg is not None:
            fp, ft = self.vgg(pred), self.vgg(target)
            perc = sum(w * (a - b).abs().mean() for w, a, b in zip(_LAYER_WEIGHTS, fp, ft))
            terms["perceptual"] = float(perc.detach())
            loss = loss + self.weights.perceptual * perc
        else:
            s = 1.0 - ssim(pred, target)
            terms["ssim"] = float(s.detach())
            loss = loss + self.weights.ssim * s
        return loss, terms
