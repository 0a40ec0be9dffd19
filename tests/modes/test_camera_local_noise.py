"""camera/local_noise: heteroscedastic (photon + read-out) noise in soft patches; M = noise amplitude."""

import math

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera.local_noise import N_PATCHES

from _frames import camera_frame

MODE = "camera/local_noise"


def _full_cover(shot, read):
    # one huge flat-topped patch with peak 1: M == 1 on the whole frame
    blob = {"x": 0.5, "y": 0.5, "a": 1.0, "b": 1.0, "angle": 0.0, "peak": 1.0}
    return {"mode": MODE, "blobs": [blob], "scale": 4.0, "shot": shot, "read": read, "noise_seed": 9}


def test_noise_std_rises_with_the_mask():
    x = np.full((160, 704, 3), 128, np.uint8)
    r = ck.corrupt(x, MODE, K=35.0, seed=4)
    d = r.data.astype(np.float64) - x
    m = np.repeat(r.mask[..., None], 3, axis=2)
    assert np.all(d[m == 0] == 0)
    sigma = math.sqrt(r.params["shot"] ** 2 * 128 / 255 + r.params["read"] ** 2)
    stds = []
    for lo, hi in [(0.05, 0.3), (0.3, 0.6), (0.6, 1.01)]:
        sel = (m > lo) & (m <= hi)
        assert sel.sum() > 2000
        stds.append(d[sel].std())
        # the noise std is M * sigma(I): the measured std over a bin matches its RMS mask value
        assert d[sel].std() == pytest.approx(sigma * np.sqrt(np.mean(m[sel] ** 2)), rel=0.12)
    assert stds[0] < stds[1] < stds[2]


def test_photon_noise_grows_with_signal_and_read_noise_is_the_floor():
    x = np.full((200, 400, 3), 60, np.uint8)
    x[:, 200:] = 160
    shot, read = 40.0, 5.0
    r = ck.replay(x, _full_cover(shot, read))
    assert r.mask.min() == 1.0
    d = r.data.astype(np.float64) - x
    for level, half in [(60, d[:, :200]), (160, d[:, 200:])]:
        expected = math.sqrt(shot**2 * level / 255 + read**2)
        assert half.std() == pytest.approx(expected, rel=0.05)
        assert abs(half.mean()) < 0.5  # zero-mean noise
    # read-out noise alone on a black frame is signal independent and clipped at 0 only
    r0 = ck.replay(np.full((100, 100, 3), 100, np.uint8), _full_cover(0.0, 12.0))
    assert (r0.data.astype(float) - 100).std() == pytest.approx(12.0, rel=0.05)


def test_patches_have_soft_edges_and_bounded_support():
    x = camera_frame(3)
    r = ck.corrupt(x, MODE, K=20.0, seed=1)
    m = r.mask
    assert N_PATCHES[0] <= len(r.params["blobs"]) <= N_PATCHES[1]
    assert (m == 0).mean() > 0.3  # local: most of the frame is untouched at K = 20
    edge = (m > 0) & (m < 0.5)
    assert edge.mean() > 0.02  # a soft fall-off, not a hard-edged cut-out
    # the mask changes smoothly: neighbouring pixels differ little
    assert np.abs(np.diff(m, axis=1)).max() < 0.2


def test_zero_target_is_the_identity_and_tiny_frames_work():
    x = camera_frame(1, 5, 7)
    r = ck.corrupt(x, MODE, K=0.0, seed=2)
    assert r.K == 0.0 and np.array_equal(r.data, x)
    r = ck.corrupt(camera_frame(1, 4, 4), MODE, K=30.0, seed=2)
    assert abs(r.K - 30.0) <= 0.25
