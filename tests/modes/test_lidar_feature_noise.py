"""lidar/feature_noise: channel-wise Gaussian noise on active cells only."""

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.datasets.bev import occupancy_of
from corruptkit.lidar.feature_noise import SIGMA_MAX

from _frames import lidar_bev, point_cloud


def test_noise_only_on_active_cells_with_channel_sigmas():
    x = lidar_bev(0, occupancy=0.3)
    x[0][occupancy_of(x)] += 3.0  # keep heights away from the clip at 0
    x[1][occupancy_of(x)] = 0.5
    r = ck.corrupt(x, "lidar/feature_noise", K=40.0, seed=1)
    occ = occupancy_of(x)
    assert np.all(r.data[:, ~occ] == 0), "empty cells stay empty"
    assert np.allclose(r.mask, 0.4)
    d = r.data - x
    c_h, c_i = r.params["channel_scale"]
    assert abs(d[0][occ].std() / (0.4 * SIGMA_MAX[0] * c_h) - 1) < 0.05
    inner = occ & (r.data[1] > 0) & (r.data[1] < 1)
    assert abs(d[1][inner].std() / (0.4 * SIGMA_MAX[1] * c_i) - 1) < 0.15
    assert (d[:, occ] != 0).mean() > 0.99
    assert r.data[0].min() >= 0 and r.data[1].min() >= 0 and r.data[1].max() <= 1


def test_zero_strength_identity():
    x = lidar_bev(1)
    assert ck.corrupt(x, "lidar/feature_noise", K=0.0, seed=1).data.tobytes() == x.tobytes()


def test_points_are_refused_with_a_clear_message():
    with pytest.raises(ValueError, match="acts on BEV"):
        ck.corrupt(point_cloud(0, 500), "lidar/feature_noise", seed=0)
