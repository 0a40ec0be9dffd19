"""camera/motion_blur: an anti-aliased line kernel in linear light, capped by angular rate x exposure."""

import math

import cv2
import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera._ops import decode_srgb, encode_srgb
from corruptkit.camera import motion_blur
from corruptkit.camera.motion_blur import _DFT_AREA, _line, _pieces, _plan, blur_encode, blur_srgb, directional_blur, line_kernel, max_length, streak

from _frames import camera_frame

MODE = "camera/motion_blur"


def _blur(x, s, angle, **over):
    return ck.replay(x, {"mode": MODE, "angle": angle, "radial": 0.0, "vp_x": 0.5, "vp_y": 0.45, **over, "strength": s}).data


def _lines():
    x = np.zeros((120, 600, 3), np.uint8)
    x[60, :] = 255  # a horizontal line
    x[:, 300] = 255  # a vertical line
    return x


def test_length_cap_is_angular_rate_times_exposure_times_focal_length():
    # 2 rad/s x 1/30 s x f, f = W / 2 for a 90 deg field of view
    assert max_length(704) == pytest.approx(2.0 / 30.0 * 352.0)
    assert max_length(1242) == pytest.approx(1242 / 30.0)


def test_blurs_along_its_angle_and_not_across():
    x = _lines()
    horizontal = _blur(x, 0.8, 0.0)[..., 0].astype(int)
    vertical = _blur(x, 0.8, math.pi / 2)[..., 0].astype(int)
    # a horizontal blur leaves the horizontal line sharp (one row) and smears the vertical one sideways
    assert np.all(horizontal[60, 10:250] == 255) and np.all(horizontal[57, 10:250] == 0)
    assert horizontal[30, 297:304].min() > 0 and horizontal[30, 300] < 200
    # and the vertical blur does the opposite
    assert np.all(vertical[10:50, 300] == 255) and np.all(vertical[10:50, 297] == 0)
    assert vertical[58:63, 100].min() > 0 and vertical[60, 100] < 200
    # the smear length is L = s * L_max
    L = 0.8 * max_length(600)
    assert abs((horizontal[30] > 0).sum() - L) <= 3


def test_highlights_streak_in_linear_light():
    # a white line blurred over L pixels keeps 1/L of its light per pixel: encoded, far above 255/L
    x = _lines()
    L = 0.8 * max_length(600)
    streak = _blur(x, 0.8, 0.0)[30, 290:310, 0].astype(float)
    linear = ((streak / 255 + 0.055) / 1.055) ** 2.4
    assert streak.max() > 2 * 255 / L
    assert linear.sum() == pytest.approx(1.0, rel=0.1)  # light is conserved in linear, not in codes


def test_diagonal_blur_follows_the_diagonal():
    x = np.zeros((101, 101, 3), np.float32)
    x[50, 50] = 1.0
    out = directional_blur(x, line_kernel(20.0, math.pi / 4))[..., 0]
    ys, xs = np.nonzero(out > 1e-6)
    # the point spreads along y = x (image rows grow downward: angle pi/4 is down-right)
    assert np.corrcoef(ys, xs)[0, 1] > 0.95


@pytest.mark.parametrize("angle", [0.0, 0.3, math.pi / 4, 1.2, math.pi / 2, 2.6])
@pytest.mark.parametrize("length", [0.0, 0.7, 6.5, 21.0, 40.0])
def test_kernel_pieces_match_a_plain_convolution(angle, length):
    x = decode_srgb(camera_frame(2, 90, 130))
    k = line_kernel(length, angle)
    assert k.sum() == pytest.approx(1.0, abs=1e-5) and k.min() >= 0
    ref = cv2.filter2D(x.astype(np.float64), -1, k.astype(np.float64), borderType=cv2.BORDER_REFLECT_101)
    assert np.abs(directional_blur(x, k) - ref).max() <= 1e-5


@pytest.mark.parametrize("angle", [0.0, 0.3, math.pi / 4, 1.2, 2.6])
@pytest.mark.parametrize("length", [0.7, 6.5, 21.0, 40.0])
def test_the_srgb_paths_match_decode_then_blur(angle, length):
    # blur_srgb pads the 8-bit frame before decoding; blur_encode scales the last sum to 16-bit codes in one pass
    x = camera_frame(4, 70, 150)
    k, box = _line(length, angle)
    rows, cols = np.nonzero(k)
    assert box == (rows.min(), rows.max(), cols.min(), cols.max()) and np.array_equal(k, line_kernel(length, angle))
    linear = blur_srgb(x, k, box).copy()  # a scratch array: blur_encode reuses it
    assert np.array_equal(linear, directional_blur(decode_srgb(x), k))
    diff = np.abs(blur_encode(x, k, box).astype(int) - encode_srgb(linear))
    assert diff.max() <= 1 and diff.mean() < 1e-3


@pytest.mark.parametrize("angle", [0.1, 0.5, math.pi / 4, 1.4])
def test_pieces_are_below_the_dft_size_and_cover_every_tap_once(angle):
    k = line_kernel(45.0, angle)
    covered = np.zeros(k.shape)
    for r0, c0, sub in _pieces(k):
        assert sub.size < _DFT_AREA
        covered[r0 : r0 + sub.shape[0], c0 : c0 + sub.shape[1]] += sub
    assert np.array_equal(covered, k)


def _moments(k, angle):
    """Weight, centroid (along, across) and variances (along, across) of a centred kernel."""
    r = k.shape[0] // 2
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    along, across = xx * math.cos(angle) + yy * math.sin(angle), -xx * math.sin(angle) + yy * math.cos(angle)
    w = k.sum()
    ma, mc = (k * along).sum() / w, (k * across).sum() / w
    return w, ma, mc, (k * (along - ma) ** 2).sum() / w, (k * (across - mc) ** 2).sum() / w


@pytest.mark.parametrize("angle", [0.05, 0.2, 0.6, math.pi / 4, 1.3, 2.5])
def test_long_lines_factor_into_a_short_line_and_its_copies(angle):
    from scipy.signal import convolve2d

    L = 45.0
    assert len(_plan(L, 0.0)) == 1  # lines that fit one filter2D call stay whole
    stages = _plan(L, angle)
    assert len(stages) == 2
    composite = convolve2d(stages[0][0].astype(np.float64), stages[1][0].astype(np.float64))
    w, ma, mc, va, vc = _moments(composite, angle)
    w0, _, _, va0, vc0 = _moments(line_kernel(L, angle).astype(np.float64), angle)
    # the line's weight, centroid and length; across it at most 0.27 px**2 more spread, along it 0.54 (of 169)
    assert w == pytest.approx(1.0, abs=1e-5) and abs(ma) < 1e-5 and abs(mc) < 1e-5
    assert va0 - 1e-3 <= va <= va0 + 0.54 and vc <= min(vc0 + 0.27, 0.42)
    if angle == math.pi / 4:
        assert vc == pytest.approx(vc0, abs=1e-6)  # the copies land on the line's own pixels
    # and the two stages run that composite kernel exactly, borders included
    x = camera_frame(5, 70, 150)
    ref = cv2.filter2D(decode_srgb(x).astype(np.float64), -1, composite, borderType=cv2.BORDER_REFLECT_101)
    assert np.abs(streak(x, L, angle, encode=False) - ref).max() <= 1e-5
    diff = np.abs(streak(x, L, angle).astype(int) - encode_srgb(ref.astype(np.float32)))
    assert diff.max() <= 1 and diff.mean() < 1e-3


def test_kernel_is_continuous_in_length_and_identity_at_zero():
    k0 = line_kernel(0.0, 1.0)
    assert k0[k0.shape[0] // 2, k0.shape[1] // 2] == 1.0 and k0.sum() == 1.0
    for L in (0.5, 3.0, 9.99):
        a, b = line_kernel(L, 0.4), line_kernel(L + 1e-3, 0.4)
        if a.shape == b.shape:
            assert np.abs(a - b).max() < 1e-3


def test_radial_component_streaks_away_from_the_vanishing_point():
    x = np.zeros((200, 600, 3), np.uint8)
    x[100, 300] = 255  # at the vanishing point: no radial streak
    x[100, 560] = 255  # right of it: streaks horizontally (radially)
    x[20, 300] = 255  # above it: streaks vertically

    def extent(img, rows, cols):
        patch = img[rows, cols, 0] > 0
        return (patch.any(axis=1)).sum(), (patch.any(axis=0)).sum()  # (vertical, horizontal)

    shake = _blur(x, 0.3, math.pi / 2)  # a vertical shake of 6 px
    both = _blur(x, 0.3, math.pi / 2, radial=2.0, vp_x=0.5, vp_y=0.5)
    right, up, centre = (slice(80, 121), slice(520, 600)), (slice(0, 60), slice(270, 331)), (slice(90, 111), slice(290, 311))
    assert extent(both, *right)[1] >= extent(shake, *right)[1] + 6  # longer along the radius (x)
    assert extent(both, *right)[0] <= extent(shake, *right)[0] + 3  # bilinear resampling: +-1 px
    assert extent(both, *up)[0] >= extent(shake, *up)[0] + 3  # longer along the radius (y)
    assert extent(both, *up)[1] <= extent(shake, *up)[1] + 3
    assert extent(both, *centre) == pytest.approx(extent(shake, *centre), abs=2)


def test_mask_is_the_uniform_blur_extent():
    r = ck.corrupt(camera_frame(3), MODE, K=50.0, seed=1)
    assert np.all(r.mask == np.float32(0.5)) and r.K == pytest.approx(50.0, abs=1e-4)
    assert r.data.std() < camera_frame(3).std()  # blur removes high-frequency energy


@pytest.mark.parametrize("angle", [0.05, 0.6, math.pi / 4, 1.3, 2.5])
@pytest.mark.parametrize("length", [21.0, 45.0])
def test_banded_stages_give_the_same_bytes_as_the_whole_frame(angle, length, monkeypatch):
    # bands of 7 rows (the last one short) read the padded rows their outputs need: the same sums
    x = camera_frame(6, 61, 150)
    assert len(_plan(length, angle)) == (1 if (length, angle) == (21.0, 0.05) else 2)  # one filter2D call, or two stages
    monkeypatch.setattr(motion_blur, "_BAND_MIN_PIXELS", 10**9)
    whole = streak(x, length, angle)
    monkeypatch.setattr(motion_blur, "_BAND_MIN_PIXELS", 0)
    monkeypatch.setattr(motion_blur, "_BAND_ROWS", 7)
    assert np.array_equal(streak(x, length, angle), whole)
    monkeypatch.setattr(motion_blur, "_MAX_SEGMENTS", 1)  # one stage in pieces
    banded = streak(x, length, angle)
    monkeypatch.setattr(motion_blur, "_BAND_MIN_PIXELS", 10**9)
    assert np.array_equal(banded, streak(x, length, angle))


def _tent_cdf(x):
    """Integral of the unit tent max(0, 1 - |t|) from -inf to x."""
    return 0.0 if x <= -1 else 0.5 * (x + 1) ** 2 if x <= 0 else 1 - 0.5 * (1 - x) ** 2 if x <= 1 else 1.0


def test_line_taps_are_the_tent_integral_split_across():
    # reference: tap u along the major axis weighs the tent's mean over [-L_m / 2, L_m / 2]; across, it
    # splits (1 - f, f) between the rows floor(u * slope) and the next, f the fractional part
    rng = np.random.default_rng(3)
    for length, angle in [(0.0, 0.3), (0.4, 1.0), (7.3, 0.0), (12.0, math.pi / 4)] + [tuple(rng.uniform([0, -4], [50, 4])) for _ in range(40)]:
        k, _ = _line(length, angle)
        c, s = math.cos(angle), math.sin(angle)
        major_is_x = abs(c) >= abs(s)
        Lm, slope = (length * abs(c), s / c) if major_is_x else (length * abs(s), c / s)
        R = k.shape[0] // 2
        ref = np.zeros(k.shape)
        for u in range(-R, R + 1):
            w = max(0.0, 1 - abs(u)) if Lm < 1e-6 else (_tent_cdf(Lm / 2 - u) - _tent_cdf(-Lm / 2 - u)) / Lm
            v = u * slope
            for dv, share in ((math.floor(v), 1 - (v - math.floor(v))), (math.floor(v) + 1, v - math.floor(v))):
                if w > 1e-7 and share > 1e-7:
                    ref[(R + dv, R + u) if major_is_x else (R + u, R + dv)] += w * share
        assert np.abs(k - ref / ref.sum()).max() < 1e-6
