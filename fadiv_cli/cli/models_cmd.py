"""`fadiv models`: the renderers this installation knows, as a table or as JSON."""

from __future__ import annotations

import json

import click

MASK_LABELS = {None: "no", "soft-mask": "soft", "plane-softmax": "planes", "unknown": "yes"}


def _params(n: int) -> str:
    if n == 0:
        return "0"
    return f"{n / 1e6:.2f}M" if n >= 1e5 else f"{n / 1e3:.1f}K"


@click.command("models")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list on stdout instead of a table.")
def models_cmd(as_json: bool):
    """List the renderers: name, parameters, planes, views, masks, depth range and export, weights,
    and whether each runs as is or needs --checkpoint."""
    from fadiv_cli.models.catalog import describe, models_with
    from fadiv_cli.models.registry import list_renderers

    specs = list_renderers()
    rows = [describe(spec) for spec in specs]
    if as_json:
        click.echo(json.dumps(rows, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console(stderr=True)
    wide = console.width >= 150  # the description column only where it fits
    mid = console.width >= 100  # the depth-export column and the plain weights column
    table = Table(title="fadiv models", title_justify="left", show_edge=mid, pad_edge=mid)  # narrow: no outer frame
    table.add_column("name", no_wrap=True)
    if wide:
        table.add_column("description", overflow="fold", ratio=1)
    for col in ("params", "planes", "views"):
        table.add_column(col, justify="right", no_wrap=True)
    table.add_column("masks", justify="center", no_wrap=True)
    table.add_column("depth", justify="right", no_wrap=True)
    if mid:
        table.add_column("--depth", justify="center", no_wrap=True)
        table.add_column("weights", no_wrap=True)
    table.add_column("runs", no_wrap=True)
    for spec, r in zip(specs, rows):
        dr = r["depth_range"]
        depth = "-" if r["planes"] is None else "scene" if dr is None else f"{dr[0]:g}-{dr[1]:g}"
        weights = "bundled" if r["weights"] else ("none" if spec.learned else "-")
        table.add_row(
            r["name"], *([r["description"]] if wide else []), _params(r["params"]),
            "-" if r["planes"] is None else str(r["planes"]), str(r["views"]),
            MASK_LABELS.get(r["masks"], "yes"), depth + (" scaled" if mid and dr is not None else ""),
            *(["yes" if r["depth_export"] else "no", weights] if mid else []),
            ("as is" if not r["weights"] or mid else "bundled") if r["runs_as_is"] else "--checkpoint",
        )
    console.print(table)
    depth_ok = ", ".join(models_with("has_depth"))
    console.print(
        "runs: 'as is' = no weights needed" + ("" if mid else " ('bundled': with bundled weights)")
        + "; '--checkpoint' = pass --checkpoint PATH (trained weights), or --allow-untrained for random "
        "weights. masks: soft = the Soft-Masking net's per-plane masks; planes = per-plane weights of the "
        "output colour (softmax over the planes). depth: how the planes meet the scene's units: scene = they "
        "span the scene's own depth range, in its units; N-M = fixed planes over N-M, the scene rescaled so "
        "its near depth lands on N (not for scenes in a dataset's units, or with --near/--far). "
        f"fadiv render --depth DIR exports depth in scene units with: {depth_ok}.", highlight=False)
