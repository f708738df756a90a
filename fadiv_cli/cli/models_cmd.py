"""`fadiv models`: the renderers this installation knows, as a table or as JSON."""

from __future__ import annotations

import json

import click


def model_rows() -> list[dict]:
    """One dict per renderer: "classic" first, then every registered variant."""
    import torch

    from fadiv_cli.models.registry import WEIGHTS_DIR, list_variants

    rows = [{
        "name": "classic",
        "description": "classical plane sweep: colour agreement across views, no learning",
        "params": 0,
        "planes": _classic_planes(),
        "views": "2+",
        "soft_masks": False,
        "depth_range": None,
        "weights": None,
    }]
    for spec in list_variants():
        with torch.device("meta"):  # shapes only: no memory, no initialisation cost
            net = spec.build()
        weights = spec.weights_path
        rows.append({
            "name": spec.name,
            "description": spec.description,
            "params": sum(p.numel() for p in net.parameters()),
            "planes": spec.num_planes,
            "views": spec.num_views,
            "soft_masks": spec.soft_masks,
            "depth_range": list(spec.depth_range) if spec.depth_range else None,
            "weights": str(weights.relative_to(WEIGHTS_DIR.parent)) if weights else None,
        })
    return rows


def _classic_planes() -> int | None:
    try:
        import inspect

        from fadiv_cli.models.classic import ClassicRenderer
    except ModuleNotFoundError:
        return None
    default = inspect.signature(ClassicRenderer).parameters.get("num_planes")
    return default.default if default is not None and isinstance(default.default, int) else None


def _params(n: int) -> str:
    if n == 0:
        return "0"
    return f"{n / 1e6:.2f}M" if n >= 1e5 else f"{n / 1e3:.1f}K"


@click.command("models")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list on stdout instead of a table.")
def models_cmd(as_json: bool):
    """List the renderers: name, parameters, planes, views, soft masks, depth range, weights."""
    rows = model_rows()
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
    for r in rows:
        dr = r["depth_range"]
        table.add_row(
            r["name"], *([r["description"]] if wide else []), _params(r["params"]),
            "-" if r["planes"] is None else str(r["planes"]), str(r["views"]),
            "yes" if r["soft_masks"] else "no",
            "scene" if dr is None else f"{dr[0]:g}-{dr[1]:g}",
            "bundled" if r["weights"] else ("-" if r["name"] == "classic" else "none"),
        )
    console.print(table)
    if any(r["weights"] is None and r["name"] != "classic" for r in rows):
        console.print("Variants without weights run with --checkpoint PATH, or with random weights "
                      "under --allow-untrained. depth: plane range in scene units (scene: the scene's own).")
