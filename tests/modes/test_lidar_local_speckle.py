"""lidar/local_speckle: dust clouds that echo with their Beer-Lambert interception probability and
hide what lies behind them; the damage follows the mask in both forms."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import corruptkit as ck
from corruptkit.core import normalise_params
from corruptkit.datasets.bev import encode_bev, occupancy_of
from corruptkit.lidar import local_speckle as ls
from corruptkit.lidar._grid import grid
from corruptkit.lidar._returns import DUST

from _frames import lidar_bev, point_cloud


def _echo_part(r, occ):
    return ls.speckle_mask(r.params, occ)[1]


def test_interception_is_beer_lambert_along_the_ray():
    # uniform dust of density 0.5 on range nodes 10..19 of one azimuth: tau grows linearly through
    # it (midpoint rule) and stays at its total behind it
    rho = np.zeros((ls.N_RANGE, ls.N_AZ), np.float32)
    rho[10:20, 7] = 0.5
    beta = 0.8
    m = ls.interception(rho, beta)
    dr = ls._D_R
    for j in range(ls.N_RANGE):
        inside = min(max(j - 10 + 0.5, 0.0), 10.0) if j < 20 else 10.0
        tau = beta * 0.5 * dr * (inside if j >= 10 else 0.0)
        assert m[j, 7] == pytest.approx(1 - math.exp(-tau), rel=1e-5, abs=1e-7)
    assert np.all(m[:, :7] == 0) and np.all(m[:, 8:] == 0), "other rays cross no dust"


def test_damage_follows_the_mask_at_table_ii_K():
    x = lidar_bev(0)
    occ = occupancy_of(x)
    r = ck.corrupt(x, "lidar/local_speckle", K=18.0, seed=2)
    assert abs(r.K - 18.0) <= 0.05
    changed = (r.data != x).any(axis=0)
    assert not np.any(changed & (r.mask == 0))
    assert changed.sum() >= 0.8 * r.mask.sum(), "a cell is damaged with its mask value (>= 20 % required)"
    echo = _echo_part(r, occ)
    dusty = changed & (r.data != 0).any(axis=0)
    hidden = changed & ~dusty
    assert np.all(echo[dusty] > 0), "dust echoes only inside the clouds"
    assert np.all(occ[hidden]), "only a surface can be hidden"
    lo_h, hi_h = DUST.height
    assert r.data[0][dusty].min() >= lo_h - 1e-6 and r.data[0][dusty].max() <= hi_h + 1e-6
    assert r.data[1][dusty].max() <= DUST.intensity[1] + 1e-6, "weak echoes"
    # the mask is the interception probability: 0 on empty cells outside the clouds
    assert np.all(r.mask[~occ & (echo == 0)] == 0)


def test_echoes_dense_where_the_mask_is_high():
    x = np.zeros((2, 256, 256), np.float32)  # an empty scene: every change is a dust echo
    r = ck.corrupt(x, "lidar/local_speckle", K=15.0, seed=4)
    changed = (r.data != 0).any(axis=0)
    for lo, hi in [(0.05, 0.3), (0.3, 0.6), (0.6, 1.0)]:
        sel = (r.mask > lo) & (r.mask <= hi)
        if sel.sum() > 200:
            freq = changed[sel].mean()
            assert abs(freq - r.mask[sel].mean()) < 0.05 + 3 / math.sqrt(sel.sum()), (lo, hi, freq)


def test_shadow_behind_a_cloud_hides_surfaces_with_the_same_probability():
    x = np.zeros((2, 256, 256), np.float32)
    x[0], x[1] = 1.0, 0.5  # a wall of returns everywhere
    params = {"blobs": [[200.0, 128.0, 1.0, 1.0, 0.0, 1.0], [190.0, 40.0, 1.0, 0.8, 0.3, 0.8]], "scale": 8.0, "beta": 1.2,
              "noise_seed": 5, "ground_z": None, "mode": "lidar/local_speckle"}
    r = ck.replay(x, params)
    echo = ls.speckle_mask(params, np.ones((256, 256), bool))[1]
    shadow = (echo == 0) & (r.mask > 0)
    assert shadow.sum() > 2000, "the cloud casts a shadow to the grid's edge"
    g = grid()
    dust_az, dust_r = g.azimuth[echo > 0], g.r[echo > 0]
    for c in np.flatnonzero(shadow)[::50]:  # behind the cloud: dust lies nearer on the cell's own ray
        az, rr = g.azimuth.ravel()[c], g.r.ravel()[c]
        assert np.any((np.abs(dust_az - az) < 0.03) & (dust_r < rr)), c
    emptied = ~(r.data != 0).any(axis=0)
    assert abs(emptied[shadow].mean() - r.mask[shadow].mean()) < 0.03
    # the same cloud over an empty scene: nothing to hide, so the shadow carries no mask
    e = ck.replay(np.zeros_like(x), params)
    assert np.all(e.mask[shadow] == 0) and np.array_equal(e.mask, echo)


@pytest.mark.parametrize("K", [5.0, 18.0, 20.0, 45.0])
def test_targets_bev_and_points(K):
    for x in (lidar_bev(3), point_cloud(3, 6000)):
        r = ck.corrupt(x, "lidar/local_speckle", K=K, seed=int(K))
        assert abs(r.K - K) <= 0.05


def test_unreachable_target_names_the_range():
    with pytest.raises(ck.SeverityError) as info:
        ck.corrupt(lidar_bev(1), "lidar/local_speckle", K=100.0, seed=0)
    lo, hi = info.value.feasible
    assert lo == 0.0 and 90.0 < hi < 100.0, "near the sensor the dust is too thin to intercept every ray"


def test_point_form_agrees_with_bev_form_and_keeps_m0_cells():
    pts = point_cloud(2, 20000)
    r = ck.corrupt(pts, "lidar/local_speckle", K=18.0, seed=1)
    g = r.params["ground_z"]
    clean, clean_occ = encode_bev(pts, ground_z=g)
    bev = r.extras["bev"]
    untouched = r.mask == 0
    assert np.array_equal(bev[:, untouched], clean[:, untouched]), "M == 0 cells bit-identical in the encoding"
    changed = (bev != clean).any(axis=0)
    assert changed.sum() >= 0.8 * r.mask.sum()
    b = ck.replay(clean, {**r.params, "ground_z": None})
    agree = occupancy_of(clean) == clean_occ
    assert np.array_equal(r.mask[agree], b.mask[agree])
    o1, o2 = r.extras["occupancy"], occupancy_of(b.data)
    assert (o1 & o2).sum() / (o1 | o2).sum() > 0.97
    n_kept = int(r.extras["kept"].sum())
    assert np.array_equal(r.data[:n_kept], pts[r.extras["kept"]])
    assert np.all(r.extras["point_damage"][n_kept:] == 1.0)
    assert n_kept < pts.shape[0], "surfaces inside and behind the dust are lost"


def test_envelope_scale_is_monotone():
    x = lidar_bev(2)
    r = ck.corrupt(x, "lidar/local_speckle", K=5.0, seed=9)
    bigger = ck.replay(x, {**r.params, "scale": r.params["scale"] * 1.5})
    assert bigger.K > r.K and np.all(bigger.mask >= r.mask - 1e-6)


def test_lattice_to_grid_map_and_its_adjoint_agree():
    # K is solved as a dot product with the adjoint of the lattice -> grid map: the two must agree
    g = np.random.default_rng(0)
    lattice = g.random((ls.N_RANGE, ls.N_AZ, 2), dtype=np.float32)
    weights = g.random((256, 256)) < 0.3
    up = ls._up(lattice)
    for c, w in ((0, np.ones((256, 256), bool)), (1, weights)):
        direct = float(up[c].astype(np.float64)[w].sum())
        via = float(np.dot(ls._adjoint(w).astype(np.float64), lattice[..., c].ravel().astype(np.float64)))
        assert via == pytest.approx(direct, rel=1e-5)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), cloud=st.integers(0, 1000), K=st.floats(1.0, 40.0))
def test_point_form_properties(seed, cloud, K):
    pts = point_cloud(cloud, 3000)
    r = ck.corrupt(pts, "lidar/local_speckle", K=K, seed=seed)
    assert abs(r.K - K) <= 0.25
    clean = encode_bev(pts, ground_z=r.params["ground_z"])[0]
    untouched = r.mask == 0
    assert np.array_equal(clean[:, untouched], r.extras["bev"][:, untouched])
    changed = (clean != r.extras["bev"]).any(axis=0)
    assert changed.sum() <= (r.mask > 0).sum()
    again = ck.replay(pts, r.params)
    assert again.data.tobytes() == r.data.tobytes() and again.mask.tobytes() == r.mask.tobytes()


def test_bad_params_name_the_key():
    x = lidar_bev(0)
    p = ck.corrupt(x, "lidar/local_speckle", K=10.0, seed=0).params
    bad = {**p, "blobs": [[100.0, 100.0, 0.0, 1.0, 0.0, 0.5], *p["blobs"][1:]]}
    with pytest.raises(ValueError, match=r"params\['blobs'\]"):
        ck.replay(x, bad)
    with pytest.raises(ValueError, match=r"params\['beta'\]"):
        ck.replay(x, {**p, "beta": 5.0})
    with pytest.raises(ValueError, match=r"params\['blobs'\]"):
        ck.replay(x, {**p, "blobs": p["blobs"] * 3})  # more than 5 clouds
    with pytest.raises(ValueError, match="ground_z"):
        ck.replay(point_cloud(0, 500), p)  # a BEV's params carry no ground for a cloud


def _fresh_thread(f):
    """f() run on a new thread, which holds none of this thread's memos."""
    import threading

    out = []
    t = threading.Thread(target=lambda: out.append(f()))
    t.start()
    t.join()
    return out[0]


@pytest.mark.parametrize("form", ["bev", "points"])
def test_the_sampler_memos_change_no_byte(form):
    # corrupt() hands the solver's lattice (and, for a cloud, its binning) to apply; a replay on a
    # thread that holds neither must give the same bytes
    x = lidar_bev(2) if form == "bev" else point_cloud(4, 4000)
    r = ck.corrupt(x, "lidar/local_speckle", K=12.0, seed=3)
    again = _fresh_thread(lambda: ck.replay(x.copy(), r.params))
    assert again.data.tobytes() == r.data.tobytes() and again.mask.tobytes() == r.mask.tobytes()
    if form == "points":
        assert again.extras["bev"].tobytes() == r.extras["bev"].tobytes()


def test_a_cloud_rewritten_in_place_after_sampling_is_binned_again():
    # a caller that samples, then loads the next scan into the same buffer and applies, gets the
    # kernel of the new contents (the memo is keyed on the array, its buffer and a sample of x, y)
    a, b = point_cloud(5, 4000), point_cloud(6, 4000)
    buf = a.copy()
    drawn = ls.LocalSpeckle.sample(buf, rng=np.random.default_rng(1), K_target=15.0)
    params = normalise_params({"mode": "lidar/local_speckle", **drawn})
    buf[:] = b
    got = ls.LocalSpeckle.apply(buf, params)
    want = ls.LocalSpeckle.apply(b.copy(), params)
    assert got[0].tobytes() == want[0].tobytes() and got[2]["bev"].tobytes() == want[2]["bev"].tobytes()


def test_fast_occupancy_and_integer_adjoint_are_exact():
    # _occupancy is occupancy_of (signed zeros empty, either channel occupies); the integer adjoint of
    # a 0/1 map is the float one bit for bit, also on a full and on a random grid
    g = np.random.default_rng(3)
    bev = np.where(g.random((2, 256, 256)) < 0.2, g.normal(size=(2, 256, 256)), 0.0).astype(np.float32)
    bev[0, :4] = -0.0
    bev[1, 5, 5] = 1e-38
    assert np.array_equal(ls._occupancy(bev), occupancy_of(bev))
    for occ in (occupancy_of(bev), np.ones((256, 256), bool), g.random((256, 256)) < 0.5):
        assert ls._adjoint_blocks_of(occ).tobytes() == ls._adjoint_blocks(occ.astype(np.float32)).tobytes()


def test_columns_handed_to_the_kernel_only_while_they_hold_its_cloud():
    # the sampler's transposed columns (x, y binned, z and intensity encoded) go to the apply that
    # follows; a binning of another cloud in between overwrites their work array, so the kernel
    # bins its cloud again: the same bytes either way
    a, b = point_cloud(7, 5000), point_cloud(8, 5000)
    drawn = ls.LocalSpeckle.sample(a, rng=np.random.default_rng(2), K_target=18.0)
    params = normalise_params({"mode": "lidar/local_speckle", **drawn})
    want = ls.LocalSpeckle.apply(a.copy(), params)
    ls.LocalSpeckle.sample(a, rng=np.random.default_rng(2), K_target=18.0)
    handed = ls.LocalSpeckle.apply(a, params)
    ls.LocalSpeckle.sample(a, rng=np.random.default_rng(2), K_target=18.0)
    ls._cloud_cells(b)
    rebinned = ls.LocalSpeckle.apply(a, params)
    for got in (handed, rebinned):
        assert got[0].tobytes() == want[0].tobytes() and got[2]["bev"].tobytes() == want[2]["bev"].tobytes()


def test_density_on_support_pairs_is_the_bump_sum_for_any_support_that_holds_the_scale():
    # the solver evaluates on pairs picked for up to 1.6x an area, the kernel (on replay) on the pairs
    # of its own scale: both must give the same bytes, and the value is min(1, sum of the blobs'
    # truncated bumps) computed directly on every node (float64 reference)
    g = np.random.default_rng(5)
    for _ in range(6):
        n = int(g.integers(2, 6))
        blobs = [[g.uniform(24, 232), g.uniform(24, 232), a, a * g.uniform(0.5, 1.0), g.uniform(0, math.pi), g.uniform(0.6, 1.0)]
                 for a in g.uniform(0.6, 1.4, n)]
        lattice = ls._blob_lattice(ls._blob_key(blobs))
        scale = float(g.uniform(5.0, 40.0))
        rho, cols = ls._density(ls._support(lattice, scale**2), scale)
        for cap in (1.3, 4.0, 1e4):
            again, cols_again = ls._density(ls._support(lattice, cap * scale**2), scale)
            assert again.tobytes() == rho.tobytes() and cols_again == cols
        q = 2.0 * lattice.half_q.reshape(n, ls.N_RANGE, ls.N_AZ).astype(np.float64)
        amp = np.array([b[5] for b in blobs])[:, None, None] / (1 - math.exp(-2.0))
        bump = np.maximum(amp * (np.exp(-q / (2 * scale**2)) - math.exp(-2.0)), 0.0).sum(0)
        assert np.allclose(rho, np.minimum(bump, 1.0), rtol=1e-5, atol=1e-6)
        live = np.flatnonzero(bump.max(0) > 0)
        assert (cols.start, cols.stop) == (live[0], live[-1] + 1), "the dusty azimuth span"
    with pytest.raises(ValueError, match="support holds"):
        ls._density(ls._support(lattice, 0.5 * scale**2), scale)
