"""Fixtures shared by the CLI, render and batch tests: tiny posed scenes written on the fly, and the
one stand-in renderer of the tests, and BN statistics that make eval-mode BN part of a check."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from fadiv_cli.models.renderer import PlaneSweepRenderer

SHARED_DATA = Path(os.environ.get("FADIV_SHARED_DATA") or Path(__file__).resolve().parents[2] / "shared" / "data")


class StandIn(PlaneSweepRenderer):
    """The stand-in renderer of the tests: the valid-weighted mean of the PSV over views and planes.

    Args:
        planes, views, depth_range, name: its renderer facts (views None: any number).
        stop_at: raise `exc` on forward call number `stop_at` (0-based); None: never.
        cost: seconds to sleep per call, as a function of the batch size; None: no sleep.
    Attributes:
        batches: the batch size of every completed call; `calls` is their number.
    """

    def __init__(self, planes=4, views=None, depth_range=None, name="stand-in", stop_at=None, exc=None,
                 cost=None):
        super().__init__()
        self.num_planes, self.num_views, self.depth_range, self.name = planes, views, depth_range, name
        self.stop_at, self.exc, self.cost = stop_at, exc, cost
        self.batches: list[int] = []

    @property
    def calls(self) -> int:
        return len(self.batches)

    def forward(self, volume, valid):  # (B, V, D, 3, H, W), (B, V, D, 1, H, W)
        if self.calls == self.stop_at:
            raise self.exc
        if self.cost is not None:
            import time

            time.sleep(self.cost(volume.shape[0]))
        self.batches.append(volume.shape[0])
        rgb = (volume * valid).sum((1, 2)) / valid.sum((1, 2)).clamp(min=1)  # (B, 3, H, W)
        return {"rgb": rgb, "masks": None}


def randomise_bn(net: torch.nn.Module, seed: int = 0, mean_spread: float = 0.2) -> torch.nn.Module:
    """Non-trivial BN statistics and affine terms (running means uniform in +-mean_spread / 2), so that
    eval-mode BN is part of a check; returns `net` in eval mode."""
    g = torch.Generator().manual_seed(seed)
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.copy_(torch.rand(m.running_mean.shape, generator=g) * mean_spread - mean_spread / 2)
            m.running_var.copy_(torch.rand(m.running_var.shape, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(m.weight.shape, generator=g) + 0.5)
            m.bias.data.copy_(torch.rand(m.bias.shape, generator=g) * 0.2 - 0.1)
    return net.eval()


def free_port() -> int:
    """A TCP port nobody listens on now (a fixed one collides with other test runs on the machine)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def forked_child_finishes(child, timeout: float = 20.0) -> bool:
    """Fork; the child runs `child()` and exits 0. True if it did within `timeout` seconds (the
    parent kills a child that hangs and returns False; a child that raised fails the test)."""
    import time

    pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        code = 1
        try:
            child()
            code = 0
        finally:
            os._exit(code)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            assert os.waitstatus_to_exitcode(status) == 0
            return True
        time.sleep(0.05)
    os.kill(pid, 9)
    os.waitpid(pid, 0)
    return False


def write_tiny_scene(folder: Path, width: int = 48, height: int = 32, views: int = 3, seed: int = 0,
                     depth_range=(2.0, 20.0), inputs=None) -> Path:
    """A scene.json with `views` cameras stepping along x in front of a textured plane at depth 4.

    The images are exact renders of that plane (nearest-pixel texture lookup), so every view is
    consistent with its camera. Returns the scene.json path.
    """
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    tex = (rng.random((height * 2, width * 4, 3)) * 255).astype(np.uint8)
    tex = cv2.GaussianBlur(tex, (3, 3), 0)
    f, depth = float(width), 4.0
    K = [[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]]
    entries = []
    for i in range(views):
        tx = -0.2 * i  # camera centre at x = 0.2 i
        # pixel u in view i sees plane point X = (u - cx) depth / f + 0.2 i -> texture column
        us = np.arange(width)
        vs = np.arange(height)
        X = (us - K[0][2]) * depth / f + 0.2 * i
        Y = (vs - K[1][2]) * depth / f
        cols = np.clip(np.round(X * f / depth + width * 1.5).astype(int), 0, tex.shape[1] - 1)
        rows = np.clip(np.round(Y * f / depth + height).astype(int), 0, tex.shape[0] - 1)
        img = tex[rows][:, cols]
        name = f"v{i}"
        cv2.imwrite(str(folder / f"{name}.png"), img[..., ::-1])
        entries.append({"name": name, "image": f"{name}.png", "K": K,
                        "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t": [tx, 0.0, 0.0]})
    data = {"views": entries}
    if depth_range is not None:
        data["depth_range"] = list(depth_range)
    if inputs is not None:
        data["inputs"] = list(inputs)
    path = folder / "scene.json"
    path.write_text(json.dumps(data, indent=2))
    return path


@pytest.fixture
def tiny_scene(tmp_path) -> Path:
    return write_tiny_scene(tmp_path / "scene")


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED_DATA
