"""`fadiv export`: a FaDIV-Syn network as an ONNX file (the plane sweep stays outside the graph)."""

from __future__ import annotations

import click


@click.command("export")
@click.option("--onnx", "onnx_path", required=True, type=click.Path(dir_okay=False), metavar="OUT.onnx",
              help="ONNX file to write (written to a temporary name, then renamed).")
@click.option("-m", "--model", "model_name", default=None, metavar="NAME",
              help="Variant to export (see `fadiv models`): a FaDIV-Syn network such as fadiv-19.")
@click.option("--checkpoint", type=click.Path(dir_okay=False), default=None,
              help="Export the network stored in this fadiv checkpoint.")
@click.option("--allow-untrained", is_flag=True, help="Export a variant without trained weights with random weights.")
@click.option("--mixed-scale", is_flag=True, help="Soft masks at half resolution in the graph (soft-mask variants).")
@click.option("--opset", type=click.IntRange(13, 21), default=None, metavar="N",
              help="ONNX opset version, 13-21 (default: 17, the opset the exports are tested with).")
@click.option("--check", "check", is_flag=True,
              help="Run the file in onnxruntime at two sizes and print the max abs difference to PyTorch.")
@click.option("--overwrite", is_flag=True, help="Replace an existing OUT.onnx.")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout (and nothing else there).")
def export_cmd(onnx_path, model_name, checkpoint, allow_untrained, mixed_scale, opset, check, overwrite, as_json):
    """Export a network to ONNX, without the plane sweep.

    \b
    Input  psv    (B, V, D, 3, H, W) float32 in [0, 1]: the plane sweep volume (view v warped
                  onto plane d, planes near to far, linear in disparity over the model's
                  depth range; zero where a view sees nothing).
    Output image  (B, 3, H, W) float32 in [0, 1].
    Output masks  (B, D, H, W) float32 in [0, 1], soft-mask variants only: the Soft-Masking
                  net's per-plane mask m before the gating (its polarity is learned).
    B, H and W are dynamic (any size; the graph pads to a multiple of 16, 32 with
    --mixed-scale); V and D are the variant's. Default opset 17. The file's metadata holds
    the model name, V, D, the depth range and plane depths. Needs the onnx extra:
    pip install 'fadiv-cli[onnx]'.
    """
    import json
    from pathlib import Path

    from fadiv_cli.errors import BadOptionError
    from fadiv_cli.models.export import export_onnx, load_network, verify_onnx
    from fadiv_cli.writers import check_output_file

    out = Path(onnx_path)
    if out.suffix.lower() != ".onnx":
        raise BadOptionError(f"--onnx {out}: the file name must end in .onnx")
    check_output_file(out, overwrite=overwrite, folder_hint="create it or choose another --onnx path",
                      exists_hint="pass --overwrite or choose another --onnx path")
    if model_name is None and checkpoint is None:
        raise BadOptionError("no model given: pass --model NAME (see `fadiv models`) or --checkpoint PATH")
    net = load_network(model_name, checkpoint=checkpoint, allow_untrained=allow_untrained)
    if mixed_scale and not net.has_masks:
        from fadiv_cli.models.fadiv import mixed_scale_error

        raise mixed_scale_error(net.name)
    from fadiv_cli.models.export import OPSET

    opset = OPSET if opset is None else opset
    meta = export_onnx(net, out, mixed_scale=mixed_scale, opset=opset)
    summary = {"onnx": str(out), "bytes": out.stat().st_size, **meta}
    if check:
        summary["check"] = verify_onnx(net, out, sizes=[(48, 64), (37, 90)], mixed_scale=mixed_scale)
    if as_json:
        click.echo(json.dumps(summary, indent=1))
        return
    from rich.console import Console

    console = Console(stderr=True)
    outs = "image, masks" if net.has_masks else "image"
    console.print(f"wrote {out} ({summary['bytes'] / 2**20:.1f} MiB): {net.name}, opset {opset}, "
                  f"input psv (B, {net.num_views}, {net.num_planes}, 3, H, W), outputs {outs}"
                  + (", mixed scale" if mixed_scale else ""))
    for row in summary.get("check", []):
        masks = "" if row["max_abs_masks"] is None else f", masks {row['max_abs_masks']:.2e}"
        console.print(f"onnxruntime vs PyTorch at {row['width']}x{row['height']}: max abs diff image "
                      f"{row['max_abs_image']:.2e}{masks}")
