"""camera/signal_drop: blackout, whiteout and snow; K = 100 * strength, M = share of information lost."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import corruptkit as ck
from corruptkit.camera.signal_drop import N_CLEAN, Q_NOISE, readout_noise

from _frames import camera_frame

MODE = "camera/signal_drop"


def _drop(x, variant, s, seed=1):
    return ck.replay(x, {"mode": MODE, "variant": variant, "strength": s, "noise_seed": seed})


@pytest.mark.parametrize("variant,check", [("blackout", lambda d: d.max() == 0), ("whiteout", lambda d: d.min() == 255)])
def test_full_strength_destroys_the_scene(variant, check):
    r = _drop(camera_frame(0), variant, 1.0)
    assert check(r.data) and r.K == 100.0


def test_snow_depends_on_the_frame_only_through_its_mean_colour():
    x = camera_frame(2)
    shuffled = x.reshape(-1, 3)[np.random.default_rng(0).permutation(x.shape[0] * x.shape[1])].reshape(x.shape)
    for s in (1.0, 0.999):
        a, b = _drop(x, "snow", s, 3).data, _drop(shuffled, "snow", s, 3).data
        if s == 1.0:  # same mean colour, same seed: the same snow, whatever the layout
            assert np.array_equal(a, b)
        else:  # nearly failed: only the 0.1 % scene share differs
            assert np.abs(a.astype(int) - b).mean() < 1.0
    # the interference rides on the frame's gain: a brighter frame gives brighter snow, with chroma
    dark, bright = np.full((64, 64, 3), 30, np.uint8), np.full((64, 64, 3), 220, np.uint8)
    d, w = _drop(dark, "snow", 1.0, 3).data, _drop(bright, "snow", 1.0, 3).data
    assert w.mean() > d.mean() + 40
    assert np.abs(w[..., 0].astype(int) - w[..., 1]).mean() > 5


def test_partial_failure_is_not_a_gain():
    # a flat frame: what a gain cannot undo is the noise, at the level the information budget sets
    x = np.full((128, 256, 3), 128, np.uint8)
    for s in (0.3, 0.5, 0.8):
        out = _drop(x, "blackout", s).data.astype(np.float64)
        assert abs(out.mean() - (1 - s) * 128) < 1.0
        assert out.std() == pytest.approx(math.hypot(readout_noise(s), 0.0), rel=0.08, abs=0.3)
        restored = (out - out.mean()) / (1 - s)  # the best gain back to the clean level
        assert restored.std() > 1.5 * s


@given(st.floats(0.0, 0.999))
def test_the_noise_keeps_exactly_the_share_1_minus_s_of_the_information(s):
    sigma = math.hypot(readout_noise(s), Q_NOISE)
    kept = math.log2(1.0 + (1.0 - s) * 255.0 / sigma)
    assert kept == pytest.approx((1.0 - s) * math.log2(N_CLEAN), rel=1e-6, abs=1e-9)


def test_readout_noise_hand_values():
    assert readout_noise(0.0) == 0.0
    assert readout_noise(0.5) == pytest.approx(4.43, abs=0.01)
    assert readout_noise(1.0 - 1e-12) == pytest.approx(math.sqrt((255 / math.log(N_CLEAN)) ** 2 - Q_NOISE**2), rel=1e-6)


def test_partial_strength_mask_and_same_noise_for_a_higher_K():
    x = camera_frame(1)
    r = ck.corrupt(x, MODE, K=40.0, seed=0)
    assert np.allclose(r.mask, 0.4) and abs(r.K - 40.0) < 1e-6
    a = _drop(x, "whiteout", 0.3, 5).data.astype(float) - 0.7 * x - 0.3 * 255
    b = _drop(x, "whiteout", 0.6, 5).data.astype(float) - 0.4 * x - 0.6 * 255
    sel = (np.abs(a) > 1.5) & (np.abs(b) > 1.5) & (b < 250 - 0.6 * 255)
    assert (np.sign(a[sel]) == np.sign(b[sel])).mean() > 0.9
