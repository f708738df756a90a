"""What a model's exported masks are: the companion description written beside `--masks` files.

Two different quantities come out as `masks` (B, D, H, W):
- "soft-mask" (the FaDIV-Syn soft-mask variants, architecture "fadiv"): per plane d, the mask m
  of the Soft-Masking net (the softmax over its two classes of plane d), before the learned gating
  of eqs. (3)-(5) reads it. Nothing in training ties either class to "this plane is at the right
  depth", so the polarity is learned, not fixed; with random weights the maps mean nothing.
- "plane-softmax" (the plane-selection model, architecture "plane-select"): a softmax over the
  D planes, the weight of each plane in the output colour; it sums to 1 over the planes.
"""

from __future__ import annotations

from typing import Any

SOFT_MASK_MEANING = (
    "per-plane mask m of the Soft-Masking net (softmax over its two classes per plane), before the "
    "learned gating: values in [0, 1] per plane, not normalised over planes"
)
SOFT_MASK_POLARITY = (
    "learned, not fixed: training never ties either class to 'this plane is at the right depth', so a "
    "trained network may mark the right plane with high or with low values; with random weights the "
    "maps mean nothing"
)
PLANE_SOFTMAX_MEANING = (
    "softmax over the D planes: the weight of each plane in the output colour (sums to 1 over the "
    "planes at every pixel); a different quantity from the Soft-Masking net's masks"
)


def masks_kind(model) -> str:
    """"soft-mask", "plane-softmax" or "unknown" for a network, an InferenceModel around one, or a
    registry spec: what the registry declares for its architecture (`Architecture.mask_kind`)."""
    from fadiv_cli.models.registry import BuiltinSpec, VariantSpec, get_architecture

    if isinstance(model, (VariantSpec, BuiltinSpec)):
        kind = model.mask_kind
    else:
        config = getattr(getattr(model, "net", model), "config", None)  # a network's config, if any
        arch = getattr(config, "architecture", None)
        kind = get_architecture(arch).mask_kind(config) if isinstance(arch, str) and model.has_masks else None
    return kind or "unknown"


def masks_info(model, plane_depths: list[float], scene_scale: float = 1.0,
               weights_source: str | None = None) -> dict[str, Any]:
    """The companion JSON of a masks folder.

    Args:
        model: the renderer whose masks were written.
        plane_depths: (D,) depths of the planes as swept (the network's units), near to far.
        scene_scale: factor the scene was scaled by before the sweep (the planes lie at
            plane_depths / scene_scale in the scene's own units).
        weights_source: where the weights came from (untrained, checkpoint, bundled).
    """
    kind = masks_kind(model)
    info: dict[str, Any] = {
        "model": model.name,
        "weights": weights_source if weights_source is not None else model.weights_source,
        "kind": kind,
        "files": "NNNNNN.npy: float16 (D, H, W), plane d = depth plane_depths[d]; "
                 "NNNNNN_planeDD.png: each plane divided by its own maximum",
        "num_planes": len(plane_depths),
        "plane_depths": [float(d) for d in plane_depths],
        "scene_scale": float(scene_scale),
        "plane_depths_scene_units": [float(d) / float(scene_scale) for d in plane_depths],
    }
    if kind == "soft-mask":
        info["meaning"], info["polarity"] = SOFT_MASK_MEANING, SOFT_MASK_POLARITY
    elif kind == "plane-softmax":
        info["meaning"], info["polarity"] = PLANE_SOFTMAX_MEANING, "fixed: high = the plane is used"
    else:
        info["meaning"], info["polarity"] = "defined by the model's architecture", "unknown"
    return info
