"""camera/color_shift: per-channel gamma then an affine white-balance / cross-talk / contrast transform."""

import numpy as np

import corruptkit as ck
from corruptkit.camera.color_shift import affine, gamma_lut

from _frames import camera_frame

MODE = "camera/color_shift"


def test_warm_or_cool_shift_changes_the_channel_balance():
    x = np.full((32, 32, 3), 128, np.uint8)
    seen = set()
    for seed in range(12):
        r = ck.corrupt(x, MODE, K=7.0, seed=seed)
        red_minus_blue = r.data[..., 0].mean() - r.data[..., 2].mean()
        warm = r.params["log_wb"][0] > 0
        seen.add(warm)
        assert (red_minus_blue > 3) if warm else (red_minus_blue < -3)
    assert seen == {True, False}


def test_larger_K_drifts_further():
    x = camera_frame(5)
    dev = [np.abs(ck.corrupt(x, MODE, K=K, seed=1).data.astype(float) - x).mean() for K in (1.0, 4.0, 7.0, 11.0)]
    assert 0 < dev[0] < dev[1] < dev[2] < dev[3]
    assert dev[0] > 0.5  # even K = 1 % is a visible calibration error


def test_transform_is_affine_and_identity_at_zero():
    p = {"log_wb": [3.0, 0.5, -3.0], "log_gamma": [1.0, -1.0, 0.0], "crosstalk": [0, 1, -1, 0.5, 0, 0, 0, 0.3, 0], "log_contrast": 2.0}
    assert np.allclose(affine(0.0, p), np.hstack([np.eye(3), np.zeros((3, 1))]))
    assert np.array_equal(gamma_lut(0.0, p["log_gamma"])[0, :, 0], np.arange(256))
    M = affine(0.1, p)
    c = np.exp(-0.1 * 2.0)
    # contrast roll-off about mid-grey: the offset keeps 127.5 fixed for a neutral matrix
    assert np.allclose(M[:, 3], (1 - c) * 127.5, atol=1e-4)
    assert M[0, 0] > 1.0 > M[2, 2]  # warm gains


def test_uniform_mask():
    r = ck.corrupt(camera_frame(1), MODE, K=5.0, seed=3)
    assert np.all(r.mask == np.float32(0.05))
