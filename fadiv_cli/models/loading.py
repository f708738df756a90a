"""From a name or a checkpoint file to a ready renderer: `get_model`, and the models built from
checkpoints (`load_checkpoint`, `build_from_checkpoint`).

`get_model(name)` resolves what a user asks for:
- a built-in renderer ("classic", "nearest"; see the registry): made by its factory.
- a network variant (`fadiv models` lists them): its bundled weights if it has any; without
  them a ModelError, unless `allow_untrained` (random weights, never silently).
- `checkpoint=PATH`: the network rebuilt from the config stored in the file; with a `name` too,
  the file must hold that variant.
Networks come back wrapped for inference (`fadiv_cli.models.inference.InferenceModel`: eval mode,
inference mode, fused kernels, channels-last, the chosen precision). Every result is a renderer
(`fadiv_cli.models.renderer.Renderer`) whose `weights_source` says where its weights came from.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from fadiv_cli.checkpoint import Checkpoint, read_checkpoint
from fadiv_cli.errors import BadOptionError, CheckpointError, ModelError
from fadiv_cli.models import registry
from fadiv_cli.models.renderer import mixed_scale_error


def load_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """A checkpoint with its config rebuilt as its architecture's config class (see
    `fadiv_cli.checkpoint.read_checkpoint` for the errors)."""
    return read_checkpoint(path, parse_config=registry.config_from_dict)


def build_from_checkpoint(
    path: str | os.PathLike, expect_variant: str | None = None, device: str | torch.device = "cpu"
) -> torch.nn.Module:
    """Rebuild the network from the config stored in `path` and load its weights.

    The model is returned in eval mode on `device`, in float32 (weights stored in float16 are
    converted), named after the stored variant (its current name when the file has a former one),
    with `model.checkpoint_meta` set to the file's JSON header.

    Raises:
        CheckpointError: see `load_checkpoint`; also when `expect_variant` is given and the file
            holds another variant, or when the weights do not fit the stored config.
    """
    ckpt = load_checkpoint(path)
    stored = registry.canonical_name(ckpt.variant)
    if expect_variant is not None and stored != registry.canonical_name(expect_variant):
        raise CheckpointError(
            f"checkpoint {path} holds variant {ckpt.variant!r}, not the asked {expect_variant!r}: "
            f"ask for --model {ckpt.variant} or pass a checkpoint of {expect_variant}"
        )
    try:
        model = registry.build_model(ckpt.config, name=stored)
    except ModelError as e:
        raise CheckpointError(f"checkpoint {path}: cannot build its network: {e}") from None
    try:
        model.load_state_dict(ckpt.state_dict, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        raise CheckpointError(
            f"checkpoint {path}: the weights do not fit the stored {ckpt.variant!r} config "
            f"({' '.join(first[:3])})"
        ) from None
    model.checkpoint_meta = ckpt.meta
    return model.to(device).eval()


def get_model(
    name: str | None,
    checkpoint: Path | str | None = None,
    allow_untrained: bool = False,
    precision: str = "auto",
    device: str = "cpu",
    mixed_scale: bool = False,
    compile: bool = False,
    gating_layout: str | None = None,
):
    """The renderer called `name` (or stored in `checkpoint`), ready for inference.

    Args:
        name: a registered renderer (a former name works too), or None with a checkpoint.
        checkpoint: a checkpoint file (see fadiv_cli.checkpoint).
        allow_untrained: run a variant without trained weights with random weights.
        precision: auto | fp32 | bf16 | fp16 (see fadiv_cli.models.inference).
        device: torch device string.
        mixed_scale: soft masks at half resolution (soft-mask variants only).
        compile: torch.compile the network (opt-in; pays only over long renders).
        gating_layout: "packed" or "grouped" inference form of a FaDIV-Syn gating; None: the
            device type's measured default (fadiv_cli.models.device_defaults).
    Raises:
        ModelError: unknown name, no trained weights without allow_untrained.
        CheckpointError: unreadable checkpoint or one of another variant.
        BadOptionError: mixed scale where the renderer has no such mode, a built-in renderer with a
            checkpoint, bad precision.
    """
    from fadiv_cli.models.inference import prepare, resolve_precision

    if name is None and checkpoint is None:
        raise ModelError("no model given: pass a model name (see `fadiv models`) or --checkpoint PATH")
    resolve_precision(precision, device)  # refuse a bad precision before loading anything
    spec = registry.get_renderer_spec(name) if name is not None else None  # unknown names fail first
    if spec is not None and not spec.learned:
        return _builtin(spec, checkpoint, mixed_scale, device)
    if spec is not None and mixed_scale and not spec.supports_mixed_scale:
        raise mixed_scale_error(spec.name, spec.has_masks)
    net, source = _network(spec, checkpoint, allow_untrained)
    if mixed_scale:
        if not net.supports_mixed_scale:
            raise mixed_scale_error(net.name, net.has_masks)
        net.mixed_scale = True
    with torch.no_grad():
        model = prepare(net, precision=precision, device=device, compile=compile, gating_layout=gating_layout)
    model.weights_source = source
    return model


def _builtin(spec, checkpoint, mixed_scale: bool, device: str):
    """A renderer without weights; refuses the options that need weights or masks."""
    if checkpoint is not None:
        raise BadOptionError(f"--model {spec.name} takes no --checkpoint: drop one of them (the {spec.name} renderer "
                             "has no weights)")
    if mixed_scale:
        raise mixed_scale_error(spec.name, spec.has_masks)
    return spec.build(device)


def _network(spec, checkpoint, allow_untrained: bool):
    """(network, weights_source) of a variant spec and/or a checkpoint file."""
    if checkpoint is not None:
        checkpoint = Path(checkpoint)
        net = build_from_checkpoint(checkpoint, expect_variant=spec.name if spec is not None else None)
        return net, f"checkpoint {checkpoint}"
    weights = spec.weights_path
    if weights is not None:
        return build_from_checkpoint(weights, expect_variant=spec.name), f"bundled {weights.name}"
    if allow_untrained:
        return spec.build(), "untrained (random weights)"
    raise ModelError(
        f"variant {spec.name} has no trained weights: pass --checkpoint PATH or --allow-untrained "
        "to run it with random weights"
    )
