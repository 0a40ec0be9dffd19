"""camera/local_noise: Poisson-Gaussian sensor noise in linear light, in soft patches; M = noise amplitude."""

import math

import cv2
import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera._ops import decode_lut
from corruptkit.camera.local_noise import N_PATCHES, READ_INTERCEPT, READ_SLOPE, READ_SPREAD, SHOT

from _frames import camera_frame

MODE = "camera/local_noise"
DEC = decode_lut().ravel().astype(np.float64)


def _full_cover(shot, read, demosaic=False, seed=9, blob=None):
    # one huge flat-topped patch with peak 1: M == 1 on the whole frame
    blob = blob or {"x": 0.5, "y": 0.5, "a": 1.0, "b": 1.0, "angle": 0.0, "peak": 1.0}
    return {"mode": MODE, "blobs": [blob], "scale": 4.0, "shot": shot, "read": read, "demosaic": demosaic, "noise_seed": seed}


def test_variance_is_a_x_plus_b_in_linear_light():
    shot, read = 0.01, 1e-4
    x = np.full((200, 400, 3), 90, np.uint8)
    x[:, 200:] = 180
    r = ck.replay(x, _full_cover(shot, read))
    assert r.mask.min() == 1.0
    lin = DEC[r.data] - DEC[x]
    for code, half in [(90, lin[:, :200]), (180, lin[:, 200:])]:
        expected = math.sqrt(shot * DEC[code] + read)
        assert half.std() == pytest.approx(expected, rel=0.06)
        assert abs(half.mean()) < 0.1 * expected  # zero-mean noise (no clipping at these levels)


def test_encoded_noise_is_strongest_in_the_shadows():
    # encoded shot noise: sigma_enc ~ sqrt(a x + b) * d(sRGB)/dx, which falls with x
    x = np.repeat(np.repeat(np.array([30, 80, 140, 220], np.uint8), 100)[None, :, None], 100, axis=0).repeat(3, axis=2)
    r = ck.replay(x, _full_cover(0.005, 2e-5))
    d = r.data.astype(float) - x
    stds = [d[:, i * 100 : (i + 1) * 100].std() for i in range(4)]
    assert stds == sorted(stds, reverse=True) and stds[0] > 1.5 * stds[3]  # 13.8 against 8.1 levels by hand


def test_sampled_sensor_follows_the_brooks_iso_relation():
    for seed in range(12):
        p = ck.corrupt(camera_frame(1, 40, 60), MODE, K=20.0, seed=seed).params
        assert SHOT[0] <= p["shot"] <= SHOT[1]
        resid = math.log(p["read"]) - (READ_SLOPE * math.log(p["shot"]) + READ_INTERCEPT)
        assert abs(resid) < 5 * READ_SPREAD


def test_same_seed_higher_K_scales_the_same_noise():
    x = camera_frame(3)
    lo, hi = ck.corrupt(x, MODE, K=20.0, seed=5), ck.corrupt(x, MODE, K=40.0, seed=5)
    assert np.all(hi.mask >= lo.mask - 1e-6) and hi.K > lo.K
    da, db = lo.data.astype(int) - x, hi.data.astype(int) - x
    both = (np.abs(da) >= 1) & (np.abs(db) >= 1)
    assert both.sum() > 5000
    assert np.mean(np.sign(da[both]) == np.sign(db[both])) >= 0.9


def test_noise_does_not_depend_on_where_the_patches_are():
    # two patch layouts that both cover the centre at full strength add the same noise there
    x = np.full((120, 200, 3), 120, np.uint8)
    small = {"x": 0.5, "y": 0.5, "a": 0.2, "b": 0.2, "angle": 0.0, "peak": 1.0}
    a = ck.replay(x, _full_cover(0.01, 1e-4, demosaic=True, seed=3, blob=small))
    b = ck.replay(x, _full_cover(0.01, 1e-4, demosaic=True, seed=3))
    core = a.mask == 1.0
    assert core.sum() > 2000
    assert np.array_equal(a.data[core], b.data[core])


def test_demosaicing_correlates_neighbouring_noise():
    x = np.full((120, 200, 3), 120, np.uint8)

    def neighbour_corr(demosaic):
        d = DEC[ck.replay(x, _full_cover(0.01, 1e-4, demosaic=demosaic)).data] - DEC[x]
        return np.corrcoef(d[:, :-1].ravel(), d[:, 1:].ravel())[0, 1]

    assert abs(neighbour_corr(False)) < 0.05
    # bilinear 2x interpolation: neighbours correlate 0.9 and 0.6 alternately (0.75 on average)
    assert neighbour_corr(True) == pytest.approx(0.75, abs=0.06)
    # and the interpolated field keeps unit variance: the same std as the white one
    std = [(DEC[ck.replay(x, _full_cover(0.01, 1e-4, demosaic=d)).data] - DEC[x]).std() for d in (False, True)]
    assert std[1] == pytest.approx(std[0], rel=0.05)


def test_patches_have_soft_edges_and_bounded_support():
    x = camera_frame(3)
    r = ck.corrupt(x, MODE, K=20.0, seed=1)
    m = r.mask
    assert N_PATCHES[0] <= len(r.params["blobs"]) <= N_PATCHES[1]
    assert (m == 0).mean() > 0.3  # local: most of the frame is untouched at K = 20
    assert np.array_equal(r.data[m == 0], x[m == 0])
    edge = (m > 0) & (m < 0.5)
    assert edge.mean() > 0.02  # a soft fall-off, not a hard-edged cut-out
    assert np.abs(np.diff(m, axis=1)).max() < 0.2


def test_pixels_too_faint_for_a_level_stay_clean():
    # the amplitude is formed at half resolution, so an edge pixel's neighbours could lend it noise:
    # below QUIET (M == 0 included) the pixel-exact amplitude rounds to nothing, and the pixel stays
    from corruptkit.camera.local_noise import QUIET

    x = camera_frame(3)
    for seed in range(4):
        r = ck.corrupt(x, MODE, K=25.0, seed=seed)
        faint = r.mask < QUIET
        assert (faint & (r.mask > 0)).sum() > 50  # the soft edges have such pixels
        assert np.array_equal(r.data[faint], x[faint])
        assert not np.array_equal(r.data[~faint], x[~faint])


def test_zero_target_is_the_identity_and_tiny_frames_work():
    x = camera_frame(1, 5, 7)
    r = ck.corrupt(x, MODE, K=0.0, seed=2)
    assert r.K == 0.0 and np.array_equal(r.data, x)
    r = ck.corrupt(camera_frame(1, 4, 4), MODE, K=30.0, seed=2)
    assert abs(r.K - 30.0) <= 0.25


def test_bad_params_name_the_key():
    p = dict(_full_cover(0.01, 1e-4), demosaic=1)
    with pytest.raises(TypeError, match=r"params\['demosaic'\]"):
        ck.replay(camera_frame(0, 20, 20), p)
    p = dict(_full_cover(0.01, 1e-4), blobs=[_full_cover(0, 0)["blobs"][0]] * (N_PATCHES[1] + 1))
    with pytest.raises(ValueError, match=r"params\['blobs'\]"):
        ck.replay(camera_frame(0, 20, 20), p)


def test_field_rows_are_the_rows_of_the_whole_stream():
    # the PCG64 stream advanced past the rows before r0 gives the same bytes as drawing them all
    from corruptkit._kernels import random_bytes
    from corruptkit.camera.local_noise import _field_rows

    shape = (37, 23, 3)  # a row of 69 bytes: row starts fall at every offset within a 64-bit word
    whole = random_bytes(37 * 23 * 3, 11).reshape(shape)
    for r0, r1 in [(0, 1), (0, 37), (1, 2), (5, 9), (36, 37), (13, 30)]:
        assert np.array_equal(_field_rows(shape, r0, r1, 11), whole[r0:r1])


@pytest.mark.parametrize("demosaic", [True, False])
def test_the_noise_of_a_box_is_the_crop_of_the_full_frame_field(demosaic):
    from corruptkit.camera.local_noise import ZERO, _half_grid, amplitude_codes

    H, W = 47, 61
    rng = np.random.default_rng(0)
    # any amplitude field: on the half-resolution grid (demosaic) or per pixel
    m = rng.uniform(0.0, 1.0, _half_grid(H, W) if demosaic else (H, W)).astype(np.float32)
    full = amplitude_codes((H, W), (0, H, 0, W), 5, demosaic, m).copy()
    assert full.min() < ZERO < full.max()
    for _ in range(20):
        r0, c0 = int(rng.integers(0, H - 1)), int(rng.integers(0, W - 1))
        r1, c1 = int(rng.integers(r0 + 1, H + 1)), int(rng.integers(c0 + 1, W + 1))
        box_m = m if demosaic else m[r0:r1, c0:c1]
        assert np.array_equal(amplitude_codes((H, W), (r0, r1, c0, c1), 5, demosaic, box_m), full[r0:r1, c0:c1])


def test_zero_amplitude_adds_nothing_and_the_half_mask_follows_the_mask():
    from corruptkit.camera.local_noise import ZERO, amplitude_codes, half_mask

    H, W = 40, 50
    zero = amplitude_codes((H, W), (0, H, 0, W), 3, True, np.zeros((H // 2 + 2, W // 2 + 2), np.float32))
    assert np.all(zero == ZERO)
    # the half-resolution mask samples the same bilinear field as the full mask, between pixel pairs
    field = np.random.default_rng(1).uniform(0.0, 1.0, (6, 8)).astype(np.float32)
    mask = cv2.resize(field, (W, H), interpolation=cv2.INTER_LINEAR)
    half = half_mask(field, H, W)
    pairs = 0.5 * (mask[0::2] + mask[1::2])
    pairs = 0.5 * (pairs[:, 0::2] + pairs[:, 1::2])
    assert np.abs(half[1:-1, 1:-1] - pairs).max() < 0.05


def test_output_does_not_depend_on_the_strip_size(monkeypatch):
    # strips of rows (down to strips of a single pixel, which take the numpy path) write the same bytes
    from corruptkit.camera import local_noise

    x = camera_frame(2, 60, 90)
    p = ck.corrupt(x, MODE, K=30.0, seed=3).params
    ref = ck.replay(x, p).data
    for strip in (3, 40, 1000):
        monkeypatch.setattr(local_noise, "STRIP", strip)
        assert np.array_equal(ck.replay(x, p).data, ref)
    # an 8 x 1 frame: one 8-pixel strip (cv2) against eight 1-pixel strips (numpy)
    thin = camera_frame(2, 8, 1)
    q = _full_cover(0.01, 1e-4, demosaic=True, seed=4)
    monkeypatch.setattr(local_noise, "STRIP", 1 << 30)
    whole = ck.replay(thin, q).data
    monkeypatch.setattr(local_noise, "STRIP", 3)
    assert np.array_equal(ck.replay(thin, q).data, whole) and not np.array_equal(whole, thin)
