"""The secant severity solver of the local camera modes (corruptkit.camera._blobs, ``guess=``)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import corruptkit as ck
from corruptkit.camera._blobs import LATTICE_TOL, Lattice, area_guess, solve_lattice
from corruptkit.errors import SeverityError
from corruptkit.rng import make_rng

from _frames import camera_frame

LATTICE = Lattice.for_frame(160, 704)
OCC = ck.get_mode("camera/local_occlusion")


def _saturating(c: float, p: float, ceil: float, calls: list[float]):
    """A lattice field whose K is ceil * (1 - exp(-c s^p)) at scale s (uniform over the lattice)."""

    def field_at(s: float) -> np.ndarray:
        calls.append(s)
        return np.full(LATTICE.shape, ceil / 100.0 * -math.expm1(-c * s**p), np.float32)

    return field_at


@settings(max_examples=60, deadline=None)
@given(
    c=st.floats(0.5, 200.0),
    p=st.floats(1.0, 3.0),
    ceil=st.floats(60.0, 100.0),
    K=st.floats(0.5, 59.0),
    off=st.floats(0.2, 5.0),
)
def test_secant_lands_within_the_tolerance_from_any_guess(c, p, ceil, K, off):
    calls: list[float] = []
    field_at = _saturating(c, p, ceil, calls)
    s = solve_lattice(OCC, LATTICE, field_at, rng=make_rng(0), K_target=K, scale_max=6.0, guess=lambda K: off * (K / 100 / c) ** (1 / p))
    assert abs(LATTICE.K(field_at(s)) - K) <= LATTICE_TOL + 1e-9
    assert 0.0 < s <= 6.0


def test_secant_takes_few_steps_from_a_good_guess_and_regula_falsi_many():
    secant: list[float] = []
    regula: list[float] = []

    def truth(K: float) -> float:  # K = 100 (1 - exp(-30 s^2))
        return (-math.log1p(-K / 100.0) / 30.0) ** 0.5

    for K in (5.0, 17.5, 30.0, 59.0):
        solve_lattice(OCC, LATTICE, _saturating(30.0, 2.0, 100.0, secant), rng=make_rng(0), K_target=K, scale_max=6.0, guess=lambda K: 1.3 * truth(K))
        solve_lattice(OCC, LATTICE, _saturating(30.0, 2.0, 100.0, regula), rng=make_rng(0), K_target=K, scale_max=6.0)
    assert len(secant) <= 4 * 4 < len(regula)


def test_drawn_target_is_the_regula_falsi_draw_clipped_to_the_ceiling():
    # the same uniform draw from the stream, clipped into the feasible range [0, K_max - 0.1]
    for ceil, K_expected in ((100.0, None), (12.0, 12.0 - 0.1)):
        field = _saturating(30.0, 2.0, ceil, [])
        s_new = solve_lattice(OCC, LATTICE, field, rng=make_rng(5), K_target=None, scale_max=6.0, guess=lambda K: 0.1)
        s_old = solve_lattice(OCC, LATTICE, field, rng=make_rng(5), K_target=None, scale_max=6.0)
        K_new, K_old = LATTICE.K(field(s_new)), LATTICE.K(field(s_old))
        assert abs(K_new - K_old) <= 2 * LATTICE_TOL
        if K_expected is not None:
            assert abs(K_new - K_expected) <= LATTICE_TOL


def test_unreachable_target_raises_with_the_range():
    calls: list[float] = []
    with pytest.raises(SeverityError) as err:
        solve_lattice(OCC, LATTICE, _saturating(30.0, 2.0, 40.0, calls), rng=make_rng(0), K_target=55.0, scale_max=6.0, guess=lambda K: 0.2)
    assert err.value.feasible[0] == 0.0 and abs(err.value.feasible[1] - 40.0) < 0.01
    assert len(calls) <= 4  # the step past the ceiling tests the ceiling at once
    # a target above the ceiling by less than the tolerance is reached
    field = _saturating(30.0, 2.0, 40.0, [])
    s = solve_lattice(OCC, LATTICE, field, rng=make_rng(0), K_target=40.01, scale_max=6.0, guess=lambda K: 0.2)
    assert abs(LATTICE.K(field(s)) - 40.01) <= LATTICE_TOL


def test_tiny_target_is_scale_zero():
    assert solve_lattice(OCC, LATTICE, _saturating(30.0, 2.0, 100.0, []), rng=make_rng(0), K_target=0.01, scale_max=6.0, guess=lambda K: 0.2) == 0.0


def test_area_guess_is_the_scale_of_random_disc_coverage():
    # one disc of radius a * diag: the guess at factor 1 covers K % of the frame as 1 - exp(-area / HW)
    H, W, a = 160, 704, 0.1
    s = area_guess([{"a": a, "b": a}], H, W, 1.0)(30.0)
    area = math.pi * (a * math.hypot(H, W) * s) ** 2
    assert abs(-math.expm1(-area / (H * W)) - 0.30) < 1e-9


@pytest.mark.parametrize("mode", ["camera/local_occlusion", "camera/local_exposure_pulse"])
def test_local_modes_solve_in_a_few_lattice_evaluations(mode, monkeypatch):
    calls = []
    K_of = Lattice.K
    monkeypatch.setattr(Lattice, "K", lambda self, f: calls.append(1) or K_of(self, f))
    spec = ck.get_mode(mode).spec
    x = camera_frame(1)
    n = 0
    for seed in range(6):
        for K in (spec.train_K[0], spec.train_K[1], spec.eval_K):
            r = ck.corrupt(x, mode, K=K, seed=seed)
            assert abs(r.K - K) <= 0.05
            n += 1
    assert len(calls) / n <= 5.0  # the regula falsi took ~9-10


def test_a_flat_saturated_top_does_not_stall_the_secant():
    # one lattice point: K is 0, then rises within ~1 % of scale to exactly 100 and stays there;
    # from a guess on the flat top the search must still come down and find 99.9 (the secant
    # through equal K values makes no progress: bisection takes over)
    lattice = Lattice.for_frame(1, 1)
    calls: list[float] = []

    def field_at(s: float) -> np.ndarray:
        calls.append(s)
        t = min(max((s - 0.25) / 0.003, 0.0), 1.0)
        return np.full((1, 1), t * t * (3 - 2 * t), np.float32)

    s = solve_lattice(OCC, lattice, field_at, rng=make_rng(0), K_target=99.9, scale_max=6.0, guess=lambda K: 0.8)
    assert abs(lattice.K(field_at(s)) - 99.9) <= LATTICE_TOL
    assert len(calls) <= 40
