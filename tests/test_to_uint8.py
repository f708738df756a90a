"""`writers.to_uint8` gives the bytes of the torch ops it replaces (clamp, x255 in float32,
round half to even, uint8, HWC) for every input: near each rounding boundary, out of range,
non-finite, strided, other dtypes and channel counts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fadiv_cli.writers import to_uint8


def reference(img: torch.Tensor) -> np.ndarray:
    arr = img.detach().float().clamp(0, 1).mul(255.0).round().to(torch.uint8)
    return arr.permute(1, 2, 0).contiguous().numpy()


def boundary_values() -> np.ndarray:
    """The float32 values within 300 steps of every (k + 1/2) / 255 and k / 255, and of 0 and 1."""
    centres = np.concatenate([(np.arange(255) + 0.5) / 255, np.arange(256) / 255]).astype(np.float32)
    bits = centres.view(np.int32)[:, None] + np.arange(-300, 301, dtype=np.int32)[None]
    vals = bits.reshape(-1).view(np.float32)
    return vals[np.isfinite(vals)]


def as_frame(vals: np.ndarray, width: int = 64) -> torch.Tensor:
    n = -(-vals.size // (3 * width)) * 3 * width
    padded = np.resize(vals.astype(np.float32), n)
    return torch.from_numpy(padded.reshape(3, -1, width).copy())


def test_every_rounding_boundary():
    img = as_frame(boundary_values())
    out = to_uint8(img)
    assert out.dtype == np.uint8 and out.shape == img.shape[1:] + (3,)
    np.testing.assert_array_equal(out, reference(img))


def test_random_and_out_of_range_values():
    g = torch.Generator().manual_seed(0)
    img = torch.rand(3, 67, 91, generator=g) * 1.4 - 0.2
    img[0, 0, :6] = torch.tensor([0.0, -0.0, 1.0, 1e30, -1e30, 1e-45])
    np.testing.assert_array_equal(to_uint8(img), reference(img))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_values(bad):
    img = torch.rand(3, 9, 11)
    img[1, 4, 5] = bad
    np.testing.assert_array_equal(to_uint8(img), reference(img))


def test_strided_dtypes_and_shapes():
    g = torch.Generator().manual_seed(1)
    base = torch.rand(20, 30, 3, generator=g)
    for img in (base.permute(2, 0, 1), base.permute(2, 0, 1)[:, ::2, 1:], base.permute(2, 0, 1).double(),
                base.permute(2, 0, 1).to(torch.bfloat16), base[None, :, :, 0], base.permute(2, 0, 1)[:, :0]):
        out = to_uint8(img)
        ref = reference(img)
        assert out.shape == ref.shape
        np.testing.assert_array_equal(out, ref)


@pytest.mark.slow
def test_every_float32_in_unit_interval():
    """All 1,065,353,217 float32 values in [0, 1], 16M at a time (about a minute)."""
    lo, hi = int(np.float32(0).view(np.int32)), int(np.float32(1).view(np.int32))
    step = 3 * 4096 * 1365
    for s in range(lo, hi + 1, step):
        vals = np.arange(s, min(s + step, hi + 1), dtype=np.int32).view(np.float32)
        img = as_frame(vals, 4096)
        np.testing.assert_array_equal(to_uint8(img), reference(img))


def test_a_process_forked_after_to_uint8_can_use_cv2():
    """to_uint8 keeps cv2's thread pool unstarted: a child forked after a frame was converted (as
    the DataLoader workers of `fadiv train` are) then runs its cv2 calls instead of hanging."""
    import cv2

    from conftest import forked_child_finishes

    to_uint8(torch.rand(3, 1080, 1920))  # big enough for cv2 to split its calls over threads

    def child():
        cv2.setNumThreads(1)
        cv2.GaussianBlur(np.ones((512, 512), np.float32), (5, 5), 0)

    assert forked_child_finishes(child), "the forked child hung in cv2 (the parent's cv2 thread pool was started)"
