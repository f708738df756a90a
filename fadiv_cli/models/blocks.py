"""Building blocks of the FaDIV-Syn network (paper Sec. 3.2 and the appendix tables).

Choices the paper leaves open, made here (all of them also noted where they are made):
- Soft-Masking (SM) net: ReLU after every convolution but the last, convolutions with bias, no
  batch normalisation (the paper mentions BN only for the fusion net). Each block is
  "one convolution followed by average pooling or bilinear upsampling" (Sec. 3.2.1); the
  table's `Pool(x)` / `Up(x)` inputs name the pooled / upsampled output of the previous block, so
  the skips listed in the table (up_1+down_3, up_2+down_2, up_3+down_1, up_4+P) meet at equal
  resolution. `P` in the last row is the grayscale PSV the SM net reads.
- Soft masks: the last SM conv gives 2 N maps, read as 2 classes per plane; the softmax is taken
  over the two classes of each plane and the mask is the probability of the second class
  (computed as sigmoid(l_1 - l_0), which is that softmax exactly).
- Fusion net: every convolution but the gating row and the 1x1 output is followed by BN and ReLU
  (convolutions before BN have no bias); the second convolution of each down block has stride 2;
  the middle block's two convolutions have dilation 2 (`ModelConfig.dilation`); upsampling is
  bilinear (align_corners=False) to the skip's size.
- Gating "G" (eq. (5), and the NoSM table: "reduces the number of feature maps by factor 2"):
  a convolution with 2 c outputs, the first c are features f, the last c gates g;
  G = ReLU(f) * sigmoid(g). In NoSM down blocks the BN sits before G.

Inference fusion: `fuse_for_inference(module)` folds every BN into its convolution and, on CPU,
runs convolution + activation as one oneDNN call (`mkldnn._convolution_pointwise`); a gated
convolution becomes two convolutions (features with ReLU, gates with sigmoid) and one product.
Numerically the same function (up to rounding); it removes whole passes over full-resolution
tensors, which on a CPU cost about as much as a convolution. Fused modules also upsample with
`upsample2x` (separable lerps; 3-5x faster than `F.interpolate` on channels-last bf16 here).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

# ITU-R BT.601 luma, for the grayscale PSV of the SM net (the paper says "grayscale" only)
LUMA = (0.299, 0.587, 0.114)

_ACTS = {
    None: lambda x: x,
    "relu": torch.relu,
    "sigmoid": torch.sigmoid,
    "tanh": torch.tanh,
}


_ACTS_INPLACE = {"sigmoid": torch.sigmoid_, "tanh": torch.tanh_}


def _fused_kernel_ok(x: torch.Tensor) -> bool:
    return x.device.type == "cpu" and x.dtype in (torch.float32, torch.bfloat16) and torch.backends.mkldnn.is_available()


def upsample2x(x: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Bilinear 2x upsampling, align_corners=False, as `F.interpolate(x, scale_factor=2,
    mode="bilinear")`, in the memory format of x, or written into `out` (B, C, 2H, 2W) of any
    strides (a view into a larger buffer) and returned.

    (B, C, H, W) -> (B, C, 2H, 2W). Separable: output sample 2i is lerp(x[i-1], x[i], 0.75) and
    2i+1 is lerp(x[i+1], x[i], 0.75), edges replicated (what align_corners=False does at a border).
    Four strided `torch.lerp` passes, each computed in float32 and rounded once to x's dtype; the
    horizontal intermediate is stored in x's dtype, so in bf16 the result may differ from
    `F.interpolate` by about one bf16 step of the neighbouring values (exact in float32 up to 1e-6).
    """
    B, C, H, W = x.shape
    fmt = torch.channels_last if x.is_contiguous(memory_format=torch.channels_last) and C > 1 else torch.contiguous_format
    xp = F.pad(x, (1, 1, 1, 1), mode="replicate")  # (B, C, H+2, W+2)
    hor = torch.empty((B, C, H + 2, 2 * W), dtype=x.dtype, device=x.device, memory_format=fmt)
    centre = xp[..., 1:-1]
    torch.lerp(xp[..., :-2], centre, 0.75, out=hor[..., 0::2])
    torch.lerp(xp[..., 2:], centre, 0.75, out=hor[..., 1::2])
    if out is None:
        out = torch.empty((B, C, 2 * H, 2 * W), dtype=x.dtype, device=x.device, memory_format=fmt)
    elif out.shape != (B, C, 2 * H, 2 * W):
        raise ValueError(f"upsample2x: out has shape {tuple(out.shape)}, expected {(B, C, 2 * H, 2 * W)}")
    centre = hor[..., 1:-1, :]
    torch.lerp(hor[..., :-2, :], centre, 0.75, out=out[..., 0::2, :])
    torch.lerp(hor[..., 2:, :], centre, 0.75, out=out[..., 1::2, :])
    return out


def upsample_to(x: torch.Tensor, size: tuple[int, int], fast: bool) -> torch.Tensor:
    """Bilinear upsampling (align_corners=False) of x (B, C, h, w) to size (H, W); with `fast`
    and an exact factor 2, by `upsample2x`."""
    if fast and tuple(size) == (2 * x.shape[-2], 2 * x.shape[-1]):
        return upsample2x(x)
    return F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False)


class ConvAct(nn.Module):
    """Convolution, optional BatchNorm, optional activation ("relu", "sigmoid", "tanh" or None).

    (B, cin, H, W) -> (B, cout, H / stride, W / stride).
    """

    def __init__(self, cin: int, cout: int, kernel: int = 3, stride: int = 1, dilation: int = 1,
                 groups: int = 1, bn: bool = False, act: str | None = "relu"):
        super().__init__()
        pad = dilation * (kernel - 1) // 2
        self.conv = nn.Conv2d(cin, cout, kernel, stride=stride, padding=pad, dilation=dilation,
                              groups=groups, bias=not bn)
        self.bn = nn.BatchNorm2d(cout) if bn else None
        self.act = act
        self.fused = False

    def forward(self, x: torch.Tensor, other: torch.Tensor | None = None) -> torch.Tensor:
        """act(bn(conv(x)) [+ other]); `other` (same shape as the output) is added before the
        activation, in the same oneDNN call when fused (used by `split_input_conv`)."""
        c = self.conv
        if self.fused and _fused_kernel_ok(x):
            args = (list(c.padding), list(c.stride), list(c.dilation), c.groups)
            if other is not None:  # oneDNN fuses add + ReLU; other activations follow in place
                fused_act = self.act if self.act == "relu" else None
                y = torch.ops.mkldnn._convolution_pointwise.binary(
                    x, other, c.weight, c.bias, *args, "add", 1.0, fused_act, [None], None)
                return y if self.act in (None, "relu") else _ACTS_INPLACE[self.act](y)
            return torch.ops.mkldnn._convolution_pointwise(x, c.weight, c.bias, *args, self.act or "none", [None], None)
        y = c(x)
        if self.bn is not None:
            y = self.bn(y)
        if other is not None:
            y = y + other
        return _ACTS[self.act](y)

    @torch.no_grad()
    def fuse_(self) -> None:
        """Fold BN (eval statistics) into the convolution; use the fused oneDNN kernel."""
        if self.bn is not None:
            w, b = nn.utils.fusion.fuse_conv_bn_weights(
                self.conv.weight, self.conv.bias, self.bn.running_mean, self.bn.running_var,
                self.bn.eps, self.bn.weight, self.bn.bias,
            )
            self.conv.weight, self.conv.bias = w, b
            self.bn = None
        self.fused = True


def split_input_conv(conv: ConvAct, at: int) -> tuple[ConvAct, ConvAct]:
    """conv(cat([a, b])) as second(b, other=first(a)): `first` reads the first `at` input channels
    (no bias, no activation), `second` the rest, adds `first`'s output, then the activation.
    Saves materialising the concatenation (a full pass over both inputs). `conv` must be fused
    (BN folded) and ungrouped."""
    c = conv.conv
    first = ConvAct(at, c.out_channels, c.kernel_size[0], c.stride[0], c.dilation[0], act=None)
    second = ConvAct(c.in_channels - at, c.out_channels, c.kernel_size[0], c.stride[0], c.dilation[0], act=conv.act)
    with torch.no_grad():
        first.conv.weight = nn.Parameter(c.weight[:, :at].clone(), requires_grad=False)
        first.conv.bias = None
        second.conv.weight = nn.Parameter(c.weight[:, at:].clone(), requires_grad=False)
        second.conv.bias = nn.Parameter(c.bias.clone(), requires_grad=False)
    first.fused = second.fused = True
    return first, second


class GatedConv(nn.Module):
    """Gated convolution G: one convolution to 2 c channels per group, then per group
    ReLU(first c) * sigmoid(last c), optionally with BN before the gate.

    (B, cin, H, W) -> (B, c * groups, H / stride, W / stride); with groups > 1 the channels are
    group-major on both sides (group j owns a contiguous block), as the per-plane gating needs.
    """

    def __init__(self, cin: int, c: int, kernel: int = 3, stride: int = 1, dilation: int = 1,
                 groups: int = 1, bn: bool = False):
        super().__init__()
        self.groups, self.c = groups, c
        self.conv = ConvAct(cin, 2 * c * groups, kernel, stride, dilation, groups, bn=bn, act=None)
        self.features: ConvAct | None = None  # set by fuse_(): W3 rows with ReLU
        self.gates: ConvAct | None = None  # set by fuse_(): W2 rows with sigmoid

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.features is not None:
            return self.features(x) * self.gates(x)
        y = self.conv(x)  # (B, G*2*c, H', W')
        B, _, H, W = y.shape
        y = y.reshape(B, self.groups, 2, self.c, H, W)  # (B, G, [features | gates], c, H', W')
        out = torch.relu(y[:, :, 0]) * torch.sigmoid(y[:, :, 1])  # (B, G, c, H', W')
        return out.reshape(B, self.groups * self.c, H, W)  # (B, G*c, H', W')

    @torch.no_grad()
    def fuse_(self) -> None:
        """Split into a ReLU conv (features) and a sigmoid conv (gates), BN folded into both."""
        self.conv.fuse_()
        src = self.conv.conv
        G, c = self.groups, self.c
        w = src.weight.reshape(G, 2, c, *src.weight.shape[1:])  # (G, 2, c, cin/G, k, k)
        b = src.bias.reshape(G, 2, c)  # (G, 2, c)
        for half, act in ((0, "relu"), (1, "sigmoid")):
            m = ConvAct(src.in_channels, G * c, src.kernel_size[0], src.stride[0], src.dilation[0], G, act=act)
            m.conv.weight.copy_(w[:, half].reshape(G * c, *src.weight.shape[1:]))  # (G*c, cin/G, k, k)
            m.conv.bias.copy_(b[:, half].reshape(G * c))  # (G*c,)
            m.to(device=src.weight.device, dtype=src.weight.dtype)
            m.fuse_()
            if half == 0:
                self.features = m
            else:
                self.gates = m
        self.conv = None


class DownBlock(nn.Module):
    """Two 3x3 conv + BN, the second with stride `stride`; ReLU after both, or for a gated block
    (NoSM) the second outputs 2 c2 channels that G reduces to c2."""

    def __init__(self, cin: int, c1: int, c2: int, gated: bool, stride: int = 2, dilation: int = 1):
        super().__init__()
        self.conv1 = ConvAct(cin, c1, dilation=dilation, bn=True)
        if gated:
            self.conv2 = GatedConv(c1, c2, stride=stride, dilation=dilation, bn=True)
        else:
            self.conv2 = ConvAct(c1, c2, stride=stride, dilation=dilation, bn=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv2(self.conv1(x))


class UpBlock(nn.Module):
    """Bilinear upsampling to the skip's size, concatenation with the skip, two 3x3 conv + BN + ReLU."""

    def __init__(self, cin: int, cskip: int, c1: int, c2: int):
        super().__init__()
        self.cin = cin
        self.conv1 = ConvAct(cin + cskip, c1, bn=True)
        self.conv2 = ConvAct(c1, c2, bn=True)
        self.conv1_up: ConvAct | None = None  # set by fuse_(): conv1 split at the concatenation
        self.conv1_skip: ConvAct | None = None

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = upsample_to(x, skip.shape[-2:], fast=self.conv1_up is not None)
        if self.conv1_up is not None:
            return self.conv2(self.conv1_skip(skip, other=self.conv1_up(x)))
        return self.conv2(self.conv1(torch.cat([x, skip], dim=1)))

    def fuse_(self) -> None:
        self.conv1.fuse_()
        self.conv1_up, self.conv1_skip = split_input_conv(self.conv1, self.cin)
        self.conv1 = None


class SoftMaskNet(nn.Module):
    """Hourglass on the grayscale PSV (appendix table "Soft-Masking network").

    Input (B, cin, H, W) grayscale planes (H, W multiples of 16). The last convolution gives
    (B, 2 D, H, W) logit pairs, plane-major ([l_0, l_1] of plane 0, then plane 1, ...); the soft
    mask of plane j is the softmax over its pair, probability of class 1, i.e. sigmoid(l_1 - l_0).
    Output masks (B, D, H, W) in [0, 1].
    """

    def __init__(self, cin: int, num_planes: int, widths: tuple[int, ...]):
        super().__init__()
        d1, d2, d3, d4, u1, u2, u3, u4 = widths
        self.num_planes = num_planes
        self.down = nn.ModuleList([ConvAct(cin, d1), ConvAct(d1, d2), ConvAct(d2, d3), ConvAct(d3, d4)])
        # up_1 reads Pool(down_4); up_2..up_4 read Up(previous) and the skip of the table
        self.up = nn.ModuleList([ConvAct(d4, u1), ConvAct(u1 + d3, u2), ConvAct(u2 + d2, u3), ConvAct(u3 + d1, u4)])
        self.final = ConvAct(u4 + cin, 2 * num_planes, act=None)
        self.u4 = u4
        self.up_in = (u1, u2, u3)  # channels of Up(up_k) entering up_{k+1}, before the skip
        self.up_split: nn.ModuleList | None = None  # set by fuse_(): up_2..up_4 split at the cat
        # set by fuse_(): D outputs l_1 - l_0 with a sigmoid, split at the concatenation [Up(up_4), P]
        self.final_up: ConvAct | None = None
        self.final_gray: ConvAct | None = None

    def forward(self, gray: torch.Tensor) -> torch.Tensor:
        skips = []
        x = gray
        for conv in self.down:
            x = F.avg_pool2d(conv(x), 2)  # down_k: conv + ReLU, then 2x2 average pooling
            skips.append(x)
        for i, conv in enumerate(self.up):
            if i > 0 and self.up_split is not None:  # fused: conv(cat) as two convs, one add
                first, second = self.up_split[i - 1]
                y = second(skips[3 - i], other=first(x))
            elif i > 0:
                y = conv(torch.cat([x, skips[3 - i]], dim=1))  # up_{i+1} with down_{4-i}
            else:
                y = conv(x)
            x = upsample_to(y, (2 * y.shape[-2], 2 * y.shape[-1]), fast=self.final_up is not None)
        if self.final_up is not None:
            return self.final_gray(gray, other=self.final_up(x))  # (B, D, H, W)
        x = torch.cat([x, gray], dim=1)  # (B, u4 + cin, H, W)
        logits = self.final(x)  # (B, 2D, H, W)
        B, _, H, W = logits.shape
        pairs = logits.reshape(B, self.num_planes, 2, H, W)  # (B, D, 2, H, W)
        return torch.sigmoid(pairs[:, :, 1].float() - pairs[:, :, 0].float()).to(logits.dtype)  # (B, D, H, W)

    @torch.no_grad()
    def fuse_(self) -> None:
        """The mask needs only l_1 - l_0, a linear function of the input: one conv with D outputs
        (weights W_1 - W_0, bias b_1 - b_0) and a fused sigmoid gives the masks directly."""
        src = self.final.conv
        w = src.weight.reshape(self.num_planes, 2, *src.weight.shape[1:])  # (D, 2, cin, 3, 3)
        b = src.bias.reshape(self.num_planes, 2)  # (D, 2)
        m = ConvAct(src.in_channels, self.num_planes, act="sigmoid").to(src.weight.device, src.weight.dtype)
        m.conv.weight.copy_(w[:, 1] - w[:, 0])
        m.conv.bias.copy_(b[:, 1] - b[:, 0])
        m.fuse_()
        self.final_up, self.final_gray = split_input_conv(m, self.u4)
        self.final = None
        for conv in self.up:
            conv.fuse_()
        self.up_split = nn.ModuleList(
            nn.ModuleList(split_input_conv(self.up[i], self.up_in[i - 1])) for i in (1, 2, 3)
        )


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
        self.w1 = ConvAct(num_planes * cin, num_planes * hidden, groups=num_planes, act="relu")
        self.w23 = GatedConv(num_planes * hidden, cout, groups=num_planes)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.w23(self.w1(x))


def _ceil_to(n: int, m: int) -> int:
    return -(-n // m) * m


class PackedPlaneGating(nn.Module):
    """Inference form of a fused `PlaneGating`: the same function, laid out for the CPU kernels.

    oneDNN's grouped convolution runs slowly on groups of 7 channels (about 120 GFLOP/s here,
    while a dense convolution reaches 1200-1700). This form pads every plane's channels to a
    multiple of 8 (`cpad`, `hpad`) and packs `k` planes into one group (k * cpad = 32 where it
    fits), with block-diagonal weights: the zero blocks keep the planes apart exactly, as the
    paper's one-group-per-plane convolution does. The plane count is padded to `Dp`, a multiple
    of k, with zero planes whose outputs are exactly 0 (ReLU(0) * sigmoid(0)). Measured here at
    512x288 bf16: W1 18.7 -> 10.9 ms, W2 / W3 18.0 -> 10.2 ms each, for ~4x the raw FLOPs.

    Input (B, Dp * cpad, H, W): per plane [its cin channels, zeros]; output (B, Dp * cout, H, W),
    plane-major, the pad planes' channels zero.
    """

    def __init__(self, gating: "PlaneGating", num_planes: int):
        super().__init__()
        w1, feats, gates = gating.w1, gating.w23.features, gating.w23.gates
        if not (w1.fused and feats is not None and gates is not None):
            raise RuntimeError("PackedPlaneGating needs a fused PlaneGating (fuse_for_inference)")
        D = num_planes
        hidden = w1.conv.out_channels // D
        cin = w1.conv.in_channels // D
        cout = feats.conv.out_channels // D
        self.cpad, self.hpad, self.cout = _ceil_to(cin, 8), _ceil_to(hidden, 8), cout
        self.k = k = max(1, 32 // max(self.cpad, self.hpad))
        self.num_planes, self.padded_planes = D, _ceil_to(D, k)
        G = self.padded_planes // k
        ref = w1.conv.weight
        self.w1 = ConvAct(G * k * self.cpad, G * k * self.hpad, groups=G, act="relu").to(ref.device, ref.dtype)
        self.features = ConvAct(G * k * self.hpad, G * k * cout, groups=G, act="relu").to(ref.device, ref.dtype)
        self.gates = ConvAct(G * k * self.hpad, G * k * cout, groups=G, act="sigmoid").to(ref.device, ref.dtype)
        with torch.no_grad():
            self._pack(self.w1, w1, cin, hidden, self.cpad, self.hpad)
            self._pack(self.features, feats, hidden, cout, self.hpad, cout)
            self._pack(self.gates, gates, hidden, cout, self.hpad, cout)
        for m in (self.w1, self.features, self.gates):
            m.fused = True

    def _pack(self, dst: "ConvAct", src: "ConvAct", ci: int, co: int, ci_pad: int, co_pad: int) -> None:
        """Block-diagonal weight of `dst` (G*k*co_pad, k*ci_pad, 3, 3) from the per-plane weight of
        `src` (D*co, ci, 3, 3): plane j sits in group j // k at slot j % k."""
        k = self.k
        w = torch.zeros_like(dst.conv.weight)
        b = torch.zeros_like(dst.conv.bias)
        for j in range(self.num_planes):
            g, r = divmod(j, k)
            rows = slice((g * k + r) * co_pad, (g * k + r) * co_pad + co)
            w[rows, r * ci_pad : r * ci_pad + ci] = src.conv.weight[j * co : (j + 1) * co]
            b[rows] = src.conv.bias[j * co : (j + 1) * co]
        dst.conv.weight.copy_(w)
        dst.conv.bias.copy_(b)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.w1(x)
        return self.features(h) * self.gates(h)


def fuse_for_inference(module: nn.Module, gating_layout: str = "packed") -> nn.Module:
    """Fold BN into convolutions and switch to fused conv + activation kernels, in place.
    Only for eval mode (uses BN running statistics); returns `module`. `gating_layout`: "packed"
    (`PackedPlaneGating`, for the CPU kernels) or "grouped" (one group per plane, as trained);
    see `fadiv_cli.models.device_defaults`."""
    if module.training:
        raise RuntimeError("fuse_for_inference needs an eval-mode module (call .eval() first)")
    for m in list(module.modules()):
        if isinstance(m, GatedConv) and m.features is None:
            m.fuse_()
        if isinstance(m, SoftMaskNet) and m.final is not None:
            m.fuse_()
        if isinstance(m, UpBlock) and m.conv1 is not None:
            m.fuse_()
    for m in module.modules():
        if isinstance(m, ConvAct) and not m.fused:
            m.fuse_()
    for m in list(module.modules()):
        if hasattr(m, "after_fuse_"):  # e.g. FadivNet packs its gating for the CPU kernels
            m.after_fuse_(gating_layout=gating_layout)
    return module
