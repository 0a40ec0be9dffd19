"""How honest the camera masks are (corruptkit.fidelity, benchmarks/fidelity_camera.py), as tests.

The metric functions on hand-built cases first, then the goals of issue #10 over the registry's camera
modes on small structured frames, so a regression in any mode's physics fails CI.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import corruptkit as ck
from corruptkit import fidelity as F

from _frames import camera_frame

CAMERA = [m for m in ck.modes() if m.startswith("camera/")]
LOST_MODES = ("camera/signal_drop", "camera/local_occlusion", "camera/local_exposure_pulse")
NOISE_MODES = ("camera/local_noise", "camera/night_lowlight")
LOCAL = [m for m in CAMERA if ck.get_mode(m).spec.scope == "local"]


# --- the metrics on hand-built cases ---------------------------------------------------------------


def test_leakage_is_one_for_the_scene_zero_for_unrelated_or_constant_frames():
    x = camera_frame(0, 96, 160)
    full = np.ones(x.shape[:2], np.float32)
    assert F.leakage(x, x, full) == pytest.approx(1.0)
    assert F.leakage(x, 255 - x, full) == pytest.approx(-1.0, abs=1e-3)
    assert F.leakage(x, np.zeros_like(x), full) == 0.0
    noise = np.random.default_rng(0).integers(0, 256, x.shape, dtype=np.uint8)
    assert abs(F.leakage(x, noise, full)) < 0.15
    assert F.leakage(x, x, np.zeros(x.shape[:2], np.float32)) is None  # nothing claimed lost


def test_damage_by_mask_bins_hand_computed():
    x = np.full((10, 10, 3), 100, np.uint8)
    y = x.copy()
    m = np.zeros((10, 10), np.float32)
    m[:, 5:] = 1.0
    y[:, 5:] = 130  # 30 levels where M = 1
    rows = F.damage_by_mask(x, y, m)
    assert [(r["lo"], r["damage"], r["pixels"]) for r in rows] == [(0.0, 0.0, 0.5), (F.LOST, 30.0, 0.5)]


def test_tone_inversion_undoes_a_tone_curve_but_not_noise():
    x = camera_frame(1, 96, 160)
    curve = np.clip(np.rint(255 * (np.arange(256) / 255) ** 1.8 * 0.6 + 20), 0, 255).astype(np.uint8)
    toned = curve[x]
    assert F.tone_inversion_rmse(x, toned) < 3.0
    noisy = np.clip(toned + np.random.default_rng(1).normal(0, 8, x.shape), 0, 255).astype(np.uint8)
    assert F.tone_inversion_rmse(x, noisy) > 8.0


def test_added_noise_removes_any_per_channel_tone_curve():
    x = camera_frame(2, 96, 160)
    lut = np.clip(255 - np.arange(256) // 2, 0, 255).astype(np.uint8)
    assert np.abs(F.added_noise(x, lut[x])).max() < 1e-4
    z = np.random.default_rng(2).normal(0, 6, x.shape)
    n = F.added_noise(x, np.clip(x + z, 0, 255).astype(np.uint8))
    assert 4.5 < n.std() < 7.0


@given(st.floats(0.1, 4.0), st.integers(0, 10_000))
@settings(max_examples=20, deadline=None)
def test_sign_agreement_of_a_scaled_noise_is_one_and_of_independent_noise_one_half(scale, seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 5, 20_000)
    assert F.sign_agreement(a, scale * a, min_level=0.5) == 1.0
    assert abs(F.sign_agreement(a, rng.normal(0, 5, 20_000), min_level=0.5) - 0.5) < 0.05


def test_mask_superset_and_noise_by_intensity_hand_computed():
    lo = np.zeros((4, 4), np.float32)
    lo[:2] = 0.5
    hi = lo.copy()
    hi[:2, :2] = 0.9
    assert F.mask_superset(lo, hi) == 1.0
    hi[0, 3] = 0.2
    assert F.mask_superset(lo, hi) == pytest.approx(7 / 8)
    assert F.mask_superset(np.zeros((4, 4), np.float32), hi) is None
    x = np.zeros((100, 100, 3), np.uint8)
    x[:, 50:] = 220
    noise = np.zeros(x.shape, np.float32)
    noise[:, :50] = np.random.default_rng(3).normal(0, 10, (100, 50, 3))
    noise[:, 50:] = np.random.default_rng(4).normal(0, 2, (100, 50, 3))
    rows = F.noise_by_intensity(x, noise * 0.5, np.full((100, 100), 0.5, np.float32))
    assert [r["lo"] for r in rows] == [0, 192]
    assert rows[0]["std"] == pytest.approx(10, rel=0.05) and rows[1]["std"] == pytest.approx(2, rel=0.05)


# --- the goals, over the registry's camera modes ---------------------------------------------------


def _frame(seed: int = 4) -> np.ndarray:
    return camera_frame(seed, 160, 704)


def _K(mode: str) -> tuple[float, float, float]:
    spec = ck.get_mode(mode).spec
    return (*spec.train_K, spec.eval_K)


@pytest.mark.parametrize("mode", CAMERA)
def test_damage_is_zero_at_M0_and_rises_with_M(mode):
    x = _frame()
    lo, hi, ev = _K(mode)
    r = ck.corrupt(x, mode, K=max(hi, ev), seed=1)
    bins = F.damage_by_mask(x, r.data, r.mask)
    if bins[0]["lo"] == 0.0:
        assert bins[0]["damage"] == 0.0
    damaged = [b for b in bins if b["lo"] > 0.0 and b["pixels"] >= 0.01]
    assert damaged and damaged[-1]["damage"] > 0.5
    if len(damaged) > 1:
        assert damaged[-1]["damage"] > damaged[0]["damage"]


@pytest.mark.parametrize("mode", [m for m in LOST_MODES if m in CAMERA])
@pytest.mark.parametrize("seed", range(4))
def test_no_leakage_where_the_scene_is_claimed_lost(mode, seed):
    x = _frame(seed)
    _, hi, ev = _K(mode)
    measured = []
    for K in sorted({hi, ev}):
        r = ck.corrupt(x, mode, K=K, seed=seed)
        leak = F.leakage(x, r.data, r.mask)
        if leak is not None:
            assert leak <= 0.2, f"{mode} K={K} seed={seed}: leakage {leak:.3f} where M >= {F.LOST}"
            measured.append(leak)
    if mode == "camera/signal_drop":
        assert measured  # M = 1 everywhere at K = 100


@pytest.mark.parametrize("variant", ["blackout", "whiteout", "snow"])
@pytest.mark.parametrize("s", [0.995, 0.999, 1.0])
def test_signal_drop_leaks_nothing_in_any_variant(variant, s):
    x = _frame(5)
    r = ck.replay(x, {"mode": "camera/signal_drop", "variant": variant, "strength": s, "noise_seed": 9})
    assert F.leakage(x, r.data, r.mask) <= 0.2


def test_night_lowlight_is_not_invertible_by_a_tone_curve():
    for seed in range(3):
        for x in (_frame(6), camera_frame(7, 160, 704)):
            r = ck.corrupt(x, "camera/night_lowlight", K=60.0, seed=seed)
            assert F.tone_inversion_rmse(x, r.data) >= 8.0


def test_partial_signal_drop_is_not_invertible_by_a_tone_curve():
    x = _frame(8)
    rmse = [F.tone_inversion_rmse(x, ck.corrupt(x, "camera/signal_drop", K=K, seed=3).data) for K in (30.0, 50.0, 80.0)]
    assert rmse[0] > 1.0 and rmse[1] > 5.0 and rmse[2] > 20.0
    assert rmse == sorted(rmse)


@pytest.mark.parametrize("mode", [m for m in NOISE_MODES if m in CAMERA])
@pytest.mark.parametrize("seed", range(3))
def test_same_seed_higher_K_is_the_same_noise_stronger(mode, seed):
    x = _frame(seed)
    lo, hi, _ = _K(mode)
    a, b = ck.corrupt(x, mode, K=lo, seed=seed), ck.corrupt(x, mode, K=hi, seed=seed)
    agree = F.sign_agreement(F.added_noise(x, a.data, a.mask), F.added_noise(x, b.data, b.mask))
    assert agree is not None and agree >= 0.9


@pytest.mark.parametrize("mode", LOCAL)
@pytest.mark.parametrize("seed", range(3))
def test_same_seed_higher_K_grows_the_same_mask(mode, seed):
    x = _frame(seed)
    lo, hi, ev = _K(mode)
    masks = [ck.corrupt(x, mode, K=K, seed=seed).mask for K in sorted({lo, hi, ev})]
    for m_lo, m_hi in zip(masks, masks[1:]):
        assert F.mask_superset(m_lo, m_hi) >= 0.999


@pytest.mark.parametrize("mode", [m for m in NOISE_MODES if m in CAMERA])
def test_added_noise_is_larger_in_the_shadows_than_in_the_highlights(mode):
    x = _frame(9)
    _, _, ev = _K(mode)
    for seed in range(2):
        r = ck.corrupt(x, mode, K=ev, seed=seed)
        rows = F.noise_by_intensity(x, F.added_noise(x, r.data, r.mask), r.mask)
        shadows = [q["std"] for q in rows if q["hi"] < 128]
        highs = [q["std"] for q in rows if q["lo"] >= 192]
        assert shadows and highs and max(shadows) > np.mean(highs)
