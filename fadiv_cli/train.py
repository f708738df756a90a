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
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch

from fadiv_cli.errors import BadOptionError, CheckpointError, FadivError

CHECKPOINT_FORMAT = "fadiv-train-state-1"  # torch files of early runs; new runs use fadiv_cli.checkpoint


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
    """

    variant: str = "fadiv-default"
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

    def __post_init__(self):
        set_ = object.__setattr__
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


def load_config_file(path: Path) -> dict[str, Any]:
    """Read a YAML training configuration into a dict (validated by `TrainConfig.from_dict`)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise BadOptionError(f"training configuration {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise BadOptionError(f"training configuration {path} is not valid YAML: {e}") from None
    if not isinstance(data, dict):
        raise BadOptionError(f"training configuration {path} must be a mapping of keys to values")
    return data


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
    `.depth_range`; the model's fixed `depth_range` overrides the sample's when given.
    """
    from fadiv_cli.psv import plane_depths, plane_sweep

    vols, valids, targets = [], [], []
    for s in samples:
        near, far = depth_range if depth_range is not None else s.depth_range
        psv = plane_sweep(s.images, s.sources, [s.target], plane_depths(float(near), float(far), num_planes))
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
            from fadiv_cli.data import RealEstate10k

            self.re10k = RealEstate10k(Path(config.re10k_root), width=config.width, height=config.height,
                                       frames_root=Path(config.re10k_frames) if config.re10k_frames else None,
                                       num_views=num_views)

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


VAL_SEED_OFFSET = 1_500_000_000


def validation_samples(config: TrainConfig, num_views: int) -> list:
    """Held-out synthetic scenes (seeds disjoint from training), in the 20/80 task mix."""
    from fadiv_cli.synthetic import SynthConfig, make_sample

    synth = SynthConfig(width=config.width, height=config.height, num_inputs=num_views, extrapolation_prob=0.8)
    return [make_sample(VAL_SEED_OFFSET + i, synth) for i in range(config.val_scenes)]


def psnr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """PSNR (B,) of images (B, 3, H, W) in [0, 1]."""
    mse = ((pred.float() - target.float()) ** 2).flatten(1).mean(1).clamp(min=1e-10)
    return -10.0 * torch.log10(mse)


# ----------------------------------------------------------------------------------------- state


def save_state(path: Path, model, optimizer, step: int, config: TrainConfig, extra: dict | None = None) -> Path:
    """Write the training state (a `fadiv_cli.checkpoint` file: weights, config, optimizer, step)."""
    from fadiv_cli.checkpoint import save_checkpoint

    net = _unwrap(model)
    info = {"train_config": config.to_dict(), **(extra or {})}
    return save_checkpoint(Path(path), net, config.variant, config=net.config, step=step, optimizer=optimizer,
                           extra=info, save_rng=True)


def load_state(path: Path) -> dict:
    """Read a training state: dict(variant, model_config, step, model, optimizer, extra).

    Reads `fadiv_cli.checkpoint` files and the torch files of format `fadiv-train-state-1`.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist: check --resume")
    if path.suffix == ".pt":
        try:
            state = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as e:
            raise CheckpointError(f"checkpoint {path} cannot be read ({e}): it may be truncated") from None
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"checkpoint {path} is not a fadiv training state ({CHECKPOINT_FORMAT})")
        from fadiv_cli.models.registry import config_from_dict

        state = dict(state)
        state["model_config"] = config_from_dict(state["model_config"])
        state["extra"] = {"train_config": state.get("train_config"), **(state.get("extra") or {})}
        return state
    from fadiv_cli.checkpoint import load_checkpoint

    ck = load_checkpoint(path)
    if ck.optimizer_state is None:
        raise CheckpointError(f"checkpoint {path} has no optimizer state: it is an inference file, not a "
                              "training checkpoint; resume from the run's checkpoints/last.safetensors")
    return {"variant": ck.variant, "model_config": ck.config, "step": ck.step,
            "model": {k: v.float() if v.is_floating_point() else v for k, v in ck.state_dict.items()},
            "optimizer": ck.optimizer_state, "extra": dict(ck.meta.get("extra") or {})}


def export_weights(state_path: Path, out_path: Path, extra: dict | None = None) -> Path:
    """Write the inference weights (fp16, no optimizer) of a training checkpoint for bundling."""
    from fadiv_cli.checkpoint import save_checkpoint
    from fadiv_cli.models.registry import build_model

    state = load_state(state_path)
    model = build_model(state["model_config"], name=state["variant"])
    model.load_state_dict(state["model"])
    info = {k: v for k, v in state["extra"].items() if k in ("train_seconds", "samples_seen", "train_config")}
    info.update(extra or {})
    return save_checkpoint(Path(out_path), model, state["variant"], config=state["model_config"],
                           step=state["step"], extra=info, weights_dtype=torch.float16)


def _unwrap(model):
    return model.module if hasattr(model, "module") else model


# ----------------------------------------------------------------------------------------- loop


def _device(config: TrainConfig) -> torch.device:
    if config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise BadOptionError("device cuda asked for, but no CUDA device is available")
        local = int(os.environ.get("LOCAL_RANK", "0"))
        return torch.device("cuda", local)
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
    tmp = out_path.with_name(out_path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, out_path)


def train(config: TrainConfig, out_dir: Path, resume: Path | None = None,
          on_event: Callable[[dict], None] | None = None) -> dict:
    """Train `config.variant`; writes the run folder `out_dir`. Returns the last "end" event.

    KeyboardInterrupt (Ctrl-C, or a signal the caller turns into one) saves a checkpoint and re-raises.
    """
    from fadiv_cli.losses import LossWeights, ViewSynthesisLoss, load_vgg19
    from fadiv_cli.models.registry import get_variant

    emit = on_event or (lambda e: None)
    out_dir = Path(out_dir)
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    device = _device(config)
    if config.threads > 0:
        torch.set_num_threads(config.threads)
    distributed = world_size > 1
    if distributed:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
        if device.type == "cuda":
            torch.cuda.set_device(device)
    is_main = rank == 0

    spec = get_variant(config.variant)
    state = load_state(resume) if resume is not None else None
    if state is not None and state["variant"] != config.variant:
        raise CheckpointError(
            f"checkpoint {resume} holds variant {state['variant']!r}, not {config.variant!r}: "
            "train the same variant or start a new run"
        )
    torch.manual_seed(config.seed)
    if state is not None:  # rebuilt from the stored configuration, whatever the registry says now
        from fadiv_cli.models.registry import build_model

        model = build_model(state["model_config"], name=config.variant)
        model.load_state_dict(state["model"])
        model = model.to(device)
    else:
        model = spec.build().to(device)
    num_views = config.num_inputs or model.num_views
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, betas=config.betas)
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])
    step = int(state["step"]) if state is not None else 0
    train_model = model
    if distributed:
        from torch.nn.parallel import DistributedDataParallel as DDP

        train_model = DDP(model, device_ids=[device.index] if device.type == "cuda" else None)

    vgg = None
    if config.vgg_weights:
        vgg = load_vgg19(Path(config.vgg_weights)).to(device)
    elif is_main:
        emit({"event": "note", "message": "no VGG-19 weights given (--vgg-weights): training with L1 + SSIM "
              "instead of L1 + perceptual loss"})
    loss_fn = ViewSynthesisLoss(LossWeights(config.loss_l1, config.loss_perceptual, config.loss_ssim), vgg)
    autocast, use_scaler = _autocast(config, device)
    scaler = torch.amp.GradScaler("cuda") if use_scaler else None

    source = SampleSource(config, num_views, rank=rank, world_size=world_size)
    val = validation_samples(config, num_views) if is_main and config.val_scenes > 0 else []
    log_path = out_dir / "log.jsonl"
    ckpt_dir = out_dir / "checkpoints"
    if is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
        import yaml

        (out_dir / "config.yaml").write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
    elapsed_before = float(state["extra"].get("train_seconds", 0.0)) if state is not None else 0.0
    samples_before = int(state["extra"].get("samples_seen", 0)) if state is not None else 0

    def log(record: dict) -> None:
        if is_main:
            with open(log_path, "a") as f:
                f.write(json.dumps(record) + "\n")

    t_start = time.time()

    def extra() -> dict:
        return {"train_seconds": elapsed_before + time.time() - t_start,
                "samples_seen": samples_before + (step - start_step) * config.batch_size * world_size}

    def checkpoint(tag: str | None = None) -> None:
        if not is_main:
            return
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        path = ckpt_dir / "last.safetensors"
        save_state(path, model, optimizer, step, config, extra())
        if tag and config.keep_every_checkpoint:
            save_state(ckpt_dir / f"{tag}.safetensors", model, optimizer, step, config, extra())
        emit({"event": "checkpoint", "step": step, "path": str(path)})

    def validate() -> float | None:
        if not val:
            return None
        model.eval()
        vals = []
        with torch.no_grad(), autocast:
            for i in range(0, len(val), 4):
                b = psv_batch(val[i : i + 4], model.num_planes, model.depth_range).to(device)
                vals.append(psnr(model(b.volume, b.valid)["rgb"], b.target))
        model.train()
        v = float(torch.cat(vals).mean())
        log({"event": "val", "step": step, "val_psnr": v, "time": time.time()})
        emit({"event": "val", "step": step, "val_psnr": v})
        try:
            write_plot(log_path, out_dir / "curve.png")
        except Exception as e:  # a plot must never stop a run
            emit({"event": "note", "message": f"could not write curve.png: {e}"})
        return v

    start_step = step
    emit({"event": "start", "step": step, "iterations": config.iterations, "resumed": state is not None,
          "loss_kind": "L1 + perceptual" if vgg is not None else "L1 + SSIM", "world_size": world_size,
          "device": str(device), "parameters": sum(p.numel() for p in model.parameters())})
    if is_main and state is None:
        validate()
    model.train()
    reason = "done"
    saved_at = step if state is not None else -1
    t_window, n_window = time.time(), 0
    try:
        batches = StepBatches(source, step, config.iterations, model.num_planes, model.depth_range)
        if config.workers > 0:
            batches = torch.utils.data.DataLoader(batches, batch_size=None, num_workers=config.workers,
                                                  prefetch_factor=2, persistent_workers=False)
        for batch in batches:
            if config.max_hours > 0 and time.time() - t_start > config.max_hours * 3600:
                reason = "time limit"
                break
            batch = batch.to(device)
            with autocast:
                out = train_model(batch.volume, batch.valid)
            loss, terms = loss_fn(out["rgb"], batch.target)
            optimizer.zero_grad(set_to_none=True)
            if scaler is not None:
                scaler.scale(loss).backward()
                scaler.step(optimizer)
                scaler.update()
            else:
                loss.backward()
                optimizer.step()
            if not math.isfinite(loss.item()):
                raise FadivError(f"training diverged at step {step} (loss {float(loss)}): lower the learning rate")
            step += 1
            n_window += config.batch_size * world_size
            if step % config.log_every == 0 or step == config.iterations:
                dt = max(time.time() - t_window, 1e-9)
                rec = {"event": "step", "step": step, "loss": loss.item(), "terms": terms,
                       "samples_per_s": n_window / dt, "lr": config.lr, "time": time.time()}
                log(rec)
                emit(rec)
                t_window, n_window = time.time(), 0
            if step % config.val_every == 0:
                validate()
            if step % config.checkpoint_every == 0:
                checkpoint(f"step_{step}")
                saved_at = step
    except KeyboardInterrupt:
        if saved_at != step:
            checkpoint()
        emit({"event": "end", "step": step, "reason": "interrupted"})
        raise
    if saved_at != step:
        checkpoint()
    if step % config.val_every != 0:
        validate()
    end = {"event": "end", "step": step, "reason": reason}
    emit(end)
    if distributed:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()
    return end
