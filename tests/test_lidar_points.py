"""Point-level LiDAR modes: corrupted cloud, per-point damage, replay, and agreement with the BEV."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.datasets.bev import MAX_RANGE_M, cell_index, encode_bev, occupancy_of
from corruptkit.lidar import _points, _returns

from _frames import REAL, point_cloud

#: Modes whose point form perturbs the values of the returns it keeps instead of only dropping or
#: adding returns: the drop/inject contract below does not describe them (tests/modes/ covers them).
VALUE_MODES = {"lidar/feature_noise"}
#: The LiDAR modes with a point form (the catalog's inputs) that drop or add returns.
POINT_MODES = [s.qualified for s in ck.catalog("lidar") if "points" in s.inputs and s.qualified not in VALUE_MODES]


@functools.cache
def _kitti() -> np.ndarray | None:
    path = REAL / "kitti" / "000000" / "velodyne.bin"
    return np.fromfile(path, np.float32).reshape(-1, 4) if path.exists() else None


def _clouds():
    yield "synthetic", point_cloud(0)
    wide = np.concatenate([point_cloud(1, 8000), np.arange(8000, dtype=np.float32)[:, None] % 32], axis=1)
    yield "five-columns", wide  # nuScenes-like extra ring column
    if _kitti() is not None:
        yield "kitti", _kitti()


@pytest.mark.parametrize("mode", POINT_MODES)
def test_point_variant_contract(mode):
    spec = ck.get_mode(mode).spec
    for name, pts in _clouds():
        K = spec.eval_K if mode != "lidar/signal_drop" else 60.0
        r = ck.corrupt(pts, mode, K=K, seed=4)
        assert abs(r.K - K) <= 0.25, (name, r.K)
        d, e = r.data, r.extras
        assert d.dtype == np.float32 and d.ndim == 2 and d.shape[1] == pts.shape[1]
        assert r.mask.shape == (256, 256) and r.mask.dtype == np.float32
        assert e["kept"].shape == (pts.shape[0],) and e["kept"].dtype == bool
        dmg = e["point_damage"]
        assert dmg.shape == (d.shape[0],) and dmg.dtype == np.float32 and dmg.min() >= 0 and dmg.max() <= 1
        n_kept = int(e["kept"].sum())
        if mode == "lidar/range_dropout":  # survivors come back dimmed by the fog, in place
            assert np.array_equal(d[:n_kept, :3], pts[e["kept"]][:, :3])
            assert np.all(d[:n_kept, 3] <= pts[e["kept"]][:, 3])
        else:
            assert np.array_equal(d[:n_kept], pts[e["kept"]]), "kept points come first, unchanged"
        assert np.all(dmg[n_kept:] == 1.0), "false returns are fully damaged"
        # the BEV in extras is the encoding of the returned cloud
        bev, occ = encode_bev(d, ground_z=r.params["ground_z"])
        assert np.array_equal(bev, e["bev"]) and np.array_equal(occ, e["occupancy"])
        # replay from JSON is bit-exact
        again = ck.replay(pts, json.loads(json.dumps(r.params)))
        assert again.data.tobytes() == d.tobytes() and again.mask.tobytes() == r.mask.tobytes()
        assert again.extras["point_damage"].tobytes() == dmg.tobytes()


@pytest.mark.parametrize("mode", POINT_MODES)
def test_mask_agrees_with_the_bev_mode_on_the_encoded_cloud(mode):
    pts = point_cloud(2)
    r = ck.corrupt(pts, mode, K=ck.get_mode(mode).spec.train_K[1], seed=1)
    clean_bev, clean_occ = encode_bev(pts, ground_z=r.params["ground_z"])
    b = ck.replay(clean_bev, {**r.params, "ground_z": None})
    agree = occupancy_of(clean_bev) == clean_occ  # all-zero occupied cells are the only possible gap
    assert agree.mean() > 0.99
    assert np.array_equal(r.mask[agree], b.mask[agree])
    assert abs(r.K - b.K) < 0.5
    # false returns land in the same cells in both forms
    new_pts = r.extras["occupancy"] & ~clean_occ
    new_bev = occupancy_of(b.data) & ~occupancy_of(clean_bev)
    assert np.array_equal(new_pts & agree, new_bev & agree)


def test_points_physics():
    pts = point_cloud(3)
    r = ck.corrupt(pts, "lidar/frustum_occlusion", K=20.0, seed=2)
    rows = _points.cell_rows(pts)
    kept = pts[r.extras["kept"] & (rows == _points.OUTSIDE)]  # outside the grid: by the return's own azimuth
    d = np.abs(np.arctan2(kept[:, 1], kept[:, 0]) - r.params["azimuth"])
    assert np.all(np.minimum(d, 2 * np.pi - d) >= r.params["half_width"] - 1e-6), "nothing survives in the wedge"
    r = ck.corrupt(pts, "lidar/range_dropout", K=40.0, seed=2)
    rng_ = np.hypot(pts[:, 0], pts[:, 1])
    near, far = r.extras["kept"][rng_ < 10].mean(), r.extras["kept"][rng_ > 30].mean()
    assert near > far + 0.2
    r = ck.corrupt(pts, "lidar/local_speckle", K=15.0, seed=2)
    assert r.data.shape[0] > r.extras["kept"].sum()


def test_known_ground_z_is_used_recorded_and_replayed():
    pts = point_cloud(4)
    for mode in ("lidar/signal_drop", "lidar/range_dropout", "lidar/frustum_occlusion"):
        r = ck.corrupt(pts, mode, K=50.0, seed=3, ground_z=-1.5)
        assert r.params["ground_z"] == -1.5
        assert np.array_equal(r.extras["bev"], encode_bev(r.data, ground_z=-1.5)[0])
        again = ck.replay(pts, r.params)
        assert again.data.tobytes() == r.data.tobytes() and again.extras["bev"].tobytes() == r.extras["bev"].tobytes()
        fitted = ck.corrupt(pts, mode, K=50.0, seed=3)
        assert fitted.params["ground_z"] != -1.5 and abs(fitted.params["ground_z"] + 1.73) < 0.05
    with pytest.raises(ValueError, match="ground_z"):
        ck.corrupt(np.zeros((2, 256, 256), np.float32), "lidar/range_dropout", K=30.0, seed=0, ground_z=-1.73)
    with pytest.raises(TypeError, match="ground_z"):
        ck.corrupt(pts, "lidar/range_dropout", K=30.0, seed=0, ground_z=float("nan"))
    with pytest.raises(ValueError, match="ground_z"):
        ck.replay(pts, {**ck.corrupt(pts, "lidar/range_dropout", K=30.0, seed=0).params, "ground_z": None})


def test_encode_cells_is_encode_bev():
    pts = np.concatenate([point_cloud(5), point_cloud(6, 500) * np.float32([1, 1, 1, 0])])  # zero-intensity rows too
    for cloud in (pts, pts[:0], pts[pts[:, 0] < 0]):
        bev, occ = encode_bev(cloud, ground_z=-1.73)
        bev2, occ2 = _points.encode_cells(cloud, _points.cells_of(cloud), -1.73)
        assert bev.tobytes() == bev2.tobytes() and np.array_equal(occ, occ2)


def test_cells_of_bins_edges_as_the_encoder():
    # the grid's edges (x = 0 and 32 m, y = +-16 m), signed zeros, values just inside and outside,
    # tiny negatives: cells_of's one-test bounds check (bit patterns) against encode_bev's binning
    edge = np.float32([0.0, -0.0, 1e-30, -1e-30, 1e-45, -1e-45, 31.999998, 32.0, 32.000004, 16.0, -16.0,
                       15.999999, -15.999999, 16.000002, -16.000002, 5.5, -3.0, 0.125, -0.125])
    x, y = np.meshgrid(edge, edge, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), np.full(x.size, -1.0), np.full(x.size, 0.5)], 1).astype(np.float32)
    pts = np.concatenate([pts, point_cloud(2, 3000)])
    cells = _points.cells_of(pts)
    from corruptkit.datasets.bev import cell_index

    rows, cols, valid = cell_index(pts)
    assert np.array_equal(cells.inside, valid)
    assert np.array_equal(cells.flat, (rows * 256 + cols)[valid])
    same = _points.cells_of(pts, _points.columns(pts))  # from the contiguous columns: the same cells
    assert np.array_equal(same.ins, cells.ins) and np.array_equal(same.flat, cells.flat)


def test_keep_points_couples_cells_to_one_uniform():
    rng = np.random.default_rng(0)
    rows = rng.integers(0, 2001, 50_000).astype(np.intp)  # ~25 returns a cell, some outside
    rows[rows == 2000] = _points.OUTSIDE
    inside = rows != _points.OUTSIDE
    cells = _points.Cells(inside, np.flatnonzero(inside), rows[inside])
    p = rng.uniform(0.5, 1.0, rows.size).astype(np.float32)
    keep = _points.keep_points(p, cells, [1, 1], [1, 2])
    assert abs((~keep).mean() - p.mean()) < 0.01, "marginals stay p_j"
    prod = np.ones(65536, np.float32)
    np.multiply.at(prod, rows[inside], p[inside])
    u = _points.uniform16(65536, [1, 1])
    lost_cells = u < prod * np.float32(65536)
    kept_cells = np.bincount(rows[inside & keep], minlength=65536) > 0
    occupied = np.bincount(rows[inside], minlength=65536) > 0
    assert np.array_equal(~kept_cells[occupied], lost_cells[occupied]), "a cell is emptied iff u_c < prod p_j"


def _cells_of_rows(rows: np.ndarray) -> _points.Cells:
    inside = rows != _points.OUTSIDE
    return _points.Cells(inside, np.flatnonzero(inside), rows[inside])


@pytest.mark.parametrize("scalar", [False, True])
def test_survivors_carry_the_cells_and_counts_of_the_kept(scalar):
    # dense cells (~25 returns each) at high loss: many cells lose every return by chance and are rescued
    rng = np.random.default_rng(1)
    rows = rng.integers(0, 2001, 50_000).astype(np.intp)
    rows[rows == 2000] = _points.OUTSIDE
    cells = _cells_of_rows(rows)
    p = np.float32(0.9) if scalar else rng.uniform(0.7, 1.0, rows.size).astype(np.float32)
    kept = _points.survivors(p, cells, [2, 1], [2, 2])
    assert np.array_equal(kept.keep, _points.keep_points(p, cells, [2, 1], [2, 2]))
    kin = kept.keep[cells.ins]
    assert np.array_equal(np.sort(kept.kept_in), np.flatnonzero(kin)), "every kept in-grid return, once"
    assert np.array_equal(kept.flat, cells.flat[kept.kept_in])
    assert np.array_equal(kept.counts, np.bincount(rows[cells.inside & kept.keep], minlength=65536))
    # each cell's returns in input order (the encoder's float64 sums depend on it)
    order = np.lexsort((np.arange(kept.flat.size), kept.flat))
    by_cell = kept.kept_in[order]
    same_cell = kept.flat[order][1:] == kept.flat[order][:-1]
    assert (by_cell[1:][same_cell] > by_cell[:-1][same_cell]).all()
    # the cell's fate is its uniform's: emptied iff u_c < prod_j p_j (one probability: p ** count)
    count = np.bincount(cells.flat, minlength=65536)
    if scalar:
        prod = np.power(np.float32(p), count.astype(np.float32))
    else:
        prod = np.ones(65536, np.float32)
        np.multiply.at(prod, cells.flat, p[cells.inside])
    lost = _points.uniform16(65536, [2, 1]) < prod * np.float32(65536)
    occupied = count > 0
    assert np.array_equal(kept.counts[occupied] == 0, lost[occupied])
    # surviving cells whose returns all fell to their conditional draws keep exactly their strongest
    pin = np.full(cells.ins.size, p, np.float32) if scalar else p[cells.inside]
    P = prod[cells.flat]
    cond = (pin - P) / np.maximum(np.float32(1) - P, np.float32(1e-30)) * np.float32(65536)
    fell = _points.uniform16(rows.size, [2, 2])[cells.ins] < cond
    by_chance = occupied & ~lost & (np.bincount(cells.flat, weights=~fell, minlength=65536) == 0)
    assert by_chance.sum() > 10 and (kept.counts[by_chance] == 1).all()
    for c in np.flatnonzero(by_chance)[:20]:
        j = cells.ins[cells.flat == c]  # the cell's returns, in input order
        strongest = j[0] if scalar else j[np.argmin(p[j])]  # smallest p, the first among equals
        assert kept.keep[j].sum() == 1 and kept.keep[strongest]
    # outside the grid: independent loss at p (the 16-bit threshold test of the scalar path included)
    u = _points.uniform16(rows.size, [2, 2])
    p_all = np.full(rows.size, p, np.float32) if scalar else p
    out = ~cells.inside
    assert np.array_equal(~kept.keep[out], (u < p_all * np.float32(65536))[out])


def test_survivors_of_a_known_keep():
    rows = np.random.default_rng(2).integers(0, 70_000, 20_000).astype(np.intp)
    rows[rows >= 65536] = _points.OUTSIDE
    cells = _cells_of_rows(rows)
    keep = np.random.default_rng(3).random(rows.size) < 0.6
    kept = _points.survivors_of(keep, cells)
    assert np.array_equal(kept.kept_in, np.flatnonzero(keep[cells.ins]))
    assert np.array_equal(kept.counts, np.bincount(rows[cells.inside & keep], minlength=65536))
    again = _points.survivors_of(keep, cells, keep[cells.ins])
    assert all(np.array_equal(a, b) for a, b in zip(kept, again))


def test_finish_encodes_the_output_cloud():
    pts = np.concatenate([point_cloud(7), point_cloud(8, 400) * np.float32([1, 1, 1, 0])])
    cells = _points.cells_of(pts)
    keep = np.random.default_rng(4).random(pts.shape[0]) < 0.7
    false_cells = np.array([255 * 256 + 128, 1000, 1000 + 256, 40000], np.intp)  # one shared with a kept return
    table = np.linspace(0.2, 1.0, 50, dtype=np.float32)
    index = np.random.default_rng(5).integers(0, 50, pts.shape[0]).astype(np.intp)
    look = _points.Appearance(height=(0.1, 1.0), intensity=(0.1, 0.9))
    for kw in ({}, {"kept": _points.survivors_of(keep, cells), "cols": _points.columns(pts)}, {"scale": table[index]}):
        data, _, extras = _points.finish(pts, keep, 0.5, false_cells, [9, 9], look, -1.73, np.zeros((256, 256), np.float32), cells=cells, **kw)
        bev, occ = encode_bev(data, ground_z=-1.73)
        assert bev.tobytes() == extras["bev"].tobytes() and np.array_equal(occ, extras["occupancy"])
        assert data.shape[0] == keep.sum() + false_cells.size
    assert np.array_equal(data[: keep.sum(), 3], pts[keep, 3] * table[index[keep]])
    # fake_in_cells: the false returns' cells taken as given, the same encoding
    fake = _points.false_points(false_cells, [9, 9], look, -1.73, pts.shape[1])
    fake[:, 2] += np.float32(0.3)  # a changed z (beam_heights) keeps the cells
    a = _points.finish(pts, keep, 0.5, false_cells, [9, 9], look, -1.73, np.zeros((256, 256), np.float32), cells=cells, fake=fake.copy())
    b = _points.finish(pts, keep, 0.5, false_cells, [9, 9], look, -1.73, np.zeros((256, 256), np.float32), cells=cells, fake=fake.copy(), fake_in_cells=True)
    assert a[2]["bev"].tobytes() == b[2]["bev"].tobytes() == encode_bev(a[0], ground_z=-1.73)[0].tobytes()


def test_returns_10m_estimate_is_the_textbook_mean():
    # returns per occupied cell scaled to 10 m over the box 6 < x < 14, |y| < 6 (strict), with
    # returns on and a float32 step either side of every box edge, -0.0 and far values
    edge = np.float32([6.0, np.nextafter(np.float32(6), np.float32(7)), 14.0, np.nextafter(np.float32(14), np.float32(0)), -0.0, 1e30, -1e30, 9.0])
    side = np.float32([6.0, -6.0, 5.9999995, -5.9999995, 0.0, 1e30])
    x, y = np.meshgrid(edge, side, indexing="ij")
    odd = np.stack([x.ravel(), y.ravel(), np.zeros(x.size), np.full(x.size, 0.5)], 1).astype(np.float32)
    for cloud in (point_cloud(3), np.concatenate([point_cloud(3), odd]), odd, np.concatenate([point_cloud(4, 2000), odd])[:, [0, 1, 2, 3, 3]]):
        cloud = np.ascontiguousarray(cloud)
        box = (cloud[:, 0] > 6) & (cloud[:, 0] < 14) & (np.abs(cloud[:, 1]) < 6)
        rows, cols, _ = cell_index(cloud[box])
        flat, counts = np.unique(rows * 256 + cols, return_counts=True)
        expect = np.mean(counts * _points.grid().r_flat[flat].astype(np.float64) * (MAX_RANGE_M / 10.0)) if flat.size else _points.RETURNS_10M
        expect = min(max(expect, _points.RETURNS_10M_RANGE[0]), _points.RETURNS_10M_RANGE[1])
        assert _points.estimate_returns_10m(cloud) == pytest.approx(expect, rel=1e-12)
    assert _points.estimate_returns_10m(np.zeros((0, 4), np.float32)) == _points.RETURNS_10M


def test_radial_values_rebuild_the_grid():
    from corruptkit.lidar._grid import grid, radial_values
    from corruptkit.lidar.range_dropout import drop_probability

    values, index = radial_values()
    assert values.size < 16_000 and np.array_equal(values[index], grid().r_flat)
    for beta, gamma in ((0.7, 1.0), (3.1, 1.37), (40.0, 2.0)):
        full = drop_probability(grid().r, beta, gamma)
        assert full.tobytes() == drop_probability(values, beta, gamma)[index].reshape(256, 256).tobytes()


def test_lose_cells_empties_with_the_geometric_law():
    bev = encode_bev(point_cloud(9), ground_z=-1.73)[0]
    occ = np.flatnonzero(occupancy_of(bev))
    p = np.random.default_rng(6).uniform(0, 1, occ.size).astype(np.float32)
    out = _points.lose_cells(bev, occ, p, 3.0, [5, 1])
    n = _points.expected_returns(_points.grid().r_flat[occ], 3.0)
    P = p / (n * (np.float32(1) - p) + p)  # E[p ** N], N geometric with mean n
    lost = _points.uniform16(65536, [5, 1])[occ] < P * np.float32(65536)
    assert np.array_equal(~occupancy_of(out).ravel()[occ], lost)
    keep = np.ones(65536, bool)
    keep[occ[lost]] = False
    assert out.reshape(2, -1)[:, keep].tobytes() == bev.reshape(2, -1)[:, keep].tobytes()


BAD_POINTS = [
    (np.zeros((0, 4), np.float32), ValueError, "empty"),
    (np.zeros((10, 2), np.float32), ValueError, "(N, 4+)"),
    (np.full((10, 4), np.nan, np.float32), ValueError, "NaN"),
    (np.zeros((10, 4), np.float64), TypeError, "float32"),
    (np.full((10, 4), 200.0, np.float32), ValueError, "intensity"),
]


@pytest.mark.parametrize("x,exc,needle", BAD_POINTS)
@pytest.mark.parametrize("mode", POINT_MODES)
def test_bad_points(mode, x, exc, needle):
    with pytest.raises(exc) as info:
        ck.corrupt(x, mode, seed=0)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_encode_with_emptied_cells_is_the_encoding_of_the_kept_cells():
    # a per-cell decision: encoding every in-grid return with the dropped cells cleared, then the
    # false returns, is bit for bit the encoding of the kept returns followed by the false ones
    pts = np.concatenate([point_cloud(7), point_cloud(8, 500) * np.float32([1, 1, 1, 0])])
    cells = _points.cells_of(pts)
    g = np.random.default_rng(0)
    emptied = g.random(256 * 256) < 0.3
    keep = np.ones(pts.shape[0], bool)
    keep[cells.ins] = ~emptied[cells.flat]
    fake_cells = np.flatnonzero(emptied)[:40]
    look = _returns.Appearance((0.1, 2.0), (0.0, 1.0))
    fake = _returns.false_points(fake_cells, 1, look, -1.73, 4)
    mask = np.zeros((256, 256), np.float32)
    a = _points.finish(pts, keep, 0.0, fake_cells, 1, look, -1.73, mask, cells=cells, fake=fake, fake_in_cells=True, emptied=emptied)[2]
    b = _points.finish(pts, keep, 0.0, fake_cells, 1, look, -1.73, mask, cells=cells, fake=fake, fake_in_cells=True)[2]
    ref, ref_occ = encode_bev(np.concatenate([pts[keep], fake]), ground_z=-1.73)
    for r in (a, b):
        assert r["bev"].tobytes() == ref.tobytes() and np.array_equal(r["occupancy"], ref_occ)
