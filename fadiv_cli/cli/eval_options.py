"""Options shared by `fadiv eval` and `fadiv bench`: LPIPS weight files, comma lists."""

from __future__ import annotations

from pathlib import Path

import click

from fadiv_cli.textio import parse_list  # noqa: F401  (the comma lists of eval and bench)


def lpips_options(f):
    """--lpips-weights VGG16 and --lpips-lin LINEAR: both local files, or neither."""
    f = click.option("--lpips-lin", type=click.Path(dir_okay=False), default=None, metavar="FILE",
                     help="LPIPS v0.1 linear-layer weights for VGG (the lpips package's weights/v0.1/vgg.pth).")(f)
    f = click.option("--lpips-weights", type=click.Path(dir_okay=False), default=None, metavar="FILE",
                     help="torchvision-format VGG16 state dict (.pth or .safetensors): adds LPIPS "
                          "(with --lpips-lin). Local files only; nothing is downloaded.")(f)
    return f


def load_lpips(vgg_file, lin_file):
    """The LPIPS metric from the two option values, or None; option errors exit 2, file errors 1."""
    from fadiv_cli.errors import BadOptionError, FadivError
    from fadiv_cli.metrics import LpipsVGG, LpipsWeightError

    if vgg_file is None and lin_file is None:
        return None
    if vgg_file is None or lin_file is None:
        raise BadOptionError("LPIPS needs both --lpips-weights (VGG16) and --lpips-lin (linear layers), or neither")
    try:
        return LpipsVGG.from_files(Path(vgg_file), Path(lin_file))
    except LpipsWeightError as e:
        raise FadivError(f"{e}: pass a torchvision VGG16 state dict to --lpips-weights and the LPIPS "
                         "v0.1 vgg.pth to --lpips-lin") from None


def parse_ints(spec: str, what: str) -> list[int]:
    """'19,32' -> [19, 32]; BadOptionError naming the option `what` for anything else or a value < 1."""
    from fadiv_cli.errors import BadOptionError

    try:
        vals = [int(x) for x in parse_list(spec)]
    except ValueError:
        raise BadOptionError(f"{what} must be whole numbers separated by commas, got {spec!r}") from None
    if any(v < 1 for v in vals):
        raise BadOptionError(f"{what} must be >= 1, got {spec!r}")
    return vals
