"""`fadiv views`: a scene's views with their camera centres, nearest neighbours and baselines."""

from __future__ import annotations

import json
from pathlib import Path

import click


@click.command("views")
@click.argument("scene", metavar="SCENE")
@click.option("--frames", "frames_dir", type=click.Path(file_okay=False), default=None,
              help="Image folder (RealEstate10k, LLFF, COLMAP), as for `fadiv render`.")
@click.option("-k", "--neighbours", type=click.IntRange(1, 10), default=3, show_default=True,
              help="Nearest views listed per view.")
@click.option("--json", "as_json", is_flag=True, help="Print the table as JSON on stdout.")
def views_cmd(scene, frames_dir, neighbours, as_json):
    """List the views of SCENE: index, name, camera centre, nearest views and their baselines
    (scene units), and the input views `fadiv render` uses when --views is not given."""
    from fadiv_cli.errors import FadivError
    from fadiv_cli.scenes import input_views, load_scene
    from fadiv_cli.scenes.choose import median_neighbour_distance, neighbour_table

    sc = load_scene(Path(scene) if not str(scene).startswith("skimage:") else scene,
                    frames=Path(frames_dir) if frames_dir else None)
    rows = neighbour_table(sc.views, k=neighbours) if len(sc.views) > 1 else []
    try:
        choice = input_views(sc, None)
        default, why = [v.name for v in choice.views], choice.reason
    except FadivError as e:
        default, why = [], str(e)
    if as_json:
        out = {"scene": str(scene), "format": sc.format, "views": [r.to_dict() for r in rows] or
               [{"index": 0, "name": sc.names[0], "center": sc.views[0].camera.center.tolist(), "neighbours": []}],
               "depth_range": list(sc.depth_range) if sc.depth_range else None,
               "median_neighbour_distance": median_neighbour_distance(sc.views) if len(sc.views) > 1 else None,
               "default_views": default, "default_reason": why, "warnings": sc.warnings}
        click.echo(json.dumps(out, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    out = Console(width=max(120, Console().width))
    out.print(f"scene  {scene} ({sc.format}, {len(sc.views)} views, "
              f"{sc.views[0].camera.width}x{sc.views[0].camera.height})", markup=False, highlight=False)
    t = Table()
    t.add_column("#", justify="right")
    t.add_column("view")
    t.add_column("centre (x, y, z)")
    t.add_column("nearest views (baseline)")
    for r in rows:
        t.add_row(str(r.index), r.name, ", ".join(f"{c:.4g}" for c in r.center),
                  ", ".join(f"{n} ({d:.3g})" for n, d in r.neighbours))
    out.print(t)
    if len(sc.views) > 1:
        out.print(f"median neighbour distance {median_neighbour_distance(sc.views):.4g}"
                  + (f"; depth range {sc.depth_range[0]:.4g}-{sc.depth_range[1]:.4g}" if sc.depth_range else ""),
                  markup=False, highlight=False)
    out.print(f"default inputs: {', '.join(default) or 'none'} ({why})", markup=False, highlight=False)
    for w in sc.warnings:
        Console(stderr=True).print(f"[yellow]Warning:[/yellow] {w}", highlight=False)
