"""The training settings the paper leaves open, and the values this program uses.

The paper (Sec. 3.3 "Training", Sec. 4) gives the loss's form (lambda_1 L1 + lambda_p perceptual on
VGG-19 activations with per-layer weights w_l), batch 20, Adam 1e-4 (0.4, 0.9), 300k-350k
iterations with early stopping on the validation score, the 54k / 13.5k split of the training
sequences, the triplet gaps, and for F-19-3view "a third frame outside of the two original source
frames ... with at least four frames distance to the other frames". It does not name the VGG
layers or their weights, give lambda_1 or lambda_p, say whether triplets run backwards in time,
how the networks were run numerically (mixed precision), how many validation triplets are scored,
or how far and on which side the third source lies. `defaults_not_from_paper(settings)` returns
those settings with the value a run of `settings` uses; `fadiv train --print-config` prints it
as a `defaults_not_from_paper` block, and a --config file may carry the block (it is ignored).
"""

from __future__ import annotations

from typing import Any

BLOCK_KEY = "defaults_not_from_paper"


def _precision(precision: str) -> str:
    return {
        "auto": "fp16 AMP on CUDA (autocast + GradScaler), bf16 autocast on CPU",
        "fp16": "fp16 AMP (autocast + GradScaler), CUDA only",
        "bf16": "bf16 autocast (no grad scaler)",
        "fp32": "none: float32 throughout",
    }.get(precision, precision)


def defaults_not_from_paper(settings: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """setting -> {"value": what a run of `settings` (TrainConfig fields as a dict) uses,
    "paper": what the paper says of it}, for every setting the paper leaves open."""
    from fadiv_cli.data import THIRD_SOURCE_GAP, TIME_REVERSAL_PROB
    from fadiv_cli.losses import VGG_LAYER_NAMES, VGG_LAYER_WEIGHTS

    held_out = float(settings.get("re10k_val_fraction") or 0) > 0  # validation on RealEstate10k (given a root)
    re10k = held_out and (bool(settings.get("re10k_root")) or settings.get("synthetic") is False)
    lo, hi = THIRD_SOURCE_GAP
    return {
        "vgg_layers": {"value": list(VGG_LAYER_NAMES),
                       "paper": "VGG-19 activations Psi_l, l = 1..L; the layers are not named"},
        "vgg_layer_weights": {"value": [round(w, 6) for w in VGG_LAYER_WEIGHTS],
                              "paper": "a weight w_l per layer, values not given"},
        "lambda_1": {"value": settings.get("loss_l1"), "paper": "symbol only (eq. 6)"},
        "lambda_p": {"value": settings.get("loss_perceptual"), "paper": "symbol only (eq. 6)"},
        "loss_without_vgg_weights": {
            "value": f"L1 + {settings.get('loss_ssim')} (1 - SSIM) (presets refuse it unless --allow-ssim-loss)",
            "paper": "always the perceptual loss"},
        "time_reversal": {"value": f"{TIME_REVERSAL_PROB:.0%} of the RealEstate10k triplets drawn backwards in time",
                          "paper": "not said"},
        "mixed_precision": {"value": _precision(str(settings.get("precision", "auto"))), "paper": "not said"},
        "validation_size": {
            "value": (f"{settings.get('val_scenes')} triplets of the held-out RealEstate10k sequences" if re10k
                      else f"{settings.get('val_scenes')} held-out synthetic scenes"),
            "paper": "13.5k validation sequences; how many triplets are scored is not said"},
        "third_source_rule": {
            "value": (f"{lo}-{hi} frames beyond the nearest source (uniform); interpolation: before the first "
                      "or after the second source (50 % each); extrapolation: on the side away from the target"),
            "paper": "outside the two sources, at least 4 frames from the other frames"},
    }
