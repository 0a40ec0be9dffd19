"""lidar/feature_noise: radial range noise growing with range and falling intensity, small angular
jitter, points re-encoded into the BEV; the BEV form emulates the same process."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import corruptkit as ck
from corruptkit.datasets.bev import MAX_RANGE_M, cell_index, encode_bev, normalised_range, occupancy_of
from corruptkit.lidar import feature_noise as fn

from _frames import lidar_bev, point_cloud


def _ring(n: int, R: float, intensity: float) -> np.ndarray:
    az = np.linspace(-1.2, 1.2, n)
    el = np.full(n, -0.05)
    pts = np.stack([R * np.cos(el) * np.cos(az), R * np.cos(el) * np.sin(az), R * np.sin(el), np.full(n, intensity)], 1)
    return pts.astype(np.float32)


@pytest.mark.parametrize("R,intensity,factor", [(5.0, 0.3, 1.0), (25.0, 0.3, 1.0), (25.0, 0.3 / 9, 3.0), (25.0, 1.0, math.sqrt(0.3))])
def test_range_noise_is_radial_and_grows_with_range_and_darkness(R, intensity, factor):
    pts = _ring(40000, R, intensity)
    s = 0.6
    *moved, rho = fn.jitter(pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3], s, 3)
    out = np.stack(moved, 1)
    assert np.allclose(rho, np.hypot(pts[:, 0], pts[:, 1]), rtol=1e-6)
    u = pts[:, :3] / np.linalg.norm(pts[:, :3], axis=1, keepdims=True)
    d = out - pts[:, :3]
    radial = (d * u).sum(1)
    sigma = s * (fn.S0 + fn.S1 * R) * factor
    assert abs(radial.std() / sigma - 1) < 0.03
    assert abs(radial.mean()) < 4 * sigma / math.sqrt(pts.shape[0])
    across = np.linalg.norm(d - radial[:, None] * u, axis=1)  # two angular components, Rayleigh
    expect = R * s * fn.ANGLE * math.sqrt(math.pi / 2)
    assert abs(across.mean() / expect - 1) < 0.03


def test_mask_is_the_relative_noise_level_at_the_cell():
    r = ck.corrupt(lidar_bev(0), "lidar/feature_noise", K=54.0, seed=1)
    s = r.params["strength"]
    rr = normalised_range()
    expect = s * (fn.S0 + fn.S1 * rr * MAX_RANGE_M) / (fn.S0 + fn.S1 * MAX_RANGE_M)
    assert np.allclose(r.mask, expect, rtol=1e-5)
    assert r.mask.min() > 0.3 * s and r.mask.max() <= s, "global: the mask spans the frame"
    assert abs(r.K - 54.0) <= 0.05


@pytest.mark.parametrize("K", [20.0, 40.0, 54.0, 60.0])
def test_targets_bev_and_points(K):
    for x in (lidar_bev(2), point_cloud(2, 4000)):
        r = ck.corrupt(x, "lidar/feature_noise", K=K, seed=2)
        assert abs(r.K - K) <= 0.05


def test_unreachable_target_names_the_range():
    with pytest.raises(ck.SeverityError) as info:
        ck.corrupt(lidar_bev(0), "lidar/feature_noise", K=90.0, seed=0)
    lo, hi = info.value.feasible
    assert lo == 0.0 and 60.0 < hi < 80.0


def test_points_move_between_cells_by_centimetres():
    pts = point_cloud(1, 20000)
    r = ck.corrupt(pts, "lidar/feature_noise", K=54.0, seed=5, ground_z=-1.73)
    d = r.data
    assert d.shape == pts.shape and d.dtype == np.float32
    assert np.array_equal(d[:, 3], pts[:, 3]), "intensity is not perturbed"
    assert r.extras["kept"].all()
    move = np.linalg.norm(d[:, :3] - pts[:, :3], axis=1)
    assert 0.02 < np.median(move) < 0.3 and np.percentile(move, 99.9) < 1.5
    assert np.percentile(np.abs(d[:, 2] - pts[:, 2]), 99.9) < 0.5, "no metre-scale height noise"
    r0, c0, v0 = cell_index(pts)
    r1, c1, v1 = cell_index(d)
    both = v0 & v1
    moved = ((r0 != r1) | (c0 != c1))[both].mean()
    assert 0.1 < moved < 0.9
    bev, occ = encode_bev(d, ground_z=-1.73)
    assert np.array_equal(bev, r.extras["bev"]) and np.array_equal(occ, r.extras["occupancy"])
    weaker = ck.corrupt(pts, "lidar/feature_noise", K=20.0, seed=5, ground_z=-1.73)
    r2, c2, v2 = cell_index(weaker.data)
    assert ((r0 != r2) | (c0 != c2))[v0 & v2].mean() < moved


def test_bev_emulation_matches_jittered_points_statistics():
    from corruptkit.datasets.synthetic import default_frame  # a ray-cast 64-beam sweep (~2 s with open3d)

    frame = default_frame()
    pts, g = frame.points, frame.ground_z
    clean, occ = encode_bev(pts, ground_z=g)
    for K in (20.0, 54.0):
        p = ck.corrupt(pts, "lidar/feature_noise", K=K, seed=6, ground_z=g)
        b = ck.replay(clean, {**p.params, "ground_z": None})
        o_p, o_b = p.extras["occupancy"], occupancy_of(b.data)
        iou_p = (o_p & occ).sum() / (o_p | occ).sum()
        iou_b = (o_b & occ).sum() / (o_b | occ).sum()
        assert abs(iou_p - iou_b) < 0.05, (K, iou_p, iou_b)
        assert abs(o_b.sum() / o_p.sum() - 1) < 0.15, (K, o_p.sum(), o_b.sum())


def test_bev_readings_move_locally_and_mix_intensities():
    x = np.zeros((2, 256, 256), np.float32)
    g = np.random.default_rng(0)
    x[0, 100:112, 60:90] = g.uniform(0.2, 1.5, (12, 30))  # two objects, the rest of the scene empty
    x[1, 100:112, 60:90] = g.uniform(0.2, 0.8, (12, 30))
    x[0, 200:210, 150:156] = 0.8
    x[1, 200:210, 150:156] = 0.4
    r = ck.corrupt(x, "lidar/feature_noise", K=60.0, seed=3)
    occ = occupancy_of(x)
    s = r.params["strength"]
    reach = math.ceil(6 * s * ((fn.S0 + fn.S1 * MAX_RANGE_M) * fn.F_MAX + MAX_RANGE_M * fn.ANGLE) * 8) + 1  # 6 sigma, cells
    near = np.zeros_like(occ)
    for dr in range(-reach, reach + 1):
        for dc in range(-reach, reach + 1):
            near |= np.roll(np.roll(occ, dr, 0), dc, 1)
    assert near.mean() < 0.9
    assert not occupancy_of(r.data)[~near].any(), "a reading moves a few cells at most"
    i_in, i_out = x[1][occ], r.data[1][occupancy_of(r.data)]
    assert i_out.min() >= i_in.min() - 1e-6 and i_out.max() <= i_in.max() + 1e-6, "means of the cells' own intensities"
    assert r.data[0].min() >= 0.0


def test_zero_strength_identity():
    x = lidar_bev(1)
    assert ck.corrupt(x, "lidar/feature_noise", K=0.0, seed=1).data.tobytes() == x.tobytes()
    pts = point_cloud(0, 3000)
    r = ck.corrupt(pts, "lidar/feature_noise", K=0.0, seed=1)
    assert r.data.tobytes() == pts.tobytes()
    assert np.array_equal(r.extras["bev"], encode_bev(pts, ground_z=r.params["ground_z"])[0])


def test_bev_cells_stand_for_their_expected_returns():
    from corruptkit.lidar import _points
    from corruptkit.lidar._grid import grid

    x = np.zeros((2, 256, 256), np.float32)
    cells = [(250, 128), (200, 128), (100, 128), (0, 0)]  # 0.7 m, 7 m, 20 m, 35 m ahead
    for r, c in cells:
        x[:, r, c] = (0.5, 0.3)
    px, py, pz, occ, rho, rho2 = fn._bev_returns(x, 4.0)
    px, py = px.T, py.T  # slot-major rows -> one row of slots per occupied cell
    used = px > -1000  # unused slots lie far behind the sensor
    n = used.sum(1)
    assert np.array_equal(used, np.arange(3)[None, :] < n[:, None]), "the first n slots are used"
    pz = np.repeat(pz, n)
    rows, cols, _ = cell_index(np.stack([px[used] / 8, py[used] / 8], 1))  # cells -> metres
    for r, c in cells:
        k = int(((rows == r) & (cols == c)).sum())
        expect = min(fn.N_SUB_MAX, round(float(_points.expected_returns(grid().r[r, c], 4.0))))
        assert k == expect, (r, c, k, expect)
    assert np.allclose(pz, 0.5 - fn.SENSOR_HEIGHT) and np.array_equal(np.repeat(occ, n), rows * 256 + cols)
    ahead = [math.hypot((255.5 - c // 256) / 8, (127.5 - c % 256) / 8) for c in occ]  # the centres' planar ranges
    assert np.allclose(rho, ahead, rtol=1e-6) and np.allclose(rho2, rho.astype(np.float64) ** 2, rtol=1e-6)
    p = ck.corrupt(point_cloud(0, 5000), "lidar/feature_noise", K=30.0, seed=0, ground_z=-1.73).params
    b = ck.corrupt(x, "lidar/feature_noise", K=30.0, seed=0).params
    assert b["returns_10m"] == _points.RETURNS_10M and p["returns_10m"] != b["returns_10m"]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), cloud=st.integers(0, 1000), K=st.floats(0.0, 65.0))
def test_point_form_properties(seed, cloud, K):
    pts = point_cloud(cloud, 3000)
    r = ck.corrupt(pts, "lidar/feature_noise", K=K, seed=seed)
    assert abs(r.K - K) <= 0.25
    assert r.mask.min() > 0 or K < 1e-3, "global: the mask spans the frame"
    assert r.data.shape == pts.shape and np.array_equal(r.data[:, 3], pts[:, 3])
    s = r.params["strength"]
    R = np.linalg.norm(pts[:, :3], axis=1)
    bound = 6 * s * ((fn.S0 + fn.S1 * R) * fn.F_MAX + R * fn.ANGLE * 2) + 1e-4  # 6 sigma of the move
    assert np.all(np.linalg.norm(r.data[:, :3] - pts[:, :3], axis=1) <= bound)
    again = ck.replay(pts, r.params)
    assert again.data.tobytes() == r.data.tobytes() and again.extras["bev"].tobytes() == r.extras["bev"].tobytes()


def test_bev_form_at_vanishing_strength_keeps_every_cell():
    # nothing moves: each cell's n returns stay in it, so the max height and the mean of its own
    # intensity come back (every slot's intensity counted once, each return counted once)
    g = np.random.default_rng(5)
    x = np.zeros((2, 256, 256), np.float32)
    cells = g.choice(256 * 256, 3000, replace=False)
    x[0].flat[cells] = g.uniform(0.0, 2.5, cells.size)
    x[1].flat[cells] = g.uniform(0.01, 1.0, cells.size)
    out = fn._bev_form(x, 1e-7, 3, 4.0)
    assert np.array_equal(occupancy_of(out), occupancy_of(x))
    assert np.allclose(out[0], x[0], atol=1e-5) and np.allclose(out[1], x[1], rtol=1e-6, atol=0)
    # an empty BEV: nothing to move, nothing returned
    out = ck.corrupt(np.zeros((2, 256, 256), np.float32), "lidar/feature_noise", K=20, seed=1)
    assert not out.data.any()


def test_returns_estimate_from_columns_is_the_shared_one():
    # _returns_10m reads the columns the kernel jitters; it must give _points.estimate_returns_10m's
    # value bit for bit: synthetic scans, returns on cell edges and box edges, signed zeros, an
    # empty box, an empty cloud
    import cv2

    from corruptkit.lidar import _points

    g = np.random.default_rng(11)
    box = np.stack([g.uniform(5.5, 14.5, 3000), g.uniform(-6.5, 6.5, 3000), g.uniform(-2, 1, 3000), g.uniform(0, 1, 3000)], 1)
    edges = np.array([[6.0, 0.0, 0, 0.5], [6.125, -6.0, 0, 0.5], [14.0, 5.875, 0, 0.5], [13.875, 0.125, 0, 0.5], [8.0, -0.0, 0, 0.5], [8.0, 6.0, 0, 0.5], [8.0, 5.9999995, 0, 0.5],
                      [6.0000005, -5.9999995, 0, 0.5], [13.999999, 0.5, 0, 0.5], [-7.0, 0.5, 0, 0.5]])
    clouds = [point_cloud(s, 20000) for s in range(3)] + [np.concatenate([box, edges]).astype(np.float32)]
    clouds += [np.array([[20.0, 0.0, -1.7, 0.5], [-8.0, 1.0, -1.7, 0.5]], np.float32), np.zeros((0, 4), np.float32)]
    for pts in clouds:
        assert fn._returns_10m(cv2.transpose(pts) if pts.size else pts.T.copy()) == _points.estimate_returns_10m(pts)


def test_kernel_reuses_the_samplers_columns_only_for_the_same_cloud():
    # sample hands its transposed columns to the apply that follows; apply gives the same bytes
    # with them as without, and a cloud changed in between (or another cloud) is transposed afresh
    pts = point_cloud(4, 6000)
    mode = ck.get_mode("lidar/feature_noise")
    params = mode.sample(pts, rng=np.random.default_rng(3), K_target=40.0, ground_z=-1.73)
    fresh = mode.apply(pts.copy(), params)
    handed = mode.apply(pts, params)
    assert handed[0].tobytes() == fresh[0].tobytes() and handed[2]["bev"].tobytes() == fresh[2]["bev"].tobytes()
    changed = pts.copy()
    params = mode.sample(changed, rng=np.random.default_rng(3), K_target=40.0, ground_z=-1.73)
    changed[:, 0] += np.float32(0.5)  # every row moves, the sampled ones included
    out = mode.apply(changed, params)
    assert out[0].tobytes() == mode.apply(changed.copy(), params)[0].tobytes()


def test_columns_handed_to_the_kernel_only_while_they_hold_its_cloud():
    # a transpose of another cloud between sample and apply overwrites the work array: refused
    a, b = point_cloud(7, 5000), point_cloud(8, 5000)
    mode = ck.get_mode("lidar/feature_noise")
    params = mode.sample(a, rng=np.random.default_rng(2), K_target=40.0, ground_z=-1.73)
    want = mode.apply(a.copy(), params)
    mode.sample(a, rng=np.random.default_rng(2), K_target=40.0, ground_z=-1.73)
    fn._columns(b)
    got = mode.apply(a, params)
    assert got[0].tobytes() == want[0].tobytes() and got[2]["bev"].tobytes() == want[2]["bev"].tobytes()
