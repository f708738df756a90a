"""`fadiv triplets`: draw the RealEstate10k evaluation triplets of a test split into a list file."""

from __future__ import annotations

import click


@click.command("triplets")
@click.argument("split", type=click.Path(file_okay=False), metavar="SPLIT")
@click.option("-o", "--out", required=True, type=click.Path(dir_okay=False), help="Triplet list file to write.")
@click.option("--count", type=click.IntRange(1), default=1500, show_default=True,
              help="Triplets per task (the paper's extrapolation protocol: 1500).")
@click.option("--task", type=click.Choice(["interpolation", "extrapolation", "both"]), default="both",
              show_default=True)
@click.option("--interp-gap", type=click.IntRange(1), default=None,
              help="Interpolation: the target exactly N frames from each source (the paper's tables: 5 and 10); "
                   "default: 4-13 frames, as in training.")
@click.option("--views", "num_sources", type=click.IntRange(2, 3), default=2, show_default=True,
              help="Sources per triplet; 3 (for fadiv-19-3view): the third 4-13 frames beyond the nearest source, "
                   "as the training sampler draws it.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the draw (same seed, same list).")
def triplets_cmd(split, out, count, task, interp_gap, num_sources, seed):
    """Draw evaluation triplets from the RealEstate10k test split SPLIT (camera <seq>.txt files with
    frames in <seq>/) with the paper's gaps; `fadiv eval SPLIT --triplets FILE` evaluates them."""
    from pathlib import Path

    from fadiv_cli.evaluation.triplets import TASKS, draw_triplets, write_triplets

    tasks = TASKS if task == "both" else (task,)
    triplets = draw_triplets(Path(split), count, seed=seed, tasks=tasks, interp_gap=interp_gap,
                             num_sources=num_sources)
    gap = f"interpolation gap {interp_gap}" if interp_gap else "interpolation gaps 4-13"
    header = (f"fadiv triplets {split} --count {count} --task {task} --seed {seed}"
              + (f" --interp-gap {interp_gap}" if interp_gap else "")
              + (" --views 3" if num_sources == 3 else "")
              + f"\n{gap}; extrapolation: sources 3-5 frames apart, target 5-7 beyond"
              + ("; third source 4-13 frames beyond the nearest source" if num_sources == 3 else "")
              + "\nsequence task " + "source " * num_sources + "target")
    write_triplets(Path(out), triplets, header)
    click.echo(f"wrote {len(triplets)} triplets to {out}", err=True)
