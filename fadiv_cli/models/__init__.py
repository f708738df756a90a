"""Renderers: the interface (`renderer`), the one registry (`registry`), the networks (`fadiv`,
`plane_select`), the classical renderer (`classic`), the nearest-input baseline (`nearest`), the
inference wrapper (`inference`) and `get_model` (`loading`), which turns a name or a checkpoint
into a ready renderer.
"""

from __future__ import annotations

from fadiv_cli.models.loading import get_model

__all__ = ["get_model"]
