"""Training data: the paper's triplet gaps, RealEstate10k on a tiny generated sequence, synthetic dataset."""

from __future__ import annotations

import random

import numpy as np
import pytest

from fadiv_cli.data import RealEstate10k, sample_triplet
from fadiv_cli.errors import SceneError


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
        assert 3 <= gaps[-1] <= 5  # the two sources of the triplet
        if num_sources == 3:  # the third source: away from the target, 4-13 frames before the first
            assert 4 <= gaps[0] <= 13
        assert 5 <= step * (target - sources[-1]) <= 7
    assert directions == {1, -1}


@pytest.mark.parametrize("mode", ["interpolation", "extrapolation"])
def test_third_source_lies_outside_the_pair_at_least_4_frames_away(mode):
    # paper, F-19-3view: a third frame outside the two source frames, >= 4 frames from the others
    rng = random.Random(2)
    nearest, sides = [], set()
    for _ in range(500):
        sources, target = sample_triplet(rng, 60, mode, 3)
        assert len(set(sources + [target])) == 4
        s = sorted(sources)
        assert sources in (s, s[::-1])
        assert all(0 <= i < 60 for i in sources + [target])
        if mode == "interpolation":
            # exactly one pair of neighbouring sources has the target between them; the third is outside it
            inner = [(a, b) for a, b in zip(s[:-1], s[1:]) if a < target < b]
            assert len(inner) == 1
            pair = list(inner[0])
        else:
            pair = sources[-2:]  # the target is 5-7 frames beyond the last source
        third = next(i for i in sources if i not in pair)
        assert not min(pair) < third < max(pair)
        d = min(abs(third - i) for i in pair + [target])
        assert 4 <= d
        nearest.append(min(abs(third - i) for i in pair))
        sides.add(third < min(pair))
    assert min(nearest) == 4  # the minimum distance is reached: the paper's 4, not 8 as two gaps gave
    assert max(nearest) <= 13
    assert sides == {True, False}  # both sides of the pair occur (time reversal for extrapolation)


def test_sequence_length_needed_for_three_views():
    from fadiv_cli.data import min_frames

    assert min_frames("interpolation", 2) == 9 and min_frames("interpolation", 3) == 13
    assert min_frames("extrapolation", 2) == 9 and min_frames("extrapolation", 3) == 13
    rng = random.Random(3)
    for mode in ("interpolation", "extrapolation"):
        drawn = 0
        for _ in range(5000):
            try:
                sample_triplet(rng, 13, mode, 3)
                drawn += 1
            except ValueError:
                pass
            with pytest.raises(ValueError, match="too short"):
                sample_triplet(rng, 12, mode, 3)
        assert drawn > 0  # the shortest gaps fit in 13 frames, and nothing fits in 12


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
