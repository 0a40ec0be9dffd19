"""camera/night_lowlight: exposure loss in linear light, the noise of the auto-exposure gain, tone roll-off."""

import math

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera.night_lowlight import READ_OFFSET, READ_SLOPE, sensor_model, tone_table

from _frames import camera_frame

MODE = "camera/night_lowlight"
P = {
    "floor": 0.05,
    "gamma": 1.0,
    "warm_r": 0.2,
    "warm_g": 0.05,
    "warm_b": 0.4,
    "contrast": 0.4,
    "lift": 0.02,
    "max_gain": 16.0,
    "electrons": 3000.0,
    "read_offset": 0.0,
    "noise_seed": 11,
}


def _night(x, s, **over):
    return ck.replay(x, {"mode": MODE, **P, **over, "strength": s})


def test_darkens_monotonically_with_K_and_mask_is_uniform():
    x = camera_frame(1)
    means = []
    for K in (30.0, 45.0, 60.0):
        r = ck.corrupt(x, MODE, K=K, seed=2)
        assert np.all(r.mask == np.float32(K / 100))
        means.append(r.data.mean())
    assert x.mean() > means[0] > means[1] > means[2]
    assert means[2] < 0.5 * x.mean()


def test_warm_shift_raises_red_over_blue():
    x = np.full((32, 32, 3), 200, np.uint8)
    r = _night(x, 0.5)
    red, green, blue = (r.data[..., c].mean() for c in range(3))
    assert red > green > blue


def test_black_level_lifts_and_contrast_rolls_off():
    x = np.zeros((8, 16, 3), np.uint8)
    x[:, 8:] = 255
    r = _night(x, 0.6)
    dark, bright = r.data[:, :8, 1].mean(), r.data[:, 8:, 1].mean()
    assert dark > 0  # veiling glare / black floor
    assert (bright - dark) / (bright + dark) < 0.95  # Michelson contrast below 1


def test_sensor_model_hand_values():
    brightness, warm, shot, read = sensor_model(0.5, P)
    assert brightness == pytest.approx(0.05**0.5)
    assert shot == pytest.approx(16.0**0.5 / 3000.0)
    assert read == pytest.approx(math.exp(READ_SLOPE * math.log(shot) + READ_OFFSET))
    assert np.allclose(warm, [1.1, 1.025, 0.8])


def test_tone_table_is_a_monotone_response():
    t = tone_table(0.5, 0.2, P).astype(int)
    assert np.all(np.diff(t) >= 0) and t[0] > 0 and t[-1] < 255


def test_noise_grows_as_the_scene_darkens():
    # a flat grey wall: relative noise (std / mean) rises with the gain auto-exposure applies
    x = np.full((96, 128, 3), 120, np.uint8)
    cv = [(d.std() / d.mean()) for d in (_night(x, s).data[..., 1].astype(float) for s in (0.2, 0.4, 0.6, 0.8))]
    assert all(a < b for a, b in zip(cv, cv[1:]))
    assert cv[0] > 0.01  # real sensor noise, not quantisation only


def test_same_seed_higher_K_scales_the_same_noise():
    x = np.full((64, 64, 3), 140, np.uint8)
    a, b = _night(x, 0.4).data.astype(float), _night(x, 0.6).data.astype(float)
    na, nb = a - np.median(a, axis=(0, 1)), b - np.median(b, axis=(0, 1))
    sel = (np.abs(na) >= 1) & (np.abs(nb) >= 1)
    assert (np.sign(na[sel]) == np.sign(nb[sel])).mean() > 0.9
    other = _night(x, 0.6, noise_seed=12).data.astype(float)
    no = other - np.median(other, axis=(0, 1))
    sel = (np.abs(no) >= 1) & (np.abs(nb) >= 1)
    assert abs((np.sign(no[sel]) == np.sign(nb[sel])).mean() - 0.5) < 0.1  # another seed: independent


def test_noise_table_entries_hand_computed():
    from corruptkit.camera._ops import srgb_eotf
    from corruptkit.camera.night_lowlight import TABLE, Z_LEVELS, _z_levels, noise_table

    s = 0.6
    brightness, warm, shot, read = sensor_model(s, P)
    table = noise_table(s, brightness, warm, shot, read, P)
    tone = tone_table(s, brightness, P)
    z = _z_levels()
    assert table.shape == (3 * Z_LEVELS * 256,) and abs(z.mean()) < 1e-6 and z.std() == pytest.approx(1.0, abs=1e-5)
    for c, x, k in ((0, 200, 0), (1, 17, 40), (2, 128, 63), (1, 0, 10)):
        mean = brightness * warm[c] * srgb_eotf(x / 255.0) ** (1 + s * P["gamma"])
        y = min(max(mean + math.sqrt(shot * mean + read) * z[k], 0.0), 1.0)
        assert table[(c * Z_LEVELS + k) * 256 + x] == tone[int(round(math.sqrt(y) * (TABLE - 1)))]


def test_each_sample_reads_its_channel_level_and_code_from_the_table():
    # the kernel's interleaved 16-bit index: low byte the clean code, high byte 64 c + the top 6 bits of the sample's byte
    from corruptkit._kernels import uniform_field
    from corruptkit.camera.night_lowlight import Z_BITS, Z_LEVELS, noise_table

    x = camera_frame(3, 24, 36)
    s = 0.55
    out = _night(x, s).data
    table = noise_table(s, *sensor_model(s, P), {**P, "strength": s})
    k = uniform_field(x.shape, P["noise_seed"]) >> (8 - Z_BITS)
    c = np.arange(3)[None, None, :]
    assert np.array_equal(out, table[(c * Z_LEVELS + k.astype(int)) * 256 + x])


def test_sampler_draws_are_numpys_uniform_log_uniform_and_normal():
    # the sampler reads rng.random() doubles and 0 + sd * standard_normal() for what
    # rng.uniform / exp(rng.uniform(log lo, log hi)) / rng.normal(0, sd) draw: the same values
    from corruptkit.camera.night_lowlight import _NAMES, _RANGES, ELECTRONS, MAX_GAIN, READ_SPREAD, NightLowlight
    from corruptkit.rng import make_rng

    for seed in range(200):
        ref = make_rng(seed)
        want = {n: ref.uniform(lo, hi) for n, (lo, hi) in zip(_NAMES, _RANGES)}
        want["max_gain"] = math.exp(ref.uniform(math.log(MAX_GAIN[0]), math.log(MAX_GAIN[1])))
        want["electrons"] = math.exp(ref.uniform(math.log(ELECTRONS[0]), math.log(ELECTRONS[1])))
        want["read_offset"] = float(np.clip(ref.normal(0.0, READ_SPREAD), -3 * READ_SPREAD, 3 * READ_SPREAD))
        got = NightLowlight.sample(np.zeros((4, 4, 3), np.uint8), rng=make_rng(seed), K_target=30.0)
        for k, v in want.items():
            assert got[k] == v, k  # the same doubles, not merely close
