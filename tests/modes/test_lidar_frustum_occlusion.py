"""lidar/frustum_occlusion: a blocked wedge, anti-aliased mask, sparse mud returns within ~2 m; the
point form decides per cell, so every M == 0 cell of its encoding is bit-identical."""

import numpy as np

import corruptkit as ck
from corruptkit.datasets.bev import MAX_RANGE_M, encode_bev, normalised_range, occupancy_of
from corruptkit.lidar import _points
from corruptkit.lidar.frustum_occlusion import _K_of, wedge_mask

from _frames import REAL, lidar_bev, point_cloud

R = normalised_range()


def test_wedge_is_emptied_except_sparse_mud_returns_near_the_dome():
    x = np.zeros((2, 256, 256), np.float32)
    x[0], x[1] = 0.8, 0.4
    mud = 0
    for seed in range(8):
        r = ck.corrupt(x, "lidar/frustum_occlusion", K=25.0, seed=seed)
        inside = r.mask > 0.5
        occ = occupancy_of(r.data)
        assert occ[inside].mean() < 0.01, "blocked: only sparse false returns remain"
        assert np.all(R[inside & occ] * MAX_RANGE_M < 3.0), "mud answers within a couple of metres"
        mud += int((inside & occ).sum())
        outside = r.mask == 0
        assert np.array_equal(r.data[:, outside], x[:, outside])
        edge = (r.mask > 0) & (r.mask < 1)
        assert edge.any() and edge.sum() < 0.1 * inside.sum()
    assert mud > 0


def _clouds():
    yield point_cloud(1, 30_000), -1.73
    path = REAL / "kitti" / "000000" / "velodyne.bin"
    if path.exists():
        yield np.fromfile(path, np.float32).reshape(-1, 4), -1.73


def test_points_decide_per_cell_so_M0_cells_stay_bit_identical():
    for pts, g in _clouds():
        clean, clean_occ = encode_bev(pts, ground_z=g)
        for seed in range(6):
            r = ck.corrupt(pts, "lidar/frustum_occlusion", K=[8.0, 25.0, 64.0][seed % 3], seed=seed, ground_z=g)
            bev = r.extras["bev"]
            low = r.mask <= 0.5
            mud = r.extras["occupancy"] & ~clean_occ
            same = (bev.view(np.uint32) == clean.view(np.uint32)).all(axis=0)
            assert np.all(same[low & ~mud]), "every cell the wedge does not claim keeps its reading"
            rows = _points.cell_rows(pts)
            kept = r.extras["kept"]
            cell_m = np.where(rows != _points.OUTSIDE, r.mask.ravel()[np.minimum(rows, 65535)], -1.0)
            assert np.all(kept[(rows != _points.OUTSIDE) & (cell_m <= 0.5)]) and not np.any(kept[cell_m > 0.5])
            dmg = r.extras["point_damage"][: int(kept.sum())]
            inside = rows[kept] != _points.OUTSIDE
            assert np.array_equal(dmg[inside], cell_m[kept][inside].astype(np.float32))


def test_mud_points_lie_near_the_dome_on_blocked_beams():
    pts = point_cloud(2, 60_000)
    n = 0
    for seed in range(10):
        r = ck.corrupt(pts, "lidar/frustum_occlusion", K=64.0, seed=seed, ground_z=-1.73)
        k = int(r.extras["kept"].sum())
        fake = r.data[k:]
        n += fake.shape[0]
        dist = np.hypot(fake[:, 0], fake[:, 1])
        assert np.all(dist < 3.0)
        lost = pts[~r.extras["kept"]]
        slopes = lost[:, 2] / np.hypot(lost[:, 0], lost[:, 1])
        for f, d in zip(fake, dist):
            assert np.min(np.abs(slopes - f[2] / d)) < 1e-4
    assert n > 0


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


def test_out_of_grid_decision_is_the_wedge_test_on_every_return():
    # the front-wedge shortcut (only out-of-grid returns ahead are tested) against the full test;
    # in-grid returns are the caller's to overwrite, so only the out-of-grid ones are compared
    from corruptkit.lidar.frustum_occlusion import _in_wedge, _out_of_grid_kept

    g = np.random.default_rng(3)
    pts = g.uniform(-60, 60, (20000, 4)).astype(np.float32)
    pts[:50, :2] = 0.0  # the sensor's own position
    pts[50:100, 0] = -0.0
    cols = _points.columns(pts)
    inside = _points.cells_of(pts, cols).inside
    for azimuth0, hw in ((0.0, 0.1), (1.2, 0.3), (-1.3, 0.27), (0.5, 1.2), (0.0, 3.1), (-1.0, 0.6)):
        keep = _out_of_grid_kept(cols, inside, azimuth0, hw)
        expect = ~_in_wedge(cols[0], cols[1], azimuth0, hw)
        assert np.array_equal(keep[~inside], expect[~inside]), (azimuth0, hw)
