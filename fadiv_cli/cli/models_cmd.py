"""`fadiv models`: the renderers this installation knows, as a table or as JSON."""

from __future__ import annotations

import json

import click


def model_rows() -> list[dict]:
    """One dict per registered renderer, in registry order (the built-ins first)."""
    return [_row(spec) for spec in _specs()]


def _specs():
    from fadiv_cli.models.registry import list_renderers

    return list_renderers()


def _row(spec) -> dict:
    from fadiv_cli.models.registry import WEIGHTS_DIR

    weights = spec.weights_path
    return {
        "name": spec.name,
        "description": spec.description,
        "params": _param_count(spec),
        "planes": spec.num_planes or None,
        "views": spec.num_views if spec.num_views is not None else "2+",
        "soft_masks": spec.has_masks,
        "depth_range": list(spec.depth_range) if spec.depth_range else None,
        "weights": str(weights.relative_to(WEIGHTS_DIR.parent)) if weights else None,
    }


def _param_count(spec) -> int:
    """Learned parameters of a renderer (counted on a shapes-only build: no memory, no init cost)."""
    if not spec.learned:
        return 0
    import torch

    with torch.device("meta"):
        net = spec.build()
    return sum(p.numel() for p in net.parameters())


def _params(n: int) -> str:
    if n == 0:
        return "0"
    return f"{n / 1e6:.2f}M" if n >= 1e5 else f"{n / 1e3:.1f}K"


@click.command("models")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list on stdout instead of a table.")
def models_cmd(as_json: bool):
    """List the renderers: name, parameters, planes, views, soft masks, depth range, weights."""
    specs = _specs()
    rows = [_row(spec) for spec in specs]
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console(stderr=True)
    wide = console.width >= 110  # the description column only where it fits
    table = Table(title="fadiv models", title_justify="left")
    table.add_column("name", no_wrap=True)
    if wide:
        table.add_column("description", overflow="fold", ratio=1)
    for col in ("params", "planes", "views"):
        table.add_column(col, justify="right", no_wrap=True)
    table.add_column("masks", justify="center", no_wrap=True)
    table.add_column("depth", justify="right", no_wrap=True)
    table.add_column("weights", no_wrap=True)
    for spec, r in zip(specs, rows):
        dr = r["depth_range"]
        table.add_row(
            r["name"], *([r["description"]] if wide else []), _params(r["params"]),
            "-" if r["planes"] is None else str(r["planes"]), str(r["views"]),
            "yes" if r["soft_masks"] else "no",
            "-" if r["planes"] is None else "scene" if dr is None else f"{dr[0]:g}-{dr[1]:g}",
            "bundled" if r["weights"] else ("none" if spec.learned else "-"),
        )
    console.print(table)
    if any(r["weights"] is None and spec.learned for spec, r in zip(specs, rows)):
        console.print("Variants without weights run with --checkpoint PATH, or with random weights "
                      "under --allow-untrained. depth: plane range in scene units (scene: the scene's own).")
