"""camera/signal_drop: blackout, whiteout and snow; K = 100 * strength."""

import numpy as np
import pytest

import corruptkit as ck

from _frames import camera_frame


@pytest.mark.parametrize("variant,check", [("blackout", lambda d: d.max() == 0), ("whiteout", lambda d: d.min() == 255)])
def test_full_strength_destroys_the_scene(variant, check):
    x = camera_frame(0)
    r = ck.replay(x, {"mode": "camera/signal_drop", "variant": variant, "strength": 1.0, "noise_seed": 1})
    assert check(r.data) and r.K == 100.0


def test_snow_follows_luminance():
    x = np.zeros((64, 64, 3), np.uint8)
    x[:, 32:] = 255
    r = ck.replay(x, {"mode": "camera/signal_drop", "variant": "snow", "strength": 1.0, "noise_seed": 3})
    dark, bright = r.data[:, :32].mean(), r.data[:, 32:].mean()
    assert bright > dark + 40
    # chromatic jitter: the channels differ pixel-wise
    assert np.abs(r.data[..., 0].astype(int) - r.data[..., 1]).mean() > 5


def test_partial_strength_is_a_blend():
    x = camera_frame(1)
    r = ck.corrupt(x, "camera/signal_drop", K=40.0, seed=0)
    assert np.allclose(r.mask, 0.4) and abs(r.K - 40.0) < 1e-6
