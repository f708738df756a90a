"""The RealEstate10k training dataset: triplets of a sequence's frames as `fadiv_cli.synthetic.Sample`
objects (source images and cameras, target camera and image, depth range, task) at the training
resolution, K scaled with the images, as `fadiv_cli.synthetic.make_sample` makes synthetic ones.

RealEstate10k (camera files `<seq>.txt`, frames `<seq>/<timestamp>.png|jpg`, as read by
`fadiv_cli.scenes.realestate`) is sampled as in the paper:
- interpolation: target between the two sources, gaps uniform in [4, 13] frames on each side;
- extrapolation: sources 3-5 frames apart, target 5-7 frames after the second;
both in either direction of time. With three sources, the third is drawn after the triplet, outside
the two sources as the paper's F-19-3view ("a third frame outside of the two original source
frames ... with at least four frames distance to the other frames"): 4-13 frames beyond the nearest
source (the interpolation gap range; the paper gives the minimum only), on either side for
interpolation, on the side away from the target for extrapolation (the target side has no room:
the target is 5-7 frames from the second source). RealEstate10k gives no depth range; the sample carries the range
the caller chooses (`depth_range`, default the dataset's, `DATASET_RANGES["realestate10k"]` = (1, 100) as
the paper's 19/32-plane models); the planes are decided by `fadiv_cli.render.dataset_plan`, as for a
RealEstate10k scene rendered or evaluated.
"""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import Dataset

from fadiv_cli.errors import SceneError
from fadiv_cli.scenes.base import DATASET_RANGES
from fadiv_cli.synthetic import Sample

INTERP_GAP = (4, 13)
EXTRAP_SOURCE_GAP = (3, 5)
EXTRAP_TARGET_GAP = (5, 7)
THIRD_SOURCE_GAP = (4, 13)  # third source (3 views): frames beyond the nearest source
TIME_REVERSAL_PROB = 0.5  # share of triplets drawn backwards in time (the paper does not say)


def is_held_out(name: str, fraction: float) -> bool:
    """Whether sequence `name` belongs to the held-out (validation) share `fraction` of a split.

    Decided by the name alone (CRC-32), so the split is the same on every machine and does not
    change when sequences are added or removed.
    """
    import zlib

    return fraction > 0 and zlib.crc32(name.encode()) / 2**32 < fraction


def min_frames(mode: str, num_sources: int = 2) -> int:
    """Shortest sequence `sample_triplet` can always draw from for `mode` and `num_sources`."""
    if mode == "interpolation":
        span = 2 * INTERP_GAP[0]
    elif mode == "extrapolation":
        span = EXTRAP_SOURCE_GAP[0] + EXTRAP_TARGET_GAP[0]
    else:
        raise ValueError(f"mode must be 'interpolation' or 'extrapolation', got {mode!r}")
    return span + (THIRD_SOURCE_GAP[0] if num_sources == 3 else 0) + 1


def sample_triplet(rng: random.Random, num_frames: int, mode: str, num_sources: int = 2) -> tuple[list[int], int]:
    """Frame indices (sources in path order, target) of one training sample, as in the paper.

    Args:
        rng: random generator.
        num_frames: frames in the sequence.
        mode: "interpolation" or "extrapolation".
        num_sources: 2 or 3 (the third source: see the module doc).
    Returns:
        (sources, target); raises ValueError when the sequence is too short for the mode.
    """
    if num_sources not in (2, 3):
        raise ValueError(f"num_sources must be 2 or 3, got {num_sources!r}")
    third = rng.randint(*THIRD_SOURCE_GAP) if num_sources == 3 else 0
    if mode == "interpolation":
        gaps = [rng.randint(*INTERP_GAP) for _ in range(2)]
        before = third if third and rng.random() < 0.5 else 0  # third source before the first or after the second
        span = sum(gaps) + third
        if span >= num_frames:
            raise ValueError(f"sequence of {num_frames} frames is too short for interpolation (needs {span + 1})")
        start = rng.randrange(num_frames - span) + before
        sources = [start, start + sum(gaps)]
        target = start + gaps[0]
        if third:
            sources = [start - third, *sources] if before else [*sources, sources[-1] + third]
    elif mode == "extrapolation":
        sgap = rng.randint(*EXTRAP_SOURCE_GAP)
        tgap = rng.randint(*EXTRAP_TARGET_GAP)
        span = third + sgap + tgap
        if span >= num_frames:
            raise ValueError(f"sequence of {num_frames} frames is too short for extrapolation (needs {span + 1})")
        start = rng.randrange(num_frames - span)
        sources = ([start] if third else []) + [start + third, start + third + sgap]
        target = sources[-1] + tgap
    else:
        raise ValueError(f"mode must be 'interpolation' or 'extrapolation', got {mode!r}")
    if rng.random() < TIME_REVERSAL_PROB:  # time reversed
        sources = [num_frames - 1 - s for s in sources]  # path order kept: the target stays beyond the last
        target = num_frames - 1 - target
    return sources, target


@dataclass
class _Sequence:
    name: str
    frames: list  # RealEstateFrame with an image
    images: list[Path]


class RealEstate10k(Dataset):
    """RealEstate10k triplets at a fixed resolution.

    Args:
        root: folder of camera files `<seq>.txt` (searched recursively).
        width, height: training resolution; images are resized and K scaled accordingly.
        frames_root: folder holding `<seq>/` frame folders (default: beside each camera file).
        num_views: 2 or 3 sources per sample.
        extrapolation_prob: share of extrapolation samples drawn by `__getitem__`.
        depth_range: the (near, far) every sample carries.
        length: nominal dataset length for samplers (each index draws a fresh sample).
        holdout: share of the sequences held out for validation (`is_held_out`); 0: none.
        part: "train" (the sequences not held out) or "val" (the held-out ones).
    """

    def __init__(self, root: Path, width: int, height: int, frames_root: Path | None = None, num_views: int = 2,
                 extrapolation_prob: float = 0.8, depth_range: tuple[float, float] = DATASET_RANGES["realestate10k"],
                 length: int | None = None, holdout: float = 0.0, part: str = "train"):
        from fadiv_cli.scenes.realestate import find_frame, read_realestate

        root = Path(root)
        if not root.is_dir():
            raise SceneError(f"RealEstate10k root {root} is not a folder: pass the folder of the camera .txt files")
        self.width, self.height, self.num_views = int(width), int(height), int(num_views)
        self.extrapolation_prob, self.depth_range = float(extrapolation_prob), tuple(depth_range)
        need = max(min_frames(m, num_views) for m in ("interpolation", "extrapolation"))
        self.sequences: list[_Sequence] = []
        skipped = 0
        if part not in ("train", "val"):
            raise ValueError(f"part must be 'train' or 'val', got {part!r}")
        for txt in sorted(root.rglob("*.txt")):
            if is_held_out(txt.stem, holdout) != (part == "val"):
                continue
            try:
                _, frames = read_realestate(txt)
            except SceneError:
                skipped += 1
                continue
            folder = (Path(frames_root) / txt.stem) if frames_root is not None else txt.with_suffix("")
            if not folder.is_dir():
                skipped += 1
                continue
            kept, imgs = [], []
            for fr in frames:
                p = find_frame(folder, fr.timestamp)
                if p is not None:
                    kept.append(fr)
                    imgs.append(p)
            if len(kept) >= need:
                self.sequences.append(_Sequence(txt.stem, kept, imgs))
            else:
                skipped += 1
        if not self.sequences and holdout > 0:
            raise SceneError(f"no usable RealEstate10k {'validation' if part == 'val' else 'training'} sequence "
                             f"under {root} when {holdout:.0%} of the sequences (chosen by name) are held out for "
                             f"validation: give more sequences (at least {need} frames each) or change "
                             "re10k_val_fraction")
        if not self.sequences:
            raise SceneError(f"no usable RealEstate10k sequence under {root}: expected <seq>.txt camera files with "
                             f"frames in <seq>/<timestamp>.png|jpg, at least {need} frames each")
        self.skipped = skipped
        self.length = int(length) if length is not None else sum(len(s.frames) for s in self.sequences)

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> Sample:
        rng = random.Random(index)
        mode = "extrapolation" if rng.random() < self.extrapolation_prob else "interpolation"
        return self.sample(index, mode)

    def sample(self, seed: int, mode: str) -> Sample:
        """One sample drawn with `seed` in `mode` ("interpolation" or "extrapolation")."""
        rng = random.Random(seed)
        for _ in range(20):
            seq = self.sequences[rng.randrange(len(self.sequences))]
            try:
                sources, target = sample_triplet(rng, len(seq.frames), mode, self.num_views)
            except ValueError:
                continue
            break
        else:
            raise SceneError(f"no RealEstate10k sequence is long enough for {mode} with {self.num_views} sources")
        return self.sample_frames(seq, sources, target, mode)

    def sample_frames(self, seq: _Sequence, sources: list[int], target: int, mode: str) -> Sample:
        """The sample of frames `sources` and `target` (indices into `seq.frames`) of one sequence."""
        from fadiv_cli.scenes.base import image_size, load_image

        cams, imgs = [], []
        for i in sources + [target]:
            w, h = image_size(seq.images[i])
            cams.append(seq.frames[i].camera(w, h).scaled(self.width, self.height))
            imgs.append(load_image(seq.images[i], size=(self.width, self.height)))
        return Sample(images=torch.stack(imgs[:-1]), sources=cams[:-1], target=cams[-1], target_image=imgs[-1],
                      depth_range=self.depth_range, task=mode)
