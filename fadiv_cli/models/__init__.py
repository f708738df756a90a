"""Models: the variant registry, the FaDIV-Syn network, the classical renderer, and `get_model`.

`get_model(name)` resolves what a user asks for into a ready-to-render `nn.Module`:
- "classic": the classical plane-sweep renderer (`fadiv_cli.models.classic.ClassicRenderer`).
- a registered variant (`fadiv models` lists them): its bundled weights if it has any; without
  them a ModelError, unless `allow_untrained` (random weights, never silently).
- `checkpoint=PATH`: the network rebuilt from the config stored in the file; with a `name` too,
  the file must hold that variant.
Learned models come back wrapped for inference (`fadiv_cli.precision.InferenceModel`: eval mode,
inference mode, fused kernels, channels-last, the chosen precision). Every model has
`name`, `num_planes`, `num_views`, `depth_range`, `has_masks` (soft masks to export or not) and
`weights_source` (a line for summaries: bundled file, checkpoint file, or untrained).
"""

from __future__ import annotations

from pathlib import Path

from fadiv_cli.errors import BadOptionError, ModelError


def get_model(
    name: str | None,
    checkpoint: Path | str | None = None,
    allow_untrained: bool = False,
    precision: str = "auto",
    device: str = "cpu",
    mixed_scale: bool = False,
    compile: bool = False,
):
    """The renderer called `name` (or stored in `checkpoint`), ready for inference.

    Args:
        name: "classic", a registered variant, or None with a checkpoint.
        checkpoint: a checkpoint file (see fadiv_cli.checkpoint).
        allow_untrained: run a variant without trained weights with random weights.
        precision: auto | fp32 | bf16 | fp16 (see fadiv_cli.precision).
        device: torch device string.
        mixed_scale: soft masks at half resolution (soft-mask variants only).
        compile: torch.compile the network (opt-in; pays only over long renders).
    Raises:
        ModelError: unknown name, no trained weights without allow_untrained.
        CheckpointError: unreadable checkpoint or one of another variant.
        BadOptionError: mixed scale without soft masks, classic with a checkpoint, bad precision.
    """
    import torch

    from fadiv_cli.models.fadiv import mixed_scale_error
    from fadiv_cli.precision import prepare, resolve_precision

    if name is None and checkpoint is None:
        raise ModelError("no model given: pass a model name (see `fadiv models`) or --checkpoint PATH")
    resolve_precision(precision, device)  # refuse a bad precision before loading anything

    if name == "classic":
        if checkpoint is not None:
            raise BadOptionError("the classic renderer has no weights: drop --checkpoint")
        if mixed_scale:
            raise mixed_scale_error("classic")
        try:
            from fadiv_cli.models.classic import ClassicRenderer
        except ModuleNotFoundError as e:
            if e.name != "fadiv_cli.models.classic":
                raise
            raise ModelError("the classic renderer is not available in this installation") from None
        model = ClassicRenderer().to(device).eval()
        model.weights_source = "none (classical renderer)"
        return model

    from fadiv_cli.checkpoint import build_from_checkpoint
    from fadiv_cli.models.registry import get_variant

    if checkpoint is not None:
        checkpoint = Path(checkpoint)
        if name is not None:
            get_variant(name)  # unknown names fail as such, before the file is read
        net = build_from_checkpoint(checkpoint, expect_variant=name)
        source = f"checkpoint {checkpoint}"
    else:
        spec = get_variant(name)
        if mixed_scale and not spec.soft_masks:
            raise mixed_scale_error(name)
        weights = spec.weights_path
        if weights is not None:
            net = build_from_checkpoint(weights, expect_variant=name)
            source = f"bundled {weights.name}"
        elif allow_untrained:
            net = spec.build()
            source = "untrained (random weights)"
        else:
            raise ModelError(
                f"variant {name} has no trained weights: pass --checkpoint PATH or --allow-untrained "
                "to run it with random weights"
            )
    if mixed_scale:
        if not getattr(net, "has_masks", False):
            raise mixed_scale_error(getattr(net, "name", str(name)))
        if not hasattr(net, "mixed_scale"):
            raise BadOptionError(f"{net.name} does not support --mixed-scale: drop it")
        net.mixed_scale = True
    with torch.no_grad():
        model = prepare(net, precision=precision, device=device, compile=compile)
    model.weights_source = source
    return model


def parameter_count(model) -> int:
    """Number of learned parameters (0 for the classical renderer)."""
    return sum(p.numel() for p in model.parameters())


__all__ = ["get_model", "parameter_count"]
