"""The one renderer registry: every renderer declared once (name, description, how to build it).

Two kinds of entries, with the same facts (`num_views`, `num_planes`, `depth_range`, `has_masks`,
`mask_kind`, `has_depth`, `places_planes`, `supports_mixed_scale`, `onnx_exportable`, `test_only`,
`learned`, `weights_path`), so that no caller infers one from a renderer's name:
- `VariantSpec`: a network variant, built from its config by the *architecture builder* looked up
  by `config.architecture` (imported only when a network is built). The FaDIV-Syn network of this
  package is the architecture "fadiv", the plane-selection network "plane-select".
- `BuiltinSpec`: a renderer without a config or weights (the classical renderer, the
  nearest-input baseline), made by a factory `(device) -> renderer` and declaring its facts
  (a test checks that the renderer it builds has them).

A leaf: this module imports no torch and no renderer code (a factory or builder is imported only
when a renderer is built), so the command line may read it before any model is loaded.

Old names stay usable as aliases (`register_alias`): every lookup accepts them, and
`resolve_alias` tells the CLI which note to print.

Bundled weights: a variant's `weights` names a file in `fadiv_cli/weights/`; when it is None, the
file `fadiv_cli/weights/<name>.safetensors` is used if present (a checkpoint written by
`fadiv_cli.checkpoint.save_checkpoint`).
"""

from __future__ import annotations

import dataclasses
import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from fadiv_cli.errors import ModelError
from fadiv_cli.models.config import ModelConfig, PlaneSelectConfig, paper_config

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
DEFAULT_RENDERER = "classic"
MASK_KINDS = ("soft-mask", "plane-softmax")  # what --masks exports (`fadiv_cli.models.masks`)


def config_to_dict(config: Any) -> dict[str, Any]:
    """`fadiv_cli.checkpoint.config_to_dict` (imported when called: this module imports no torch)."""
    from fadiv_cli.checkpoint import config_to_dict as to_dict

    return to_dict(config)


def _resolve(target: str | Callable) -> Callable:
    """A callable, or "module:attribute" imported now."""
    if callable(target):
        return target
    module, _, attr = target.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class Architecture:
    """How to build a network from a config.

    Attributes:
        name: the value of `config.architecture` this builder handles.
        builder: "module:attribute" (imported lazily) or a callable `(config) -> nn.Module`.
        config_cls: dataclass the stored config dict is turned into (with `from_dict` if it has one).
        has_masks: whether a network of this config returns soft masks.
        supports_mixed_scale: whether it has the half-resolution mask mode.
        has_depth: whether its output carries `plane_index` (depth export); what the network class
            declares (a test checks they agree).
        places_planes: whether the network places its own planes (`place_planes`, see
            `fadiv_cli.models.renderer.Renderer`); what the class declares.
        mask_kind: what its masks are (one of `MASK_KINDS`), or None without masks.
        onnx_exportable: `fadiv export` can write it as ONNX (`fadiv_cli.models.export`).
    """

    name: str
    builder: str | Callable[[Any], Any]
    config_cls: type = ModelConfig
    has_masks: Callable[[Any], bool] = lambda config: bool(config.soft_masks)
    supports_mixed_scale: Callable[[Any], bool] = lambda config: False
    has_depth: Callable[[Any], bool] = lambda config: False
    places_planes: Callable[[Any], bool] = lambda config: False
    mask_kind: Callable[[Any], str | None] = lambda config: None
    onnx_exportable: bool = False

    def resolve(self) -> Callable[[Any], Any]:
        return _resolve(self.builder)


@dataclass(frozen=True)
class VariantSpec:
    """One network variant.

    Attributes:
        name: what users type (`fadiv render --model NAME`).
        description: one line for `fadiv models`.
        config: the architecture's config (a `ModelConfig` for the "fadiv" architecture).
        weights: file name of bundled weights in `fadiv_cli/weights/`, or None (see module doc).
        test_only: a tiny variant for the tests, not for real use (benchmarks and reports leave
            it out).
    """

    name: str
    description: str
    config: Any
    weights: str | None = None
    test_only: bool = False
    learned = True

    @property
    def weights_path(self) -> Path | None:
        """Bundled weights file if it exists, else None."""
        path = WEIGHTS_DIR / (self.weights or f"{self.name}.safetensors")
        return path if path.is_file() else None

    @property
    def architecture(self) -> Architecture:
        return get_architecture(self.config.architecture)

    @property
    def num_planes(self) -> int:
        return self.config.num_planes

    @property
    def num_views(self) -> int:
        return self.config.num_views

    @property
    def has_masks(self) -> bool:
        return self.architecture.has_masks(self.config)

    @property
    def soft_masks(self) -> bool:
        """Same as has_masks (the name of the config field of the paper's variants)."""
        return self.has_masks

    @property
    def supports_mixed_scale(self) -> bool:
        return self.architecture.supports_mixed_scale(self.config)

    @property
    def has_depth(self) -> bool:
        return bool(self.architecture.has_depth(self.config))

    @property
    def places_planes(self) -> bool:
        return bool(self.architecture.places_planes(self.config))

    @property
    def mask_kind(self) -> str | None:
        return self.architecture.mask_kind(self.config) if self.has_masks else None

    @property
    def onnx_exportable(self) -> bool:
        return self.architecture.onnx_exportable

    @property
    def depth_range(self) -> tuple[float, float] | None:
        dr = self.config.depth_range
        return tuple(dr) if dr is not None else None

    def build(self):
        """A freshly initialised network (nn.Module) of this variant, named after it."""
        return build_model(self.config, name=self.name)


@dataclass(frozen=True)
class BuiltinSpec:
    """A renderer without config or weights, and its facts (those of the `Renderer` interface).

    Attributes:
        name, description: as for a variant.
        factory: "module:attribute" or a callable `(device) -> renderer`.
        num_views, num_planes, depth_range, has_masks, has_depth, places_planes,
            supports_mixed_scale: what the renderer it builds has (a test checks they agree).
    """

    name: str
    description: str
    factory: str | Callable[[str], Any]
    num_views: int | None = None
    num_planes: int = 0
    depth_range: tuple[float, float] | None = None
    has_masks: bool = False
    has_depth: bool = False
    places_planes: bool = False
    supports_mixed_scale: bool = False
    learned = False
    weights_path = None
    mask_kind = None
    onnx_exportable = False
    test_only = False

    def build(self, device: str = "cpu"):
        """The renderer on `device`."""
        return _resolve(self.factory)(device)


RendererSpec = VariantSpec | BuiltinSpec

_ARCHITECTURES: dict[str, Architecture] = {}
_RENDERERS: dict[str, RendererSpec] = {}
_ALIASES: dict[str, str] = {}


def register_architecture(arch: Architecture) -> Architecture:
    """Add an architecture builder (replacing one of the same name is an error)."""
    if arch.name in _ARCHITECTURES and _ARCHITECTURES[arch.name] != arch:
        raise ValueError(f"architecture {arch.name!r} is already registered")
    _ARCHITECTURES[arch.name] = arch
    return arch


def register(spec: RendererSpec) -> RendererSpec:
    """Add a renderer (a variant or a built-in). Names are unique, aliases included."""
    if (spec.name in _RENDERERS and _RENDERERS[spec.name] != spec) or spec.name in _ALIASES:
        raise ValueError(f"renderer {spec.name!r} is already registered")
    _RENDERERS[spec.name] = spec
    return spec


register_variant = register


def register_alias(old: str, new: str) -> None:
    """Let `old` (a former name) stand for the registered renderer `new`."""
    if old in _RENDERERS or new not in _RENDERERS:
        raise ValueError(f"alias {old!r} -> {new!r}: the old name is taken or the new one unknown")
    _ALIASES[old] = new


def resolve_alias(name: str) -> tuple[str, str | None]:
    """(current name, the note to show when `name` is a former name, else None)."""
    new = _ALIASES.get(name)
    if new is None:
        return name, None
    return new, f"model {name!r} is now called {new!r}; the old name still works"


def canonical_name(name: str) -> str:
    return _ALIASES.get(name, name)


def list_renderers() -> list[RendererSpec]:
    """Every renderer in registration order (built-ins first)."""
    return list(_RENDERERS.values())


def list_variants() -> list[VariantSpec]:
    """Every network variant, in registration order."""
    return [s for s in _RENDERERS.values() if isinstance(s, VariantSpec)]


def _unknown(name: str) -> ModelError:
    known = ", ".join(_RENDERERS)
    return ModelError(f"unknown model {name!r}; known models: {known} (see `fadiv models`)")


def get_renderer_spec(name: str) -> RendererSpec:
    """The renderer called `name` (or a former name of it); ModelError listing the known names."""
    try:
        return _RENDERERS[canonical_name(name)]
    except KeyError:
        raise _unknown(name) from None


def get_variant(name: str) -> VariantSpec:
    """The network variant called `name`; ModelError for an unknown name or a built-in renderer."""
    spec = get_renderer_spec(name)
    if not isinstance(spec, VariantSpec):
        raise ModelError(f"{name} is not a network (it has no config or weights): pick a network variant "
                         "(see `fadiv models`)")
    return spec


def get_architecture(name: str) -> Architecture:
    try:
        return _ARCHITECTURES[name]
    except KeyError:
        known = ", ".join(_ARCHITECTURES)
        raise ModelError(f"unknown architecture {name!r}; known architectures: {known}") from None


def config_from_dict(data: dict[str, Any]) -> Any:
    """Rebuild a stored config: the architecture named in it picks the config class."""
    if not isinstance(data, dict):
        raise ModelError(f"invalid model configuration: expected an object, got {type(data).__name__}")
    arch = get_architecture(str(data.get("architecture", "fadiv")))
    cls = arch.config_cls
    if hasattr(cls, "from_dict"):
        return cls.from_dict(data)
    try:
        return cls(**data)
    except (TypeError, ValueError) as e:
        raise ModelError(f"invalid model configuration for architecture {arch.name!r}: {e}") from None


def build_model(config: Any, name: str | None = None):
    """Build the network for `config` with its architecture's builder, named `name` (default: the
    architecture's name). The result is checked to be a renderer (`fadiv_cli.models.renderer`),
    so that a foreign builder that forgets an attribute fails loudly."""
    from fadiv_cli.models.renderer import missing_members

    arch = get_architecture(config.architecture)
    model = arch.resolve()(config)
    missing = missing_members(model)
    if missing:
        raise ModelError(f"architecture {arch.name!r} built a model that is not a renderer (it lacks {missing})")
    model.name = canonical_name(name) if name is not None else arch.name
    return model


__all__ = [
    "Architecture", "BuiltinSpec", "VariantSpec", "RendererSpec", "WEIGHTS_DIR", "DEFAULT_RENDERER",
    "register", "register_architecture", "register_variant", "register_alias", "resolve_alias",
    "canonical_name", "list_renderers", "list_variants", "get_renderer_spec", "get_variant",
    "get_architecture", "config_from_dict", "config_to_dict", "build_model",
]


# ---------------------------------------------------------------------------------------------
# Built-in renderers: the default (classic) and the baseline of `fadiv eval` / `fadiv bench`.

register(BuiltinSpec("classic", "classical plane sweep: colour agreement across views, no learning",
                     "fadiv_cli.models.classic:build", num_planes=48, has_depth=True, places_planes=True))
register(BuiltinSpec("nearest", "baseline: the input view nearest the target, unwarped",
                     "fadiv_cli.models.nearest:build"))

# ---------------------------------------------------------------------------------------------
# The FaDIV-Syn variants of the paper (Tables of Sec. 4 and the appendix).

register_architecture(Architecture("fadiv", "fadiv_cli.models.fadiv:FadivNet", ModelConfig,
                                   supports_mixed_scale=lambda config: bool(config.soft_masks),
                                   mask_kind=lambda config: "soft-mask", onnx_exportable=True))

_NEAR_FAR_WIDE = (1.0, 100.0)  # RealEstate10k planes of F-19 / F-32 (Tab. 2)
_NEAR_FAR_CLOSE = (0.3, 16.0)  # F-13 / F-17 (caption of the interpolation table)

_F32 = paper_config(32, soft_masks=True, depth_range=_NEAR_FAR_WIDE)
_F19 = paper_config(19, soft_masks=True, depth_range=_NEAR_FAR_WIDE)

# test-sized network: same structure as fadiv-19 (soft masks, gating, U-Net), few channels
_TINY = ModelConfig(
    num_planes=4,
    num_views=2,
    depth_range=_NEAR_FAR_WIDE,
    soft_masks=True,
    sm_widths=(4, 8, 8, 8, 8, 8, 4, 4),
    gate_features_per_plane=2,
    bottleneck_widths=(8, 4),
    down_widths=((8, 8), (8, 8), (16, 16), (16, 16)),
    dilated_widths=(16, 16),
    up_widths=((16, 8), (8, 8), (8, 4), (8, 8)),
)

for _spec in (
    VariantSpec("fadiv-32", "FaDIV-Syn, 32 planes, soft masks (paper's Ours-32)", _F32),
    VariantSpec("fadiv-32-nosm", "32 planes, no soft masks, gated down blocks (Ours-32-NoSM)",
                paper_config(32, soft_masks=False, depth_range=_NEAR_FAR_WIDE)),
    VariantSpec("fadiv-19", "FaDIV-Syn, 19 planes, soft masks: the paper's fast model (Ours-19)", _F19),
    VariantSpec("fadiv-19-nosm", "19 planes, no soft masks (Ours-19-NoSM)",
                paper_config(19, soft_masks=False, depth_range=_NEAR_FAR_WIDE)),
    VariantSpec("fadiv-17-nosm", "17 planes over [0.3, 16], no soft masks (Ours-17-NoSM)",
                paper_config(17, soft_masks=False, depth_range=_NEAR_FAR_CLOSE)),
    VariantSpec("fadiv-13-nosm", "13 planes over [0.3, 16], no soft masks: the fastest (F-13-NoSM)",
                paper_config(13, soft_masks=False, depth_range=_NEAR_FAR_CLOSE)),
    VariantSpec("fadiv-19-3view", "fadiv-19 with three input views (F-19-3view)",
                dataclasses.replace(_F19, num_views=3)),
    VariantSpec("fadiv-test-tiny", "tiny soft-mask network for tests (not for real use)", _TINY, test_only=True),
    VariantSpec("fadiv-test-tiny-nosm", "tiny NoSM network for tests (not for real use)",
                dataclasses.replace(_TINY, soft_masks=False, sm_widths=(), gate_every_block=True), test_only=True),
):
    register(_spec)

# ---------------------------------------------------------------------------------------------
# The plane-selection network (not in the paper; `fadiv_cli.models.plane_select`).

register_architecture(Architecture("plane-select", "fadiv_cli.models.plane_select:build", PlaneSelectConfig,
                                   has_masks=lambda config: True, has_depth=lambda config: True,
                                   places_planes=lambda config: True, mask_kind=lambda config: "plane-softmax"))
register(VariantSpec(
    "plane-select",
    "not in the paper: learned plane/view selection on the classic renderer's cost (starts as classic)",
    PlaneSelectConfig(),
))
register(VariantSpec("plane-select-tiny", "tiny plane-select for tests (not for real use)",
                     PlaneSelectConfig(num_planes=8, plane_group=2, widths=(8, 8, 8), cost_windows=(3, 5), shift=3),
                     test_only=True))
register_alias("fadiv-default", "plane-select")  # its name until the renderer registry
register_alias("fadiv-default-tiny", "plane-select-tiny")
