"""lidar/range_dropout: drop probability rises with range; backscatter false returns near the sensor."""

import numpy as np

import corruptkit as ck
from corruptkit.datasets.bev import normalised_range, occupancy_of
from corruptkit.lidar.range_dropout import drop_probability

from _frames import lidar_bev

R = normalised_range()


def test_mask_is_the_drop_probability_at_range():
    r = ck.corrupt(lidar_bev(0), "lidar/range_dropout", K=40.0, seed=3)
    p = r.params
    assert np.array_equal(r.mask, drop_probability(R, p["beta"], p["gamma"]))
    order = np.argsort(R.ravel())
    assert np.all(np.diff(r.mask.ravel()[order]) >= 0), "M rises with range"
    assert r.mask.min() > 0, "a global fault: every cell is degraded"


def test_dropout_rises_with_range():
    x = np.zeros((2, 256, 256), np.float32)
    x[0], x[1] = 1.0, 0.5  # every cell holds a return
    r = ck.corrupt(x, "lidar/range_dropout", K=50.0, seed=1)
    lost = ~occupancy_of(r.data)
    rates = [lost[(R >= lo) & (R < lo + 0.2)].mean() for lo in (0.0, 0.2, 0.4, 0.6, 0.8)]
    assert all(b > a for a, b in zip(rates, rates[1:])), rates
    # the observed loss follows M in each band (false returns refill a few cells)
    for lo, rate in zip((0.0, 0.2, 0.4, 0.6, 0.8), rates):
        band = (R >= lo) & (R < lo + 0.2)
        assert abs(rate - r.mask[band].mean()) < 0.03


def test_backscatter_is_near_weak_and_only_where_degraded():
    x = lidar_bev(2, occupancy=0.05)
    r = ck.corrupt(x, "lidar/range_dropout", K=55.0, seed=5)
    new = occupancy_of(r.data) & ~occupancy_of(x)
    assert new.sum() > 10
    assert R[new].mean() < 0.5, "false returns concentrate near the sensor"
    assert r.data[1][new].max() <= 0.12 and r.data[0][new].min() > 0
    untouched = r.mask == 0
    assert np.array_equal(r.data[:, untouched], x[:, untouched])
