"""Settings whose best value depends on the device type, read from `device_defaults.json` beside
this module: `device_default(key, device)`.

gating_layout: how the inference form of the FaDIV-Syn gating (eqs. (3)-(5)) is laid out.
    "grouped": one convolution group per plane, as the paper's network (7 or 10 channels a group);
    "packed": `PackedPlaneGating`, planes packed into groups of 32 channels with block-diagonal
    weights (about 4x the raw FLOPs, faster on oneDNN's CPU kernels). Both compute the same
    function. A device type without a measured entry gets `FALLBACK` (the CPU's choice).
The file records where each value came from (`measured`; null: not measured yet).
benchmarks/gpu_run.sh times both layouts on CUDA and writes the file with the faster one.
"""

from __future__ import annotations

import functools
import json
from importlib import resources

import torch

GATING_LAYOUTS = ("grouped", "packed")
FALLBACK = {"gating_layout": "packed"}
FILE = "device_defaults.json"


@functools.cache
def load_defaults() -> dict:
    """The parsed device_defaults.json (package data)."""
    return json.loads(resources.files(__package__).joinpath(FILE).read_text())


def device_default(key: str, device: str | torch.device) -> str:
    """The value of setting `key` for the type of `device` ("cpu", "cuda", ...)."""
    kind = torch.device(device).type
    value = load_defaults().get(key, {}).get(kind) or FALLBACK[key]
    if key == "gating_layout" and value not in GATING_LAYOUTS:
        raise ValueError(f"{FILE}: gating_layout for {kind} is {value!r}, not one of {GATING_LAYOUTS}")
    return value


def with_measured(key: str, kind: str, value: str, note: str) -> dict:
    """A copy of the defaults with `key` of device type `kind` set to `value`, measured as `note`
    (what benchmarks/gpu_run.py writes as its device_defaults.json)."""
    data = json.loads(json.dumps(load_defaults()))
    data.setdefault(key, {})[kind] = value
    data.setdefault("measured", {}).setdefault(key, {})[kind] = note
    return data
