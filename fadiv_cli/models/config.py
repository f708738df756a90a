"""Model configurations: frozen dataclasses, validated on construction, free of torch.

A `ModelConfig` describes an architecture completely: a checkpoint stores it as JSON and the network
is rebuilt from it (`fadiv_cli.models.registry.build_model`). Widths are absolute channel counts; the
paper writes most of them as multiples of the plane count N, and `paper_config` turns the paper's
tables (appendix: Soft-Masking net, Fusion net, NoSM net) into such a config for any N.

`architecture` names the builder that turns the config into a network ("fadiv" is the FaDIV-Syn
network of this package); other architectures register their own builder and may carry extra
settings in `options`. `PlaneSelectConfig` is the plane-selection network's (architecture
"plane-select", `fadiv_cli.models.plane_select`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from fadiv_cli.errors import ModelError

Pair = tuple[int, int]


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of one network variant.

    Attributes:
        num_planes: N, depth planes of the plane sweep volume.
        num_views: V, input views (2 in the paper; 3 for the 3-view ablation).
        depth_range: (near, far) of the planes the network was trained with, in scene units.
        soft_masks: True for the Soft-Masking net + learned gating; False for the NoSM variant.
        sm_widths: 8 channel counts of the Soft-Masking hourglass: down_1..down_4, up_1..up_4.
            Its last layer always outputs 2 N (two classes per plane).
        gate_hidden_per_plane: channels per plane of the first grouped conv (W1 of eq. (3)); None
            means as many as it reads (3 V + 1 with a soft mask, 3 V without), as the tables do.
        gate_features_per_plane: channels per plane after the gating of eq. (5) (the grouped conv
            W2/W3 outputs twice as many: features and gate).
        bottleneck_widths: (c1, c2) of the bottleneck row (c2 after gating in NoSM).
        down_widths: (c1, c2) of down_1..down_4; c2 is the width after gating in NoSM, where the
            convolution itself outputs 2 c2.
        dilated_widths: (c1, c2) of the dilated middle block.
        up_widths: (c1, c2) of up_1..up_4.
        dilation: dilation of the middle block's convolutions.
        gate_every_block: NoSM: gated convolutions in the bottleneck and every down block.
        architecture: builder name ("fadiv" for the network of `fadiv_cli.models.fadiv`).
        options: extra settings for foreign architectures (JSON-serialisable values).
    """

    num_planes: int
    num_views: int = 2
    depth_range: tuple[float, float] = (1.0, 100.0)
    soft_masks: bool = True
    sm_widths: tuple[int, ...] = ()
    gate_hidden_per_plane: int | None = None
    gate_features_per_plane: int = 6
    bottleneck_widths: Pair = (0, 0)
    down_widths: tuple[Pair, ...] = ()
    dilated_widths: Pair = (256, 256)
    up_widths: tuple[Pair, ...] = ()
    dilation: int = 2
    gate_every_block: bool = False
    architecture: str = "fadiv"
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # normalise lists (from JSON) to tuples so that equality and repr are stable
        set_ = object.__setattr__
        set_(self, "depth_range", tuple(float(x) for x in self.depth_range))
        set_(self, "sm_widths", tuple(int(x) for x in self.sm_widths))
        for name in ("bottleneck_widths", "dilated_widths"):
            set_(self, name, _pair(name, getattr(self, name)))
        for name in ("down_widths", "up_widths"):
            set_(self, name, tuple(_pair(name, p) for p in getattr(self, name)))
        set_(self, "options", dict(self.options))
        self._validate()

    def _validate(self) -> None:
        def bad(msg: str) -> ModelError:
            return ModelError(f"invalid model configuration: {msg}")

        if not isinstance(self.architecture, str) or not self.architecture:
            raise bad("architecture must be a non-empty string")
        if not _is_int(self.num_planes) or self.num_planes < 1:
            raise bad(f"num_planes must be a positive integer, got {self.num_planes!r}")
        if not _is_int(self.num_views) or self.num_views < 2:
            raise bad(f"num_views must be an integer >= 2, got {self.num_views!r}")
        near, far = self.depth_range if len(self.depth_range) == 2 else (0.0, 0.0)
        if not (len(self.depth_range) == 2 and 0 < near < far):
            raise bad(f"depth_range must be (near, far) with 0 < near < far, got {self.depth_range}")
        if not isinstance(self.soft_masks, bool) or not isinstance(self.gate_every_block, bool):
            raise bad("soft_masks and gate_every_block must be booleans")
        try:
            json.dumps(self.options)
        except TypeError as e:
            raise bad(f"options must be JSON-serialisable ({e})") from None
        if self.architecture != "fadiv":
            return  # foreign architectures validate their own fields
        if self.soft_masks and len(self.sm_widths) != 8:
            raise bad(f"sm_widths needs 8 widths (down_1..4, up_1..4), got {len(self.sm_widths)}")
        if len(self.down_widths) != 4 or len(self.up_widths) != 4:
            raise bad("down_widths and up_widths need 4 (c1, c2) pairs each")
        widths = [*self.sm_widths, self.gate_features_per_plane, *self.bottleneck_widths,
                  *self.dilated_widths, *(c for p in self.down_widths + self.up_widths for c in p)]
        if self.gate_hidden_per_plane is not None:
            widths.append(self.gate_hidden_per_plane)
        if any(not _is_int(c) or c < 1 for c in widths):
            raise bad(f"every channel width must be a positive integer, got {widths}")
        if not _is_int(self.dilation) or self.dilation < 1:
            raise bad(f"dilation must be a positive integer, got {self.dilation!r}")

    @property
    def gate_inputs_per_plane(self) -> int:
        """Channels per plane entering the grouped gating conv: V RGB images (+ the soft mask)."""
        return 3 * self.num_views + (1 if self.soft_masks else 0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists); `from_dict` inverts it."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ModelConfig":
        """Config from `to_dict` output. Unknown keys are refused with a ModelError."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ModelError(f"invalid model configuration: unknown fields {unknown}")
        try:
            return cls(**data)
        except TypeError as e:
            raise ModelError(f"invalid model configuration: {e}") from None


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _pair(name: str, p: Any) -> Pair:
    try:
        a, b = p
        return (int(a), int(b))
    except (TypeError, ValueError):
        raise ModelError(f"invalid model configuration: {name} entries must be (c1, c2) pairs, got {p!r}") from None


def paper_config(
    num_planes: int,
    soft_masks: bool = True,
    num_views: int = 2,
    depth_range: tuple[float, float] = (1.0, 100.0),
) -> ModelConfig:
    """The configuration of the paper's tables for N planes.

    Soft-Masking net (appendix table): widths min(c N, 256) with c = 2, 8, 16, 32 | 16, 8, 4, 2.
    Fusion net: bottleneck (6N, 3N); down (6N, 6N), (128, 128), (256, 256), (256, 256);
    dilated (256, 256); up (256, 128), (128, 6N), (6N, 3N), (32, 32).
    NoSM net (widths after gating, which halves): bottleneck (6N, 3N); down (6N, 6N),
    (128, 128), (256, 256), (256, 512); dilated (512, 512); up (256, 256), (min(12N, 256), min(12N, 256)),
    (6N, 6N), (32, 32). The NoSM table's groupconv row reads "12 * 6" for c2; we take it as
    12 N like the fusion table (a 12-channel output could not be grouped per plane).

    NoSM up_2 is min(12 N, 256) wide, not 12 N. Read literally, the NoSM table gives
    Ours-32-NoSM 17.63M parameters against the 16M of the paper's Tab. 2, while every other
    variant lands within 5 % (Ours-19-NoSM 14.27M vs 14M, Ours-17-NoSM 13.87M vs 14M, Ours-32
    11.45M vs 12M, Ours-19 8.71M vs 9M). Readings that were counted for N = 32 / 19 / 17:
    - up_2 capped at 256, as every width of the Soft-Masking table is: 16.23M / 14.27M / 13.87M.
      Only N > 21 is affected (12 N > 256), so the other NoSM counts stay; chosen.
    - c1 or c2 of up_2 capped alone: 16.74M or 16.96M for N = 32 (does not explain 16M).
    - dilated block (512, 256): 15.86M / 12.50M / 12.10M (breaks the 14M of N = 19 and 17).
    - down_4's "1024" read as the gated width (512 convolution outputs): 15.27M / 11.91M / 11.51M.
    The cap also fits Tab. 5, where F-32-NoSM runs faster than F-32 despite more gated blocks.
    """
    n = num_planes
    if soft_masks:
        return ModelConfig(
            num_planes=n,
            num_views=num_views,
            depth_range=depth_range,
            soft_masks=True,
            sm_widths=tuple(min(c * n, 256) for c in (2, 8, 16, 32, 16, 8, 4, 2)),
            gate_features_per_plane=6,
            bottleneck_widths=(6 * n, 3 * n),
            down_widths=((6 * n, 6 * n), (128, 128), (256, 256), (256, 256)),
            dilated_widths=(256, 256),
            up_widths=((256, 128), (128, 6 * n), (6 * n, 3 * n), (32, 32)),
            gate_every_block=False,
        )
    return ModelConfig(
        num_planes=n,
        num_views=num_views,
        depth_range=depth_range,
        soft_masks=False,
        sm_widths=(),
        gate_features_per_plane=6,
        bottleneck_widths=(6 * n, 3 * n),
        down_widths=((6 * n, 6 * n), (128, 128), (256, 256), (256, 512)),
        dilated_widths=(512, 512),
        up_widths=((256, 256), (min(12 * n, 256), min(12 * n, 256)), (6 * n, 6 * n), (32, 32)),
        gate_every_block=True,
    )


@dataclass(frozen=True)
class PlaneSelectConfig:
    """Configuration of the plane-selection network.

    Attributes:
        num_planes: PSV planes D the model expects (the geometry).
        plane_group: planes per group of the learned part (D must be a multiple).
        num_views: input views V.
        widths: channel widths of the U-Net levels (full resolution first).
        cost_windows: box-filter sizes at which the matching cost is aggregated; the last one is the
            window of the classical selection.
        init_temperature: initial softness of the classical plane selection, in cost units.
        brightness_floor: the matching error is divided by (local brightness + this).
        min_support: planes whose selection window two views see less than this fraction of are
            not selected by the classical part.
        residual_scale: scale of the learned RGB residual (its last layer starts at zero).
        shift: shiftable windows: each plane's logit is the best of the windows within a shift x shift
            neighbourhood (a max filter; 0 or 1: off), which keeps wide windows from fattening edges.
        view_power: classical view weights 1 / parallax^view_power (views nearer the target weigh
            more; parallax read from the PSV); 0 weighs the views equally.
        depth_range: fixed (near, far) of the planes, or None to sweep each scene's own range.
        architecture: builder name in the registry.
    """

    num_planes: int = 64
    plane_group: int = 2
    num_views: int = 2
    widths: tuple[int, ...] = (24, 32, 48, 64, 64)
    cost_windows: tuple[int, ...] = (5, 31)
    init_temperature: float = 0.01
    brightness_floor: float = 0.3
    min_support: float = 0.25
    residual_scale: float = 0.1
    shift: int = 9
    view_power: float = 2.0
    depth_range: tuple[float, float] | None = None
    architecture: str = "plane-select"

    def __post_init__(self):
        # lists from JSON become tuples, so that equality and repr are stable
        set_ = object.__setattr__
        set_(self, "widths", tuple(int(w) for w in self.widths))
        set_(self, "cost_windows", tuple(int(k) for k in self.cost_windows))
        if self.depth_range is not None:
            set_(self, "depth_range", tuple(float(x) for x in self.depth_range))
        if self.architecture != "plane-select":
            raise ValueError(f"architecture must be 'plane-select', got {self.architecture!r}")
        if self.num_planes < 2:
            raise ValueError(f"num_planes must be >= 2, got {self.num_planes}")
        if self.plane_group < 1 or self.num_planes % self.plane_group:
            raise ValueError(f"num_planes ({self.num_planes}) must be a multiple of plane_group ({self.plane_group})")
        if self.num_views < 2:
            raise ValueError(f"num_views must be >= 2, got {self.num_views}")
        if not self.widths or any(w < 1 for w in self.widths):
            raise ValueError(f"widths must be positive, got {self.widths}")
        if not self.cost_windows or any(k < 1 or k % 2 == 0 for k in self.cost_windows):
            raise ValueError(f"cost_windows must be odd sizes >= 1, got {self.cost_windows}")
        if self.shift < 0 or (self.shift > 1 and self.shift % 2 == 0):
            raise ValueError(f"shift must be 0, 1 or an odd size, got {self.shift}")
        if self.view_power < 0:
            raise ValueError(f"view_power must be >= 0, got {self.view_power}")
        if self.init_temperature <= 0:
            raise ValueError(f"init_temperature must be > 0, got {self.init_temperature}")
