"""Scene discovery, sharding and the report of `fadiv batch` (no printing here)."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from fadiv_cli.errors import BadOptionError, SceneError

def discover_scenes(root: Path) -> list[Path]:
    """Every scene under `root`, sorted: each folder that `detect_format` recognises (not searched
    further), and each RealEstate10k camera `.txt` of a folder that holds several sequences.
    """
    from fadiv_cli.scenes import detect_format
    from fadiv_cli.scenes.realestate import is_realestate

    root = Path(root)
    if not root.exists():
        raise SceneError(f"batch root {root} does not exist: check the path")
    if not root.is_dir():
        raise SceneError(f"batch root {root} is not a folder: give the folder that holds the scenes")
    found: list[Path] = []
    for dirpath, dirnames, _ in os.walk(root):
        dirnames.sort()
        d = Path(dirpath)
        try:
            detect_format(d)
        except SceneError:
            found.extend(p for p in sorted(d.glob("*.txt")) if is_realestate(p))
            continue
        found.append(d)
        dirnames[:] = []
    return sorted(found)


def scene_key(root: Path, scene: Path) -> str:
    """The name of a scene's output folder: its path relative to the root ("." -> root's name)."""
    rel = Path(scene).relative_to(root)
    if rel.suffix == ".txt":
        rel = rel.with_suffix("")
    key = rel.as_posix()
    return Path(root).resolve().name if key in ("", ".") else key


def parse_shard(spec: str | None) -> tuple[int, int]:
    """'K/N' (1 <= K <= N) -> (K, N); None -> (1, 1)."""
    if spec is None:
        return 1, 1
    try:
        k, n = (int(x) for x in spec.split("/"))
    except ValueError:
        raise BadOptionError(f"--shard must look like K/N with whole numbers, e.g. 3/8; got {spec!r}") from None
    if n < 1 or not 1 <= k <= n:
        raise BadOptionError(f"--shard {spec}: need 1 <= K <= N")
    return k, n


def shard(items: list, k: int, n: int) -> list:
    """The K-th of N disjoint slices (round robin over the sorted list), K from 1."""
    return [x for i, x in enumerate(items) if i % n == k - 1]


@dataclass
class SceneResult:
    scene: str
    path: str
    status: str  # "done", "skipped" (already complete), "failed"
    frames: int = 0
    rendered: int = 0
    seconds: float = 0.0
    outputs: list[str] = field(default_factory=list)
    error: str | None = None


def write_report(path: Path, results: list[SceneResult], meta: dict) -> None:
    """Write the JSON report atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    data = dict(meta)
    data["scenes"] = [asdict(r) for r in results]
    data["failed"] = sum(r.status == "failed" for r in results)
    data["done"] = sum(r.status == "done" for r in results)
    data["skipped"] = sum(r.status == "skipped" for r in results)
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)
