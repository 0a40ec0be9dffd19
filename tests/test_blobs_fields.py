"""The blob lattice's helpers (corruptkit.camera._blobs): boxes, bicubic matrices, squared radii."""

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from corruptkit.camera._blobs import Lattice, _cubic_matrix, unit_rho2, value_noise


def _field(seed: int, shape: tuple[int, int], density: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.0, 1.0, shape).astype(np.float32)
    f[rng.uniform(size=shape) > density] = 0.0
    return f


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), density=st.floats(0.0, 0.3), size=st.sampled_from([(160, 704), (37, 53), (375, 1242), (5, 7)]))
def test_supports_are_disjoint_and_hold_every_nonzero_pixel(seed, density, size):
    H, W = size
    lattice = Lattice.for_frame(H, W)
    field = _field(seed, lattice.shape, density)
    boxes = lattice.supports(field)
    covered = np.zeros((H, W), np.int32)
    for r0, r1, c0, c1 in boxes:
        covered[r0:r1, c0:c1] += 1
    assert covered.max(initial=0) <= 1  # disjoint
    mask = lattice.upsample(field)
    assert np.all(covered[mask > 0] == 1)  # every pixel with M > 0 lies in a box
    one = lattice.support(field)
    assert (one is None) == (not boxes)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), threshold=st.floats(0.3, 0.99), margin=st.integers(0, 5))
def test_above_holds_every_pixel_over_the_threshold_and_its_margin(seed, threshold, margin):
    H, W = 160, 704
    lattice = Lattice.for_frame(H, W)
    mask = lattice.upsample(_field(seed, lattice.shape, 0.2))
    box = lattice.above(_field(seed, lattice.shape, 0.2), threshold, margin)
    hot = np.argwhere(mask >= np.float32(threshold))
    if box is None:
        assert hot.size == 0
        return
    r0, r1, c0, c1 = box
    for y, x in hot:
        assert r0 <= max(0, y - margin) and min(H, y + margin + 1) <= r1
        assert c0 <= max(0, x - margin) and min(W, x + margin + 1) <= c1


@pytest.mark.parametrize("n_in,n_out", [(2, 22), (5, 94), (13, 33), (40, 22), (9, 9), (3, 1)])
def test_cubic_matrix_is_cv2_bicubic_resize(n_in, n_out):
    grid = np.random.default_rng(n_in * 100 + n_out).uniform(-1, 1, (n_in, 7)).astype(np.float32)
    ref = cv2.resize(grid, (7, n_out), interpolation=cv2.INTER_CUBIC)
    assert np.abs(_cubic_matrix(n_in, n_out) @ grid - ref).max() < 2e-5
    assert np.allclose(_cubic_matrix(n_in, n_out).sum(axis=1), 1.0, atol=1e-6)  # a partition of unity


def test_value_noise_is_the_same_pattern_at_every_resolution():
    # the lattice of a frame and a 4x finer sampling of it read one continuous field
    H, W = 160, 704
    coarse = value_noise((20, 88), H, W, 60.0, 7)
    fine = value_noise((80, 352), H, W, 60.0, 7)
    assert np.abs(cv2.resize(fine, (88, 20), interpolation=cv2.INTER_AREA) - coarse).max() < 0.05
    assert 0.2 < float(coarse.std()) < 0.8


def test_unit_rho2_is_the_elliptical_radius():
    H, W = 100, 200
    lattice = Lattice.for_frame(H, W)
    diag = math.hypot(H, W)
    blobs = [{"x": 0.3, "y": 0.6, "a": 0.2, "b": 0.1, "angle": 0.7}, {"x": 1.2, "y": -0.1, "a": 0.05, "b": 0.3, "angle": -2.0}]
    rho2 = unit_rho2(blobs, lattice, H, W)
    for i, b in enumerate(blobs):
        dx = lattice.xs[None, :].astype(np.float64) - b["x"] * W
        dy = lattice.ys[:, None].astype(np.float64) - b["y"] * H
        c, s = math.cos(b["angle"]), math.sin(b["angle"])
        u, v = c * dx + s * dy, -s * dx + c * dy  # along and across the major axis
        expected = (u / (b["a"] * diag)) ** 2 + (v / (b["b"] * diag)) ** 2
        assert np.allclose(rho2[i], expected, rtol=1e-4, atol=1e-5)
