"""Renderers: the interface (`renderer`), the one registry (`registry`), the networks (`fadiv`,
`plane_select`), the classical renderer (`classic`), the nearest-input baseline (`nearest`), the
inference wrapper (`inference`) and `get_model` (`loading`), which turns a name or a checkpoint
into a ready renderer.

Importing the package imports nothing heavy: `get_model` (and torch with it) is loaded on first
use, so that `fadiv_cli.models.registry` stays a light read for the command line.
"""

from __future__ import annotations

__all__ = ["get_model"]


def __getattr__(name: str):
    if name == "get_model":
        from fadiv_cli.models.loading import get_model

        return get_model
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
