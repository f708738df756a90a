"""Variant registry: every network variant declared once (name, description, config), created by name.

No torch.nn here: building a network goes through an *architecture builder*, looked up by
`config.architecture` and imported only when a model is built. The FaDIV-Syn network of this
package is the architecture "fadiv"; other modules add their own with `register_architecture`
and their variants with `register_variant`.

Extension hook: the modules named in `_PLUGIN_MODULES` are imported (once, on the first lookup) if
they exist; they call `register_variant` / `register_architecture` at import time.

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
from fadiv_cli.models.config import ModelConfig, paper_config

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"

_PLUGIN_MODULES = ["fadiv_cli.models.default_net"]


@dataclass(frozen=True)
class Architecture:
    """How to build a network from a config.

    Attributes:
        name: the value of `config.architecture` this builder handles.
        builder: "module:attribute" (imported lazily) or a callable `(config) -> nn.Module`.
        config_cls: dataclass the stored config dict is turned into (with `from_dict` if it has one).
    """

    name: str
    builder: str | Callable[[Any], Any]
    config_cls: type = ModelConfig

    def resolve(self) -> Callable[[Any], Any]:
        if callable(self.builder):
            return self.builder
        module, _, attr = self.builder.partition(":")
        return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class VariantSpec:
    """One registered variant.

    Attributes:
        name: what users type (`fadiv render --model NAME`).
        description: one line for `fadiv models`.
        config: the architecture's config (a `ModelConfig` for the "fadiv" architecture).
        weights: file name of bundled weights in `fadiv_cli/weights/`, or None (see module doc).
    """

    name: str
    description: str
    config: Any
    weights: str | None = None

    @property
    def weights_path(self) -> Path | None:
        """Bundled weights file if it exists, else None."""
        file = self.weights or f"{self.name}.safetensors"
        path = WEIGHTS_DIR / file
        return path if path.is_file() else None

    @property
    def num_planes(self) -> int:
        return self.config.num_planes

    @property
    def num_views(self) -> int:
        return self.config.num_views

    @property
    def soft_masks(self) -> bool:
        return bool(getattr(self.config, "soft_masks", False))

    @property
    def depth_range(self) -> tuple[float, float] | None:
        dr = getattr(self.config, "depth_range", None)
        return tuple(dr) if dr is not None else None

    def build(self):
        """A freshly initialised network (nn.Module) of this variant, named after it."""
        return build_model(self.config, name=self.name)


_ARCHITECTURES: dict[str, Architecture] = {}
_VARIANTS: dict[str, VariantSpec] = {}
_plugins_loaded = False


def register_architecture(arch: Architecture) -> Architecture:
    """Add an architecture builder (replacing one of the same name is an error)."""
    if arch.name in _ARCHITECTURES and _ARCHITECTURES[arch.name] != arch:
        raise ValueError(f"architecture {arch.name!r} is already registered")
    _ARCHITECTURES[arch.name] = arch
    return arch


def register_variant(spec: VariantSpec) -> VariantSpec:
    """Add a variant. Names are unique; the architecture must be registered (or registered later,
    before the variant is built)."""
    if spec.name in _VARIANTS and _VARIANTS[spec.name] != spec:
        raise ValueError(f"variant {spec.name!r} is already registered")
    if spec.name == "classic":
        raise ValueError("'classic' is reserved for the classical renderer")
    _VARIANTS[spec.name] = spec
    return spec


def _load_plugins() -> None:
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    for mod in _PLUGIN_MODULES:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name != mod:
                raise


def list_variants() -> list[VariantSpec]:
    """Every registered variant, in registration order."""
    _load_plugins()
    return list(_VARIANTS.values())


def get_variant(name: str) -> VariantSpec:
    """The variant called `name`; ModelError (listing the known names) if there is none."""
    _load_plugins()
    try:
        return _VARIANTS[name]
    except KeyError:
        known = ", ".join(["classic", *_VARIANTS])
        raise ModelError(f"unknown model {name!r}; known models: {known} (see `fadiv models`)") from None


def get_architecture(name: str) -> Architecture:
    _load_plugins()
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


def config_to_dict(config: Any) -> dict[str, Any]:
    """JSON-ready dict of a config dataclass (inverse of `config_from_dict`)."""
    if hasattr(config, "to_dict"):
        return config.to_dict()
    import json

    return json.loads(json.dumps(dataclasses.asdict(config)))


REQUIRED_ATTRIBUTES = ("num_planes", "num_views", "depth_range", "has_masks")


def build_model(config: Any, name: str | None = None):
    """Build the network for `config` with its architecture's builder; sets `model.name`.

    The result has the attributes every renderer has: name, num_planes, num_views, depth_range,
    has_masks (checked here, so a foreign builder that forgets one fails loudly)."""
    arch = get_architecture(getattr(config, "architecture", "fadiv"))
    model = arch.resolve()(config)
    missing = [a for a in REQUIRED_ATTRIBUTES if not hasattr(model, a)]
    if missing:
        raise ModelError(f"architecture {arch.name!r} built a model without attributes {missing}")
    if name is not None:
        model.name = name
    elif not hasattr(model, "name"):
        model.name = arch.name
    return model


# ---------------------------------------------------------------------------------------------
# The FaDIV-Syn variants of the paper (Tables of Sec. 4 and the appendix).

register_architecture(Architecture("fadiv", "fadiv_cli.models.fadiv:FadivNet", ModelConfig))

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
    VariantSpec("fadiv-test-tiny", "tiny soft-mask network for tests (not for real use)", _TINY),
    VariantSpec("fadiv-test-tiny-nosm", "tiny NoSM network for tests (not for real use)",
                dataclasses.replace(_TINY, soft_masks=False, sm_widths=(), gate_every_block=True)),
):
    register_variant(_spec)
