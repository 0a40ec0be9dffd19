"""BEV encoders (corruptkit.datasets.bev): a hand-computed 10-point cloud, grid geometry, errors,
and agreement with a naive reference on random clouds."""

from __future__ import annotations

import numpy as np
import pytest
from _frames import point_cloud

from corruptkit.datasets import bev

# ground_z = -2.0, so height above ground = z + 2.
# Cell arithmetic: row = 255 - floor(8 x), col = floor(128 - 8 y).
TEN = np.array(
    [
        [0.05, 0.00, -1.0, 0.50],  # (255, 128) h 1.0
        [0.10, -0.10, -1.5, 0.10],  # (255, 128) h 0.5  -> max 1.0, mean i 0.3
        [10.00, 5.00, -2.5, 1.00],  # (175, 88) h -0.5 -> clamped to 0, still a return
        [10.05, 4.95, -1.9, 0.00],  # (175, 88) h 0.1  -> max 0.1, mean i 0.5
        [31.99, -15.99, 0.0, 0.25],  # (0, 255) h 2.0 (far right corner)
        [32.00, 0.00, 0.0, 0.50],  # x = 32 m: outside
        [1.00, 1.00, -2.2, 0.00],  # (247, 120) h -0.2 -> 0, intensity 0: occupied but all-zero
        [5.00, 16.00, -1.0, 0.50],  # (215, 0) y = +16 m is the left edge, inside
        [5.00, -16.00, -1.0, 0.50],  # y = -16 m: outside
        [-0.01, 0.00, 0.0, 0.50],  # behind the sensor: outside
    ],
    np.float32,
)
CELLS = {(255, 128): (1.0, 0.3), (175, 88): (0.1, 0.5), (0, 255): (2.0, 0.25), (247, 120): (0.0, 0.0), (215, 0): (1.0, 0.5)}


def test_cell_index_ten_points():
    rows, cols, valid = bev.cell_index(TEN)
    assert valid.tolist() == [True, True, True, True, True, False, True, True, False, False]
    assert list(zip(rows[valid].tolist(), cols[valid].tolist())) == [
        (255, 128), (255, 128), (175, 88), (175, 88), (0, 255), (247, 120), (215, 0)
    ]
    assert (rows[~valid] == -1).all() and (cols[~valid] == -1).all()


def test_encode_bev_ten_points():
    out, occ = bev.encode_bev(TEN, ground_z=-2.0)
    assert out.dtype == np.float32 and out.shape == (2, 256, 256)
    assert occ.dtype == bool and occ.shape == (256, 256)
    assert occ.sum() == len(CELLS)
    for (r, c), (h, i) in CELLS.items():
        assert occ[r, c]
        assert out[0, r, c] == pytest.approx(h, abs=1e-6)
        assert out[1, r, c] == pytest.approx(i, abs=1e-6)
    empty = ~occ
    assert (out[:, empty] == 0).all()
    # the below-ground, zero-intensity return occupies its cell but leaves both channels at 0
    derived = bev.occupancy_of(out)
    assert derived.sum() == len(CELLS) - 1 and not derived[247, 120] and occ[247, 120]


def test_encode_transfuser_ten_points():
    out = bev.encode_transfuser(TEN, ground_z=-2.0)
    assert out.dtype == np.float32 and out.shape == (2, 256, 256)
    below = {(175, 88): 2, (247, 120): 1}  # heights -0.5, 0.1 and -0.2 are <= 0.2 m
    above = {(255, 128): 2, (0, 255): 1, (215, 0): 1}
    for ch, cells in ((0, below), (1, above)):
        expect = np.zeros((256, 256), np.float32)
        for (r, c), n in cells.items():
            expect[r, c] = n / 5
        np.testing.assert_allclose(out[ch], expect, atol=1e-7)


def test_transfuser_count_saturates_at_five():
    pts = np.tile(np.array([[3.0, 0.0, 0.0, 0.5]], np.float32), (9, 1))
    out = bev.encode_transfuser(pts, ground_z=-1.0)
    assert out[1, 255 - 24, 128] == 1.0 and out.sum() == 1.0


def test_geometry_consistent():
    x, y = bev.cell_centres()
    assert x.shape == y.shape == (256, 256)
    assert x[255, 0] == pytest.approx(0.0625) and x[0, 0] == pytest.approx(31.9375)
    assert y[0, 127] == pytest.approx(0.0625) and y[0, 128] == pytest.approx(-0.0625)
    assert y[0, 0] == pytest.approx(15.9375) and y[0, 255] == pytest.approx(-15.9375)
    centres = np.stack([x.ravel(), y.ravel()], 1)
    rows, cols, valid = bev.cell_index(centres)
    assert valid.all()
    rr, cc = np.divmod(np.arange(256 * 256), 256)
    assert (rows == rr).all() and (cols == cc).all()
    # straight ahead is column 128, forward is up
    r, c, v = bev.cell_index(np.array([[0.01, 0.0], [20.0, 0.0], [31.99, 0.0]]))
    assert v.all() and (c == 128).all() and r.tolist() == [255, 95, 0]


def test_normalised_range():
    r = bev.normalised_range()
    assert r.dtype == np.float32 and r.shape == (256, 256)
    assert 0 < r.min() and r.max() < 1
    assert np.unravel_index(r.argmin(), r.shape)[0] == 255
    assert r[0, 0] == pytest.approx(r[0, 255]) and r[0, 0] > 0.99
    x, y = bev.cell_centres()
    np.testing.assert_allclose(r, np.hypot(x, y) / np.hypot(32, 16), rtol=1e-6)
    np.testing.assert_allclose(bev.point_range(np.stack([x.ravel(), y.ravel()], 1)), r.ravel(), rtol=1e-6)


def _naive(points: np.ndarray, ground_z: float) -> tuple[np.ndarray, np.ndarray]:
    rows, cols, valid = bev.cell_index(points)
    h = np.maximum(points[valid, 2] - np.float32(ground_z), 0)
    ref = np.zeros((2, 256, 256), np.float32)
    np.maximum.at(ref[0], (rows[valid], cols[valid]), h)
    cnt = np.zeros((256, 256))
    np.add.at(cnt, (rows[valid], cols[valid]), 1)
    s = np.zeros((256, 256))
    np.add.at(s, (rows[valid], cols[valid]), points[valid, 3])
    ref[1] = np.where(cnt > 0, s / np.maximum(cnt, 1), 0)
    return ref, cnt > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_naive_reference(seed):
    pts = point_cloud(seed, n=30000)
    out, occ = bev.encode_bev(pts, ground_z=-1.73)
    ref, ref_occ = _naive(pts, -1.73)
    assert np.array_equal(out[0], ref[0])
    np.testing.assert_allclose(out[1], ref[1], atol=1e-6)
    assert np.array_equal(occ, ref_occ)


def test_ground_estimate_on_a_plane():
    rng = np.random.default_rng(5)
    n = 20000
    x, y = rng.uniform(-30, 30, n), rng.uniform(-30, 30, n)
    z = -1.6 + 0.01 * x + rng.normal(0, 0.02, n)  # a slightly tilted road
    objects = np.column_stack([rng.uniform(5, 25, 3000), rng.uniform(-8, 8, 3000), rng.uniform(-1.6, 1.0, 3000)])
    pts = np.vstack([np.column_stack([x, y, z]), objects])
    pts = np.column_stack([pts, np.full(len(pts), 0.5)]).astype(np.float32)
    g = bev.estimate_ground_z(pts)
    assert g == pytest.approx(-1.6, abs=0.03)
    assert bev.estimate_ground_z(pts) == g  # no randomness
    out_est, _ = bev.encode_bev(pts)
    out_given, _ = bev.encode_bev(pts, ground_z=g)
    assert np.array_equal(out_est, out_given)


def test_empty_cloud():
    out, occ = bev.encode_bev(np.zeros((0, 4), np.float32), ground_z=-1.73)
    assert not out.any() and not occ.any()
    assert not bev.encode_transfuser(np.zeros((0, 4), np.float32), ground_z=-1.73).any()


def test_float64_and_extra_columns_accepted():
    pts = np.column_stack([TEN.astype(np.float64), np.arange(10)])  # a ring column, as nuScenes
    out, occ = bev.encode_bev(pts, ground_z=-2.0)
    ref, ref_occ = bev.encode_bev(TEN, ground_z=-2.0)
    assert np.array_equal(out, ref) and np.array_equal(occ, ref_occ)


@pytest.mark.parametrize(
    "bad, exc, words",
    [
        ([[1.0, 2.0, 3.0, 0.5]], TypeError, "numpy array"),
        (np.zeros((5, 4), np.int32), TypeError, "float32"),
        (np.zeros((5, 3), np.float32), ValueError, "(N, 4+)"),
        (np.zeros(4, np.float32), ValueError, "(N, 4+)"),
        (np.array([[1, 0, np.nan, 0.5]], np.float32), ValueError, "NaN"),
        (np.array([[1, 0, 0, 200.0]], np.float32), ValueError, "[0, 1]"),
    ],
)
def test_bad_points(bad, exc, words):
    with pytest.raises(exc, match=None) as info:
        bev.encode_bev(bad, ground_z=-1.73)
    assert words in str(info.value) and "points" in str(info.value)


def test_bad_ground_and_bare_bev():
    with pytest.raises(ValueError, match="ground_z"):
        bev.encode_bev(TEN, ground_z=float("nan"))
    with pytest.raises(ValueError, match="ground plane"):
        bev.encode_bev(TEN)  # 10 points cannot define a plane
    with pytest.raises(ValueError, match="bev must be"):
        bev.occupancy_of(np.zeros((256, 256), np.float32))


def _textbook_cells(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # the grid's definition, literally, in the encoder's float32: v = 8 x, u = 128 - 8 y
    v = x.astype(np.float32) * np.float32(8.0)
    u = np.float32(128.0) - y.astype(np.float32) * np.float32(8.0)
    inside = (v >= 0) & (v < 256) & (u >= 0) & (u < 256)
    flat = (255 - np.floor(v[inside]).astype(np.int64)) * 256 + np.floor(u[inside]).astype(np.int64)
    return inside, flat


def test_point_cells_is_the_textbook_binning():
    # the grid's edges (x = 0 and 32 m, y = +-16 m), signed zeros, denormals, values a float32 step
    # either side of each edge, far returns up to 1e37 m (no overflow in the flat-index arithmetic)
    edge = np.float32([0.0, -0.0, 1e-30, -1e-30, 1e-45, -1e-45, 31.999998, 32.0, 32.000004, 16.0, -16.0,
                       15.999999, -15.999999, 16.000002, -16.000002, 5.5, -3.0, 0.125, -0.125, 0.124999996,
                       1e6, -1e6, 1e37, -1e37])
    x, y = np.meshgrid(edge, edge, indexing="ij")
    x, y = np.concatenate([x.ravel(), point_cloud(2, 3000)[:, 0]]), np.concatenate([y.ravel(), point_cloud(2, 3000)[:, 1]])
    inside, flat = _textbook_cells(x, y)
    with np.errstate(all="raise"):  # no overflow or invalid value on the way
        got_inside, ins, got_flat = bev.point_cells(x, y)
    assert np.array_equal(got_inside, inside)
    assert np.array_equal(ins, np.flatnonzero(inside)) and ins.dtype == np.intp
    assert np.array_equal(got_flat, flat) and got_flat.dtype == np.intp
    # strided column views read the same; a work slot holds the same values
    cloud = np.stack([x, y, np.zeros_like(x), np.zeros_like(x)], 1)
    strided = bev.point_cells(cloud[:, 0], cloud[:, 1], slot="test.flat")
    assert np.array_equal(strided[0], inside) and np.array_equal(strided[2], flat)
    rows, cols, valid = bev.cell_index(cloud)
    assert np.array_equal(valid, inside) and np.array_equal((rows * 256 + cols)[valid], flat)
    assert bev.point_occupancy(cloud).sum() == np.unique(flat).size


def test_mirror_gather_is_the_gather_of_every_cell():
    from corruptkit.lidar._grid import left_half, mirror_gather, radial_values

    values, index = radial_values()
    v = np.random.default_rng(0).random(values.size).astype(np.float32)
    out = mirror_gather(v, left_half(index))
    assert out.dtype == np.float32 and out.shape == (256, 256) and out.flags.c_contiguous
    assert out.tobytes() == v[index].reshape(256, 256).tobytes()
