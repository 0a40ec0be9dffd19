"""lidar/frustum_occlusion: a blocked wedge, anti-aliased mask, sparse near-sensor false returns."""

import numpy as np

import corruptkit as ck
from corruptkit.datasets.bev import normalised_range, occupancy_of
from corruptkit.lidar.frustum_occlusion import _K_of, wedge_mask

from _frames import lidar_bev

R = normalised_range()


def test_wedge_is_emptied_except_sparse_near_false_returns():
    x = np.zeros((2, 256, 256), np.float32)
    x[0], x[1] = 0.8, 0.4
    r = ck.corrupt(x, "lidar/frustum_occlusion", K=25.0, seed=7)
    inside = r.mask > 0.5
    occ = occupancy_of(r.data)
    assert occ[inside].mean() < 0.03, "blocked: only sparse false returns remain"
    assert occ[inside].sum() > 0
    assert R[inside & occ].mean() < R[inside].mean(), "false returns sit nearer the sensor"
    outside = r.mask == 0
    assert np.array_equal(r.data[:, outside], x[:, outside])
    edge = (r.mask > 0) & (r.mask < 1)
    assert edge.any() and edge.sum() < 0.1 * inside.sum()


def test_K_is_continuous_in_the_wedge_angle_and_exact():
    widths = np.linspace(0.1, 1.2, 400)
    Ks = np.array([_K_of(0.2, w) for w in widths])
    assert np.all(np.diff(Ks) > 0) and np.diff(Ks).max() < 0.5
    for w in (0.01, 0.3, 1.0, 2.5):
        m = wedge_mask({"azimuth": 0.2, "half_width": w})
        assert abs(100 * m.mean(dtype=np.float64) - _K_of(0.2, w)) < 1e-3


def test_table_ii_target_and_full_block():
    x = lidar_bev(3)
    r = ck.corrupt(x, "lidar/frustum_occlusion", K=64.0, seed=0)
    assert abs(r.K - 64.0) <= 0.25
    full = ck.replay(x, {**r.params, "half_width": np.pi})
    assert full.K == 100.0
