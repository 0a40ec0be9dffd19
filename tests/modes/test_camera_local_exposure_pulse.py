"""camera/local_exposure_pulse: flare spots with a directional bloom streak and gamma-gain saturation."""

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera.local_exposure_pulse import N_SPOTS

from _frames import camera_frame

MODE = "camera/local_exposure_pulse"


def test_spots_only_brighten_and_saturate_to_white():
    x = camera_frame(2)
    r = ck.corrupt(x, MODE, K=30.0, seed=5)
    assert N_SPOTS[0] <= len(r.params["blobs"]) // 2 <= N_SPOTS[1]
    assert np.all(r.data >= x)  # over-exposure never darkens a pixel
    full = r.mask == 1.0
    assert full.any() and np.all(r.data[full] == 255)  # washed out where M = 1
    gain = r.data.astype(float).mean(axis=2) - x.mean(axis=2)
    hi, lo = r.mask > 0.7, (r.mask > 0) & (r.mask < 0.2)
    assert gain[hi].mean() > gain[lo].mean() + 30


def test_gamma_gain_lifts_midtones_more_than_a_linear_blend():
    # at a partial mask the response follows the gamma-gain curve, above the straight blend to white
    x = np.full((64, 64, 3), 80, np.uint8)
    blob = {"x": 0.5, "y": 0.5, "a": 1.0, "b": 1.0, "angle": 0.0, "peak": 0.4}
    p = {"mode": MODE, "blobs": [blob], "scale": 5.0, "gamma": 0.5, "gain": 1.8, "tint": [1.0, 1.0, 1.0]}
    r = ck.replay(x, p)
    m = float(r.mask[32, 32])
    assert 0.3 < m < 0.41
    linear = 80 + m * (255 - 80)
    A = min(255.0, 255 * 1.8 * (80 / 255) ** 0.5)
    expected = (1 - m) ** 2 * 80 + 2 * m * (1 - m) * A + m * m * 255
    assert r.data[32, 32, 0] == pytest.approx(expected, abs=1.0)
    assert r.data[32, 32, 0] > linear + 10


def test_bloom_streak_is_directional():
    x = np.zeros((201, 201, 3), np.uint8)
    core = {"x": 0.5, "y": 0.5, "a": 0.05, "b": 0.05, "angle": 0.0, "peak": 2.0}
    streak = {"x": 0.5, "y": 0.5, "a": 0.2, "b": 0.02, "angle": 0.0, "peak": 1.0}
    p = {"mode": MODE, "blobs": [core, streak], "scale": 1.0, "gamma": 0.5, "gain": 1.8, "tint": [1.0, 0.95, 0.85]}
    r = ck.replay(x, p)
    along, across = (r.mask[100] > 0).sum(), (r.mask[:, 100] > 0).sum()
    assert along > 2.5 * across
    assert r.data[100, 100, 2] < 255 or r.data[100, 100, 0] == 255  # warm tint or full saturation
    # rotating the streak by 90 degrees swaps the axes
    p["blobs"][1] = dict(streak, angle=np.pi / 2)
    r = ck.replay(x, p)
    assert (r.mask[:, 100] > 0).sum() > 2.5 * (r.mask[100] > 0).sum()


@pytest.mark.parametrize("size", [(4, 4), (5, 9), (48, 96)])
def test_eval_target_on_tiny_frames(size):
    r = ck.corrupt(camera_frame(0, *size), MODE, K=70.0, seed=1)
    assert abs(r.K - 70.0) <= 0.25 and np.all(r.data >= camera_frame(0, *size))
