"""lidar/signal_drop: jamming loses each true return with probability s and adds spurious returns on
the sensor's rays, in arcs at shared false ranges, range-modulated and capped at 1-3 % per ray."""

import numpy as np

import corruptkit as ck
from corruptkit.datasets.bev import MAX_RANGE_M, normalised_range, occupancy_of
from corruptkit.lidar import _points
from corruptkit.lidar.signal_drop import BEAMS, RAYS_AZIMUTH, _arc_ranges, spurious_cells

from _frames import lidar_bev, point_cloud

R = normalised_range()


def test_full_jamming_replaces_every_true_return():
    x = lidar_bev(0, occupancy=0.25)
    r = ck.corrupt(x, "lidar/signal_drop", seed=4)  # training K is 100
    assert r.K == 100.0 and np.all(r.mask == 1.0)
    occ_out = occupancy_of(r.data)
    # what is left is spurious: sparse, not the scene
    assert occ_out.mean() < 0.03 and occ_out.sum() > 50
    same = occ_out & occupancy_of(x) & (r.data == x).all(axis=0)
    assert same.sum() == 0
    assert r.data[0].min() >= 0 and 0 <= r.data[1].min() and r.data[1].max() <= 1
    assert (r.data[0][occ_out] > 0).all()


def test_spurious_returns_form_arcs_at_shared_false_ranges():
    for seed in range(4):
        r = ck.corrupt(np.zeros((2, 256, 256), np.float32), "lidar/signal_drop", seed=seed)
        cells = np.flatnonzero(occupancy_of(r.data))
        dist = R.ravel()[cells] * MAX_RANGE_M
        # i.i.d. cells would spread over ~280 range bins of 1/8 m; arcs share a few ranges
        counts = np.bincount((dist * 8).astype(int))
        top = np.sort(counts)[::-1][:30].sum()
        assert top > 0.6 * cells.size, (seed, top, cells.size)
        # each run of azimuth steps shares one normalised false range
        r_step = _arc_ranges(r.params["noise_seed"])
        assert r_step.shape == (RAYS_AZIMUTH,) and np.unique(r_step).size < RAYS_AZIMUTH / 8


def test_ray_density_is_range_modulated_and_capped():
    hits_near, hits_far, rays_near, rays_far = 0, 0, 0, 0
    for seed in range(20):
        params = {"peak": 0.03, "noise_seed": seed}
        r_step = _arc_ranges(seed)
        cells = spurious_cells(params, 1.0)
        d = R.ravel()[cells]
        hits_near += int((d < 0.3).sum())
        hits_far += int((d > 0.7).sum())
        rays_near += int((r_step < 0.3).sum())
        rays_far += int((r_step > 0.7).sum())
    # a step's cell is hit when any of its 64 beams is: 1 - (1 - 0.03 (1 - r))^64 at most
    assert hits_near / rays_near <= 1 - (1 - 0.03) ** BEAMS
    assert hits_near / rays_near > 1.5 * hits_far / max(rays_far, 1)


def test_more_strength_is_a_superset_of_spurious_cells():
    params = {"peak": 0.02, "noise_seed": 11}
    a, b = spurious_cells(params, 0.3), spurious_cells(params, 0.9)
    assert a.size > 0 and np.isin(a, b).all() and b.size > a.size


def test_partial_strength_loses_each_return_with_s():
    x = lidar_bev(1, occupancy=0.25)
    r = ck.corrupt(x, "lidar/signal_drop", K=40.0, seed=2)
    assert np.allclose(r.mask, 0.4) and abs(r.K - 40.0) < 1e-4
    occ = occupancy_of(x)
    lost = occ & ~occupancy_of(r.data)
    n = _points.expected_returns(R, r.params["returns_10m"])
    expected = (0.4 / (n * 0.6 + 0.4))[occ].mean()  # a cell holding N ~ geometric(n) returns
    assert abs(lost.sum() / occ.sum() - expected) < 0.03
    pts = point_cloud(2, 100_000)
    rp = ck.corrupt(pts, "lidar/signal_drop", K=40.0, seed=2, ground_z=-1.73)
    assert abs((~rp.extras["kept"]).mean() - 0.4) < 0.01


def test_zero_strength_is_identity():
    x = lidar_bev(2)
    r = ck.corrupt(x, "lidar/signal_drop", K=0.0, seed=0)
    assert r.data.tobytes() == x.tobytes() and r.K == 0.0


def test_subnormal_strength_changes_nothing_while_M_is_zero():
    # issue #13 item 7: K = 1.4e-45 gave a float32 mask of zeros but still emptied a cell
    x = lidar_bev(3, occupancy=0.3)
    pts = point_cloud(3)
    for seed in range(30):
        r = ck.corrupt(x, "lidar/signal_drop", K=1.4e-45, seed=seed)
        assert not r.mask.any() and r.data.tobytes() == x.tobytes()
    rp = ck.corrupt(pts, "lidar/signal_drop", K=1.4e-45, seed=0, ground_z=-1.73)
    assert rp.extras["kept"].all() and rp.data.tobytes() == pts.tobytes()


def test_points_all_true_points_dropped_at_full_jamming():
    pts = point_cloud(3)
    r = ck.corrupt(pts, "lidar/signal_drop", seed=1)
    assert not r.extras["kept"].any()
    assert r.data.shape[0] == int((r.extras["point_damage"] == 1).sum()) > 0


def test_full_jamming_bev_is_lose_cells_at_certain_loss():
    # at s = 1 the BEV kernel skips lose_cells' draw (every occupied cell is lost with P = 1): the
    # same bytes, signed zeros of empty cells and negative heights of occupied ones included, and
    # the spurious cells are the sorted distinct cells of np.unique
    from corruptkit.lidar import _returns
    from corruptkit.lidar.signal_drop import _LOOK

    x = lidar_bev(5, occupancy=0.2)
    x[0, 3, :40] = -0.0
    x[1, 4, :40] = -0.0
    x[0, 10, 10:20], x[1, 10, 10:20] = -0.5, 0.0  # occupied: a height below the ground
    mode = ck.get_mode("lidar/signal_drop")
    params = mode.sample(x, rng=np.random.default_rng(2), K_target=100.0)
    out, _ = mode.apply(x, params)
    want = _points.lose_cells(x, np.flatnonzero(occupancy_of(x)), 1.0, params["returns_10m"], [params["noise_seed"], 1])
    cells = spurious_cells(params, 1.0)
    assert np.array_equal(cells, np.unique(cells)) and cells.size > 0
    _returns.write_cells(want, cells, [params["noise_seed"], _LOOK], _returns.SPURIOUS)
    assert out.tobytes() == want.tobytes()
