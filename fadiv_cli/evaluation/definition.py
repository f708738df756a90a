"""The quality benchmark's definition file (YAML, see benchmarks/quality.yaml).

A definition names a data folder, a border crop and scenes, each with a pose file, a depth range
and tasks {inputs, targets, kind}; and optionally RealEstate10k-protocol sets (`triplets:`), each
a test split folder and a triplet list (`fadiv triplets`) evaluated as `fadiv eval SPLIT --triplets
LIST` does. `load_definition` reads and checks it; `check_task_kinds`
checks each task's declared kind against the cameras. `RangeSetting` says how a task's depth range
is used: as given (`TIGHT`) or loosened (`LOOSE`: near x0.7, far x2), for the robustness column.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fadiv_cli.depth_range import DepthRange
from fadiv_cli.errors import FadivError
from fadiv_cli.evaluation.cameras import KINDS, classify
from fadiv_cli.evaluation.targets import find_views
from fadiv_cli.scenes.base import Scene


class BenchmarkDefinitionError(FadivError):
    """A benchmark definition file that cannot be read or does not make sense."""


@dataclass
class Task:
    """One benchmark task: render `targets` from `inputs`."""

    scene: str
    inputs: list[str]
    targets: list[str]
    kind: str

    @property
    def views(self) -> int:
        return len(self.inputs)


@dataclass
class SceneSpec:
    key: str
    path: Path
    depth_range: tuple[float, float] | None
    tasks: list[Task]


@dataclass
class TripletSet:
    """A RealEstate10k-protocol set: the triplets of list file `triplets` on the split folder `split`."""

    key: str
    split: Path
    triplets: Path
    size: tuple[int, int] | None = None  # (W, H) the frames are resized to; None: their stored size


@dataclass
class Definition:
    source: Path | None  # None: no definition file (triplet sets given on the command line only)
    data: Path
    crop: int
    scenes: list[SceneSpec]
    skipped: dict[str, str] = field(default_factory=dict)
    triplet_sets: list[TripletSet] = field(default_factory=list)

    @property
    def tasks(self) -> list[Task]:
        return [t for s in self.scenes for t in s.tasks]


@dataclass(frozen=True)
class RangeSetting:
    """How the benchmark's depth range [near, far] is given to a renderer: [near x near_scale,
    far x far_scale]. `suffix` is added to the model's label in tables ("" for the range as given)."""

    name: str
    near_scale: float
    far_scale: float
    suffix: str

    def apply(self, depth_range: tuple[float, float] | None) -> tuple[float, float] | None:
        if depth_range is None:
            return None
        return depth_range[0] * self.near_scale, depth_range[1] * self.far_scale


TIGHT = RangeSetting("benchmark", 1.0, 1.0, "")
LOOSE = RangeSetting("loose", 0.7, 2.0, ", loose range")


def load_definition(path: Path, data: Path | None = None) -> Definition:
    """Read and check a benchmark definition (YAML). `data` overrides the file's `data` folder.

    Raises BenchmarkDefinitionError naming the file and the entry for anything malformed.
    """
    path = Path(path)
    doc = _read_yaml(path)
    if data is None:
        if "data" not in doc:
            raise BenchmarkDefinitionError(f"benchmark definition {path} names no `data:` folder: pass --data DIR")
        data = (path.parent / str(doc["data"])).resolve()
    data = Path(data)
    crop = doc.get("crop", 0)
    if not isinstance(crop, int) or crop < 0:
        raise BenchmarkDefinitionError(f"benchmark definition {path}: `crop` must be a whole number >= 0, got {crop!r}")
    scenes = [_scene(f"benchmark definition {path}, scene {key}", str(key), spec, data)
              for key, spec in (doc.get("scenes") or {}).items()]
    sets = [_triplet_set(f"benchmark definition {path}, triplets {key}", str(key), spec, data, path.parent)
            for key, spec in (doc.get("triplets") or {}).items()]
    skipped = {str(k): str(v) for k, v in (doc.get("skipped") or {}).items()}
    return Definition(source=path, data=data, crop=crop, scenes=scenes, skipped=skipped, triplet_sets=sets)


def _triplet_set(where: str, key: str, spec, data: Path, here: Path) -> TripletSet:
    """`triplets.<key>: {split: DIR relative to data, list: FILE relative to the definition, size: WxH}`
    (`size` optional: the frames and their intrinsics resized to W x H before the sweep)."""
    if not isinstance(spec, dict) or not isinstance(spec.get("split"), str) or not isinstance(spec.get("list"), str):
        raise BenchmarkDefinitionError(f"{where}: needs `split:` (the test split folder, relative to `data`) and "
                                       "`list:` (the triplet list of `fadiv triplets`, relative to the definition)")
    size = None
    if spec.get("size") is not None:
        size = parse_size(str(spec["size"]))
        if size is None:
            raise BenchmarkDefinitionError(f"{where}: `size:` must be WIDTHxHEIGHT (e.g. 512x288), got "
                                           f"{str(spec['size'])[:40]!r}")
    return TripletSet(key=key, split=data / spec["split"], triplets=here / spec["list"], size=size)


def parse_size(text: str) -> tuple[int, int] | None:
    """(W, H) of "WxH" (both at least 16), or None when `text` is not of that form."""
    import re

    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or min(int(m[1]), int(m[2])) < 16:
        return None
    return int(m[1]), int(m[2])


def _read_yaml(path: Path) -> dict:
    """The definition's YAML document through the project's text reader (`fadiv_cli.textio`)."""
    from fadiv_cli.textio import parse_yaml, read_text

    if not path.is_file():
        raise BenchmarkDefinitionError(f"benchmark definition {path} does not exist: pass --definition FILE")
    text = read_text(path, "benchmark definition", BenchmarkDefinitionError, expect="a YAML file")
    doc = parse_yaml(text, path, "benchmark definition", BenchmarkDefinitionError)
    if not isinstance(doc, dict) or not any(isinstance(doc.get(k), dict) and doc[k] for k in ("scenes", "triplets")):
        raise BenchmarkDefinitionError(f"benchmark definition {path} needs a non-empty `scenes:` mapping "
                                       "(or `triplets:`)")
    for k in ("scenes", "triplets"):
        if doc.get(k) is not None and not isinstance(doc[k], dict):
            raise BenchmarkDefinitionError(f"benchmark definition {path}: `{k}:` must be a mapping of names to entries")
    return doc


def _scene(where: str, key: str, spec, data: Path) -> SceneSpec:
    if not isinstance(spec, dict) or "path" not in spec or not spec.get("tasks"):
        raise BenchmarkDefinitionError(f"{where}: needs `path:` and a non-empty `tasks:` list")
    dr = spec.get("depth_range")
    if dr is not None:
        if not isinstance(dr, list) or len(dr) != 2:
            raise BenchmarkDefinitionError(f"{where}: depth_range must be [near, far], got {dr!r}")
        dr = tuple(DepthRange(dr[0], dr[1], f"{where}, depth_range"))
    tasks = [_task(f"{where}, task {j + 1}", key, t) for j, t in enumerate(spec["tasks"])]
    return SceneSpec(key=key, path=data / str(spec["path"]), depth_range=dr, tasks=tasks)


def _task(where: str, scene: str, t) -> Task:
    if not isinstance(t, dict):
        raise BenchmarkDefinitionError(f"{where}: expected a mapping with inputs, targets, kind")
    ins, tgs, kind = t.get("inputs"), t.get("targets"), t.get("kind")
    if not (isinstance(ins, list) and len(ins) >= 2 and all(isinstance(x, str) for x in ins)):
        raise BenchmarkDefinitionError(f"{where}: `inputs` must list at least 2 view names")
    if not (isinstance(tgs, list) and tgs and all(isinstance(x, str) for x in tgs)):
        raise BenchmarkDefinitionError(f"{where}: `targets` must list at least 1 view name")
    if kind not in KINDS:
        raise BenchmarkDefinitionError(f"{where}: `kind` must be one of {', '.join(KINDS)}, got {kind!r}")
    if set(ins) & set(tgs):
        raise BenchmarkDefinitionError(f"{where}: views {sorted(set(ins) & set(tgs))} are both inputs and targets")
    return Task(scene=scene, inputs=list(ins), targets=list(tgs), kind=kind)


def check_task_kinds(scene: Scene, tasks: list[Task]) -> None:
    """Check each task's declared kind against the cameras (see `cameras.classify`)."""
    for t in tasks:
        ins = [v.camera for v in find_views(scene, t.inputs, "input")]
        for tv in find_views(scene, t.targets, "target"):
            got = classify(ins, tv.camera)
            if got != t.kind:
                raise BenchmarkDefinitionError(
                    f"benchmark task {t.inputs} -> {tv.name} in scene {t.scene} is declared {t.kind}, "
                    f"but its cameras make it {got}: fix its `kind`"
                )


def quick_tasks(tasks: list[Task]) -> list[Task]:
    """A short subset for quick checks: the first two-view task of each kind of each scene."""
    seen, out = set(), []
    for t in tasks:
        if t.views == 2 and (t.scene, t.kind) not in seen:
            seen.add((t.scene, t.kind))
            out.append(t)
    return out


DEFAULT_DEFINITION = "benchmarks/quality.yaml"


def definition_file(definition_path: str | None) -> Path:
    """--definition, else benchmarks/quality.yaml in the current folder, else in the source tree this
    package runs from (a checkout or an editable install)."""
    if definition_path is not None:
        return Path(definition_path)
    here = Path(DEFAULT_DEFINITION)
    if here.is_file():
        return here
    import fadiv_cli

    tree = Path(fadiv_cli.__file__).resolve().parents[1] / DEFAULT_DEFINITION
    if tree.is_file():
        return tree
    raise BenchmarkDefinitionError(
        f"no benchmark definition: {DEFAULT_DEFINITION} is neither in the current folder {Path.cwd()} nor beside "
        "the installed package; pass --definition FILE (the source tree's benchmarks/quality.yaml, or your own), "
        "or --triplets FILE --split DIR for RealEstate10k triplets only"
    )


def quality_definition(definition_path: str | None, data_dir: str | None, triplets_file: str | None,
                       split_dir: str | None):
    """The benchmark to run: the definition (`definition_file`) with a --triplets/--split set added;
    with --triplets and no --definition, that set alone."""
    from fadiv_cli.errors import BadOptionError

    if (triplets_file is None) != (split_dir is None):
        raise BadOptionError("--triplets FILE and --split DIR go together (the triplet list and the RealEstate10k "
                             "split folder it was drawn from): give both or neither")
    extra = [TripletSet(key=Path(split_dir).name or str(split_dir), split=Path(split_dir),
                        triplets=Path(triplets_file))] if triplets_file else []
    if definition_path is None and extra:
        return Definition(source=None, data=Path(split_dir), crop=0, scenes=[], triplet_sets=extra)
    definition = load_definition(definition_file(definition_path), Path(data_dir) if data_dir else None)
    definition.triplet_sets += extra
    return definition
