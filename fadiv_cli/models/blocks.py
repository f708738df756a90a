"""Building blocks of the FaDIV-Syn network (paper Sec. 3.2 and the appendix tables).

Choices the paper leaves open, made here (all of them also noted where they are made):
- Soft-Masking (SM) net: ReLU after every convolution but the last, convolutions with bias, no
  batch normalisation (the paper mentions BN only for the fusion net). Each block is
  "one convolution followed by average pooling or bilinear upsampling" (Sec. 3.2.1); the
  table's `Pool(x)` / `Up(x)` inputs name the pooled / upsampled output of the previous block, so
  the skips listed in the table (up_1+down_3, up_2+down_2, up_3+down_1, up_4+P) meet at equal
  resolution. `P` in the last row is the grayscale PSV the SM net reads.
- Soft masks: the last SM conv gives 2 N maps, read as 2 classes per plane; the softmax is taken
  over the two classes of each plane and the mask is the probability of the second class.
- Fusion net: every convolution but the gating row and the 1x1 output is followed by BN and ReLU
  (convolutions before BN have no bias); the second convolution of each down block has stride 2;
  the middle block's two convolutions have dilation 2 (`ModelConfig.dilation`); upsampling is
  bilinear (align_corners=False) to the skip's size.
- Gating "G" (eq. (5), and the NoSM table: "reduces the number of feature maps by factor 2"):
  a convolution with 2 c outputs, the first c are features f, the last c gates g;
  G = ReLU(f) * sigmoid(g). In NoSM down blocks the BN sits before G.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# ITU-R BT.601 luma, for the grayscale PSV of the SM net (the paper says "grayscale" only)
_LUMA = (0.299, 0.587, 0.114)


def to_gray(rgb: torch.Tensor, dim: int) -> torch.Tensor:
    """Luma of an RGB tensor along `dim` (size 3), which is removed."""
    r, g, b = rgb.unbind(dim)
    return _LUMA[0] * r + _LUMA[1] * g + _LUMA[2] * b


def gate(x: torch.Tensor) -> torch.Tensor:
    """Gating G: (B, 2C, H, W) -> (B, C, H, W), ReLU(features) * sigmoid(gates)."""
    f, g = x.chunk(2, dim=1)
    return torch.relu(f) * torch.sigmoid(g)


class ConvBNReLU(nn.Sequential):
    """3x3 convolution (no bias) + BatchNorm + ReLU."""

    def __init__(self, cin: int, cout: int, stride: int = 1, dilation: int = 1, relu: bool = True):
        layers: list[nn.Module] = [
            nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
            nn.BatchNorm2d(cout),
        ]
        if relu:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class DownBlock(nn.Module):
    """Two 3x3 convolutions, the second with stride 2. Gated: the second outputs 2 c2 channels
    that G reduces to c2 (NoSM)."""

    def __init__(self, cin: int, c1: int, c2: int, gated: bool, stride: int = 2, dilation: int = 1):
        super().__init__()
        self.gated = gated
        self.conv1 = ConvBNReLU(cin, c1, dilation=dilation)
        self.conv2 = ConvBNReLU(c1, 2 * c2 if gated else c2, stride=stride, dilation=dilation, relu=not gated)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv2(self.conv1(x))
        return gate(y) if self.gated else y


class UpBlock(nn.Module):
    """Bilinear x2 upsampling, concatenation with the skip, two 3x3 conv + BN + ReLU."""

    def __init__(self, cin: int, cskip: int, c1: int, c2: int):
        super().__init__()
        self.conv1 = ConvBNReLU(cin + cskip, c1)
        self.conv2 = ConvBNReLU(c1, c2)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.conv2(self.conv1(torch.cat([x, skip], dim=1)))


class SoftMaskNet(nn.Module):
    """Hourglass on the grayscale PSV (appendix table "Soft-Masking network").

    Input (B, V*D, H, W) grayscale planes (H, W multiples of 16); output masks (B, D, H, W) in
    [0, 1], one per plane.
    """

    def __init__(self, in_planes: int, num_planes: int, widths: tuple[int, ...]):
        super().__init__()
        d1, d2, d3, d4, u1, u2, u3, u4 = widths
        conv = lambda cin, cout: nn.Conv2d(cin, cout, 3, padding=1)  # noqa: E731
        self.num_planes = num_planes
        self.down = nn.ModuleList([conv(in_planes, d1), conv(d1, d2), conv(d2, d3), conv(d3, d4)])
        # up_1 reads Pool(down_4); up_2..up_4 read Up(previous) with the skip of the table
        self.up = nn.ModuleList([conv(d4, u1), conv(u1 + d3, u2), conv(u2 + d2, u3), conv(u3 + d1, u4)])
        self.final = conv(u4 + in_planes, 2 * num_planes)

    def forward(self, gray: torch.Tensor) -> torch.Tensor:
        skips = []
        x = gray
        for conv in self.down:
            x = F.avg_pool2d(torch.relu(conv(x)), 2)  # down_k: conv, then 2x2 average pooling
            skips.append(x)
        for i, conv in enumerate(self.up):
            if i > 0:
                x = torch.cat([x, skips[3 - i]], dim=1)  # up_{i+1} with down_{4-i}
            x = F.interpolate(torch.relu(conv(x)), scale_factor=2, mode="bilinear", align_corners=False)
        logits = self.final(torch.cat([x, gray], dim=1))  # (B, 2D, H, W)
        B, _, H, W = logits.shape
        logits = logits.reshape(B, self.num_planes, 2, H, W)  # (B, D, 2, H, W): two classes per plane
        return torch.softmax(logits.float(), dim=2)[:, :, 1].to(logits.dtype)  # (B, D, H, W)


class PlaneGating(nn.Module):
    """Learned gating of eqs. (3)-(5), grouped so that each plane sees only its own inputs.

    For plane j with inputs x_j = [P_1^(j), ..., P_V^(j), m^(j)] (3 V + 1 channels; 3 V in NoSM):
        GGC_1^(j) = ReLU(W_1 * x_j)
        m~^(j)    = sigmoid(W_2 * GGC_1^(j))
        GGC_2^(j) = ReLU(W_3 * GGC_1^(j)) . m~^(j)
    W_1 is one grouped 3x3 convolution with one group per plane; W_2 and W_3 are one grouped
    convolution whose per-plane outputs are [W_3 rows (features), W_2 rows (gates)].

    Input (B, D*cin, H, W), plane-major channels; output (B, D*cout, H, W), plane-major.
    """

    def __init__(self, num_planes: int, cin: int, hidden: int, cout: int):
        super().__init__()
        self.num_planes, self.cout = num_planes, cout
        self.w1 = nn.Conv2d(num_planes * cin, num_planes * hidden, 3, padding=1, groups=num_planes)
        self.w23 = nn.Conv2d(num_planes * hidden, num_planes * 2 * cout, 3, padding=1, groups=num_planes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ggc1 = torch.relu(self.w1(x))  # (B, D*hidden, H, W)
        y = self.w23(ggc1)  # (B, D*2*cout, H, W)
        B, _, H, W = y.shape
        y = y.reshape(B, self.num_planes, 2, self.cout, H, W)  # (B, D, [W3 | W2], cout, H, W)
        out = torch.relu(y[:, :, 0]) * torch.sigmoid(y[:, :, 1])  # (B, D, cout, H, W)
        return out.reshape(B, self.num_planes * self.cout, H, W)  # (B, D*cout, H, W)
