"""Range-modulated Bernoulli noise: density follows peak * (1 - r) * weight, capped at 1-3 %."""

import numpy as np
import pytest

from corruptkit.datasets.bev import normalised_range
from corruptkit.lidar import bernoulli

R = normalised_range()


@pytest.mark.parametrize("peak", [0.01, 0.03])
def test_cell_density_profile_follows_one_minus_r(peak):
    draws = 200
    hits = np.zeros(R.shape, np.int64)
    for seed in range(draws):
        hits += bernoulli.draw(R, peak, seed)
    edges = np.linspace(0.0, 1.0, 11)
    which = np.digitize(R, edges) - 1
    for b in range(10):
        sel = which == b
        n = sel.sum() * draws
        if n < 20000:  # the first bin holds few cells
            continue
        expected = peak * (1.0 - R[sel].astype(np.float64)).mean()
        observed = hits[sel].sum() / n
        se = np.sqrt(expected * (1 - expected) / n)
        assert abs(observed - expected) < 5 * se + 1e-6, (b, observed, expected)
    # the near-sensor density never exceeds the cap
    near = R < 0.1
    assert hits[near].sum() / (near.sum() * draws) <= peak * (1 + 5 / np.sqrt(near.sum() * draws * peak))


def test_point_density_and_weight():
    r = np.random.default_rng(0).uniform(0, 1.2, 400_000).astype(np.float32)
    hit = bernoulli.draw(r, 0.02, 5, weight=0.5)
    assert not hit[r >= 1].any()
    for lo in (0.0, 0.4, 0.8):
        sel = (r >= lo) & (r < lo + 0.1)
        expected = 0.02 * 0.5 * (1 - r[sel].astype(np.float64)).mean()
        se = np.sqrt(expected / sel.sum())
        assert abs(hit[sel].mean() - expected) < 5 * se


def test_larger_weight_selects_a_superset_and_zero_weight_nothing():
    a = bernoulli.draw(R, 0.03, 9, weight=0.3)
    b = bernoulli.draw(R, 0.03, 9, weight=0.8)
    assert a.sum() > 0 and (a <= b).all() and b.sum() > a.sum()
    gate = np.zeros(R.shape, np.float32)
    gate[:, :100] = 1.0
    g = bernoulli.draw(R, 0.03, 9, weight=gate)
    assert not g[:, 100:].any() and g.any()
    assert np.array_equal(bernoulli.draw(R, 0.03, 9), bernoulli.draw(R, 0.03, 9))
    assert not np.array_equal(bernoulli.draw(R, 0.03, 9), bernoulli.draw(R, 0.03, 10))


def test_inclusion_probability():
    p = bernoulli.inclusion_probability(np.array([0.0, 0.5, 1.0, 1.5]), 0.02)
    assert np.allclose(p, [0.02, 0.01, 0.0, 0.0])


@pytest.mark.parametrize("peak,exc", [(0.005, ValueError), (0.031, ValueError), ("1%", TypeError), (True, TypeError)])
def test_peak_is_capped(peak, exc):
    with pytest.raises(exc, match="peak"):
        bernoulli.draw(R, peak, 0)


def test_bad_weight():
    with pytest.raises(ValueError, match="weight"):
        bernoulli.draw(R, 0.02, 0, weight=1.5)
    with pytest.raises(ValueError, match="shape"):
        bernoulli.draw(R, 0.02, 0, weight=np.ones(5))


@pytest.mark.parametrize("weight", [None, 0.4, "array"])
def test_sparse_draw_is_the_dense_draw(weight):
    w = np.random.default_rng(3).uniform(0, 1, R.size) if weight == "array" else weight
    dense = bernoulli.draw(R, 0.03, [4, 2], weight=None if w is None else (w.reshape(R.shape) if weight == "array" else w))
    sparse = bernoulli.draw_sparse(R.size, R.ravel().__getitem__, 0.03, [4, 2], weight=w)
    assert np.array_equal(sparse, np.flatnonzero(dense))
    # ranges given by a function of the index (rays sharing their step's range), as signal_drop draws them
    step_r = np.linspace(0.03, 1.0, 1024)
    rays = bernoulli.draw_sparse(1024 * 64, lambda i: step_r[i // 64], 0.02, 7, weight=0.7)
    assert np.array_equal(rays, np.flatnonzero(bernoulli.draw(np.repeat(step_r, 64), 0.02, 7, weight=0.7)))
    with pytest.raises(ValueError, match="weight"):
        bernoulli.draw_sparse(10, np.zeros(10).__getitem__, 0.02, 0, weight=np.ones(5))
