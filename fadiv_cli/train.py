"""Training loop of `fadiv train`: data, PSV, model, loss, Adam, checkpoints, validation, logs.

The loop reports through a callback (`on_event(dict)`) and never prints. Events:
    {"event": "start", "step", "iterations", "resumed", "loss_kind", "world_size", ...}
    {"event": "step", "step", "loss", "terms", "samples_per_s", "lr"}
    {"event": "val", "step", "val_psnr"}
    {"event": "checkpoint", "step", "path"}
    {"event": "note", "message"}            (things the user should read once)
    {"event": "end", "step", "reason"}      (reason: "done" or "interrupted")

Distributed: launched by `torchrun`, every process trains on its own rank-seeded synthetic samples
(or its DistributedSampler share of RealEstate10k triplets); gradients are averaged by DDP; only
rank 0 writes logs, plots and checkpoints. gloo on CPU, nccl on CUDA.

Run folder layout:
    config.yaml          the resolved training configuration
    log.jsonl            one JSON object per logged step / validation
    curve.png            loss and validation PSNR
    checkpoints/last.safetensors  latest state (`fadiv_cli.checkpoint`: weights, config, optimizer,
                         step); step_<N>.safetensors every N steps with keep_every_checkpoint
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import torch

from fadiv_cli.errors import BadOptionError, CheckpointError, FadivError, OutputError, Terminated
from fadiv_cli.textio import shorten


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs (a YAML file's keys are these field names).

    Attributes:
        variant: registered model variant to train.
        synthetic: train on procedural synthetic scenes.
        re10k_root: RealEstate10k root (camera .txt files + frame folders), or None.
        re10k_frames: frame folder root if different from re10k_root.
        synthetic_fraction: share of synthetic samples when both sources are given.
        width, height: training resolution.
        batch_size: samples per step (per process under torchrun).
        iterations: total optimizer steps.
        lr, betas: Adam settings (paper: 1e-4, (0.4, 0.9)).
        loss_l1, loss_perceptual, loss_ssim: loss weights.
        vgg_weights: torchvision-format VGG-19 state dict for the perceptual loss, or None.
        interpolation_steps: steps of interpolation-only pre-training before the 20/80 mix.
        extrapolation_prob: share of extrapolation triplets after pre-training.
        num_inputs: source views (the variant's num_views if 0).
        checkpoint_every, val_every, log_every: periods in steps.
        val_scenes: number of held-out synthetic validation scenes.
        seed: base seed of the data and the initialisation.
        threads: torch intra-op threads (0 = torch's default).
        precision: "auto" (bf16 autocast on CPU, fp16 AMP on CUDA), "fp32", "bf16", "fp16".
        device: "auto", "cpu" or "cuda".
        max_hours: stop (with a checkpoint) after this many hours; 0 = no limit.
        keep_every_checkpoint: keep step_<N>.safetensors files besides last.safetensors.
        workers: data-loader processes that render samples and build the PSVs ahead of the
            training step (0: in the training process). Batches stay in step order, so the run is
            the same whatever the number of workers.
        global_batch_size: samples per step across all processes (batch_size per process is this
            divided by the number of processes); 0: batch_size is per process.
        init_from: checkpoint whose weights start a new run (optimizer and step fresh), or None.
        re10k_val_fraction: share of the RealEstate10k sequences held out (chosen by name) for
            validation; above 0, validation draws `val_scenes` triplets from them instead of
            synthetic scenes.
        best_from_step: validations from this step on compete for checkpoints/best.safetensors.
        preset: the preset the settings started from (recorded only).
    """

    variant: str = "plane-select"
    synthetic: bool = True
    re10k_root: str | None = None
    re10k_frames: str | None = None
    synthetic_fraction: float = 0.5
    width: int = 160
    height: int = 120
    batch_size: int = 4
    iterations: int = 100000
    lr: float = 1e-4
    betas: tuple[float, float] = (0.4, 0.9)
    loss_l1: float = 1.0
    loss_perceptual: float = 0.1
    loss_ssim: float = 0.2
    vgg_weights: str | None = None
    interpolation_steps: int = 0
    extrapolation_prob: float = 0.8
    num_inputs: int = 0
    checkpoint_every: int = 500
    val_every: int = 500
    log_every: int = 10
    val_scenes: int = 32
    seed: int = 0
    threads: int = 0
    precision: str = "auto"
    device: str = "auto"
    max_hours: float = 0.0
    keep_every_checkpoint: bool = False
    workers: int = 0
    global_batch_size: int = 0
    init_from: str | None = None
    re10k_val_fraction: float = 0.0
    best_from_step: int = 0
    preset: str | None = None

    def __post_init__(self):
        set_ = object.__setattr__
        bad = _check_types(self)
        if bad:
            raise BadOptionError("invalid training configuration: " + "; ".join(bad))
        set_(self, "betas", tuple(float(b) for b in self.betas))
        bad = []
        if self.width < 16 or self.height < 16:
            bad.append(f"resolution must be at least 16x16, got {self.width}x{self.height}")
        if self.batch_size < 1:
            bad.append(f"batch_size must be >= 1, got {self.batch_size}")
        if self.iterations < 0:
            bad.append(f"iterations must be >= 0, got {self.iterations}")
        if self.lr <= 0:
            bad.append(f"lr must be > 0, got {self.lr}")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            bad.append(f"betas must be two numbers in [0, 1), got {self.betas}")
        if not self.synthetic and not self.re10k_root:
            bad.append("no training data: enable synthetic data or give a RealEstate10k root")
        if not (0.0 <= self.synthetic_fraction <= 1.0):
            bad.append(f"synthetic_fraction must be in [0, 1], got {self.synthetic_fraction}")
        if self.precision not in ("auto", "fp32", "bf16", "fp16"):
            bad.append(f"precision must be auto, fp32, bf16 or fp16, got {self.precision!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            bad.append(f"device must be auto, cpu or cuda, got {self.device!r}")
        if min(self.checkpoint_every, self.val_every, self.log_every) < 1:
            bad.append("checkpoint_every, val_every and log_every must be >= 1")
        if self.workers < 0:
            bad.append(f"workers must be >= 0, got {self.workers}")
        if self.global_batch_size < 0:
            bad.append(f"global_batch_size must be >= 0, got {self.global_batch_size}")
        if not (0.0 <= self.re10k_val_fraction < 1.0):
            bad.append(f"re10k_val_fraction must be in [0, 1), got {self.re10k_val_fraction}")
        if self.num_inputs not in (0, 2, 3):
            bad.append(f"num_inputs must be 0 (the variant's), 2 or 3, got {self.num_inputs}")
        if bad:
            raise BadOptionError("invalid training configuration: " + "; ".join(bad))

    @staticmethod
    def from_dict(data: dict[str, Any], source: str = "the configuration") -> "TrainConfig":
        names = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise BadOptionError(
                f"unknown keys {unknown} in {source}; known keys: {', '.join(sorted(names))}"
            )
        return TrainConfig(**data)

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))


_INT_LIMIT = 10**9


def _check_types(config) -> list[str]:
    """Each field's value of the declared type (whole numbers for int, finite numbers for float); ints
    given as integral floats (1e5) are converted in place. Returns the problems found."""
    bad = []
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        kind = str(f.type)
        if kind == "bool":
            if not isinstance(v, bool):
                bad.append(f"{f.name} must be true or false, got {shorten(v, 40)}")
        elif kind == "int":
            ok = isinstance(v, int) and not isinstance(v, bool) or (
                isinstance(v, float) and math.isfinite(v) and v.is_integer())
            if not ok or abs(v) > _INT_LIMIT:
                bad.append(f"{f.name} must be a whole number up to {_INT_LIMIT:g}, got {shorten(v, 40)}")
            else:
                object.__setattr__(config, f.name, int(v))
        elif kind == "float":
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok:
                bad.append(f"{f.name} must be a finite number, got {shorten(v, 40)}")
            else:
                object.__setattr__(config, f.name, float(v))
        elif kind.startswith("tuple[float"):
            ok = isinstance(v, (list, tuple)) and all(
                isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b) for b in v)
            if not ok:
                bad.append(f"{f.name} must be a list of finite numbers, got {shorten(v, 40)}")
        elif kind.startswith("str"):
            if not (isinstance(v, str) or (v is None and "None" in kind)):
                bad.append(f"{f.name} must be a string, got {shorten(v, 40)}")
    return bad


def load_config_file(path: Path) -> dict[str, Any]:
    """Read a YAML training configuration into a dict (validated by `TrainConfig.from_dict`)."""
    path = Path(path)
    if not path.is_file():
        raise BadOptionError(f"training configuration {path} does not exist")
    from fadiv_cli.textio import parse_yaml, read_text

    text = read_text(path, "training configuration", BadOptionError, expect="a YAML file")
    data = parse_yaml(text, path, "training configuration", BadOptionError) or {}
    if not isinstance(data, dict):
        raise BadOptionError(f"training configuration {path} must be a mapping of keys to values")
    data.pop("defaults_not_from_paper", None)  # what --print-config adds for the reader (presets.open_settings)
    return data


def resolve_settings(out_dir: Path, *, preset: str | None = None, config_file: Path | None = None,
                     resume: str | Path | None = None, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The TrainConfig fields of a run, in layers: the preset's settings; `config_file` if given,
    else, when resuming, the run's own config.yaml or the settings stored in the checkpoint;
    `overrides` (explicit options) on top. Unvalidated (see `TrainConfig.from_dict`)."""
    out_dir = Path(out_dir)
    data: dict[str, Any] = {}
    if preset:
        from fadiv_cli.presets import load_preset

        data.update(load_preset(preset).settings, preset=preset)
    if resume not in (None, "auto") and not Path(resume).is_file():
        raise BadOptionError(f"--resume {resume}: no such checkpoint file")
    if config_file:
        data.update(load_config_file(Path(config_file)))
    elif resume is not None and (out_dir / "config.yaml").is_file():
        data.update(load_config_file(out_dir / "config.yaml"))  # continue with the run's own settings
    elif resume not in (None, "auto"):
        data.update(load_state(Path(resume))["extra"].get("train_config") or {})  # the settings it was trained with
    data.update(overrides or {})
    return data


def per_process_batch(config: TrainConfig, world_size: int) -> TrainConfig:
    """`config` with batch_size = global_batch_size / world_size when a global batch is set."""
    if not config.global_batch_size:
        return config
    if config.global_batch_size % world_size:
        raise BadOptionError(f"a batch of {config.global_batch_size} in total cannot be split over {world_size} "
                             "processes: give a --global-batch-size divisible by the number of processes")
    return dataclasses.replace(config, batch_size=config.global_batch_size // world_size)


_NEEDS = {
    "re10k_root": "trains on RealEstate10k only (no synthetic scenes): give --re10k ROOT (the folder of the "
                  "camera .txt files)",
    "vgg_weights": "trains with the L1 + VGG-19 perceptual loss: give --vgg-weights FILE (a torchvision vgg19 "
                   "state dict), or --allow-ssim-loss to train with L1 + SSIM instead",
    "init_from": "starts from an interpolation network: give --init-from CKPT (e.g. a paper-interp run's "
                 "checkpoints/best.safetensors)",
}


def preset_problems(data: dict[str, Any], allow_ssim_loss: bool = False, resuming: bool = False) -> list[str]:
    """What the resolved settings `data` still lack for their preset (one message each; [] when ready).

    A resumed run was checked when it started: nothing is asked again.
    """
    preset = data.get("preset")
    if not preset or resuming:
        return []
    from fadiv_cli.presets import load_preset

    out = []
    for key in load_preset(preset).requires:
        if data.get(key) or (key == "vgg_weights" and allow_ssim_loss):
            continue
        out.append(f"preset {preset} {_NEEDS[key]}")
    return out


def resolved_config(out_dir: Path, *, preset: str | None = None, config_file: Path | None = None,
                    resume: str | Path | None = None, overrides: dict[str, Any] | None = None,
                    world_size: int = 1) -> tuple[dict[str, Any], list[str]]:
    """(the resolved settings as a dict, what they still lack) for `fadiv train --print-config`.

    Every value is validated as for training; a missing RealEstate10k root that the preset
    requires is reported in the list rather than raised. Nothing is written.
    """
    data = resolve_settings(out_dir, preset=preset, config_file=config_file, resume=resume, overrides=overrides)
    problems = preset_problems(data, resuming=resume is not None)
    check = dict(data)
    if not check.get("re10k_root") and any("--re10k" in p for p in problems):
        check["re10k_root"] = "-"  # checked by the list above, not by TrainConfig
    config = per_process_batch(TrainConfig.from_dict(check, _source(config_file)), world_size)
    out = config.to_dict()
    out["re10k_root"] = data.get("re10k_root")
    return out, problems


def _source(config_file) -> str:
    return f"training configuration {config_file}" if config_file else "the options"


def prepare_run(out_dir: Path, *, config_file: Path | None = None, resume: str | Path | None = None,
                overrides: dict[str, Any] | None = None, preset: str | None = None,
                allow_ssim_loss: bool = False, world_size: int = 1) -> tuple[TrainConfig, Path | None]:
    """The configuration of a run in `out_dir` and the checkpoint it resumes from (`fadiv train`).

    Settings: see `resolve_settings` (preset, then `config_file` or the resumed run's, then
    `overrides`); a preset's requirements (`preset_problems`) must be met; a global batch is
    split over `world_size` processes.

    Args:
        resume: None (a new run), "auto" (out_dir/checkpoints/last.safetensors if there is one) or a
            checkpoint file.
        allow_ssim_loss: let a preset that asks for VGG-19 weights train with L1 + SSIM without them.
    Raises:
        BadOptionError for a missing --resume, --init-from or VGG weights file, what a preset lacks,
        or bad settings; OutputError when out_dir holds a run and no resume was asked, or cannot be
        created.
    """
    out_dir = Path(out_dir)
    data = resolve_settings(out_dir, preset=preset, config_file=config_file, resume=resume, overrides=overrides)
    problems = preset_problems(data, allow_ssim_loss=allow_ssim_loss, resuming=resume is not None)
    if problems:
        raise BadOptionError("; ".join(problems))
    config = per_process_batch(TrainConfig.from_dict(data, _source(config_file)), world_size)
    last = out_dir / "checkpoints" / "last.safetensors"
    if resume == "auto":
        resume_path = last if last.is_file() else None
    elif resume is not None:
        resume_path = Path(resume)
    elif last.is_file():
        raise OutputError(f"{out_dir} already holds a training run ({last}): pass --resume auto to continue it, "
                          "or another --out")
    else:
        resume_path = None
    if config.vgg_weights and not Path(config.vgg_weights).is_file():
        raise BadOptionError(f"--vgg-weights {config.vgg_weights}: no such file")
    if config.init_from and resume_path is None and not Path(config.init_from).is_file():
        raise BadOptionError(f"--init-from {config.init_from}: no such checkpoint file")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the run folder {out_dir}: {e.strerror}") from None
    return config, resume_path


# ----------------------------------------------------------------------------------------- batches


@dataclass
class Batch:
    """A training batch: PSV in, target out.

    Attributes:
        volume: (B, V, D, 3, H, W); valid: (B, V, D, 1, H, W); target: (B, 3, H, W).
    """

    volume: torch.Tensor
    valid: torch.Tensor
    target: torch.Tensor

    def to(self, device) -> "Batch":
        return Batch(self.volume.to(device), self.valid.to(device), self.target.to(device))


def psv_batch(samples: list, num_planes: int, depth_range: tuple[float, float] | None) -> Batch:
    """Plane sweep every sample (images, sources, target camera, its depth range) and stack.

    Each sample has `.images (V, 3, H, W)`, `.sources`, `.target`, `.target_image (3, H, W)`,
    `.depth_range`; the model's fixed `depth_range` overrides the sample's when given
    (`fadiv_cli.render.dataset_plan`, as for a scene in a dataset's units rendered or evaluated).
    """
    from fadiv_cli.psv import plane_sweep
    from fadiv_cli.render import dataset_plan

    vols, valids, targets = [], [], []
    for s in samples:
        plan = dataset_plan(depth_range, s.depth_range, "training sample")
        psv = plane_sweep(s.images, s.sources, [s.target], plan.depths(num_planes))
        vols.append(psv.volume)
        valids.append(psv.valid)
        targets.append(s.target_image)
    return Batch(torch.cat(vols), torch.cat(valids), torch.stack(targets))  # (B, V, D, 3, H, W), ...


class SampleSource:
    """Draws training samples: synthetic (rank-seeded, deterministic) and/or RealEstate10k."""

    def __init__(self, config: TrainConfig, num_views: int, rank: int = 0, world_size: int = 1):
        from fadiv_cli.synthetic import SynthConfig

        self.config = config
        self.rank, self.world_size = rank, world_size
        self.num_views = num_views
        self.synth = SynthConfig(width=config.width, height=config.height, num_inputs=num_views,
                                 extrapolation_prob=config.extrapolation_prob)
        self.re10k = None
        if config.re10k_root:
            self.re10k = re10k_dataset(config, num_views, "train")

    def task_for(self, step: int) -> str | None:
        """"interpolation" during pre-training, else None (the configured mix)."""
        return "interpolation" if step < self.config.interpolation_steps else None

    def samples(self, step: int) -> list:
        """The batch of samples of `step` on this rank (deterministic from seed, step and rank)."""
        from fadiv_cli.synthetic import make_sample

        out = []
        cfg = self.config
        for i in range(cfg.batch_size):
            index = (step * self.world_size + self.rank) * cfg.batch_size + i
            seed = (cfg.seed * 1_000_003 + index) % (2**31 - 1)
            use_synth = cfg.synthetic and (
                self.re10k is None or (seed * 2654435761 % 2**32) / 2**32 < cfg.synthetic_fraction
            )
            task = self.task_for(step)
            if use_synth:
                out.append(make_sample(seed, self.synth, task=task))
            else:
                mode = task or ("extrapolation" if (seed * 40503 % 2**16) / 2**16 < cfg.extrapolation_prob
                                else "interpolation")
                out.append(self.re10k.sample(seed, mode=mode))
        return out


class StepBatches(torch.utils.data.IterableDataset):
    """The PSV batches of steps start..stop-1 in order; DataLoader worker k makes steps k, k + n, ...

    The DataLoader takes one item from each worker in turn, so the batches arrive in step order.
    """

    def __init__(self, source: SampleSource, start: int, stop: int, num_planes: int, depth_range):
        self.source, self.start, self.stop = source, start, stop
        self.num_planes, self.depth_range = num_planes, depth_range

    def __iter__(self):
        info = torch.utils.data.get_worker_info()
        k, n = (info.id, info.num_workers) if info is not None else (0, 1)
        if info is not None:
            torch.set_num_threads(1)
        for step in range(self.start + k, self.stop, n):
            yield psv_batch(self.source.samples(step), self.num_planes, self.depth_range)


def _cv2_pool_before_fork() -> None:
    """Stop cv2's own thread pool before a fork (the DataLoader workers): a child forked while
    the pool has threads hangs in its first `cv2.setNumThreads` (it waits for threads that were
    not forked), and every PSV warp sets it (`psv._sweep_cv2`). The count is changed twice (a
    count already 1 can still have live threads, left by a change made during a threaded call),
    and comes back after, per forking thread."""
    import sys

    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        _cv2_saved.__dict__.setdefault("counts", []).append(cv2.getNumThreads())
        cv2.setNumThreads(2)
        cv2.setNumThreads(1)


def _cv2_pool_after_fork() -> None:
    import sys

    cv2 = sys.modules.get("cv2")
    counts = _cv2_saved.__dict__.get("counts")
    if cv2 is not None and counts:
        cv2.setNumThreads(counts.pop())


_cv2_saved = threading.local()  # the counts saved by this thread's forks (the after-hooks run in the forking thread)
os.register_at_fork(before=_cv2_pool_before_fork, after_in_parent=_cv2_pool_after_fork,
                    after_in_child=_cv2_pool_after_fork)


VAL_SEED_OFFSET = 1_500_000_000


def re10k_dataset(config: TrainConfig, num_views: int, part: str):
    """The RealEstate10k training or held-out validation sequences of `config` (see `re10k_val_fraction`)."""
    from fadiv_cli.data import RealEstate10k

    return RealEstate10k(Path(config.re10k_root), width=config.width, height=config.height,
                         frames_root=Path(config.re10k_frames) if config.re10k_frames else None,
                         num_views=num_views, holdout=config.re10k_val_fraction, part=part)


def validation_samples(config: TrainConfig, num_views: int) -> list:
    """The validation samples: with a RealEstate10k hold-out (`re10k_val_fraction` > 0), `val_scenes`
    triplets of the held-out sequences in the training task mix (`extrapolation_prob`); else
    held-out synthetic scenes (seeds disjoint from training) in the 20/80 task mix."""
    from fadiv_cli.synthetic import SynthConfig, make_sample

    if config.re10k_root and config.re10k_val_fraction > 0:
        val = re10k_dataset(config, num_views, "val")
        out = []
        for i in range(config.val_scenes):
            seed = VAL_SEED_OFFSET + i
            mode = "extrapolation" if (seed * 40503 % 2**16) / 2**16 < config.extrapolation_prob else "interpolation"
            out.append(val.sample(seed, mode=mode))
        return out
    synth = SynthConfig(width=config.width, height=config.height, num_inputs=num_views, extrapolation_prob=0.8)
    return [make_sample(VAL_SEED_OFFSET + i, synth) for i in range(config.val_scenes)]


# ----------------------------------------------------------------------------------------- state


def save_state(path: Path, model, optimizer, step: int, config: TrainConfig, extra: dict | None = None) -> Path:
    """Write the training state (a `fadiv_cli.checkpoint` file: weights, config, optimizer, step)."""
    from fadiv_cli.checkpoint import save_checkpoint

    net = _unwrap(model)
    info = {"train_config": config.to_dict(), **(extra or {})}
    return save_checkpoint(Path(path), net, config.variant, config=net.config, step=step, optimizer=optimizer,
                           extra=info, save_rng=True)


def load_state(path: Path) -> dict:
    """Read a training state (a `fadiv_cli.checkpoint` file with optimizer state):
    dict(variant, model_config, step, model, optimizer, extra)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist: check --resume")
    from fadiv_cli.models.loading import load_checkpoint

    ck = load_checkpoint(path)
    if ck.optimizer_state is None:
        raise CheckpointError(f"checkpoint {path} has no optimizer state: it is an inference file, not a "
                              "training checkpoint; resume from the run's checkpoints/last.safetensors")
    return {"variant": ck.variant, "model_config": ck.config, "step": ck.step,
            "model": {k: v.float() if v.is_floating_point() else v for k, v in ck.state_dict.items()},
            "optimizer": ck.optimizer_state, "extra": dict(ck.meta.get("extra") or {})}


def _unwrap(model):
    return model.module if hasattr(model, "module") else model


# ----------------------------------------------------------------------------------------- loop


def check_batch_norm(model, batch_size: int, width: int, height: int, num_inputs: int = 0) -> None:
    """Refuse a batch of one sample whose network has a batch-normalised layer of a single pixel.

    Batch normalisation in training needs more than one value per channel; a batch of one at a
    size the network reduces to 1x1 (e.g. 16x16 for the FaDIV-Syn nets) has one, and torch would
    stop the first step with a traceback. Found by one forward of a blank batch at the size.
    Raises BadOptionError saying what to change.
    """
    from torch import nn

    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if batch_size > 1 or not norms:
        return
    pixels: list[int] = []
    hooks = [m.register_forward_pre_hook(lambda mod, inp: pixels.append(inp[0][0, 0].numel())) for m in norms]
    was_training = model.training
    V, D = num_inputs or model.num_views, model.num_planes
    try:
        model.eval()
        with torch.no_grad():
            p = next(model.parameters())
            model(torch.zeros(1, V, D, 3, height, width, device=p.device),
                  torch.ones(1, V, D, 1, height, width, device=p.device))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    if pixels and min(pixels) < 2:
        raise BadOptionError(f"training {model.name} at {width}x{height} with a batch of 1 (per process) leaves its "
                             "batch normalisation a single value per channel where the network is smallest (1x1): "
                             "give --batch-size 2 or more, or train at a larger --width/--height")


@dataclass(frozen=True)
class Processes:
    """Where this process stands in a run (torchrun sets RANK, WORLD_SIZE and LOCAL_RANK; the
    command line reads them): its rank, how many there are, and its GPU on the node."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0


def _device(config: TrainConfig, local_rank: int = 0) -> torch.device:
    if config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise BadOptionError("device cuda asked for, but no CUDA device is available")
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def _autocast(config: TrainConfig, device: torch.device):
    prec = config.precision
    if prec == "auto":
        prec = "fp16" if device.type == "cuda" else "bf16"
    if prec == "fp32":
        return torch.autocast(device.type, enabled=False), False
    dtype = torch.float16 if prec == "fp16" else torch.bfloat16
    if device.type == "cpu" and dtype == torch.float16:
        raise BadOptionError("fp16 autocast is for CUDA; use bf16 or fp32 on CPU")
    return torch.autocast(device.type, dtype=dtype), dtype == torch.float16


def write_plot(log_path: Path, out_path: Path) -> None:
    """Plot loss (left) and validation PSNR (right) from a JSONL log into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps, losses, vsteps, vpsnr = [], [], [], []
    for line in Path(log_path).read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if r.get("event") == "step":
            steps.append(r["step"])
            losses.append(r["loss"])
        elif r.get("event") == "val":
            vsteps.append(r["step"])
            vpsnr.append(r["val_psnr"])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    if steps:
        a.plot(steps, losses, lw=0.6, alpha=0.5, label="loss")
        k = max(1, len(losses) // 50)
        if len(losses) > k:
            sm = torch.tensor(losses).unfold(0, k, 1).mean(1).tolist()
            a.plot(steps[k - 1 :], sm, lw=1.5, label=f"mean of {k}")
        a.set_xlabel("step")
        a.set_ylabel("training loss")
        a.legend()
    if vsteps:
        b.plot(vsteps, vpsnr, "o-", ms=3)
    b.set_xlabel("step")
    b.set_ylabel("validation PSNR (dB), synthetic")
    fig.tight_layout()
    from fadiv_cli.atomic import atomic_write

    try:
        with atomic_write(out_path, what="plot") as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)


class Trainer:
    """One training run of `config.variant` into the run folder `out_dir`.

    `__init__` sets everything up (process group, model and optimizer, possibly restored from
    `resume`, loss, data, run folder); `run()` is the loop, built from `step` (one optimizer step),
    `validate` (PSNR on the held-out scenes, logged and plotted) and `checkpoint` (rank 0 writes).
    Progress goes to `on_event` (see the module docstring); nothing is printed.
    """

    def __init__(self, config: TrainConfig, out_dir: Path, resume: Path | None = None,
                 on_event: Callable[[dict], None] | None = None, processes: Processes | None = None):
        self.config = config
        self.processes = processes or Processes()
        self.out_dir = Path(out_dir)
        self.emit = on_event or (lambda e: None)
        self.log_path = self.out_dir / "log.jsonl"
        self.ckpt_dir = self.out_dir / "checkpoints"
        self._setup_process()
        self.config = config = per_process_batch(config, self.world_size)
        self._setup_model(resume)
        self._setup_loss()
        self._setup_data()
        self.start_step = self.step_count
        self.t_start = time.time()
        self._window = (self.t_start, 0)  # (time, samples) since the last reported step

    # ------------------------------------------------------------------------------------- setup

    def _setup_process(self) -> None:
        """Rank, world size and device; under torchrun, the process group (nccl on CUDA, else gloo)."""
        self.world_size = self.processes.world_size
        self.rank = self.processes.rank
        self.is_main = self.rank == 0
        self.device = _device(self.config, self.processes.local_rank)
        if self.config.threads > 0:
            torch.set_num_threads(self.config.threads)
        self.distributed = self.world_size > 1
        if self.distributed:
            import torch.distributed as dist

            if not dist.is_initialized():
                dist.init_process_group("nccl" if self.device.type == "cuda" else "gloo")
            if self.device.type == "cuda":
                torch.cuda.set_device(self.device)

    def _setup_model(self, resume: Path | None) -> None:
        """The model and Adam, fresh (seeded) or restored from the training state `resume`."""
        from fadiv_cli.models.registry import build_model, canonical_name, get_variant

        config = self.config
        spec = get_variant(config.variant)
        self.state = load_state(resume) if resume is not None else None
        if self.state is not None and canonical_name(self.state["variant"]) != canonical_name(config.variant):
            raise CheckpointError(
                f"checkpoint {resume} holds variant {self.state['variant']!r}, not {config.variant!r}: "
                "train the same variant or start a new run"
            )
        torch.manual_seed(config.seed)
        if self.state is not None:  # rebuilt from the stored configuration, whatever the registry says now
            model = build_model(self.state["model_config"], name=config.variant)
            model.load_state_dict(self.state["model"])
            self.model = model.to(self.device)
        elif config.init_from:
            self.model = self._initial_weights(Path(config.init_from)).to(self.device)
        else:
            self.model = spec.build().to(self.device)
        check_batch_norm(self.model, config.batch_size, config.width, config.height, config.num_inputs)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr, betas=config.betas)
        if self.state is not None:
            self.optimizer.load_state_dict(self.state["optimizer"])
        self.step_count = int(self.state["step"]) if self.state is not None else 0
        self.train_model = self.model
        if self.distributed:
            from torch.nn.parallel import DistributedDataParallel as DDP

            self.train_model = DDP(self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)

    def _initial_weights(self, path: Path):
        """The network of checkpoint `path` (weights only: a fresh run starts from them)."""
        from fadiv_cli.models.loading import build_from_checkpoint

        model = build_from_checkpoint(path, expect_variant=self.config.variant).train()
        if self.is_main:
            self.emit({"event": "note", "message": f"weights from {path} (its step {model.checkpoint_meta.get('step', '?')}); "
                       "optimizer and step start fresh"})
        return model

    def _setup_loss(self) -> None:
        """L1 + perceptual (with VGG-19 weights) or L1 + SSIM; autocast and the fp16 grad scaler."""
        from fadiv_cli.losses import LossWeights, ViewSynthesisLoss, load_vgg19

        config = self.config
        self.vgg = None
        if config.vgg_weights:
            self.vgg = load_vgg19(Path(config.vgg_weights)).to(self.device)
        elif self.is_main:
            self.emit({"event": "note", "message": "no VGG-19 weights given (--vgg-weights): training with L1 + "
                       "SSIM instead of L1 + perceptual loss"})
        self.loss_fn = ViewSynthesisLoss(LossWeights(config.loss_l1, config.loss_perceptual, config.loss_ssim),
                                         self.vgg)
        self.autocast, use_scaler = _autocast(config, self.device)
        self.scaler = torch.amp.GradScaler("cuda") if use_scaler else None

    def _setup_data(self) -> None:
        """Training samples, the held-out validation scenes (rank 0), the run folder and config.yaml."""
        config = self.config
        num_views = config.num_inputs or self.model.num_views
        self.source = SampleSource(config, num_views, rank=self.rank, world_size=self.world_size)
        self.val = validation_samples(config, num_views) if self.is_main and config.val_scenes > 0 else []
        if self.is_main:
            import yaml

            from fadiv_cli.atomic import atomic_write_text

            self.out_dir.mkdir(parents=True, exist_ok=True)
            atomic_write_text(self.out_dir / "config.yaml", yaml.safe_dump(config.to_dict(), sort_keys=False))
        extra = self.state["extra"] if self.state is not None else {}
        self.elapsed_before = float(extra.get("train_seconds", 0.0))
        self.samples_before = int(extra.get("samples_seen", 0))
        self.best_val = extra.get("best_val_psnr")  # best validation PSNR so far (best.safetensors)

    # ------------------------------------------------------------------------------------- parts

    def log(self, record: dict) -> None:
        """Append one record to log.jsonl (rank 0)."""
        if self.is_main:
            with open(self.log_path, "a") as f:
                f.write(json.dumps(record) + "\n")

    def extra(self) -> dict:
        """Totals over the whole run, resumed parts included: train_seconds, samples_seen."""
        return {"train_seconds": self.elapsed_before + time.time() - self.t_start,
                "samples_seen": self.samples_before
                + (self.step_count - self.start_step) * self.config.batch_size * self.world_size,
                "best_val_psnr": self.best_val}

    def checkpoint(self, tag: str | None = None) -> None:
        """Save checkpoints/last.safetensors (and <tag>.safetensors with keep_every_checkpoint); rank 0."""
        if not self.is_main:
            return
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        path = self.ckpt_dir / "last.safetensors"
        save_state(path, self.model, self.optimizer, self.step_count, self.config, self.extra())
        if tag and self.config.keep_every_checkpoint:
            save_state(self.ckpt_dir / f"{tag}.safetensors", self.model, self.optimizer, self.step_count,
                       self.config, self.extra())
        self.emit({"event": "checkpoint", "step": self.step_count, "path": str(path)})

    def validate(self) -> float | None:
        """Mean PSNR on the validation scenes (None without any), logged, reported and plotted."""
        from fadiv_cli.metrics import psnr

        if not self.val:
            return None
        model = self.model
        model.eval()
        vals = []
        with torch.no_grad(), self.autocast:
            for i in range(0, len(self.val), 4):
                b = psv_batch(self.val[i : i + 4], model.num_planes, model.depth_range).to(self.device)
                vals += psnr(model(b.volume, b.valid)["rgb"], b.target)
        model.train()
        v = sum(vals) / len(vals)
        self.log({"event": "val", "step": self.step_count, "val_psnr": v, "time": time.time()})
        self.emit({"event": "val", "step": self.step_count, "val_psnr": v})
        if self.step_count >= self.config.best_from_step and (self.best_val is None or v > self.best_val):
            self.best_val = v
            self.ckpt_dir.mkdir(parents=True, exist_ok=True)
            path = save_state(self.ckpt_dir / "best.safetensors", self.model, self.optimizer, self.step_count,
                              self.config, self.extra())
            self.log({"event": "best", "step": self.step_count, "val_psnr": v, "time": time.time()})
            self.emit({"event": "checkpoint", "step": self.step_count, "path": str(path)})
        try:
            write_plot(self.log_path, self.out_dir / "curve.png")
        except Exception as e:  # a plot must never stop a run
            self.emit({"event": "note", "message": f"could not write curve.png: {e}"})
        return v

    def step(self, batch: Batch) -> tuple[torch.Tensor, dict]:
        """One optimizer step on `batch`; returns (loss, its terms). FadivError if the loss diverged."""
        batch = batch.to(self.device)
        with self.autocast:
            out = self.train_model(batch.volume, batch.valid)
        loss, terms = self.loss_fn(out["rgb"], batch.target)
        self.optimizer.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(loss).backward()
            self.scaler.step(self.optimizer)
            self.scaler.update()
        else:
            loss.backward()
            self.optimizer.step()
        if not math.isfinite(loss.item()):
            raise FadivError(f"training diverged at step {self.step_count} (loss {float(loss)}): "
                             "lower the learning rate")
        self.step_count += 1
        return loss, terms

    def batches(self):
        """The PSV batches of the remaining steps, in step order (from `workers` processes if asked)."""
        config = self.config
        batches = StepBatches(self.source, self.step_count, config.iterations, self.model.num_planes,
                              self.model.depth_range)
        if config.workers > 0:
            batches = torch.utils.data.DataLoader(batches, batch_size=None, num_workers=config.workers,
                                                  prefetch_factor=2, persistent_workers=False)
        return batches

    def _report_step(self, loss: torch.Tensor, terms: dict) -> None:
        """Count the step's samples; every `log_every` steps (and at the last) log and report the loss
        and the samples per second since the previous report. Under DDP the loss and its terms are the
        mean over every process's part of the global batch (every rank reaches the same steps here)."""
        config = self.config
        t_window, n_window = self._window
        n_window += config.batch_size * self.world_size
        if self.step_count % config.log_every == 0 or self.step_count == config.iterations:
            value, terms = self._global_mean(loss, terms)
            dt = max(time.time() - t_window, 1e-9)
            rec = {"event": "step", "step": self.step_count, "loss": value, "terms": terms,
                   "samples_per_s": n_window / dt, "lr": config.lr, "time": time.time()}
            self.log(rec)
            self.emit(rec)
            t_window, n_window = time.time(), 0
        self._window = (t_window, n_window)

    def _global_mean(self, loss: torch.Tensor, terms: dict) -> tuple[float, dict]:
        """(loss, terms) averaged over the processes (as they are with one process)."""
        if not self.distributed:
            return loss.item(), terms
        import torch.distributed as dist

        keys = sorted(terms)
        t = torch.tensor([float(loss.detach())] + [float(terms[k]) for k in keys], dtype=torch.float64)
        if self.device.type == "cuda":  # nccl reduces GPU tensors only
            t = t.to(self.device)
        dist.all_reduce(t)  # SUM
        t = t.cpu() / self.world_size
        return float(t[0]), {k: float(v) for k, v in zip(keys, t[1:].tolist())}

    def _stop_reason(self) -> str | None:
        """Whether to stop before the next step: "time limit" (`max_hours`, by rank 0's clock),
        "terminated" / "interrupted" (a stop asked with `request_stop`), or None. Under DDP one
        decision for every rank (an all-reduce each step): the ranks stop after the same step, so none
        waits in a collective for a rank that has left, and rank 0 writes the checkpoint."""
        config = self.config
        late = config.max_hours > 0 and time.time() - self.t_start > config.max_hours * 3600
        asked = _STOP_CODES.get(_stop_request[0], 0)
        if not self.distributed:
            return _stop_request[0] if asked else ("time limit" if late else None)
        import torch.distributed as dist

        flags = torch.tensor([int(late and self.is_main), asked], dtype=torch.int64)
        if self.device.type == "cuda":
            flags = flags.to(self.device)
        dist.all_reduce(flags, op=dist.ReduceOp.MAX)
        late, asked = (int(v) for v in flags.cpu())
        if asked:
            return next(k for k, v in _STOP_CODES.items() if v == asked)
        return "time limit" if late else None

    # ------------------------------------------------------------------------------------- loop

    def run(self) -> dict:
        """Train to `config.iterations` (or the time limit); returns the "end" event.

        KeyboardInterrupt (Ctrl-C, or a signal the caller turns into one) saves a checkpoint and re-raises.
        """
        config = self.config
        self.emit({"event": "start", "step": self.step_count, "iterations": config.iterations,
                   "resumed": self.state is not None,
                   "loss_kind": "L1 + perceptual" if self.vgg is not None else "L1 + SSIM",
                   "world_size": self.world_size, "device": str(self.device),
                   "parameters": sum(p.numel() for p in self.model.parameters())})
        if self.is_main and self.state is None:
            self.validate()
        self.model.train()
        reason = "done"
        saved_at = self.step_count if self.state is not None else -1
        self._window = (time.time(), 0)
        try:
            for batch in self.batches():
                stop = self._stop_reason()
                if stop is not None:
                    reason = stop
                    break
                loss, terms = self.step(batch)
                step = self.step_count
                self._report_step(loss, terms)
                if step % config.val_every == 0:
                    self.validate()
                if step % config.checkpoint_every == 0:
                    self.checkpoint(f"step_{step}")
                    saved_at = step
        except KeyboardInterrupt:
            if saved_at != self.step_count:
                self.checkpoint()
            self.emit({"event": "end", "step": self.step_count, "reason": "interrupted"})
            raise
        if saved_at != self.step_count:
            self.checkpoint()
        if self.step_count % config.val_every != 0 and reason not in _STOP_CODES:
            self.validate()
        end = {"event": "end", "step": self.step_count, "reason": reason}
        self.emit(end)
        if self.distributed:
            import torch.distributed as dist

            dist.barrier()
            dist.destroy_process_group()
        if reason in _STOP_CODES:  # a stop asked by a signal ends like Ctrl-C, the checkpoint written
            raise Terminated() if reason == "terminated" else KeyboardInterrupt()
        return end


_STOP_CODES = {"interrupted": 1, "terminated": 2}
_stop_request: list[str | None] = [None]


def request_stop(reason: str = "terminated") -> None:
    """Ask a running `Trainer` to stop before its next step ("terminated" or "interrupted"), with a
    checkpoint; `run()` then raises `Terminated` or KeyboardInterrupt. Safe in a signal handler:
    under DDP a signal must not raise mid-step (the ranks would leave their collectives at different
    points and wait for each other for ever); the ranks agree on the stop at the next step instead."""
    if reason not in _STOP_CODES:
        raise ValueError(f"unknown stop reason {reason!r}")
    if _STOP_CODES[reason] > _STOP_CODES.get(_stop_request[0], 0):
        _stop_request[0] = reason


def lock_run(out_dir: Path, resume: Path | None):
    """Lock the run folder for this process (`fadiv_cli.jobstate.acquire_lock`, `.<name>.lock` beside
    it, keyed on its real path), then check again that a new run does not start over a finished one
    (another run may have ended between `prepare_run`'s check and the lock). Returns the lock."""
    from fadiv_cli.jobstate import acquire_lock

    lock = acquire_lock(out_dir, what="fadiv train run", option="--out")
    last = Path(out_dir) / "checkpoints" / "last.safetensors"
    if resume is None and last.is_file():
        lock.release()
        raise OutputError(f"{out_dir} already holds a training run ({last}): pass --resume auto to continue it, "
                          "or another --out")
    return lock


def train(config: TrainConfig, out_dir: Path, resume: Path | None = None,
          on_event: Callable[[dict], None] | None = None, processes: Processes | None = None) -> dict:
    """Train `config.variant` into the run folder `out_dir` (see `Trainer`), as process
    `processes` of a run (default: the only one); returns the "end" event.

    The run folder is locked by rank 0 (`lock_run`) for as long as it trains: a second run into it
    is refused."""
    processes = processes or Processes()
    lock = lock_run(out_dir, resume) if processes.rank == 0 else None
    try:
        return Trainer(config, out_dir, resume=resume, on_event=on_event, processes=processes).run()
    finally:
        _stop_request[0] = None  # answered (or the run failed): the next run in this process starts clean
        if lock is not None:
            lock.release()
