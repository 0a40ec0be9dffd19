"""camera/night_lowlight: gain loss, gamma, warm white balance and contrast roll-off, one LUT."""

import numpy as np

import corruptkit as ck
from corruptkit.camera.night_lowlight import night_lut

from _frames import camera_frame

MODE = "camera/night_lowlight"


def test_darkens_monotonically_with_K_and_mask_is_uniform():
    x = camera_frame(1)
    means = []
    for K in (30.0, 45.0, 60.0):
        r = ck.corrupt(x, MODE, K=K, seed=2)
        assert np.all(r.mask == np.float32(K / 100))
        means.append(r.data.mean())
    assert x.mean() > means[0] > means[1] > means[2]
    assert means[2] < 0.4 * x.mean()


def test_warm_shift_raises_red_over_blue():
    x = np.full((32, 32, 3), 200, np.uint8)
    r = ck.corrupt(x, MODE, K=50.0, seed=3)
    red, green, blue = (r.data[..., c].mean() for c in range(3))
    assert red > green > blue


def test_black_level_lifts_and_contrast_rolls_off():
    x = np.zeros((8, 16, 3), np.uint8)
    x[:, 8:] = 255
    r = ck.corrupt(x, MODE, K=60.0, seed=4)
    dark, bright = r.data[:, :8, 1].mean(), r.data[:, 8:, 1].mean()
    assert dark > 0  # veiling glare / black floor
    assert (bright - dark) / (bright + dark) < 0.95  # Michelson contrast below 1


def test_lut_is_identity_at_zero_and_nonlinear_in_between():
    p = {"floor": 0.05, "gamma": 1.0, "warm_r": 0.2, "warm_g": 0.05, "warm_b": 0.4, "contrast": 0.4, "lift": 0.02}
    assert np.array_equal(night_lut(0.0, p)[0, :, 1], np.arange(256))
    g = night_lut(0.5, p)[0, :, 1].astype(float)
    assert np.all(np.diff(g) >= 0)  # still a monotone response
    # not an affine map of the input: the gamma bends it
    fit = np.polyval(np.polyfit(np.arange(256), g, 1), np.arange(256))
    assert np.abs(fit - g).max() > 2
