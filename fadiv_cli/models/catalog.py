"""How each registered renderer describes itself (`fadiv models`, and what an error may advise).

`describe(spec)` is one renderer's row: its parameters, planes, views, masks, depth range and how
the planes meet a scene's units, whether it exports depth, its weights and whether it runs as is.
`models_with(fact)` names the renderers that have a fact and run as is, the default first.
"""

from __future__ import annotations

from fadiv_cli.models.registry import WEIGHTS_DIR, list_renderers


def runs_as_is(spec) -> bool:
    """Whether a renderer runs without --checkpoint: it needs no weights, or has bundled ones."""
    return not spec.learned or spec.weights_path is not None


def models_with(fact: str) -> list[str]:
    """Names of the renderers that have `fact` (e.g. "has_depth") and run as is (`runs_as_is`),
    the default first: what an error may advise."""
    return [s.name for s in list_renderers() if getattr(s, fact, False) and runs_as_is(s)]


def masks_kind(spec) -> str | None:
    """What --masks exports for a renderer: "soft-mask", "plane-softmax" (`fadiv_cli.models.masks`), or None."""
    return spec.mask_kind


def depth_mapping(spec) -> str:
    """How the planes meet a scene's units, in words (the depth column's meaning)."""
    if not spec.num_planes:
        return "no planes (no depth plan)"
    if spec.depth_range is None:
        return "planes over the scene's own depth range, in its units (no rescale)"
    near, far = spec.depth_range
    return (f"fixed planes {near:g}-{far:g}: the scene is rescaled so its near depth lands on {near:g} "
            "(no rescale for scenes in a dataset's units, or with --near/--far)")


def param_count(spec) -> int:
    """Learned parameters of a renderer (counted on a shapes-only build: no memory, no init cost)."""
    if not spec.learned:
        return 0
    import torch

    with torch.device("meta"):
        net = spec.build()
    return sum(p.numel() for p in net.parameters())


def describe(spec) -> dict:
    """One renderer as `fadiv models --json` lists it."""
    weights = spec.weights_path
    ok = runs_as_is(spec)
    return {
        "name": spec.name,
        "description": spec.description,
        "params": param_count(spec),
        "planes": spec.num_planes or None,
        "views": spec.num_views if spec.num_views is not None else "2+",
        "soft_masks": spec.has_masks,
        "masks": masks_kind(spec),
        "depth_range": list(spec.depth_range) if spec.depth_range else None,
        "depth_units": depth_mapping(spec),
        "depth_export": spec.has_depth,
        "weights": str(weights.relative_to(WEIGHTS_DIR.parent)) if weights else None,
        "runs_as_is": ok,
        "runs": ("bundled weights" if weights else "no weights needed") if ok else "needs --checkpoint",
    }
