"""Self-describing checkpoints: one safetensors file holds the weights and everything needed to
rebuild the network.

File layout (format "fadiv-checkpoint", version 1):
- tensors `model/<state-dict key>`: the model's state dict (floating tensors optionally stored in
  float16 or bfloat16, `weights_dtype` below; they are converted back when loaded into a model).
- tensors `optimizer/<param id>/<state key>`: tensor entries of the optimizer state, if saved.
- tensor `rng/torch`: torch's CPU random generator state, if saved.
- metadata key "fadiv": a JSON object with
  `format`, `format_version`, `variant`, `architecture`, `config` (the full config dict),
  `num_planes`, `num_views`, `depth_range`, `soft_masks`, `step`, `weights_dtype`,
  `optimizer` (null, or {"class", "param_groups", "scalars": {param id: {key: number}}}),
  `created` (UTC, ISO 8601), `fadiv_version`, `torch_version`, `extra` (caller's JSON object),
  and `content_sha256`, a digest of every tensor (name, dtype, shape, bytes) so that a damaged file
  is detected even where the safetensors header still parses.

Split files (written only when `save_checkpoint(max_file_bytes=...)` has to; a reader without
split support reports such a main file as damaged, since its checksum covers the parts):
the tensors are spread over the main file and part files `<stem>.part1<suffix>`, ... beside it,
each under the limit; the main file's header lists them (`parts`) and its `content_sha256` covers
every tensor, so loading the main file loads and checks them all.

Training state therefore lives in the same file as the weights; a bundled inference checkpoint
simply has no optimizer entries. Files are written to a temporary name in the same folder and
renamed into place, so a crash never leaves a half-written checkpoint under the final name.

This module is file I/O only: it knows no model. The stored config comes back as the JSON dict
unless the caller passes `parse_config`; the models build themselves from a checkpoint
(`fadiv_cli.models.loading.load_checkpoint` / `build_from_checkpoint`).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import os
import pickle
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch

from fadiv_cli.errors import CheckpointError, FadivError

FORMAT = "fadiv-checkpoint"
FORMAT_VERSION = 1
META_KEY = "fadiv"

_MODEL = "model/"
_OPTIM = "optimizer/"
_RNG = "rng/torch"


@dataclass
class Checkpoint:
    """A loaded checkpoint.

    Attributes:
        variant: variant name the weights belong to (as stored: possibly a former name).
        config: the stored config: its JSON dict, or what `parse_config` made of it.
        step: training step at which it was saved.
        state_dict: model weights as stored (dtype `meta["weights_dtype"]`).
        optimizer_state: an `optimizer.state_dict()`-shaped dict, or None.
        meta: the whole JSON header.
        rng_state: torch CPU generator state (uint8 tensor), or None.
    """

    variant: str
    config: Any
    step: int
    state_dict: dict[str, torch.Tensor]
    optimizer_state: dict[str, Any] | None
    meta: dict[str, Any]
    rng_state: torch.Tensor | None = field(default=None)


def read_state_dict_file(path: str | os.PathLike) -> Any:
    """The raw contents of a weights file: safetensors by suffix, else a torch file read with
    weights_only=True. Raises whatever the reader raises; callers turn that into their own error."""
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    return torch.load(path, map_location="cpu", weights_only=True)


def read_weights(path: str | os.PathLike, error: type[Exception], missing: str,
                 unreadable: Callable[[Exception], str]) -> Any:
    """`read_state_dict_file` for a user's weights file, every failure as `error`.

    `missing` is the message when the file does not exist; `unreadable(cause)` the message when
    the reader fails, given a one-line cause (torch's multi-page unpickler text is cut to what
    it means for a user).
    """
    path = Path(path)
    if not path.is_file():
        raise error(missing)
    try:
        return read_state_dict_file(path)
    except Exception as e:
        raise error(unreadable(_short_cause(e))) from None


def _short_cause(e: Exception) -> str:
    text = str(e)
    if "Weights only load failed" in text or isinstance(e, pickle.UnpicklingError):
        return "not a PyTorch weights file, or one holding objects other than tensors"
    first = text.strip().splitlines()[0] if text.strip() else type(e).__name__
    return first if len(first) <= 200 else first[:197] + "..."


def config_to_dict(config: Any) -> dict[str, Any]:
    """JSON-ready dict of a config dataclass (its `to_dict()` when it has one)."""
    if hasattr(config, "to_dict"):
        return config.to_dict()
    return json.loads(json.dumps(dataclasses.asdict(config)))


def _digest(tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())  # raw bytes (numel * itemsize,)
    return h.hexdigest()


def _jsonable(value: Any, what: str) -> Any:
    try:
        return json.loads(json.dumps(value))
    except (TypeError, ValueError) as e:
        raise TypeError(f"{what} must be JSON-serialisable: {e}") from None


def save_checkpoint(
    path: str | os.PathLike,
    model: torch.nn.Module,
    variant: str,
    config: Any,
    step: int = 0,
    optimizer: torch.optim.Optimizer | None = None,
    extra: dict[str, Any] | None = None,
    *,
    weights_dtype: torch.dtype | None = None,
    save_rng: bool = False,
    max_file_bytes: int | None = None,
) -> Path:
    """Write `model` (and optionally the optimizer and RNG state) to `path` atomically.

    Args:
        path: target file (conventionally `*.safetensors`); its folder must exist.
        model: the network; its `state_dict()` is stored.
        variant: variant name recorded in the file (checked by `build_from_checkpoint`).
        config: the model's config dataclass (stored as JSON; see `config_to_dict`).
        step: training step.
        optimizer: its `state_dict()` is stored when given.
        extra: any JSON-serialisable dict (training options, metrics, ...).
        weights_dtype: store floating-point weights in this dtype (e.g. torch.float16 for bundled
            weights); None keeps them as they are.
        save_rng: also store torch's CPU random generator state.
        max_file_bytes: split the tensors over part files beside `path` so that no file's tensor
            data exceeds this many bytes (see the module doc); None: one file.
    Returns:
        The path written (the main file; `checkpoint_files(path)` lists the parts too).
    """
    path = Path(path)
    tensors = _model_tensors(model, weights_dtype)
    optim_meta = _add_optimizer(tensors, optimizer) if optimizer is not None else None
    if save_rng:
        tensors[_RNG] = torch.get_rng_state().clone()
    meta = _header(variant, config_to_dict(config), step, weights_dtype, optim_meta, extra, tensors)
    groups = _split(tensors, max_file_bytes)
    if len(groups) > 1:
        meta["parts"] = [_part_name(path, i) for i in range(1, len(groups))]
        for i, group in enumerate(groups[1:], 1):  # parts first: the main file refers to them
            _write_file(path.parent / meta["parts"][i - 1], group,
                        {META_KEY + "-part": json.dumps({"of": path.name, "index": i})})
    _write_file(path, groups[0], {META_KEY: json.dumps(meta)})
    return path


def _model_tensors(model: torch.nn.Module, weights_dtype: torch.dtype | None) -> dict[str, torch.Tensor]:
    tensors: dict[str, torch.Tensor] = {}
    for k, v in model.state_dict().items():
        t = v.detach().cpu()
        if weights_dtype is not None and t.is_floating_point():
            t = t.to(weights_dtype)
        tensors[_MODEL + k] = t.contiguous().clone()
    return tensors


def _add_optimizer(tensors: dict[str, torch.Tensor], optimizer: torch.optim.Optimizer) -> dict[str, Any]:
    """Put the optimizer's tensor state into `tensors`; return the rest as the header's entry."""
    sd = optimizer.state_dict()
    scalars: dict[str, dict[str, Any]] = {}
    for pid, entries in sd["state"].items():
        for key, value in entries.items():
            if torch.is_tensor(value):
                tensors[f"{_OPTIM}{pid}/{key}"] = value.detach().cpu().contiguous().clone()
            else:
                scalars.setdefault(str(pid), {})[key] = value
    return {
        "class": type(optimizer).__name__,
        "param_groups": _jsonable(sd["param_groups"], "optimizer param_groups"),
        "scalars": _jsonable(scalars, "optimizer state"),
        "param_ids": [str(p) for p in sd["state"]],
    }


def _header(variant, config_dict, step, weights_dtype, optim_meta, extra, tensors) -> dict[str, Any]:
    """The JSON header (see the module doc)."""
    from fadiv_cli import __version__

    weights_dt = str(weights_dtype).removeprefix("torch.") if weights_dtype is not None else "as-trained"
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "variant": variant,
        "architecture": config_dict.get("architecture", "fadiv"),
        "config": config_dict,
        "num_planes": config_dict.get("num_planes"),
        "num_views": config_dict.get("num_views"),
        "depth_range": config_dict.get("depth_range"),
        "soft_masks": config_dict.get("soft_masks"),
        "step": int(step),
        "weights_dtype": weights_dt,
        "optimizer": optim_meta,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "fadiv_version": __version__,
        "torch_version": torch.__version__,
        "extra": _jsonable(extra or {}, "extra"),
        "content_sha256": _digest(tensors),
    }


def _part_name(path: Path, i: int) -> str:
    return f"{path.stem}.part{i}{path.suffix}"


def _split(tensors: dict[str, torch.Tensor], max_bytes: int | None) -> list[dict[str, torch.Tensor]]:
    """Tensors in key order, in groups of at most `max_bytes` of data (one group without a limit)."""
    if max_bytes is None:
        return [tensors]
    groups: list[dict[str, torch.Tensor]] = [{}]
    used = 0
    for k, t in tensors.items():
        n = t.numel() * t.element_size()
        if n > max_bytes:
            raise ValueError(f"tensor {k} has {n} bytes, more than max_file_bytes={max_bytes}")
        if used + n > max_bytes and groups[-1]:
            groups.append({})
            used = 0
        groups[-1][k] = t
        used += n
    return groups


def _write_file(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str]) -> None:
    """A safetensors file under a temporary name in the same folder, synced, then renamed."""
    from safetensors.torch import save_file

    from fadiv_cli.atomic import atomic_write

    with atomic_write(path, what="checkpoint") as tmp:
        save_file(tensors, str(tmp), metadata=metadata)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())


def checkpoint_files(path: str | os.PathLike) -> list[Path]:
    """The main file and its part files (see the module doc)."""
    from safetensors import safe_open

    path = Path(path)
    with safe_open(str(path), framework="pt") as f:
        meta = json.loads((f.metadata() or {}).get(META_KEY, "{}"))
    return [path] + [path.parent / p for p in meta.get("parts", [])]


def read_checkpoint(path: str | os.PathLike, parse_config: Callable[[dict], Any] | None = None) -> Checkpoint:
    """Read a checkpoint written by `save_checkpoint`.

    Args:
        parse_config: turns the stored config dict into the config object (a FadivError,
            ValueError or TypeError from it means the config is unusable); None keeps the dict.
    Raises:
        CheckpointError: missing file, not a fadiv checkpoint, corrupt or truncated file, a format
            version newer than this program, or a config that does not validate.
    """
    path = Path(path)
    meta, tensors = _read_verified(path)
    config = meta.get("config")
    if parse_config is not None:
        try:
            config = parse_config(config)
        except (FadivError, ValueError, TypeError) as e:
            raise CheckpointError(f"checkpoint {path} has an unusable config: {e}") from None
    bad = next((k[len(_MODEL):] for k, v in tensors.items() if k.startswith(_MODEL) and v.is_floating_point()
                and not bool(torch.isfinite(v).all())), None)
    if bad is not None:
        raise CheckpointError(f"checkpoint {path} holds NaN or inf weights ({bad}): it cannot render anything; it "
                              "may come from a training run that diverged: use an earlier checkpoint")
    return Checkpoint(
        variant=str(meta.get("variant")),
        config=config,
        step=int(meta.get("step", 0)),
        state_dict={k[len(_MODEL):]: v for k, v in tensors.items() if k.startswith(_MODEL)},
        optimizer_state=_optimizer_state(meta.get("optimizer"), tensors),
        meta=meta,
        rng_state=tensors.get(_RNG),
    )


def _read_verified(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """(JSON header, tensors) of a fadiv checkpoint file whose format and checksum are right."""
    from safetensors import safe_open

    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist: check the path")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} is not a file")
    corrupt = f"checkpoint {path} is corrupt or truncated"
    if _is_pickle(path):
        raise CheckpointError(
            f"checkpoint {path} is a PyTorch pickle (torch.save, .pt/.pth), not a safetensors file; fadiv never "
            "unpickles (a pickle can run code): where you trust the file, load it with torch.load(path, "
            "weights_only=True) into the model and save it with fadiv_cli.checkpoint.save_checkpoint")
    try:
        with safe_open(str(path), framework="pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:  # safetensors raises its own error types for damaged headers and data
        raise CheckpointError(f"{corrupt} ({type(e).__name__}: {e}); re-save or re-download it") from None
    if META_KEY not in header:
        raise CheckpointError(
            f"{path} is a safetensors file but not a fadiv checkpoint (no '{META_KEY}' metadata); "
            "save it with fadiv_cli.checkpoint.save_checkpoint"
        )
    try:
        meta = json.loads(header[META_KEY])
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{corrupt}: its metadata is not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a fadiv checkpoint (format {meta.get('format')!r})")
    version = meta.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {version!r}; this fadiv reads up to "
            f"{FORMAT_VERSION}: update fadiv"
        )
    tensors.update(_read_parts(path, meta))
    if meta.get("content_sha256") != _digest(tensors):
        raise CheckpointError(f"{corrupt}: its tensors do not match the stored checksum")
    return meta, tensors


def _is_pickle(path: Path) -> bool:
    """Whether the file starts like torch.save's output: a zip archive (torch >= 1.6) or a raw pickle
    (protocol 2 to 5), which a safetensors file never does (it starts with its header's length)."""
    try:
        with open(path, "rb") as f:
            head = f.read(9)
    except OSError:
        return False
    if len(head) == 9 and head[8:9] == b"{":  # a safetensors header (its JSON starts at byte 8)
        return False
    return head[:4] == b"PK\x03\x04" or (len(head) >= 3 and head[0] == 0x80 and 2 <= head[1] <= 5
                                          and head[2] in b"\x95\x7d\x63\x8a\x5d\x28\x8c")


def _read_parts(path: Path, meta: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The tensors of a split checkpoint's part files (none for a single file)."""
    from safetensors import safe_open

    tensors: dict[str, torch.Tensor] = {}
    for name in meta.get("parts", []) if isinstance(meta.get("parts"), list) else []:
        part = path.parent / str(name)
        if not part.is_file():
            raise CheckpointError(f"checkpoint {path} is split and its part {part.name} is missing: keep the "
                                  f"files {', '.join(meta['parts'])} beside it")
        try:
            with safe_open(str(part), framework="pt") as f:
                tensors.update({k: f.get_tensor(k) for k in f.keys()})
        except Exception as e:
            raise CheckpointError(f"checkpoint part {part} is corrupt or truncated ({type(e).__name__}: {e})") from None
    return tensors


def _optimizer_state(om: dict[str, Any] | None, tensors: dict[str, torch.Tensor]) -> dict[str, Any] | None:
    """An `optimizer.state_dict()`-shaped dict from the header's entry and the stored tensors."""
    if not om:
        return None
    st: dict[int, dict[str, Any]] = {int(p): {} for p in om.get("param_ids", [])}
    for k, v in tensors.items():
        if k.startswith(_OPTIM):
            pid, key = k[len(_OPTIM):].split("/", 1)
            st.setdefault(int(pid), {})[key] = v
    for pid, entries in om.get("scalars", {}).items():
        st.setdefault(int(pid), {}).update(entries)
    return {"state": st, "param_groups": om["param_groups"]}
