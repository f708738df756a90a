"""Training presets shipped with the package: one YAML file per preset in this folder.

A preset file holds `description`, `requires` (TrainConfig fields the user must give, e.g. the
RealEstate10k root) and `settings` (TrainConfig fields). `fadiv train --preset NAME` starts from
`settings`; a --config file and explicit command-line options go on top.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from typing import Any

from fadiv_cli.errors import BadOptionError

PRESETS = ("paper-interp", "paper-extrap")


@dataclass(frozen=True)
class Preset:
    """A training preset.

    Attributes:
        name: as given to --preset.
        description: one line.
        requires: TrainConfig fields that must be set before training (re10k_root, vgg_weights, init_from).
        settings: TrainConfig field -> value.
    """

    name: str
    description: str
    requires: tuple[str, ...]
    settings: dict[str, Any]


def load_preset(name: str) -> Preset:
    """The preset `name` (one of PRESETS), read from its YAML file in the package."""
    import yaml

    if name not in PRESETS:
        raise BadOptionError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    text = resources.files(__name__).joinpath(f"{name}.yaml").read_text()
    data = yaml.safe_load(text)
    return Preset(name, str(data.get("description", "")), tuple(data.get("requires") or ()),
                  dict(data["settings"]))
