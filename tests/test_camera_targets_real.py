"""Every camera mode reaches its training-range and Table II targets on real KITTI and nuScenes frames,
both resized to the network's 160 x 704 and at their native sizes (1224 x 370, 1600 x 900)."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest

import corruptkit as ck

from _frames import REAL, real_image

CAMERA = [m for m in ck.modes() if m.startswith("camera/")]
FRAMES = ["kitti-160x704", "kitti-native", "nuscenes-160x704", "nuscenes-native"]

pytestmark = pytest.mark.skipif(
    real_image("kitti") is None or real_image("nuscenes") is None,
    reason=f"real frames not found under {REAL} (the shared data folder is absent)",
)


@functools.cache
def frame(which: str) -> np.ndarray:
    name, size = which.split("-")
    img = real_image(name)
    if size == "160x704":
        img = cv2.resize(img, (704, 160), interpolation=cv2.INTER_AREA)
    return img


def targets(mode: str) -> list[float]:
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K
    return sorted({lo, 0.5 * (lo + hi), hi, spec.eval_K})


@pytest.mark.parametrize("which", FRAMES)
@pytest.mark.parametrize("mode", CAMERA)
def test_targets_on_real_frames(mode, which):
    x = frame(which)
    if which.endswith("native"):
        assert x.shape in ((370, 1224, 3), (900, 1600, 3))
    achieved = []
    for K in targets(mode):
        r = ck.corrupt(x, mode, K=K, seed=7)
        assert abs(r.K - K) <= 0.25, f"{mode} on {which}: K={r.K:.3f} for target {K}"
        untouched = r.mask == 0
        assert np.array_equal(r.data[untouched], x[untouched])
        achieved.append(r.K)
    assert achieved == sorted(achieved)
