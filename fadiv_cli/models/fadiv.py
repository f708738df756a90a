"""The FaDIV-Syn view synthesis network (paper Sec. 3.2, Fig. 3, appendix tables).

PSV -> [Soft-Masking net -> masks m] -> learned gating (grouped per plane, eqs. (3)-(5))
    -> fusion U-Net (bottleneck, 4 down blocks, dilated middle, 4 up blocks, 1x1 conv, tanh) -> RGB.
NoSM variants have no SM net; their gating reads the PSV alone and every down block is gated.

Output range: the fusion net ends in tanh (in [-1, 1], as the paper); `forward` maps it to
[0, 1] with (tanh + 1) / 2, the library's image range. A model trained elsewhere on targets in
[-1, 1] therefore loads unchanged.

Input size: any H, W. The PSV is zero-padded at the bottom and right to a multiple of 16 (32 in
mixed scale, where the SM net runs at half resolution) and the outputs are cropped back. Zero is
what the PSV holds where a view sees nothing, so padding looks like the image border.

Choices the paper leaves open (besides those listed in `fadiv_cli.models.blocks`):
- The `valid` masks are not an input: the network reads the PSV, whose zeros already mark what a
  view does not see (as the paper's P_k). `valid` is checked for shape only.
- Channel order: the gating reads plane-major [P_1^(j), ..., P_V^(j), m^(j)] per plane j (the
  grouping needs it); the SM net reads the gray planes plane-major too (j * V + v).
- Three views (F-19-3view): the SM net reads V N gray planes with the widths of the table in N;
  the grouped gating reads 3 V + 1 = 10 channels per plane and keeps its first conv as wide as
  its input (10 N), the rest of the network is that of F-19.
- Mixed scale: the gray PSV is 2x2 average pooled, the SM net runs on it, its masks are
  upsampled bilinearly to full resolution before the gating.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fadiv_cli.errors import ModelError
from fadiv_cli.models.blocks import (
    LUMA, ConvAct, DownBlock, PackedPlaneGating, PlaneGating, SoftMaskNet, UpBlock, upsample2x, upsample_to,
)
from fadiv_cli.models.config import ModelConfig
from fadiv_cli.models.renderer import PlaneSweepRenderer, mixed_scale_error


class FadivNet(PlaneSweepRenderer):
    """FaDIV-Syn network for a `ModelConfig` (architecture "fadiv").

    Attributes:
        name, num_planes, num_views, depth_range, has_masks, supports_mixed_scale: the renderer
            interface (`fadiv_cli.models.renderer`).
        mixed_scale: default of `forward(mixed_scale=...)`: soft masks at half resolution,
            upsampled, fusion at full resolution (paper Sec. 4.3). Only with soft masks.
    """

    supports_bf16_weights = True  # runs with bf16 weights: casts its input, masks in float32

    def __init__(self, config: ModelConfig):
        super().__init__()
        if config.architecture != "fadiv":
            raise ModelError(f"FadivNet cannot build architecture {config.architecture!r}")
        self.config = config
        self.name = "fadiv"
        self.num_planes = D = config.num_planes
        self.num_views = V = config.num_views
        self.depth_range = tuple(config.depth_range)
        self.has_masks = config.soft_masks
        self._mixed_scale = False
        self._gray_cache: dict = {}

        if config.soft_masks:
            self.soft_mask = SoftMaskNet(V * D, D, config.sm_widths)
        cin = config.gate_inputs_per_plane
        hidden = config.gate_hidden_per_plane or cin  # the tables: c1 = (6 + 1) N, i.e. what it reads
        f = config.gate_features_per_plane
        self.gating = PlaneGating(D, cin, hidden, f)

        gated = config.gate_every_block
        b1, b2 = config.bottleneck_widths
        # bottleneck: "G(groupconv)" -> (c1, c2); in NoSM its output is gated too ("G(bottleneck)")
        self.bottleneck = DownBlock(D * f, b1, b2, gated=gated, stride=1)
        downs, c = [], b2
        for c1, c2 in config.down_widths:
            downs.append(DownBlock(c, c1, c2, gated=gated))
            c = c2
        self.downs = nn.ModuleList(downs)
        m1, m2 = config.dilated_widths
        self.middle = nn.Sequential(
            ConvAct(c, m1, dilation=config.dilation, bn=True), ConvAct(m1, m2, dilation=config.dilation, bn=True)
        )
        skips = [config.down_widths[2][1], config.down_widths[1][1], config.down_widths[0][1], b2]
        ups, c = [], m2
        for (c1, c2), cs in zip(config.up_widths, skips):
            ups.append(UpBlock(c, cs, c1, c2))
            c = c2
        self.ups = nn.ModuleList(ups)
        self.head = ConvAct(c, 3, kernel=1, act="tanh")

    # -- mixed scale -----------------------------------------------------------------------------
    @property
    def supports_mixed_scale(self) -> bool:
        return self.has_masks

    @property
    def mixed_scale(self) -> bool:
        return self._mixed_scale

    @mixed_scale.setter
    def mixed_scale(self, value: bool) -> None:
        if value and not self.has_masks:
            raise mixed_scale_error(self.name)
        self._mixed_scale = bool(value)

    # -- forward ---------------------------------------------------------------------------------
    def _gray_weight(self, width: int, planes: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        """1x1 conv weight (D*V, planes*width, 1, 1): gray of view v on plane j (output d*V + v, the
        SM net's plane-major input order) from channels j*width + 3v + c of the plane buffer
        (`planes` >= D: a buffer padded with zero planes)."""
        key = (width, planes, dtype, device)
        if key not in self._gray_cache:
            D, V = self.num_planes, self.num_views
            w = torch.zeros(D * V, planes * width, 1, 1)
            for d in range(D):
                for v in range(V):
                    for c in range(3):
                        w[d * V + v, d * width + 3 * v + c] = LUMA[c]
            self._gray_cache[key] = w.to(device=device, dtype=dtype).contiguous(memory_format=torch.channels_last)
        return self._gray_cache[key]

    @torch.no_grad()
    def after_fuse_(self, gating_layout: str = "packed") -> None:
        """Called by `fuse_for_inference`: with `gating_layout` "packed" the gating becomes a
        `PackedPlaneGating` (planes packed into wider groups, zero-padded to `padded_planes`), and
        the bottleneck's first convolution gets zero weights for the pad planes' features. The same
        function, faster on the CPU. "grouped" keeps the fused one-group-per-plane gating."""
        from fadiv_cli.models.device_defaults import GATING_LAYOUTS

        if gating_layout not in GATING_LAYOUTS:
            raise ValueError(f"gating_layout must be one of {GATING_LAYOUTS}, got {gating_layout!r}")
        if gating_layout == "grouped" or not isinstance(self.gating, PlaneGating):
            return
        packed = PackedPlaneGating(self.gating, self.num_planes)
        extra = (packed.padded_planes - self.num_planes) * packed.cout
        conv = self.bottleneck.conv1.conv
        if extra:
            w = conv.weight
            pad = w.new_zeros(w.shape[0], extra, *w.shape[2:])
            new = nn.Conv2d(conv.in_channels + extra, conv.out_channels, conv.kernel_size, conv.stride,
                            conv.padding, conv.dilation, bias=conv.bias is not None).to(w.device, w.dtype)
            new.weight.copy_(torch.cat([w, pad], 1))
            if conv.bias is not None:
                new.bias.copy_(conv.bias)
            self.bottleneck.conv1.conv = new
        self.gating = packed

    def check_input(self, volume: torch.Tensor, valid: torch.Tensor | None) -> None:
        """ModelError unless volume is (B, V, D, 3, H, W) with this model's V and D."""
        if volume.dim() != 6 or volume.shape[3] != 3:
            raise ModelError(f"{self.name}: expected a PSV of shape (B, V, D, 3, H, W), got {tuple(volume.shape)}")
        B, V, D = volume.shape[:3]
        if V != self.num_views:
            raise ModelError(
                f"{self.name} takes {self.num_views} input views, got {V}: select exactly "
                f"{self.num_views} views (e.g. --views A,B{',C' if self.num_views == 3 else ''})"
            )
        if D != self.num_planes:
            raise ModelError(f"{self.name} takes a PSV of {self.num_planes} planes, got {D}")
        if valid is not None and (valid.dim() != 6 or valid.shape[:3] != volume.shape[:3] or valid.shape[-2:] != volume.shape[-2:]):
            raise ModelError(f"{self.name}: valid mask {tuple(valid.shape)} does not match the PSV {tuple(volume.shape)}")

    def forward(
        self, volume: torch.Tensor, valid: torch.Tensor | None = None, mixed_scale: bool | None = None
    ) -> dict[str, torch.Tensor | None]:
        """Synthesise the target view.

        Args:
            volume: (B, V, D, 3, H, W) PSV in [0, 1], zero where invalid.
            valid: (B, V, D, 1, H, W); checked for shape only: as in the paper the network reads
                the PSV alone, whose zeros already mark what a view does not see.
            mixed_scale: override of `self.mixed_scale` for this call.
        Returns:
            dict(rgb=(B, 3, H, W) in [0, 1], masks=(B, D, H, W) in [0, 1] or None for NoSM).
        """
        self.check_input(volume, valid)
        mixed = self._mixed_scale if mixed_scale is None else bool(mixed_scale)
        if mixed and not self.has_masks:
            raise mixed_scale_error(self.name)
        H, W = volume.shape[-2:]
        mult = 32 if mixed else 16
        Hp, Wp = -(-H // mult) * mult, -(-W // mult) * mult
        dtype = self.head.conv.weight.dtype
        if torch.is_autocast_enabled(volume.device.type):
            dtype = torch.get_autocast_dtype(volume.device.type)
        inplace = isinstance(self.gating, PackedPlaneGating) or not torch.is_grad_enabled()
        buf = self._plane_buffer(volume, Hp, Wp, dtype, inplace)
        masks_full = None  # (B, D, Hp, Wp), any strides
        if self.has_masks:
            buf, masks_full = self._add_soft_masks(buf, mixed, inplace)
        rgb = self._fuse(buf)[:, :, :H, :W]  # (B, 3, H, W)
        masks = None
        if masks_full is not None:
            masks = masks_full[:, :, :H, :W]  # (B, D, H, W), a view (strided when read from the slot)
        return {"rgb": rgb, "masks": masks}

    def _plane_buffer(self, volume: torch.Tensor, Hp: int, Wp: int, dtype: torch.dtype, inplace: bool) -> torch.Tensor:
        """Per-pixel plane-major buffer (B, Hp, Wp, Dp, width) of the PSV (B, V, D, 3, H, W).

        Plane j holds [P_1^j .. P_V^j, m^j] (then zeros up to `width` when the gating is packed,
        and Dp - D zero planes). Seen as (B, Dp*width, Hp, Wp) it is a channels-last image, the
        layout every conv below runs in. Built with one strided copy; only the padding is zeroed.
        With `inplace` (no autograd, or packed) the mask slot is part of it; otherwise the masks are
        concatenated later.
        """
        B, V, D, _, H, W = volume.shape
        cin = 3 * V + (1 if self.has_masks else 0)
        packed = isinstance(self.gating, PackedPlaneGating)
        Dp = self.gating.padded_planes if packed else D
        width = self.gating.cpad if packed else (cin if inplace else 3 * V)  # channels per plane of the buffer
        buf = torch.empty((B, Hp, Wp, Dp, width), dtype=dtype, device=volume.device)
        rgb_in = buf[:, :, :, :D, : 3 * V]  # (B, Hp, Wp, D, 3V)
        src = volume.permute(0, 4, 5, 2, 1, 3)  # (B, H, W, D, V, 3), a strided view
        dst = rgb_in.unflatten(-1, (V, 3))  # (B, Hp, Wp, D, V, 3)
        for v in range(V):  # a transpose; one (D, H*W) -> (H*W, D) copy per colour is 3x faster
            for c in range(3):
                dst[:, :H, :W, :, v, c].copy_(src[..., v, c])  # (B, H, W, D)
        if Hp > H:
            rgb_in[:, H:] = 0
        if Wp > W:
            rgb_in[:, :H, W:] = 0
        if width > 3 * V:
            buf[:, :, :, :D, 3 * V :] = 0  # the mask slot (read with weight 0 by the gray conv) and pads
        if Dp > D:
            buf[:, :, :, D:] = 0
        return buf

    def _add_soft_masks(self, buf: torch.Tensor, mixed: bool, inplace: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the Soft-Masking net on the buffer's gray planes (at half resolution when `mixed`)
        and put the masks into the buffer's mask slot (or concatenate them). Returns (buffer,
        masks (B, D, Hp, Wp))."""
        B, Hp, Wp, Dp, width = buf.shape
        D, V = self.num_planes, self.num_views
        dtype, device = buf.dtype, buf.device
        planes = buf.reshape(B, Hp, Wp, Dp * width).permute(0, 3, 1, 2)  # (B, Dp*width, Hp, Wp)
        slot = buf[:, :, :, :D, 3 * V].permute(0, 3, 1, 2) if inplace else None  # (B, D, Hp, Wp) view of the mask slot
        if mixed:
            # gray and 2x2 average pooling in one stride-2 conv (both are linear)
            w = self._gray_weight(width, Dp, dtype, device).expand(-1, -1, 2, 2) / 4
            small = F.conv2d(planes, w.contiguous(memory_format=torch.channels_last), stride=2)  # (B, D*V, Hp/2, Wp/2)
            small_masks = self.soft_mask(small)  # (B, D, Hp/2, Wp/2)
            if slot is not None and self.soft_mask.final_up is not None:  # fused: upsample into the slot
                masks_full = upsample2x(small_masks, out=slot)
            else:
                masks_full = upsample_to(small_masks, (Hp, Wp), fast=False)
        else:
            gray = F.conv2d(planes, self._gray_weight(width, Dp, dtype, device))  # (B, D*V, Hp, Wp)
            masks_full = self.soft_mask(gray)  # (B, D, Hp, Wp)
        if slot is not None:
            if masks_full.data_ptr() != slot.data_ptr():
                slot.copy_(masks_full)
        else:
            buf = torch.cat([buf, masks_full.permute(0, 2, 3, 1)[..., None].to(dtype)], dim=-1)  # (B, Hp, Wp, D, 3V+1)
        return buf, masks_full

    def _fuse(self, buf: torch.Tensor) -> torch.Tensor:
        """Gating, bottleneck and U-Net on the buffer (B, Hp, Wp, Dp, width): rgb (B, 3, Hp, Wp) in [0, 1]."""
        B, Hp, Wp = buf.shape[:3]
        x = buf.reshape(B, Hp, Wp, -1).permute(0, 3, 1, 2)  # (B, Dp*width, Hp, Wp) channels-last
        y = self.gating(x)  # (B, Dp*f, Hp, Wp)
        skips = [self.bottleneck(y)]  # (B, b2, Hp, Wp)
        for down in self.downs:
            skips.append(down(skips[-1]))  # down_k at 1/2^k
        y = self.middle(skips[-1])  # (B, m2, Hp/16, Wp/16)
        for up, skip in zip(self.ups, reversed(skips[:-1])):
            y = up(y, skip)  # up_1 + down_3, up_2 + down_2, up_3 + down_1, up_4 + bottleneck
        return (self.head(y) + 1) * 0.5  # tanh output mapped to [0, 1]
