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


def runs_as_is(spec) -> bool:
    """Whether a renderer runs without --checkpoint: it needs no weights, or has bundled ones."""
    return not spec.learned or spec.weights_path is not None


def models_with(fact: str) -> list[str]:
    """Names of the renderers that have `fact` (e.g. "has_depth") and run as is (`runs_as_is`),
    the default first: what an error may advise."""
    return [s.name for s in _specs() if getattr(s, fact, False) and runs_as_is(s)]


def masks_kind(spec) -> str | None:
    """What --masks exports for a renderer: "soft-mask", "plane-softmax" (`fadiv_cli.models.masks`), or None."""
    from fadiv_cli.models.masks import masks_kind as kind

    return kind(spec) if spec.has_masks else None


MASK_LABELS = {None: "no", "soft-mask": "soft", "plane-softmax": "planes", "unknown": "yes"}


def depth_mapping(spec) -> str:
    """How the planes meet a scene's units, in words (the depth column's meaning)."""
    if not spec.num_planes:
        return "no planes (no depth plan)"
    if spec.depth_range is None:
        return "planes over the scene's own depth range, in its units (no rescale)"
    near, far = spec.depth_range
    return (f"fixed planes {near:g}-{far:g}: the scene is rescaled so its near depth lands on {near:g} "
            "(no rescale for scenes in a dataset's units, or with --near/--far)")


def _row(spec) -> dict:
    from fadiv_cli.models.registry import WEIGHTS_DIR

    weights = spec.weights_path
    ok = runs_as_is(spec)
    return {
        "name": spec.name,
        "description": spec.description,
        "params": _param_count(spec),
        "planes": spec.num_planes or None,
        "views": spec.num_views if spec.num_views is not None else "2+",
        "soft_masks": spec.has_masks,
        "masks": masks_kind(spec),
        "depth_range": list(spec.depth_range) if spec.depth_range else None,
        "depth_units": depth_mapping(spec),
        "depth_export": spec.has_depth,
        "weights": str(weights.relative_to(WEIGHTS_DIR.parent)) if weights else None,
        "runs_as_is": ok,
        "runs": ("bundled weights" if weights else "no weights needed") if ok else "needs --checkpoint",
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
    """List the renderers: name, parameters, planes, views, masks, depth range and export, weights,
    and whether each runs as is or needs --checkpoint."""
    specs = _specs()
    rows = [_row(spec) for spec in specs]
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
