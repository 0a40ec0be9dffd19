"""camera/ghosting: lens ghosts of the highlights (point-reflected, defocused, tinted) or shifted
translucent copies composited in linear light; M = the share of the signal that is ghost light."""

import math

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera._ops import decode_lut
from corruptkit.camera.ghosting import N_GHOSTS, SHIFT

from _frames import camera_frame

MODE = "camera/ghosting"
DEC = decode_lut().ravel().astype(np.float64)


def _copies(s):
    # ghost 1 shifts right, ghost 2 shifts down
    return {
        "mode": MODE,
        "variant": "copies",
        "ghosts": [{"angle": 0.0, "magnitude": 1.0, "opacity": 0.2}, {"angle": math.pi / 2, "magnitude": 0.5, "opacity": 0.25}],
        "surfaces": [],
        "strength": s,
    }


def _lens(u, magnification=-1.0, defocus=0.01, gain=0.02, blades=0):
    surface = {"magnification": magnification, "defocus": defocus, "blades": blades, "rotation": 0.0, "gain": gain, "tint": [1.0, 1.0, 1.0]}
    return {"mode": MODE, "variant": "lens", "ghosts": [], "surfaces": [surface], "strength": u}


def _street_with_sun(h=160, w=320):
    x = np.full((h, w, 3), 50, np.uint8)
    x[: h // 3] = 150
    x[10:40, 30:80] = 255  # a clipped sun glint in the upper left
    return x


def test_copies_mask_is_the_ghost_share_uniform():
    # M = the copies' total opacity everywhere, also where a copy's source leaves the frame (the
    # pixel keeps 1 - A of its own scene there)
    H, W = 120, 200
    s = 0.8
    r = ck.replay(camera_frame(1, H, W), _copies(s))
    assert np.all(r.mask == np.float32(s * 0.45))
    assert r.K == pytest.approx(100 * s * 0.45, abs=1e-4)
    x = camera_frame(2)
    for K in (15.0, 31.0, 35.0):
        r = ck.replay(x, dict(_copies(K / 45.0)))
        assert abs(r.K - K) <= 1e-3


def _one_lit_pixel_copied(s: float) -> tuple[ck.Corruption, float, np.ndarray]:
    """The copies variant at strength ``s`` on a black 100 x 200 frame with one pixel lit to 250 at
    (50, 60): the corruption, the first copy's shift in pixels and the red channel in linear light."""
    x = np.zeros((100, 200, 3), np.uint8)
    x[50, 60] = 250
    r = ck.replay(x, _copies(s))
    return r, s * SHIFT * math.hypot(100, 200), DEC[r.data[..., 0]]


def test_copies_are_composited_in_linear_light():
    s = 0.5
    r, d, out = _one_lit_pixel_copied(s)
    assert out[50, 60] == pytest.approx(DEC[250] * (1 - s * 0.45), rel=0.01)
    c = 60 + d  # the right-shifted ghost, spread over the two columns around 60 + d
    assert out[50, int(c) : int(c) + 2].sum() == pytest.approx(DEC[250] * s * 0.2, rel=0.03)
    r0 = 50 + 0.5 * d
    assert out[int(r0) : int(r0) + 2, 60].sum() == pytest.approx(DEC[250] * s * 0.25, rel=0.03)


def test_lens_ghost_is_the_highlight_point_reflected_through_the_centre():
    x = _street_with_sun()
    r = ck.replay(x, _lens(0.5))
    added = DEC[r.data].mean(axis=2) - DEC[x].mean(axis=2)
    assert added.min() >= -1e-9  # ghosts only add light
    ys, xs = np.nonzero(added > 0.5 * added.max())
    # the glint's centre (25, 55) reflected through the frame centre (79.5, 159.5): (134, 264)
    assert abs(ys.mean() - 134) < 6 and abs(xs.mean() - 264) < 6
    # nothing lands where no ghost reaches: M == 0 and the pixels untouched there
    assert (r.mask == 0).mean() > 0.5
    assert np.array_equal(r.data[r.mask == 0], x[r.mask == 0])


def test_lens_ghost_magnification_and_mask_meaning():
    x = _street_with_sun()
    half = ck.replay(x, _lens(0.5, magnification=-0.5))
    ys, xs = np.nonzero(half.mask > 0.5 * half.mask.max())
    assert abs(ys.mean() - (79.5 + 0.5 * (79.5 - 25))) < 6 and abs(xs.mean() - (159.5 + 0.5 * (159.5 - 55))) < 6
    # the ghost's share of the signal rises with the sources' radiance, and never passes 1
    lo, hi = ck.replay(x, _lens(0.3)), ck.replay(x, _lens(0.8))
    assert np.all(hi.mask >= lo.mask - 1e-6) and hi.K > lo.K and hi.mask.max() <= 1.0


def test_variant_is_lens_only_where_the_frame_has_highlights():
    dull = np.full((90, 160, 3), 120, np.uint8)
    assert {ck.corrupt(dull, MODE, K=25.0, seed=s).params["variant"] for s in range(12)} == {"copies"}
    sunny = _street_with_sun()
    sunny[:60, :] = 255  # a bright, clipped sky
    variants = [ck.corrupt(sunny, MODE, K=25.0, seed=s).params["variant"] for s in range(12)]
    assert "lens" in variants and "copies" in variants


def test_same_seed_higher_K_keeps_the_variant_and_grows_the_damage():
    x = _street_with_sun()
    x[:60, :] = 255
    for seed in range(6):
        lo, hi = ck.corrupt(x, MODE, K=15.0, seed=seed), ck.corrupt(x, MODE, K=35.0, seed=seed)
        assert lo.params["variant"] == hi.params["variant"]
        assert abs(lo.K - 15.0) <= 0.05 and abs(hi.K - 35.0) <= 0.05
        if lo.params["variant"] == "lens":
            assert np.all(hi.mask >= lo.mask - 1e-6)


def test_sampled_copies_and_the_ceiling():
    x = camera_frame(2)
    r = ck.corrupt(x, MODE, K=25.0, seed=4)
    assert N_GHOSTS[0] <= len(r.params["ghosts"]) <= N_GHOSTS[1]
    assert abs(r.K - 25.0) <= 0.05
    with pytest.raises(ck.SeverityError, match="ghosting ceiling"):
        ck.corrupt(np.full((90, 160, 3), 120, np.uint8), MODE, K=99.0, seed=1)
    # the ceiling is the copies' total opacity at full strength (40-60 %)
    with pytest.raises(ck.SeverityError) as e:
        ck.corrupt(np.full((90, 160, 3), 120, np.uint8), MODE, K=70.0, seed=1)
    assert 40.0 <= e.value.feasible[1] <= 60.0


def test_bad_params_name_the_key():
    with pytest.raises(ValueError, match=r"params\['variant'\]"):
        ck.replay(camera_frame(0, 20, 20), dict(_copies(0.5), variant="mirror"))
    with pytest.raises(ValueError, match=r"params\['surfaces'\]\[0\]\['gain'\]"):
        p = _lens(0.5)
        p["surfaces"][0]["gain"] = 5.0
        ck.replay(camera_frame(0, 20, 20), p)


def test_sparse_highlight_weights_equal_the_dense_ones(monkeypatch):
    # a few clipped highlights (the sparse path, weights at the candidate pixels only) against the
    # same frame through the dense path: the same lattice of highlight energy, to the bit
    from corruptkit.camera import _blobs
    from corruptkit.camera import ghosting as G

    x = camera_frame(4, 96, 160)
    x[10:14, 20:30] = 255
    x[50:52, 100:140] = (250, 240, 230)
    x[70, 5] = (90, 255, 90)  # bright green, luminance below THRESHOLD: a candidate that adds 0
    lattice = G.Lattice.for_frame(96, 160)
    sparse = G.highlights(x, lattice).copy()
    assert sparse.max() > 0
    _blobs._FRAME_MEMO.__dict__.clear()
    monkeypatch.setattr(G, "SPARSE_SHARE", -1.0)
    dense = G.highlights(x, lattice)
    assert np.array_equal(sparse, dense)


def test_copies_are_sharp_whole_pixel_shifts():
    # one bright pixel: each copy lands whole on the pixel nearest p + d_i, with its opacity
    s = 0.7
    r, d, out = _one_lit_pixel_copied(s)
    assert out[50, 60 + round(d)] == pytest.approx(DEC[250] * s * 0.2, rel=0.02)
    assert out[50 + round(0.5 * d), 60] == pytest.approx(DEC[250] * s * 0.25, rel=0.02)
    lit = np.argwhere(r.data[..., 0] > 0)
    assert {tuple(p) for p in lit.tolist()} == {(50, 60), (50, 60 + round(d)), (50 + round(0.5 * d), 60)}


def test_copies_read_the_replicated_edge_outside_the_frame():
    # a copy shifted right by 2 px reads the left column where its source leaves the frame
    x = np.zeros((20, 30, 3), np.uint8)
    x[:, 0] = 200
    p = {"mode": MODE, "variant": "copies", "ghosts": [{"angle": 0.0, "magnitude": 1.0, "opacity": 0.3}], "surfaces": [], "strength": 1.0}
    r = ck.replay(x, p)
    shift = round(SHIFT * math.hypot(20, 30))
    assert shift == 2
    ghost = DEC[r.data[:, 1:, 0]]  # columns whose own scene is black: all their light is the copy's
    expected = np.where(np.arange(1, 30) <= shift, 0.3 * DEC[200], 0.0)
    assert np.allclose(ghost, expected[None, :], atol=2e-3)
    # a one-row frame shifted down by 2 px (more than the frame): the copy is the row itself
    row = camera_frame(3, 1, 30)
    r = ck.replay(row, dict(p, ghosts=[{"angle": math.pi / 2, "magnitude": 1.0, "opacity": 0.3}]))
    assert np.array_equal(r.data, row)


def test_lens_light_is_computed_once_per_frame_and_surfaces():
    from corruptkit.camera import ghosting as G

    x = _street_with_sun()
    lattice = G.Lattice.for_frame(*x.shape[:2])
    surfaces = _lens(0.5)["surfaces"]
    g1, scene = G.lens_inputs(x, lattice, surfaces)
    assert np.array_equal(g1, G.ghost_light(G.highlights(x, lattice), lattice, surfaces))
    assert G.lens_inputs(x, lattice, surfaces)[0] is g1  # the same frame and surfaces: remembered
    other = [dict(surfaces[0], gain=0.01)]
    assert not np.array_equal(G.lens_inputs(x, lattice, other)[0], g1)
    y = x.copy()
    y[50:60, 200:240] = 255  # another highlight: a new frame, new light
    g2 = G.lens_inputs(y, lattice, surfaces)[0]
    assert g2 is not g1 and not np.array_equal(g2, g1)
    assert np.array_equal(G.lens_inputs(x, lattice, surfaces)[0], g1)


def test_no_copies_is_the_identity():
    x = camera_frame(1, 40, 60)
    r = ck.replay(x, dict(_copies(0.5), ghosts=[]))
    assert r.K == 0.0 and np.array_equal(r.data, x)
