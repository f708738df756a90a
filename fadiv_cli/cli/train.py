"""`fadiv train`: train a variant on synthetic scenes and/or RealEstate10k (also under torchrun)."""

from __future__ import annotations

import click

from fadiv_cli.cli.common import FiniteFloatRange, precision_device_options, stop_on_signals
from fadiv_cli.presets import PRESETS

# option name -> TrainConfig field, for flags that override the config file
_FIELDS = {
    "variant": "variant", "synthetic": "synthetic", "re10k": "re10k_root", "re10k_frames": "re10k_frames",
    "synthetic_fraction": "synthetic_fraction", "width": "width", "height": "height",
    "batch_size": "batch_size", "iterations": "iterations", "lr": "lr", "betas": "betas",
    "loss_l1": "loss_l1", "loss_perceptual": "loss_perceptual", "loss_ssim": "loss_ssim",
    "vgg_weights": "vgg_weights", "interpolation_steps": "interpolation_steps",
    "extrapolation_prob": "extrapolation_prob", "checkpoint_every": "checkpoint_every",
    "val_every": "val_every", "val_scenes": "val_scenes", "seed": "seed", "threads": "threads",
    "precision": "precision", "device": "device", "max_hours": "max_hours", "workers": "workers",
    "global_batch_size": "global_batch_size", "init_from": "init_from", "re10k_val_fraction": "re10k_val_fraction",
    "best_from_step": "best_from_step",
}


@click.command("train")
@click.option("--preset", type=click.Choice(PRESETS), default=None,
              help="Start from the paper's settings for a task (fadiv_cli/presets/<name>.yaml); --config and "
                   "explicit options go on top. Needs --re10k and --vgg-weights (paper-extrap: --init-from too).")
@click.option("-c", "--config", "config_file", type=click.Path(dir_okay=False), default=None,
              help="YAML file of training settings (keys: the option names with underscores); flags override it.")
@click.option("--print-config", is_flag=True,
              help="Print the resolved settings as YAML on stdout (with a defaults_not_from_paper block: the settings "
                   "the paper leaves open and their values here) and exit without training.")
@click.option("-o", "--out", default=None, type=click.Path(file_okay=False),
              help="Run folder: config.yaml, log.jsonl, curve.png, checkpoints/ (last and best.safetensors). "
                   "Required unless --print-config.")
@click.option("--resume", "resume", default=None, metavar="CKPT|auto",
              help="Continue from a training checkpoint ('auto': OUT/checkpoints/last.safetensors), with "
                   "OUT/config.yaml as the settings unless --config is given.")
@click.option("--variant", default=None, help="Model variant to train (see `fadiv models`). [default: plane-select]")
@click.option("--synthetic/--no-synthetic", default=None, help="Train on procedural synthetic scenes. [default: on]")
@click.option("--re10k", type=click.Path(file_okay=False), default=None,
              help="RealEstate10k root: camera <seq>.txt files with frames in <seq>/<timestamp>.png|jpg.")
@click.option("--re10k-frames", type=click.Path(file_okay=False), default=None,
              help="Folder of the <seq>/ frame folders, if not beside the camera files.")
@click.option("--synthetic-fraction", type=FiniteFloatRange(0, 1), default=None,
              help="Share of synthetic samples when RealEstate10k is used too. [default: 0.5]")
@click.option("--width", type=click.IntRange(16), default=None, help="Training width. [default: 160]")
@click.option("--height", type=click.IntRange(16), default=None, help="Training height. [default: 120]")
@click.option("--batch-size", type=click.IntRange(1), default=None,
              help="Samples per step and process (replaces a preset's --global-batch-size). [default: 4]")
@click.option("--global-batch-size", type=click.IntRange(0), default=None,
              help="Samples per step across all processes (split evenly; 0: --batch-size per process). [default: 0]")
@click.option("--iterations", type=click.IntRange(0), default=None, help="Total steps. [default: 100000]")
@click.option("--lr", type=FiniteFloatRange(min=0, min_open=True), default=None, help="Adam learning rate. [default: 1e-4]")
@click.option("--betas", type=(float, float), default=None, help="Adam betas. [default: 0.4 0.9]")
@click.option("--loss-l1", type=float, default=None, help="Weight of the L1 loss. [default: 1]")
@click.option("--loss-perceptual", type=float, default=None, help="Weight of the VGG-19 loss. [default: 0.1]")
@click.option("--loss-ssim", type=float, default=None, help="Weight of 1 - SSIM (used without VGG weights). [default: 0.2]")
@click.option("--vgg-weights", type=click.Path(dir_okay=False), default=None,
              help="torchvision-format VGG-19 state dict for the perceptual loss (without it: L1 + SSIM).")
@click.option("--allow-ssim-loss", is_flag=True,
              help="Let a preset train with L1 + SSIM when no --vgg-weights are given.")
@click.option("--init-from", type=click.Path(dir_okay=False), default=None,
              help="Checkpoint whose weights start the run (optimizer and step fresh), e.g. an interpolation "
                   "network for extrapolation training.")
@click.option("--re10k-val-fraction", type=FiniteFloatRange(0, 1, max_open=True), default=None,
              help="Share of RealEstate10k sequences held out (by name) for validation instead of synthetic "
                   "scenes. [default: 0]")
@click.option("--best-from-step", type=click.IntRange(0), default=None,
              help="Validations from this step on compete for checkpoints/best.safetensors. [default: 0]")
@click.option("--interpolation-steps", type=click.IntRange(0), default=None,
              help="Interpolation-only pre-training steps before the 20/80 mix. [default: 0]")
@click.option("--extrapolation-prob", type=FiniteFloatRange(0, 1), default=None,
              help="Share of extrapolation samples after pre-training. [default: 0.8]")
@click.option("--checkpoint-every", type=click.IntRange(1), default=None, help="Steps between checkpoints. [default: 500]")
@click.option("--val-every", type=click.IntRange(1), default=None, help="Steps between validations. [default: 500]")
@click.option("--val-scenes", type=click.IntRange(0), default=None, help="Held-out synthetic validation scenes. [default: 32]")
@click.option("--seed", type=int, default=None, help="Seed of data and initialisation. [default: 0]")
@click.option("--threads", type=click.IntRange(0), default=None, help="torch threads per process (0: torch's choice).")
@precision_device_options(precision_default=None, precision_help="auto: bf16 autocast on CPU, fp16 AMP on CUDA.",
                          devices=["auto", "cpu", "cuda"], device_default=None, device_help="[default: auto]")
@click.option("--workers", type=click.IntRange(0), default=None,
              help="Data-loader processes rendering samples ahead of the GPU/CPU step (0: none). [default: 0]")
@click.option("--max-hours", type=FiniteFloatRange(0), default=None, help="Stop with a checkpoint after this long (0: no limit).")
def train_cmd(preset, config_file, print_config, out, resume, allow_ssim_loss, **flags):
    """Train a model; checkpoints every N steps and at exit (Ctrl-C included).

    Multi-GPU / multi-node: `torchrun --nproc_per_node N -m fadiv_cli train ...` (DDP; rank 0
    logs and writes checkpoints; gloo on CPU, nccl on CUDA).
    """
    from pathlib import Path

    from fadiv_cli.cli import env
    from fadiv_cli.cli.common import current_model_name
    from fadiv_cli.errors import FadivError
    from fadiv_cli.train import prepare_run, request_stop, train

    overrides = {_FIELDS[opt]: str(v) if opt in _PATH_OPTIONS else v for opt, v in flags.items() if v is not None}
    if "batch_size" in overrides and "global_batch_size" not in overrides:
        overrides["global_batch_size"] = 0  # an explicit per-process batch replaces a preset's total
    processes = env.processes()  # RANK, WORLD_SIZE, LOCAL_RANK checked once, before any work
    world_size = processes.world_size
    if print_config:
        if processes.rank == 0:  # under torchrun: printed once, not once per process
            _print_config(out, preset, config_file, resume, overrides, world_size)
        return
    if out is None:
        raise click.UsageError("Missing option '-o' / '--out' (the run folder).")
    out = Path(out)
    new_folder = not out.exists()
    config, resume_path = prepare_run(out, config_file=config_file, resume=resume, overrides=overrides,
                                      preset=preset, allow_ssim_loss=allow_ssim_loss, world_size=world_size)
    current_model_name(config.variant)  # a former name (option, config file or checkpoint): the one-line note
    # SIGTERM as Ctrl-C: the trainer saves a checkpoint (exit 143, Ctrl-C 130); under DDP the signal is a
    # stop request the ranks agree on before the next step (raised mid-step, a rank would leave the others
    # waiting in a collective)
    stop_on_signals(ask=request_stop if world_size > 1 else None)
    report = _Report(config, is_main=processes.rank == 0)
    last = out / "checkpoints" / "last.safetensors"
    with report.progress:
        try:
            train(config, out, resume=resume_path, on_event=report, processes=processes)
        except KeyboardInterrupt:
            report.say(f"interrupted at step {report.last.get('step', '?')}; checkpoint saved to {last}; "
                       "continue with --resume auto")
            raise
        except FadivError:
            if new_folder and out.is_dir() and not any(out.iterdir()):
                out.rmdir()  # refused before anything was written: leave no empty run folder behind
            raise
    wrote = [f"{what} {p}" for what, p in (("checkpoint", last), ("log", out / "log.jsonl"),
                                            ("curve", out / "curve.png")) if p.is_file()]  # name only what exists
    report.say(f"done: step {report.last.get('step')}; " + ("; ".join(wrote) or "no file written"))


_PATH_OPTIONS = ("re10k", "re10k_frames", "vgg_weights", "init_from")


def _print_config(out, preset, config_file, resume, overrides, world_size) -> None:
    """The resolved settings as YAML on stdout; what a preset still needs, on stderr."""
    from pathlib import Path

    import yaml

    from fadiv_cli.train import resolved_config

    data, problems = resolved_config(Path(out) if out else Path("."), preset=preset, config_file=config_file,
                                     resume=resume, overrides=overrides, world_size=world_size)
    from fadiv_cli.cli.common import current_model_name

    from fadiv_cli.presets.open_settings import BLOCK_KEY, defaults_not_from_paper

    current_model_name(data.get("variant"))  # a former name: the one-line note on stderr
    click.echo(yaml.safe_dump(data, sort_keys=False), nl=False)
    click.echo(yaml.safe_dump({BLOCK_KEY: defaults_not_from_paper(data)}, sort_keys=False, width=120), nl=False)
    for p in problems:
        click.echo(f"note: to train, {p}", err=True)


class _Report:
    """The trainer's events as a rich progress bar and lines on stderr (rank 0 only)."""

    def __init__(self, config, is_main: bool):
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        self.config, self.is_main = config, is_main
        self.console = Console(stderr=True)
        self.progress = Progress(TextColumn("train"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[rate]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                                 TextColumn("{task.fields[status]}"), console=self.console, disable=not is_main)
        self.task = None
        self.loss = self.val = None
        self.last: dict = {}

    def say(self, text: str) -> None:
        if self.is_main:
            self.console.print(text)

    def __call__(self, e: dict) -> None:
        self.last.update(e)
        kind = e["event"]
        if not self.is_main:
            return
        if kind == "start":
            self.say(f"training {self.config.variant} ({e['parameters']:,} parameters) on {e['device']}, "
                     f"{e['world_size']} process(es), loss {e['loss_kind']}"
                     + (f", resumed at step {e['step']}" if e["resumed"] else ""))
            self.task = self.progress.add_task("train", total=e["iterations"], completed=e["step"], rate="",
                                               status="")
        elif kind == "note":
            self.say(f"[yellow]note:[/] {e['message']}")
        elif kind == "step" and self.task is not None:
            self.loss = e["loss"]
            self.progress.update(self.task, completed=e["step"], rate=f"{e['samples_per_s']:.1f} samples/s",
                                 status=self.status())
        elif kind == "val":
            self.val = e["val_psnr"]
            if self.task is not None:
                self.progress.update(self.task, status=self.status())
        elif kind == "end" and self.task is not None:
            self.progress.update(self.task, completed=e["step"])

    def status(self) -> str:
        parts = []
        if self.loss is not None:
            parts.append(f"loss {self.loss:.4f}")
        if self.val is not None:
            parts.append(f"val {self.val:.2f} dB")
        return "  ".join(parts)
