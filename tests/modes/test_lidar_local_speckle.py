"""lidar/local_speckle: 2-5 oriented dust blobs, false returns only on empty cells."""

import numpy as np

import corruptkit as ck
from corruptkit.datasets.bev import occupancy_of

from _frames import lidar_bev


def test_speckle_only_on_empty_cells():
    x = lidar_bev(0, occupancy=0.2)
    occ = occupancy_of(x)
    r = ck.corrupt(x, "lidar/local_speckle", K=18.0, seed=2)
    assert np.all(r.mask[occ] == 0)
    assert np.array_equal(r.data[:, occ], x[:, occ]), "occupied cells are left as they are"
    changed = (r.data != x).any(axis=0)
    assert changed.any() and not (changed & occ).any()
    assert np.all(r.mask[changed] > 0)
    assert r.data[1][changed].max() <= 0.1 and r.data[0][changed].min() > 0


def test_blobs_are_local_and_false_returns_sparse():
    x = lidar_bev(1)
    for seed in range(5):
        r = ck.corrupt(x, "lidar/local_speckle", K=10.0, seed=seed)
        assert 2 <= len(r.params["blobs"]) <= 5
        support = r.mask > 0
        assert support.mean() < 0.4, "bounded support: most of the grid is untouched"
        changed = (r.data != x).any(axis=0)
        assert changed.sum() <= 0.03 * support.sum() + 5


def test_envelope_scale_is_monotone():
    x = lidar_bev(2)
    r = ck.corrupt(x, "lidar/local_speckle", K=5.0, seed=9)
    bigger = ck.replay(x, {**r.params, "scale": r.params["scale"] * 1.5})
    assert bigger.K > r.K and np.all(bigger.mask >= r.mask - 1e-6)
