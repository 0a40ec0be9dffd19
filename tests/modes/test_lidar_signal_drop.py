"""lidar/signal_drop: jamming replaces true returns by sparse, range-conditioned spurious returns."""

import numpy as np

import corruptkit as ck
from corruptkit.datasets.bev import normalised_range, occupancy_of

from _frames import lidar_bev, point_cloud

R = normalised_range()


def test_full_jamming_replaces_every_true_return():
    x = lidar_bev(0, occupancy=0.25)
    r = ck.corrupt(x, "lidar/signal_drop", seed=4)  # training K is 100
    assert r.K == 100.0 and np.all(r.mask == 1.0)
    occ_out = occupancy_of(r.data)
    # what is left is spurious: sparse (<= 3 % at the sensor, falling with range), not the scene
    assert occ_out.mean() < 0.03 and occ_out.sum() > 50
    same = occ_out & occupancy_of(x) & (r.data == x).all(axis=0)
    assert same.sum() == 0
    near, far = occ_out[R < 0.5].mean(), occ_out[R >= 0.5].mean()
    assert near > 1.5 * far
    assert r.data[0].min() >= 0 and 0 <= r.data[1].min() and r.data[1].max() <= 1
    assert (r.data[0][occ_out] > 0).all()


def test_partial_strength_loses_that_share_of_returns():
    x = lidar_bev(1, occupancy=0.25)
    r = ck.corrupt(x, "lidar/signal_drop", K=40.0, seed=2)
    assert np.allclose(r.mask, 0.4) and abs(r.K - 40.0) < 1e-4
    occ = occupancy_of(x)
    lost = occ & ~occupancy_of(r.data)
    assert abs(lost.sum() / occ.sum() - 0.4) < 0.03


def test_zero_strength_is_identity():
    x = lidar_bev(2)
    r = ck.corrupt(x, "lidar/signal_drop", K=0.0, seed=0)
    assert r.data.tobytes() == x.tobytes() and r.K == 0.0


def test_points_all_true_points_dropped_at_full_jamming():
    pts = point_cloud(3)
    r = ck.corrupt(pts, "lidar/signal_drop", seed=1)
    assert not r.extras["kept"].any()
    assert r.data.shape[0] == int((r.extras["point_damage"] == 1).sum()) > 0
