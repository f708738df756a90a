"""Training data: the paper's triplet gaps, RealEstate10k on a tiny generated sequence, synthetic dataset."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from fadiv_cli.data import RealEstate10k, SyntheticDataset, sample_triplet
from fadiv_cli.errors import SceneError
from fadiv_cli.synthetic import SynthConfig


@pytest.mark.parametrize("num_sources", [2, 3])
def test_interpolation_triplets_respect_the_gaps(num_sources):
    rng = random.Random(0)
    for _ in range(300):
        sources, target = sample_triplet(rng, 60, "interpolation", num_sources)
        assert len(sources) == num_sources
        s = sorted(sources)
        assert sources in (s, s[::-1])
        assert all(0 <= i < 60 for i in sources + [target])
        # the target lies strictly between two neighbouring sources, 4..13 frames from each
        pairs = list(zip(s[:-1], s[1:]))
        between = [(a, b) for a, b in pairs if a < target < b]
        assert len(between) == 1
        a, b = between[0]
        assert 4 <= target - a <= 13 and 4 <= b - target <= 13


@pytest.mark.parametrize("num_sources", [2, 3])
def test_extrapolation_triplets_respect_the_gaps(num_sources):
    rng = random.Random(1)
    directions = set()
    for _ in range(300):
        sources, target = sample_triplet(rng, 40, "extrapolation", num_sources)
        step = 1 if sources[1] > sources[0] else -1
        directions.add(step)
        gaps = [step * (b - a) for a, b in zip(sources[:-1], sources[1:])]
        assert all(3 <= g <= 5 for g in gaps)
        assert 5 <= step * (target - sources[-1]) <= 7
    assert directions == {1, -1}


def test_too_short_sequence_is_refused():
    with pytest.raises(ValueError, match="too short"):
        sample_triplet(random.Random(0), 8, "interpolation")
    with pytest.raises(ValueError, match="mode"):
        sample_triplet(random.Random(0), 80, "sideways")


def _write_sequence(root, name="seq0", n=30, w=64, h=48):
    """A RealEstate10k camera file and frames; frame i is a flat image of intensity i / 40."""
    import cv2

    (root / name).mkdir(parents=True)
    lines = ["https://www.youtube.com/watch?v=test"]
    for i in range(n):
        ts = str(1000000 + 33366 * i)
        pose = [1, 0, 0, -0.05 * i, 0, 1, 0, 0, 0, 0, 1, 0]  # camera moving along +x
        lines.append(" ".join([ts, "0.9", "1.2", "0.5", "0.5", "0", "0"] + [str(v) for v in pose]))
        img = np.full((h, w, 3), int(round(255 * i / 40)), np.uint8)
        if i != 7:  # one frame missing: must be skipped
            cv2.imwrite(str(root / name / f"{ts}.png"), img)
    (root / f"{name}.txt").write_text("\n".join(lines) + "\n")


def test_realestate10k_samples_resized_triplets_with_scaled_intrinsics(tmp_path):
    _write_sequence(tmp_path)
    ds = RealEstate10k(tmp_path, width=32, height=24)
    assert len(ds.sequences) == 1 and len(ds.sequences[0].frames) == 29
    for seed in range(10):
        for mode in ("interpolation", "extrapolation"):
            s = ds.sample(seed, mode)
            assert s.images.shape == (2, 3, 24, 32) and s.target_image.shape == (3, 24, 32)
            assert s.task == mode
            for cam in s.sources + [s.target]:
                assert (cam.width, cam.height) == (32, 24)
                assert float(cam.K[0, 0]) == pytest.approx(0.9 * 32)
                assert float(cam.K[1, 1]) == pytest.approx(1.2 * 24)
                assert float(cam.K[0, 2]) == pytest.approx(0.5 * 32 - 0.5)
            # the frame index is encoded in the intensity and in the camera position
            idx = [round(float(im.mean()) * 40) for im in list(s.images) + [s.target_image]]
            xs = [float(c.center[0]) / 0.05 for c in s.sources + [s.target]]
            assert idx == [round(x) for x in xs]
            if mode == "interpolation":
                assert min(idx[:2]) < idx[2] < max(idx[:2])
            else:
                assert not (min(idx[:2]) < idx[2] < max(idx[:2]))
    item = ds[3]
    assert item.task in ("interpolation", "extrapolation")


def test_realestate10k_without_sequences_is_an_error(tmp_path):
    with pytest.raises(SceneError, match="no usable RealEstate10k sequence"):
        RealEstate10k(tmp_path, width=32, height=24)


def test_synthetic_dataset_is_deterministic():
    ds = SyntheticDataset(4, SynthConfig(width=32, height=24, max_layers=2), seed=5)
    assert len(ds) == 4
    assert torch.equal(ds[1].target_image, ds[1].target_image)
    assert not torch.equal(ds[1].target_image, ds[2].target_image)
    with pytest.raises(IndexError):
        ds[4]
