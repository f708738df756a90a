"""ONNX export of the FaDIV-Syn networks: the network alone, the plane sweep left outside the graph.

Graph contract (every "fadiv" architecture variant, mixed scale too):
- input `psv`: (B, V, D, 3, H, W) float32, the plane sweep volume in [0, 1] (zero where a view
  sees nothing), as `fadiv_cli.psv` builds it: view v warped onto plane d, planes ordered near to
  far at the inverse-depth-uniform depths of `fadiv_cli.psv` for the model's depth range.
  B, H and W are dynamic (any H, W >= 1; the graph pads to a multiple of 16, 32 in mixed scale,
  and crops back, as `FadivNet.forward`); V and D are fixed by the variant.
- output `image`: (B, 3, H, W) float32 in [0, 1].
- output `masks` (soft-mask variants only): (B, D, H, W) float32 in [0, 1], the Soft-Masking
  net's per-plane mask m before the learned gating (see `FadivNet`).
The opset is `OPSET` (default of `export_onnx`). Weights are stored in the `.onnx` file itself.

The graph is traced from `ExportGraph`, a plain-operator form of `FadivNet.forward` (no fused
CPU kernels, no in-place buffer writes), which computes the same function (checked in the tests
against `FadivNet.forward`). BN uses the running statistics (eval mode).
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from fadiv_cli.errors import BadOptionError, FadivError, ModelError

OPSET = 17
INPUT_NAME = "psv"
OUTPUT_NAMES = ("image", "masks")
_PAD_MULTIPLE = {False: 16, True: 32}


class ExportError(FadivError):
    """The export could not be done (missing optional dependency, failed conversion)."""


class ExportGraph(nn.Module):
    """`FadivNet.forward` in plain operators, for tracing: psv (B, V, D, 3, H, W) ->
    (image (B, 3, H, W), masks (B, D, H, W)) or (image,) without soft masks.

    Shares the modules (and so the weights) of `net`, which must be unfused and in eval mode."""

    def __init__(self, net: nn.Module, mixed_scale: bool = False):
        super().__init__()
        from fadiv_cli.models.blocks import LUMA, PackedPlaneGating
        from fadiv_cli.models.fadiv import FadivNet, mixed_scale_error

        if not isinstance(net, FadivNet):
            raise ModelError(f"{type(net).__name__}: ONNX export supports the FaDIV-Syn networks only")
        if isinstance(net.gating, PackedPlaneGating) or net.head.fused:
            raise ModelError("ExportGraph needs an unfused network (build it, do not prepare it for inference)")
        if mixed_scale and not net.has_masks:
            raise mixed_scale_error(net.name)
        self.net = net.eval()
        self.mixed_scale = bool(mixed_scale)
        D, V = net.num_planes, net.num_views
        # gray of view v on plane d -> channel d*V + v (the SM net's plane-major input), from the
        # plane-major RGB stack whose channel d*3V + 3v + c holds colour c of view v on plane d
        w = torch.zeros(D * V, D * 3 * V, 1, 1)
        for d in range(D):
            for v in range(V):
                for c in range(3):
                    w[d * V + v, d * 3 * V + 3 * v + c] = LUMA[c]
        self.register_buffer("gray_weight", w.to(net.head.conv.weight.dtype), persistent=False)

    def forward(self, psv: torch.Tensor) -> tuple[torch.Tensor, ...]:
        net = self.net
        B, V, D, _, H, W = psv.shape
        mult = _PAD_MULTIPLE[self.mixed_scale]
        pad_h, pad_w = (mult - H % mult) % mult, (mult - W % mult) % mult
        x = psv.permute(0, 2, 1, 3, 4, 5).reshape(B, D * V * 3, H, W)  # (B, D*3V, H, W) plane-major
        x = F.pad(x, (0, pad_w, 0, pad_h))  # (B, D*3V, Hp, Wp), zeros at the bottom and right
        Hp, Wp = x.shape[-2], x.shape[-1]
        masks = None
        if net.has_masks:
            gray = F.conv2d(x, self.gray_weight)  # (B, D*V, Hp, Wp)
            if self.mixed_scale:
                small = net.soft_mask(F.avg_pool2d(gray, 2))  # (B, D, Hp/2, Wp/2)
                masks = F.interpolate(small, size=(Hp, Wp), mode="bilinear", align_corners=False)
            else:
                masks = net.soft_mask(gray)  # (B, D, Hp, Wp)
            x = torch.cat([x.reshape(B, D, 3 * V, Hp, Wp), masks.unsqueeze(2)], dim=2)  # (B, D, 3V+1, Hp, Wp)
            x = x.reshape(B, D * (3 * V + 1), Hp, Wp)
        y = net.gating(x)  # (B, D*f, Hp, Wp)
        skips = [net.bottleneck(y)]
        for down in net.downs:
            skips.append(down(skips[-1]))
        y = net.middle(skips[-1])
        for up, skip in zip(net.ups, reversed(skips[:-1])):
            y = up(y, skip)
        image = ((net.head(y) + 1) * 0.5)[:, :, :H, :W]  # (B, 3, H, W)
        if masks is None:
            return (image,)
        return image, masks[:, :, :H, :W]


def load_network(name: str | None, checkpoint: str | os.PathLike | None = None,
                 allow_untrained: bool = False) -> nn.Module:
    """The unfused float32 network to export, resolved as `fadiv_cli.models.get_model` resolves it
    (bundled weights, `checkpoint`, or random weights under `allow_untrained`), in eval mode.

    Raises ModelError for "classic" (no network), for architectures other than "fadiv", for a
    variant without weights unless `allow_untrained`; CheckpointError for a bad checkpoint."""
    from fadiv_cli.models.loading import build_from_checkpoint
    from fadiv_cli.models.registry import get_renderer_spec, get_variant

    if name is None and checkpoint is None:
        raise ModelError("no model given: pass --model NAME (see `fadiv models`) or --checkpoint PATH")
    if name is not None and not get_renderer_spec(name).learned:
        raise ModelError(f"the {name} renderer has no network to export: pick a FaDIV-Syn network "
                         "such as fadiv-19, with --checkpoint PATH (or --allow-untrained for random weights)")
    if checkpoint is not None:
        if name is not None:
            get_variant(name)  # unknown names fail as such, before the file is read
        net = build_from_checkpoint(Path(checkpoint), expect_variant=name)
    else:
        spec = get_variant(name)
        _check_architecture(spec.name, spec.config)
        if spec.weights_path is not None:
            net = build_from_checkpoint(spec.weights_path, expect_variant=name)
        elif allow_untrained:
            net = spec.build()
        else:
            raise ModelError(f"variant {name} has no trained weights: pass --checkpoint PATH or --allow-untrained "
                             "to export it with random weights")
    _check_architecture(net.name, net.config)
    return net.float().eval()


def _check_architecture(name: str, config: Any) -> None:
    """ModelError unless the registry declares the architecture of `config` exportable."""
    from fadiv_cli.models.registry import get_architecture, list_variants

    arch = config.architecture
    if not get_architecture(arch).onnx_exportable:
        ok = ", ".join(s.name for s in list_variants() if s.onnx_exportable)
        raise ModelError(f"{name} (architecture {arch!r}) cannot be exported to ONNX: export supports the "
                         f"FaDIV-Syn networks ({ok})")


def verify_onnx(net: nn.Module, path: str | os.PathLike, sizes: list[tuple[int, int]],
                mixed_scale: bool = False, seed: int = 0) -> list[dict[str, Any]]:
    """Run the ONNX file in onnxruntime (CPU) on random PSVs of each (H, W) in `sizes` and compare
    with `net` in PyTorch (float32). Returns one dict per size: height, width, max_abs_image,
    max_abs_masks (None without masks), image_std (spread of the image compared).

    Raises ExportError when onnxruntime is not installed."""
    try:
        import onnxruntime as ort
    except ModuleNotFoundError:
        raise ExportError("checking an export needs onnxruntime: pip install 'fadiv-cli[onnx]'") from None
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    gen = torch.Generator().manual_seed(seed)
    rows = []
    for H, W in sizes:
        psv = torch.rand(1, net.num_views, net.num_planes, 3, H, W, generator=gen)
        with torch.no_grad():
            ref = net.float().eval()(psv, mixed_scale=mixed_scale)
        outs = sess.run(None, {INPUT_NAME: psv.numpy()})
        image = torch.from_numpy(outs[0])
        row = {"height": H, "width": W, "max_abs_image": float((image - ref["rgb"]).abs().max()),
               "max_abs_masks": None, "image_std": float(ref["rgb"].std())}
        if ref.get("masks") is not None:
            row["max_abs_masks"] = float((torch.from_numpy(outs[1]) - ref["masks"]).abs().max())
        rows.append(row)
    return rows


def output_names(net: nn.Module) -> list[str]:
    return list(OUTPUT_NAMES) if net.has_masks else [OUTPUT_NAMES[0]]


def export_metadata(net: nn.Module, mixed_scale: bool, opset: int) -> dict[str, Any]:
    """What a consumer needs besides the graph: stored in the ONNX file's metadata_props."""
    from fadiv_cli.psv import plane_depths

    near, far = net.depth_range
    depths = plane_depths(float(near), float(far), net.num_planes)
    meta = {
        "fadiv_model": str(net.name),
        "num_views": int(net.num_views),
        "num_planes": int(net.num_planes),
        "depth_range": [float(near), float(far)],
        "plane_depths": [float(d) for d in depths],
        "mixed_scale": bool(mixed_scale),
        "opset": int(opset),
        "input": "psv (B, V, D, 3, H, W) float32 in [0, 1]; B, H, W dynamic",
        "outputs": "image (B, 3, H, W) in [0, 1]" + ("; masks (B, D, H, W) in [0, 1]" if net.has_masks else ""),
    }
    if net.has_masks:
        from fadiv_cli.models.masks import SOFT_MASK_MEANING, SOFT_MASK_POLARITY

        meta["masks_meaning"], meta["masks_polarity"] = SOFT_MASK_MEANING, SOFT_MASK_POLARITY
    return meta


def export_onnx(net: nn.Module, path: str | os.PathLike, mixed_scale: bool = False, opset: int = OPSET,
                example_size: tuple[int, int] = (48, 64)) -> dict[str, Any]:
    """Write `net` (an unfused FadivNet) as ONNX to `path`, atomically (temp file + rename).

    Args:
        net: the network (e.g. `VariantSpec.build()` or `models.loading.build_from_checkpoint`).
        path: output `.onnx` file.
        mixed_scale: soft masks at half resolution in the graph (soft-mask variants only).
        opset: ONNX opset version.
        example_size: (H, W) of the example input traced (the graph keeps H and W dynamic).
    Returns:
        the metadata dict stored in the file.
    Raises:
        ExportError: onnx is not installed, or the conversion failed.
        ModelError / BadOptionError: not a FaDIV-Syn network, mixed scale without soft masks.
    """
    try:
        import onnx
    except ModuleNotFoundError:
        raise ExportError("ONNX export needs the onnx package: pip install 'fadiv-cli[onnx]'") from None
    path = Path(path)
    if not path.parent.is_dir():
        raise BadOptionError(f"output folder {path.parent} does not exist: create it or pick another --onnx path")
    net = net.float().eval()
    graph = ExportGraph(net, mixed_scale=mixed_scale).eval()
    H, W = example_size
    example = torch.rand(1, net.num_views, net.num_planes, 3, H, W)
    names = output_names(net)
    dynamic = {INPUT_NAME: {0: "batch", 4: "height", 5: "width"}}
    dynamic.update({n: {0: "batch", 2: "height", 3: "width"} for n in names})
    meta = export_metadata(net, mixed_scale, opset)
    from fadiv_cli.atomic import atomic_write

    with atomic_write(path, what="ONNX model") as tmp:
        tmp = str(tmp)
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the TorchScript exporter announces its successor
            try:
                torch.onnx.export(graph, (example,), tmp, input_names=[INPUT_NAME], output_names=names,
                                  opset_version=opset, dynamic_axes=dynamic, dynamo=False)
            except Exception as e:  # the exporter raises many types; one line for the user
                raise ExportError(f"ONNX conversion of {net.name} failed: {type(e).__name__}: {e}") from e
        model = onnx.load(tmp)
        for k, v in meta.items():
            entry = model.metadata_props.add()
            entry.key, entry.value = k, json.dumps(v)
        onnx.save(model, tmp)
    return meta
