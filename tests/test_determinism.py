"""Same seed, same bytes, whatever ran before and wherever the input lies in memory.

A kernel whose rounding depends on the alignment of a buffer (``cv2.magnitude`` does: its vector
path rounds differently from its scalar path, chosen by the pointers) gives other bytes for the same
seed once a work array has been re-allocated at another address. These tests cycle inputs of
several sizes (so the per-thread work arrays move), place each input at several offsets inside a
larger buffer, and require the same data, mask and params every time.
"""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest

import corruptkit as ck
from corruptkit.registry import modes


def _cloud(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.uniform(2.0, 60.0, n)
    az = rng.uniform(-np.pi, np.pi, n)
    pts = np.stack([r * np.cos(az), r * np.sin(az), rng.uniform(-1.8, 1.5, n), rng.uniform(0.0, 1.0, n)], 1)
    return pts.astype(np.float32)


def _frame(h: int, w: int, seed: int) -> np.ndarray:
    """A textured uint8 frame with highlights (the blob modes anchor on bright regions)."""
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (0, 0), 3.0)


def _at(x: np.ndarray, offset: int) -> np.ndarray:
    """A C-contiguous copy of ``x`` starting ``offset`` elements into a larger buffer."""
    buf = np.empty(x.size + offset + 16, x.dtype)
    out = buf[offset : offset + x.size].reshape(x.shape)
    out[...] = x
    assert out.flags.c_contiguous
    return out


def _digest(c: ck.Corruption) -> str:
    h = hashlib.sha256(np.ascontiguousarray(c.data).tobytes())
    h.update(np.ascontiguousarray(c.mask).tobytes())
    h.update(repr(sorted(c.params.items())).encode())
    return h.hexdigest()


LIDAR = sorted(m for m in modes() if m.startswith("lidar/"))
CAMERA = sorted(m for m in modes() if m.startswith("camera/"))


@pytest.mark.parametrize("mode", LIDAR)
def test_point_modes_give_the_same_bytes_whatever_ran_before_and_wherever_the_cloud_lies(mode):
    clouds = [_cloud(n, i) for i, n in enumerate((35_001, 20_003, 41_000))]
    seen: dict[tuple[int, int], str] = {}
    for rep in range(3):
        for i, cloud in enumerate(clouds):
            for offset in (0, 1, 3):
                d = _digest(ck.corrupt(_at(cloud, offset), mode, None, seed=7 + i, ground_z=-1.73))
                assert seen.setdefault((i, 0), d) == d, (mode, rep, i, offset)


@pytest.mark.parametrize("mode", CAMERA)
def test_camera_modes_give_the_same_bytes_whatever_ran_before_and_wherever_the_frame_lies(mode):
    frames = [_frame(h, w, i) for i, (h, w) in enumerate(((64, 200), (80, 352), (61, 131)))]
    seen: dict[int, str] = {}
    for rep in range(2):
        for i, frame in enumerate(frames):
            for offset in (0, 5):
                d = _digest(ck.corrupt(_at(frame, offset), mode, None, seed=3 + i))
                assert seen.setdefault(i, d) == d, (mode, rep, i, offset)
