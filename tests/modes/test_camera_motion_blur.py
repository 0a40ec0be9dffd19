"""camera/motion_blur: an anti-aliased line kernel blurs along its angle and not across it."""

import math

import cv2
import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera.motion_blur import LMAX_FRACTION, directional_blur, line_kernel

from _frames import camera_frame

MODE = "camera/motion_blur"


def _lines():
    x = np.zeros((120, 160, 3), np.uint8)
    x[60, :] = 255  # a horizontal line
    x[:, 80] = 255  # a vertical line
    return x


def test_blurs_along_its_angle_and_not_across():
    x = _lines()
    horizontal = ck.replay(x, {"mode": MODE, "angle": 0.0, "strength": 0.8}).data[..., 0].astype(int)
    vertical = ck.replay(x, {"mode": MODE, "angle": math.pi / 2, "strength": 0.8}).data[..., 0].astype(int)
    # a horizontal blur leaves the horizontal line sharp (one row) and smears the vertical one sideways
    assert np.all(horizontal[60, 10:70] == 255) and np.all(horizontal[57, 10:70] == 0)
    assert horizontal[30, 78:83].min() > 0 and horizontal[30, 80] < 128
    # and the vertical blur does the opposite
    assert np.all(vertical[10:50, 80] == 255) and np.all(vertical[10:50, 77] == 0)
    assert vertical[58:63, 30].min() > 0 and vertical[60, 30] < 128
    # the smear length is L = s * L_max
    L = 0.8 * LMAX_FRACTION * 120
    assert abs((horizontal[30] > 0).sum() - L) <= 3


def test_diagonal_blur_follows_the_diagonal():
    x = np.zeros((101, 101, 3), np.uint8)
    x[50, 50] = 255
    k = line_kernel(20.0, math.pi / 4)
    out = directional_blur(x, k)[..., 0].astype(float)
    ys, xs = np.nonzero(out)
    # the point spreads along y = x (image rows grow downward: angle pi/4 is down-right)
    assert np.corrcoef(ys, xs)[0, 1] > 0.95


@pytest.mark.parametrize("angle", [0.0, 0.3, math.pi / 4, 1.2, math.pi / 2, 2.6])
@pytest.mark.parametrize("length", [0.0, 0.7, 6.5, 21.0, 40.0])
def test_kernel_pieces_match_a_plain_convolution(angle, length):
    x = camera_frame(2, 90, 130)
    k = line_kernel(length, angle)
    assert k.sum() == pytest.approx(1.0, abs=1e-5) and k.min() >= 0
    ref = cv2.filter2D(x.astype(np.float32), -1, k, borderType=cv2.BORDER_REFLECT_101)
    assert np.abs(directional_blur(x, k).astype(np.float32) - ref).max() <= 0.52


def test_kernel_is_continuous_in_length_and_identity_at_zero():
    k0 = line_kernel(0.0, 1.0)
    assert k0[k0.shape[0] // 2, k0.shape[1] // 2] == 1.0 and k0.sum() == 1.0
    for L in (0.5, 3.0, 9.99):
        a, b = line_kernel(L, 0.4), line_kernel(L + 1e-3, 0.4)
        if a.shape == b.shape:
            assert np.abs(a - b).max() < 1e-3


def test_mask_is_the_uniform_blur_extent():
    r = ck.corrupt(camera_frame(3), MODE, K=50.0, seed=1)
    assert np.all(r.mask == np.float32(0.5)) and r.K == pytest.approx(50.0, abs=1e-4)
    assert r.data.std() < camera_frame(3).std()  # blur removes high-frequency energy
