"""camera/color_shift: a white-balance error along the Planckian locus (diagonal, in linear light) plus tone drift."""

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera._ops import srgb_eotf
from corruptkit.camera.color_shift import _LUMA, planckian_xy, shift_lut, wb_gains, white_rgb

from _frames import camera_frame

MODE = "camera/color_shift"


def test_warm_or_cool_shift_changes_the_channel_balance():
    x = np.full((32, 32, 3), 128, np.uint8)
    seen = set()
    for seed in range(12):
        r = ck.corrupt(x, MODE, K=7.0, seed=seed)
        red_minus_blue = r.data[..., 0].mean() - r.data[..., 2].mean()
        warm = r.params["mired"] > 0
        seen.add(warm)
        assert (red_minus_blue > 3) if warm else (red_minus_blue < -3)
    assert seen == {True, False}


def test_larger_K_drifts_further():
    x = camera_frame(5)
    dev = [np.abs(ck.corrupt(x, MODE, K=K, seed=1).data.astype(float) - x).mean() for K in (1.0, 4.0, 7.0, 11.0)]
    assert 0 < dev[0] < dev[1] < dev[2] < dev[3]
    assert dev[0] > 0.5  # even K = 1 % is a visible calibration error


def test_planckian_locus_hand_values():
    # Kim et al. 2002 at 6500 K and CIE illuminant A (2856 K): x, y to 1e-3
    assert np.allclose(planckian_xy(6500.0), (0.3135, 0.3237), atol=1e-3)
    assert np.allclose(planckian_xy(2856.0), (0.4476, 0.4074), atol=1e-3)
    # linear sRGB of D65's temperature is nearly neutral; a tungsten white is red-heavy
    w = white_rgb(6504.0)
    assert np.abs(w / w.mean() - 1).max() < 0.05
    a = white_rgb(2856.0)
    assert a[0] > a[1] > a[2]


def test_gains_are_diagonal_luminance_neutral_and_follow_the_mired_sign():
    assert np.allclose(wb_gains(0.0, 700.0, 0.05), 1.0)
    for s, mired in ((0.05, 700.0), (0.05, -700.0), (0.11, 1000.0)):
        g = wb_gains(s, mired, 0.0)
        assert float(_LUMA @ g) == pytest.approx(1.0)
        assert (g[0] > 1 > g[2]) if mired > 0 else (g[0] < 1 < g[2])
    # a green tint raises green against red and blue
    g = wb_gains(0.1, 0.0, 0.08)
    assert g[1] > g[0] and g[1] > g[2]


def test_the_fault_is_a_per_channel_gain_in_linear_light_without_cross_talk():
    p = {"mired": 600.0, "tint": 0.03, "log_gamma": [0.0, 0.0, 0.0], "log_contrast": 0.0}
    lut = shift_lut(0.05, p)[0].astype(float)  # (256, 3)
    codes = np.arange(40, 200)
    ratio = srgb_eotf(lut[codes] / 255.0) / srgb_eotf(codes / 255.0)[:, None]
    assert np.allclose(ratio, wb_gains(0.05, 600.0, 0.03)[None, :], rtol=0.03)
    # each output channel is a function of its own input channel only
    x = camera_frame(3)
    y = x.copy()
    y[..., 0] = 255 - y[..., 0]
    p = {**p, "strength": 0.07, "mode": MODE}
    a, b = ck.replay(x, p).data, ck.replay(y, p).data
    assert np.array_equal(a[..., 1:], b[..., 1:]) and not np.array_equal(a[..., 0], b[..., 0])


def test_uniform_mask():
    r = ck.corrupt(camera_frame(1), MODE, K=5.0, seed=3)
    assert np.all(r.mask == np.float32(0.05))


def test_shift_lut_is_the_textbook_pipeline_bit_for_bit():
    # the in-place table (oetf written out, cv2's saturating round) against the formula on whole arrays
    import math

    from corruptkit.camera._ops import srgb_oetf

    rng = np.random.default_rng(3)
    lin = srgb_eotf(np.arange(256) / 255.0)[:, None]
    for _ in range(200):
        s = float(rng.choice([rng.uniform(0, 0.12), rng.uniform(0, 1)]))
        p = {"mired": float(rng.uniform(-5000, 5000)), "tint": float(rng.uniform(-1, 1)),
             "log_gamma": rng.uniform(-10, 10, 3).tolist(), "log_contrast": float(rng.uniform(0, 20))}
        e = srgb_oetf(lin * wb_gains(s, p["mired"], p["tint"])[None, :])
        e = e ** np.exp(s * np.asarray(p["log_gamma"]))[None, :]
        e = 0.5 + (e - 0.5) * math.exp(-s * p["log_contrast"])
        ref = np.clip(np.rint(255.0 * e), 0, 255).astype(np.uint8).reshape(1, 256, 3)
        assert np.array_equal(shift_lut(s, p), ref)


@pytest.mark.parametrize("shape", [(1, 1), (3, 5), (7, 2), (2, 2), (4, 6), (160, 704), (375, 1242)])
def test_grouped_lut_is_the_per_pixel_table(shape):
    # the kernel reads groups of 8 / 4 / 2 / 1 pixels as 24 / 12 / 6 / 3 channels: the same bytes as the plain LUT
    import cv2

    from corruptkit.camera.color_shift import ColorShift

    rng = np.random.default_rng(sum(shape))
    wide = rng.integers(0, 256, (shape[0], 2 * shape[1], 3), dtype=np.uint8)
    p = ck.corrupt(wide, MODE, K=6.0, seed=2).params
    for x in (np.ascontiguousarray(wide[:, : shape[1]]), wide[:, ::2]):  # contiguous and strided
        assert np.array_equal(ColorShift.apply(x, p)[0], cv2.LUT(np.ascontiguousarray(x), shift_lut(p["strength"], p)))
