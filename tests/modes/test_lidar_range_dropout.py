"""lidar/range_dropout: returns lost below the detection threshold after fog attenuation (dark and far
first), survivors dimmed by exp(-2 alpha R), backscatter near the dome; the BEV emulates the points."""

import numpy as np

import corruptkit as ck
from corruptkit.datasets.bev import MAX_RANGE_M, normalised_range, occupancy_of
from corruptkit.lidar import _points
from corruptkit.lidar.range_dropout import MARGIN_NEPERS, SPECKLE, _blur_inverse, _loss_given_rank, drop_probability

from _frames import lidar_bev, point_cloud

R = normalised_range()


def test_mask_is_the_drop_probability_at_range():
    r = ck.corrupt(lidar_bev(0), "lidar/range_dropout", K=40.0, seed=3)
    p = r.params
    # p(r) at each cell centre's range rounded to the 1 cm step its loss and fade are read at
    steps = np.round(R.astype(np.float64) * MAX_RANGE_M / 0.01)
    R_cm = (steps * 0.01 / MAX_RANGE_M).astype(np.float32)
    assert np.array_equal(r.mask, drop_probability(R_cm, p["beta"], p["gamma"]))
    assert np.abs(r.mask - drop_probability(R, p["beta"], p["gamma"])).max() < 2e-3
    pts = ck.corrupt(point_cloud(0), "lidar/range_dropout", K=40.0, seed=3)
    assert np.array_equal(pts.mask, drop_probability(R_cm, pts.params["beta"], pts.params["gamma"]))
    order = np.argsort(R.ravel())
    assert np.all(np.diff(r.mask.ravel()[order]) >= 0), "M rises with range"
    assert r.mask.min() > 0, "a global fault: every cell is degraded"


def test_blur_inverse_and_rank_loss_by_hand():
    # T is the CDF of 0.5 U1 + 0.5 U2 (triangular on [0, 1]) for SPECKLE = 0.5
    assert SPECKLE == 0.5
    p = np.array([0.0, 0.125, 0.5, 0.875, 1.0], np.float32)
    assert np.allclose(_blur_inverse(p.copy()), [0.0, 0.25, 0.5, 0.75, 1.0], atol=1e-6)
    # a return of rank q is lost with clip((T^-1(p) - 0.5 q) / 0.5, 0, 1): darkest first
    q = np.array([0.0, 0.5, 1.0], np.float32)
    assert np.allclose(_loss_given_rank(np.full(3, 0.5, np.float32), q), [1.0, 0.5, 0.0])
    # averaged over uniform ranks it is exactly p
    qs = (np.arange(100_000, dtype=np.float32) + 0.5) / 100_000
    for pv in (0.05, 0.3, 0.7, 0.95):
        assert abs(_loss_given_rank(np.full(qs.size, pv, np.float32), qs).mean() - pv) < 1e-3


def test_bev_emulates_per_point_loss_band_by_band():
    x = np.zeros((2, 256, 256), np.float32)
    x[0], x[1] = 1.0, 0.5  # every cell holds a return, all of one intensity (rank 1/2)
    r = ck.corrupt(x, "lidar/range_dropout", K=50.0, seed=1)
    lost = ~occupancy_of(r.data)
    n = _points.expected_returns(R, r.params["returns_10m"])
    p = _loss_given_rank(r.mask.ravel(), np.full(R.size, 0.5, np.float32)).reshape(R.shape)
    expected = p / (n * (1 - p) + p)  # E[p^N], N geometric with mean n
    rates = []
    for lo in (0.0, 0.2, 0.4, 0.6, 0.8):
        band = (R >= lo) & (R < lo + 0.2)
        rates.append(lost[band].mean())
        assert abs(rates[-1] - expected[band].mean()) < 0.03, (lo, rates[-1], expected[band].mean())
    assert all(b > a for a, b in zip(rates, rates[1:])), rates


def test_survivors_are_attenuated_in_both_forms():
    x = lidar_bev(1, occupancy=0.2)
    r = ck.corrupt(x, "lidar/range_dropout", K=40.0, seed=2)
    kept = occupancy_of(r.data) & occupancy_of(x) & (r.data[0] == x[0])
    fade = np.exp(np.float32(-MARGIN_NEPERS * r.params["beta"]) * R)
    assert kept.sum() > 100
    assert np.allclose(r.data[1][kept], x[1][kept] * fade[kept], rtol=2e-3)  # tabulated every 1 cm
    pts = point_cloud(4)
    rp = ck.corrupt(pts, "lidar/range_dropout", K=40.0, seed=2, ground_z=-1.73)
    k = int(rp.extras["kept"].sum())
    src, out = pts[rp.extras["kept"]], rp.data[:k]
    assert np.array_equal(src[:, :3], out[:, :3]), "positions unchanged"
    dist = np.hypot(src[:, 0], src[:, 1])
    factor = np.exp(-MARGIN_NEPERS * rp.params["beta"] * dist / MAX_RANGE_M)
    assert np.allclose(out[:, 3], src[:, 3] * factor, rtol=2e-3, atol=1e-7)  # tabulated every 1 cm


def test_points_dark_and_far_targets_are_lost_first_and_loss_follows_M():
    rng = np.random.default_rng(0)
    n = 200_000
    dist, az = rng.uniform(3.0, 30.0, n), rng.uniform(-1.2, 1.2, n)
    pts = np.stack([dist * np.cos(az), dist * np.sin(az), np.full(n, -1.5), rng.uniform(0, 1, n)], 1).astype(np.float32)
    r = ck.corrupt(pts, "lidar/range_dropout", K=45.0, seed=3, ground_z=-1.73)
    lost = ~r.extras["kept"]
    p = drop_probability(dist / MAX_RANGE_M, r.params["beta"], r.params["gamma"])
    for lo in (3, 10, 20):
        band = (dist >= lo) & (dist < lo + 5)
        dark, bright = band & (pts[:, 3] < 0.3), band & (pts[:, 3] > 0.7)
        assert lost[dark].mean() > lost[bright].mean() + 0.1, lo
        # one return per cell is rare here, so the per-cell coupling leaves the marginal at ~p
        assert abs(lost[band].mean() - p[band].mean()) < 0.03, (lo, lost[band].mean(), p[band].mean())


def test_backscatter_is_near_weak_and_on_lost_beams():
    pts = point_cloud(5, 60_000)
    near_counts = []
    for seed in range(6):
        r = ck.corrupt(pts, "lidar/range_dropout", K=55.0, seed=seed, ground_z=-1.73)
        k = int(r.extras["kept"].sum())
        fake = r.data[k:]
        dist = np.hypot(fake[:, 0], fake[:, 1])
        near_counts.append(fake.shape[0])
        assert np.all(dist < 4.0), "the fog's echo fades within a few metres"
        assert np.all(fake[:, 3] <= 0.12)
        # on the beam of a lost return: its elevation slope z / R is one of the lost returns'
        lost = pts[~r.extras["kept"]]
        slopes = lost[:, 2] / np.hypot(lost[:, 0], lost[:, 1])
        for f, d in zip(fake, dist):
            assert np.min(np.abs(slopes - f[2] / d)) < 1e-4
    assert sum(near_counts) > 0
    x = lidar_bev(2, occupancy=0.05)
    new = sum((occupancy_of(ck.corrupt(x, "lidar/range_dropout", K=55.0, seed=s).data) & ~occupancy_of(x)).sum() for s in range(6))
    assert new > 0


def test_vanishing_beta_leaves_M0_cells_bit_identical():
    x = lidar_bev(3)
    pts = point_cloud(6)
    for K in (1e-6, 1e-3):
        r = ck.corrupt(x, "lidar/range_dropout", K=K, seed=0)
        zero = r.mask == 0
        assert zero.any()
        assert np.array_equal(r.data[:, zero].view(np.uint32), x[:, zero].view(np.uint32))
        rp = ck.corrupt(pts, "lidar/range_dropout", K=K, seed=0, ground_z=-1.73)
        clean, _ = _points.encode_cells(pts, _points.cells_of(pts), -1.73)
        zero = rp.mask == 0
        assert np.array_equal(rp.extras["bev"][:, zero].view(np.uint32), clean[:, zero].view(np.uint32))


def test_tiny_clouds_and_a_far_return():
    # OpenCV reads a 1-D array of up to 4 values as a scalar: the range index must not
    for n in (1, 2, 3, 4, 5):
        pts = np.zeros((n, 4), np.float32)
        pts[:, 0] = np.linspace(3.0, 20.0, n)
        pts[:, 3] = 0.5
        r = ck.corrupt(pts, "lidar/range_dropout", K=40.0, seed=1, ground_z=-1.73)
        assert np.array_equal(ck.replay(pts, r.params).data, r.data)
        assert r.extras["kept"].shape == (n,)
    far = np.array([[1e6, 0.0, 0.0, 0.5], [3.0, 1.0, -1.7, 0.2]], np.float32)  # beyond the tables' reach
    r = ck.corrupt(far, "lidar/range_dropout", K=40.0, seed=1, ground_z=-1.73)
    assert r.data.shape[1] == 4
