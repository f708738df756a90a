"""The RealEstate10k evaluation protocol: a list of triplets (sequence, two source timestamps, a
target timestamp, task), drawn once from a test split with a fixed seed, and read by `fadiv eval
--triplets`, so that everyone evaluates the same triplets.

File format (text, UTF-8): one triplet per line, five fields separated by white space (six for
three sources):

    # comments and blank lines are ignored
    <sequence> <task> <source timestamp> <source timestamp> [<source timestamp>] <target timestamp>

`sequence` is the camera file's name without `.txt`; `task` is "interpolation" or "extrapolation";
timestamps are as written in the camera file. Sources are listed in path order.

Drawing (`draw_triplets`): the sequences of the split (every `<seq>.txt` with its frames) in name
order; for each triplet a sequence is drawn, then the frames with the paper's gaps
(`fadiv_cli.data.sample_triplet`): interpolation with the target 4-13 frames from each source (or
exactly `interp_gap` frames, as the paper's Delta t = 5 and 10 tables), extrapolation with sources
3-5 frames apart and the target 5-7 frames beyond the second. The same split, count, seed and gaps
give the same list on every machine. With `num_sources=3` (`fadiv triplets --views 3`, for
fadiv-19-3view) the third source is drawn by the training sampler's rule (`fadiv_cli.data`:
`THIRD_SOURCE_GAP` frames beyond the nearest source; interpolation: before the first or after the
second, extrapolation: on the side away from the target), as the paper: "in training and
evaluation, we always choose a third frame outside of the two original source frames".

Size (`evaluate_triplets(size=(W, H))`, `fadiv eval --size WxH`): every frame and its intrinsics are
resized to W x H before the sweep (the paper scores Table 3 at 512x288, Tables 1, 2 and 5 at
1024x576); without it, frames are used at their stored size.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path

from fadiv_cli import metrics
from fadiv_cli.errors import SceneError

TASKS = ("interpolation", "extrapolation")


@dataclass(frozen=True)
class Triplet:
    """One evaluation triplet: `sources` (two or three timestamps, path order) and `target` of `sequence`."""

    sequence: str
    task: str
    sources: tuple[str, ...]
    target: str

    def line(self) -> str:
        return " ".join([self.sequence, self.task, *self.sources, self.target])


def read_triplets(path: Path) -> list[Triplet]:
    """The triplets of a list file (format: module docstring). SceneError naming the file and line."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"triplet list {path} does not exist: draw one with `fadiv triplets`")
    out = []
    for i, ln in enumerate(path.read_text(errors="replace").splitlines(), start=1):
        tok = ln.split("#", 1)[0].split()
        if not tok:
            continue
        if len(tok) not in (5, 6):
            raise SceneError(f"triplet list {path}, line {i}: expected 5 fields (sequence task source source "
                             f"target; 6 with a third source), got {len(tok)}")
        if tok[1] not in TASKS:
            raise SceneError(f"triplet list {path}, line {i}: task must be interpolation or extrapolation, "
                             f"got {tok[1]!r}")
        t = Triplet(tok[0], tok[1], tuple(tok[2:-1]), tok[-1])
        if out and len(t.sources) != len(out[0].sources):
            raise SceneError(f"triplet list {path}, line {i}: {len(t.sources)} sources, while the lines above have "
                             f"{len(out[0].sources)}: one list holds triplets of one source count")
        out.append(t)
    if not out:
        raise SceneError(f"triplet list {path} holds no triplet: one line per triplet, "
                         "'<sequence> <task> <source> <source> <target>'")
    return out


def write_triplets(path: Path, triplets: list[Triplet], header: str = "") -> Path:
    """Write the list file whole or not at all (temporary name, then rename)."""
    path = Path(path)
    text = "".join(f"# {h}\n" for h in header.splitlines()) + "".join(t.line() + "\n" for t in triplets)
    from fadiv_cli.atomic import atomic_write_text

    return atomic_write_text(path, text, what="the triplet list")


def _sequences(root: Path) -> list[tuple[str, list[str]]]:
    """(name, timestamps with a frame) of every RealEstate10k sequence under `root`, by name."""
    from fadiv_cli.scenes.realestate import find_frame, read_realestate

    out = []
    for txt in sorted(Path(root).rglob("*.txt"), key=lambda p: p.stem):
        try:
            _, frames = read_realestate(txt)
        except SceneError:
            continue
        folder = txt.with_suffix("")
        if folder.is_dir():
            out.append((txt.stem, [f.timestamp for f in frames if find_frame(folder, f.timestamp) is not None]))
    return out


def draw_triplets(root: Path, count: int, seed: int = 0, tasks: tuple[str, ...] = TASKS,
                  interp_gap: int | None = None, num_sources: int = 2) -> list[Triplet]:
    """`count` triplets per task from the RealEstate10k split under `root`, of `num_sources` (2 or 3)
    sources each (see the module docstring). Two sources draw the same list as before three existed."""
    from fadiv_cli.data import THIRD_SOURCE_GAP, min_frames, sample_triplet

    root = Path(root)
    if not root.is_dir():
        raise SceneError(f"RealEstate10k split {root} is not a folder: give the folder of the camera .txt files")
    if num_sources not in (2, 3):
        raise SceneError(f"triplets have 2 or 3 sources, not {num_sources}")
    third_min = THIRD_SOURCE_GAP[0] if num_sources == 3 else 0
    seqs = _sequences(root)
    out = []
    for task in tasks:
        fixed = task == "interpolation" and interp_gap
        need = 2 * interp_gap + third_min + 1 if fixed else min_frames(task, num_sources)
        usable = [s for s in seqs if len(s[1]) >= need]
        if not usable:
            raise SceneError(f"no RealEstate10k sequence under {root} has the {need} frames {task} needs")
        seed_key = f"{seed}:{task}:{interp_gap}" + (":3" if num_sources == 3 else "")
        rng = random.Random(seed_key)
        for _ in range(count):
            name, stamps = usable[rng.randrange(len(usable))]
            if fixed:
                src, tgt = _fixed_gap(rng, len(stamps), interp_gap, num_sources)
            else:
                src, tgt = sample_triplet(rng, len(stamps), task, num_sources=num_sources)
            out.append(Triplet(name, task, tuple(stamps[s] for s in src), stamps[tgt]))
    return out


def _fixed_gap(rng: random.Random, num_frames: int, gap: int, num_sources: int) -> tuple[list[int], int]:
    """Interpolation with the target exactly `gap` frames from each source; a third source by the
    training sampler's rule (`fadiv_cli.data.THIRD_SOURCE_GAP` frames beyond the nearest source,
    before the first or after the second, where the sequence has room: else the other side).
    Needs num_frames >= 2 gap + 1 (+ the rule's minimum with a third source)."""
    from fadiv_cli.data import THIRD_SOURCE_GAP

    if num_sources == 2:
        start = rng.randrange(num_frames - 2 * gap)
        return [start, start + 2 * gap], start + gap
    span = 2 * gap
    third = min(rng.randint(*THIRD_SOURCE_GAP), num_frames - 1 - span)  # within the sequence
    before = rng.random() < 0.5
    start = rng.randrange(num_frames - span - third) + (third if before else 0)
    sources = [start, start + span]
    sources = [start - third, *sources] if before else [*sources, start + span + third]
    return sources, start + gap


@dataclass
class TaskScore:
    """The mean metrics of one task's triplets (`lpips` None unless every triplet has it)."""

    count: int
    psnr: float
    ssim: float
    lpips: float | None = None

    def to_dict(self) -> dict:
        return {"count": self.count, "psnr": self.psnr, "ssim": self.ssim, "lpips": self.lpips}


def evaluate_triplets(root: Path, triplets: list[Triplet], model, *, crop: int = 0, lpips=None,
                      device: str = "cpu", on_triplet=None, size: tuple[int, int] | None = None) -> dict[str, TaskScore]:
    """Evaluate `model` on every triplet (its sequence loaded from `root`/<sequence>.txt, in the
    dataset's units; with `size` (W, H) every frame and its intrinsics resized to it first) and
    return the per-task means, {task: TaskScore}, tasks in `TASKS` order.

    `on_triplet(i, triplet, EvalResult)` is called after each one. SceneError when the model takes
    another number of input views than the triplets have sources.
    """
    from fadiv_cli.evaluation.targets import evaluate_views
    from fadiv_cli.scenes.realestate import load_realestate

    root = Path(root)
    need = getattr(model, "num_views", None)
    have = {len(t.sources) for t in triplets}
    if need and have and have != {need}:
        raise SceneError(f"{model.name} takes {need} input views, but the triplets have {min(have)} sources: "
                         f"draw a list with `fadiv triplets --views {need}`")
    scenes: dict[str, object] = {}
    per_task: dict[str, list] = {}
    for i, t in enumerate(triplets):
        if t.sequence not in scenes:
            txt = root / f"{t.sequence}.txt"
            if not txt.is_file():
                found = sorted(root.rglob(f"{t.sequence}.txt"))
                if not found:
                    raise SceneError(f"sequence {t.sequence} of the triplet list has no camera file under {root}")
                txt = found[0]
            scenes = {t.sequence: load_realestate(txt)}  # one sequence held at a time (its frames stay cached)
        sc = scenes[t.sequence]
        try:
            views = [sc.view(n) for n in (*t.sources, t.target)]
        except KeyError as e:
            raise SceneError(f"sequence {t.sequence} has no frame {e.args[0]} (triplet {i + 1}): extract its "
                             "frames or draw the list from the frames you have") from None
        if size is not None:
            views = [v.resized(*size) for v in views]
        res = evaluate_views(views[:-1], views[-1:], model, scene_range=sc.depth_range, units=sc.units, crop=crop,
                             lpips=lpips, device=device)
        per_task.setdefault(t.task, []).append(res.targets[0])
        if on_triplet is not None:
            on_triplet(i, t, res)
    out = {}
    for task in TASKS:
        rs = per_task.get(task)
        if rs:
            lp = [r.lpips for r in rs if r.lpips is not None]
            out[task] = TaskScore(len(rs), metrics.mean([r.psnr for r in rs]), metrics.mean([r.ssim for r in rs]),
                                  metrics.mean(lp) if len(lp) == len(rs) else None)
    return out
