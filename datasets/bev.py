"""Point cloud -> bird's-eye-view grid (SPEC section 3): the paper's encoder and a TransFuser one.

The grid
--------
256 x 256 cells at 8 px/m cover 32 m x 32 m in front of the sensor, forward is up:

- rows: ``row = 255 - floor(8 x)``. Row 255 holds 0 <= x < 0.125 m (nearest), row 0 holds
  31.875 <= x < 32 m. Points with x < 0 (behind the sensor) or x >= 32 m are outside the grid.
- columns: ``col = floor(128 - 8 y)`` (y points left, so left is towards column 0). The lateral span is
  centred on the sensor, -16 m < y <= 16 m; a point straight ahead (y = 0) falls in column 128, the
  column whose right edge is at y = -0.125 m; the sensor's own position is the bottom-edge point
  between columns 127 and 128.
- cell centres: x = (255.5 - row) / 8, y = (127.5 - col) / 8 (:func:`cell_centres`).
- normalised range ``r`` (SPEC section 3): the planar distance sqrt(x^2 + y^2) from the sensor
  divided by :data:`MAX_RANGE_M` = sqrt(32^2 + 16^2) = 35.78 m, the distance to the grid's far
  corners. Cell centres therefore have 0 < r < 1 (:func:`normalised_range`); :func:`point_range`
  gives the same quantity for points.

The paper's encoder (:func:`encode_bev`)
----------------------------------------
Channel 0 is the maximum height above the ground plane of the returns in a cell, in metres; channel 1
is their mean intensity in [0, 1]. Returns below the ground plane (negative height: ground noise,
kerb drops, a slightly wrong ground estimate) are clamped to height 0 but still count as returns, so
they occupy their cell and enter its mean intensity. Empty cells are 0 in both channels. The occupancy
grid (cell has >= 1 return) is returned alongside and is the authoritative one: a cell whose only
returns sit on or below the ground with intensity 0 is occupied yet all-zero, which
:func:`occupancy_of` (the SPEC's derivation for a bare BEV array) cannot see.

Speed: :func:`point_cells` computes the flat cell index of the in-grid points (the one binning the
encoders and every LiDAR kernel share, so a point-level corruption bins its cloud once and encodes
its result from those cells); ``np.maximum.at`` on the flat (1-D) height channel (numpy >= 2 runs
1-D ``ufunc.at`` through a fast indexed loop) gives the maxima and ``np.add.at`` the counts and
intensity sums. Every per-point temporary lives in a per-thread work buffer reused across calls:
fresh cloud-sized arrays cost ~1,000 page faults per encoding (more than the arithmetic). 1.5-2 ms
for a 120k-point KITTI scan on one core, see benchmarks/bench_scene.py.

Ground plane
------------
``ground_z`` is the z of the ground in the sensor frame (KITTI: -1.73, the HDL-64E is 1.73 m above
the road). When a source does not know it, :func:`estimate_ground_z` fits it with no randomness at
all: a trimmed least-squares plane through the low returns near the sensor. (open3d's
``segment_plane`` RANSAC draws from open3d's process-wide generator, and seeding that would be
global state, which corruptkit never touches.)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from corruptkit._kernels import scratch

__all__ = [
    "GRID_SIZE",
    "PX_PER_M",
    "EXTENT_M",
    "MAX_RANGE_M",
    "TRANSFUSER_SPLIT_M",
    "TRANSFUSER_MAX_COUNT",
    "point_cells",
    "cell_index",
    "cell_centres",
    "normalised_range",
    "point_range",
    "encode_bev",
    "point_occupancy",
    "encode_transfuser",
    "occupancy_of",
    "estimate_ground_z",
    "check_points",
]

#: Cells per side of the BEV grid.
GRID_SIZE = 256
#: Cells per metre.
PX_PER_M = 8.0
#: Side of the covered square in metres (32 m ahead, 16 m to each side).
EXTENT_M = GRID_SIZE / PX_PER_M
#: Largest planar distance from the sensor inside the grid (its far corners), metres.
MAX_RANGE_M = float(np.hypot(EXTENT_M, EXTENT_M / 2))
#: TransFuser encoder: returns up to this height above ground go to the "below" channel.
TRANSFUSER_SPLIT_M = 0.2
#: TransFuser encoder: per-cell counts saturate here.
TRANSFUSER_MAX_COUNT = 5

_N_CELLS = GRID_SIZE * GRID_SIZE
_HALF = GRID_SIZE // 2
def check_points(points: Any, name: str = "points") -> np.ndarray:
    """Validate a point cloud and return it as C-contiguous float32 (N, 4+).

    Args:
        points: (N, 4+) float32 or float64 x, y, z, intensity in the sensor frame, finite, N >= 0.
        name: the argument name used in error messages.

    Raises:
        TypeError: not a numpy array of floats.
        ValueError: wrong rank or fewer than 4 columns, NaN/Inf values, intensity outside [0, 1].
    """
    if not isinstance(points, np.ndarray):
        raise TypeError(f"{name} must be a float32 numpy array (N, 4+); got {type(points).__name__}")
    if points.dtype not in (np.float32, np.float64):
        raise TypeError(f"{name} must be float32 (N, 4+) x, y, z, intensity; got {points.dtype} {points.shape}")
    if points.ndim != 2 or points.shape[1] < 4:
        raise ValueError(f"{name} must be (N, 4+) x, y, z, intensity; got {points.dtype} {points.shape}")
    pts = np.ascontiguousarray(points, dtype=np.float32)
    if pts.shape[0] == 0:
        return pts
    if not np.isfinite(pts[:, :4]).all():
        raise ValueError(f"{name} contains NaN or Inf in x, y, z or intensity; expected finite values")
    lo, hi = float(pts[:, 3].min()), float(pts[:, 3].max())
    if lo < 0.0 or hi > 1.0:
        raise ValueError(
            f"{name} intensity (column 3) must lie in [0, 1]; got {lo:g}..{hi:g} "
            "(normalise per source, e.g. divide nuScenes' 0-255 by 255)"
        )
    return pts


_GRID_BITS = np.uint32(np.float32(GRID_SIZE).view(np.uint32))


def point_cells(x: np.ndarray, y: np.ndarray, *, slot: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where points fall on the grid: the one binning :func:`encode_bev`, :func:`cell_index` and
    every LiDAR kernel share (row = 255 - floor(8 x), col = floor(128 - 8 y), exact in float32).

    Args:
        x, y: (N,) float32 forward and left coordinates (column views of a cloud, any stride; the
            contiguous columns of a transposed cloud are read ~4x faster).
        slot: when given, ``flat`` is written into this per-thread work array (valid until the next
            call with the same slot) instead of a fresh one.

    Returns:
        inside: bool (N,), the point lies in the grid (fresh).
        ins: intp (m,), the indices of the in-grid points, ascending (fresh).
        flat: intp (m,), their flat cells row * 256 + col.
    """
    n = x.shape[0]
    v = np.multiply(x, np.float32(PX_PER_M), out=scratch("bev.v", (n,), np.float32))  # 8 x; rows count down from 255
    v += np.float32(0.0)  # -0.0 -> +0.0 (every other value unchanged), for the bit test below
    u = np.multiply(y, np.float32(-PX_PER_M), out=scratch("bev.u", (n,), np.float32))
    u += np.float32(_HALF)  # 128 - 8 y, never -0.0
    # 0 <= v, u < 256 in one test: a finite float32 lies in [+0, 256) iff its bit pattern, read as
    # unsigned, is below 256.0's (negative values and NaN have larger patterns)
    top = np.maximum(v.view(np.uint32), u.view(np.uint32), out=scratch("bev.top", (n,), np.uint32))
    inside = np.less(top, _GRID_BITS)
    ins = np.flatnonzero(inside)
    # The flat cell of every point in float32, gathered once for the in-grid ones: there both are
    # non-negative, truncation is floor, and (255 - v) * 256 + u is exact (integers below 2^24).
    # v is clipped first so that far-away points cannot overflow the product.
    np.clip(v, np.float32(-1.0), np.float32(GRID_SIZE), out=v)
    np.trunc(v, out=v)
    np.trunc(u, out=u)
    v *= np.float32(-GRID_SIZE)
    v += u
    m = ins.size
    # (mode="clip": np.take with out= is buffered, hence slow, in the default mode="raise")
    cell = np.take(v, ins, out=scratch("bev.cell", (m,), np.float32), mode="clip")
    cell += np.float32((GRID_SIZE - 1) * GRID_SIZE)
    # float32 -> int32 is one vector instruction, float32 -> int64 is not: two casts beat one
    narrow = scratch("bev.cell32", (m,), np.int32)
    np.copyto(narrow, cell, casting="unsafe")
    flat = np.empty(m, np.intp) if slot is None else scratch(slot, (m,), np.intp)
    np.copyto(flat, narrow)
    return inside, ins, flat


def _flat_cells(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat cell index (row * 256 + col, int32) of the points inside the grid, and their positions."""
    _, ins, flat = point_cells(pts[:, 0], pts[:, 1], slot="bev.flat")
    return flat.astype(np.int32), ins


def _work_cells(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_flat_cells` with the index as intp in a work array (valid until the next call on
    this thread; what ``ufunc.at`` and ``bincount`` take without a conversion). ``keep`` is fresh."""
    _, ins, flat = point_cells(pts[:, 0], pts[:, 1], slot="bev.flat")
    return flat, ins


def point_occupancy(points: np.ndarray) -> np.ndarray:
    """bool (256, 256): cells holding at least one of the points, i.e. :func:`encode_bev`'s
    occupancy without encoding heights and intensities.

    Args:
        points: (N, 2+) float32 x, y (further columns ignored), sensor frame.
    """
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"points must be (N, 2+) with x, y in the first columns; got {pts.dtype} {pts.shape}")
    occ = np.zeros(_N_CELLS, bool)
    occ[_work_cells(pts)[0]] = True
    return occ.reshape(GRID_SIZE, GRID_SIZE)


def cell_index(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The BEV cell of every point.

    Args:
        points: (N, 2+) float x, y (further columns ignored), sensor frame.

    Returns:
        rows (N,) int64, cols (N,) int64, valid (N,) bool. ``rows``/``cols`` are -1 where the point
        is outside the grid (``valid`` False).
    """
    pts = np.asarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"points must be (N, 2+) with x, y in the first columns; got {pts.dtype} {pts.shape}")
    flat, keep = _flat_cells(pts)
    rows = np.full(pts.shape[0], -1, np.int64)
    cols = np.full(pts.shape[0], -1, np.int64)
    rows[keep], cols[keep] = np.divmod(flat, GRID_SIZE)
    valid = np.zeros(pts.shape[0], bool)
    valid[keep] = True
    return rows, cols, valid


def cell_centres() -> tuple[np.ndarray, np.ndarray]:
    """(x, y) in metres of every cell centre, float64 (256, 256) each (x forward, y left)."""
    idx = np.arange(GRID_SIZE, dtype=np.float64)
    x = (GRID_SIZE - 0.5 - idx) / PX_PER_M  # by row
    y = (_HALF - 0.5 - idx) / PX_PER_M  # by column
    return np.repeat(x[:, None], GRID_SIZE, 1), np.repeat(y[None, :], GRID_SIZE, 0)


def normalised_range() -> np.ndarray:
    """float32 (256, 256): planar distance of each cell centre from the sensor / :data:`MAX_RANGE_M`."""
    x, y = cell_centres()
    return (np.hypot(x, y) / MAX_RANGE_M).astype(np.float32)


def point_range(points: np.ndarray) -> np.ndarray:
    """float32 (N,): normalised planar range sqrt(x^2 + y^2) / :data:`MAX_RANGE_M` of each point
    (exceeds 1 for points beyond the grid's corners)."""
    pts = np.asarray(points)
    return (np.hypot(pts[:, 0], pts[:, 1]) / np.float32(MAX_RANGE_M)).astype(np.float32)


def _ground(pts: np.ndarray, ground_z: float | None) -> float:
    """The ground plane z: ``ground_z`` checked finite, or estimated from ``pts`` when None."""
    g = estimate_ground_z(pts) if ground_z is None else float(ground_z)
    if not np.isfinite(g):
        raise ValueError(f"ground_z must be a finite number (z of the ground in the sensor frame); got {ground_z!r}")
    return g


def _heights(pts: np.ndarray, sel: np.ndarray, ground_z: float | None) -> np.ndarray:
    """float32 heights above the ground of the rows ``sel`` (a subset of ``pts``)."""
    return sel[:, 2] - np.float32(_ground(pts, ground_z))


def encode_bev(
    points: np.ndarray, *, ground_z: float | None = None, checked: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's BEV: max height above ground and mean intensity per cell, plus occupancy.

    Args:
        points: (N, 4+) float32 x, y, z, intensity in [0, 1], sensor frame (x forward, y left, z up).
        ground_z: z of the ground plane in the sensor frame (KITTI: -1.73). None estimates it with
            :func:`estimate_ground_z`.
        checked: True when ``points`` already is what :func:`check_points` returns (C-contiguous
            float32, finite, intensity in [0, 1]): skips that validation pass (~0.3 ms at 120k
            points). The corruption kernels use it on clouds they built from checked ones.

    Returns:
        bev: float32 (2, 256, 256); channel 0 max height above ground in metres (>= 0; returns below
            the ground count with height 0), channel 1 mean intensity in [0, 1]; empty cells 0.
        occupancy: bool (256, 256), True where the cell holds at least one return.

    Raises:
        TypeError, ValueError: see :func:`check_points`; a non-finite ``ground_z``.
    """
    pts = points if checked else check_points(points)
    bev = np.zeros((2, _N_CELLS), np.float32)
    if pts.shape[0] == 0:
        return bev.reshape(2, GRID_SIZE, GRID_SIZE), np.zeros((GRID_SIZE, GRID_SIZE), bool)
    flat, keep = _work_cells(pts)
    m = keep.size
    g = _ground(pts, ground_z)
    # one gather of the in-grid rows (whole rows: faster than two strided column gathers)
    rows = scratch("bev.rows", (m * pts.shape[1],), np.float32).reshape(m, pts.shape[1])
    sel = np.take(pts, keep, axis=0, out=rows, mode="clip")
    h = np.subtract(sel[:, 2], np.float32(g), out=scratch("bev.h", (m,), np.float32))
    np.maximum(h, np.float32(0.0), out=h)
    # bincount sums its weights in float64; converting them here (exactly) spares it a fresh copy
    weights = scratch("bev.weights", (m,), np.float64)
    np.copyto(weights, sel[:, 3])
    top, mean = bev[0], bev[1]
    # numpy >= 2 runs ufunc.at on a 1-D target with 1-D indices through a fast indexed loop.
    np.maximum.at(top, flat, h)
    # np.add.at accumulates in input order like np.bincount (same float64 sums, bit for bit) but
    # into reused arrays: three fresh grid-sized arrays a call were enough to make the allocator
    # hand memory back to the OS and fault it in again on the next call.
    counts = scratch("bev.counts", (_N_CELLS,), np.int64)
    counts[:] = 0
    np.add.at(counts, flat, 1)
    sums = scratch("bev.sums", (_N_CELLS,), np.float64)
    sums[:] = 0.0
    np.add.at(sums, flat, weights)
    occupied = counts > 0
    np.divide(sums, np.maximum(counts, 1, out=counts), out=mean, casting="unsafe")
    return bev.reshape(2, GRID_SIZE, GRID_SIZE), occupied.reshape(GRID_SIZE, GRID_SIZE)


def encode_transfuser(points: np.ndarray, *, ground_z: float | None = None) -> np.ndarray:
    """TransFuser-compatible BEV: per-cell return counts below / above 0.2 m over the ground.

    Args:
        points: (N, 4+) float32 sensor-frame points (intensity unused but validated).
        ground_z: as in :func:`encode_bev`.

    Returns:
        float32 (2, 256, 256): channel 0 = min(count of returns with height <= 0.2 m, 5) / 5
        (returns below the ground included), channel 1 = the same for height > 0.2 m.
    """
    pts = check_points(points)
    out = np.zeros((2, _N_CELLS), np.float32)
    if pts.shape[0]:
        flat, keep = _flat_cells(pts)
        above = _heights(pts, np.take(pts, keep, axis=0), ground_z) > np.float32(TRANSFUSER_SPLIT_M)
        counts = np.bincount(flat + above * _N_CELLS, minlength=2 * _N_CELLS).reshape(2, _N_CELLS)
        out[:] = np.minimum(counts, TRANSFUSER_MAX_COUNT) / np.float32(TRANSFUSER_MAX_COUNT)
    return out.reshape(2, GRID_SIZE, GRID_SIZE)


def occupancy_of(bev: np.ndarray) -> np.ndarray:
    """bool (256, 256): cells where any channel of a bare (C, 256, 256) BEV is non-zero (SPEC 3)."""
    arr = np.asarray(bev)
    if arr.ndim != 3 or arr.shape[1:] != (GRID_SIZE, GRID_SIZE):
        raise ValueError(f"bev must be (C, {GRID_SIZE}, {GRID_SIZE}); got {arr.dtype} {arr.shape}")
    return (arr != 0).any(axis=0)


def estimate_ground_z(points: np.ndarray, *, radius_m: float = 30.0) -> float:
    """Estimate the ground plane's z below the sensor, deterministically (no RNG).

    Method: take the returns within ``radius_m`` (planar) of the sensor and outside 2.5 m (the ego
    car's own body and the ring gaps), keep the lowest 30 % by z, fit z = a x + b y + c by least
    squares, then three times keep the returns within 0.15 m of the plane (from the full set) and
    refit. The result is the plane's height at the sensor, c. The 30 % quantile is numpy's linear
    one from a two-element partition, and each fit solves the 3 x 3 normal equations (float64, the
    same plane as an SVD least squares to ~1e-15 m; ~0.1 ms for the 2k returns
    :func:`corruptkit.lidar._points.ground_of` fits, a third of np.quantile and np.linalg.lstsq).

    Args:
        points: (N, 3+) float x, y, z in the sensor frame.
        radius_m: planar radius of the region used for the fit.

    Returns:
        z of the ground plane under the sensor, metres (negative for a roof-mounted sensor).

    Raises:
        ValueError: fewer than 50 returns in the fitting region.
    """
    pts = np.asarray(points, dtype=np.float64)
    r = np.hypot(pts[:, 0], pts[:, 1])
    near = pts[(r > 2.5) & (r < radius_m), :3]
    if near.shape[0] < 50:
        raise ValueError(
            f"cannot estimate the ground plane: only {near.shape[0]} returns within 2.5-{radius_m:g} m "
            "of the sensor (need 50); pass ground_z explicitly"
        )
    z = near[:, 2]
    sel = z <= _quantile_linear(z, 0.3)
    # rows x, y, 1, z: a selection's normal equations are the 4 x 4 product of these with
    # themselves, weighted by the selection (no gather of the selected rows)
    rows = np.column_stack([near[:, :2], np.ones(near.shape[0]), z])
    design = rows[:, :3]
    coef: np.ndarray = np.zeros(3)
    for _ in range(4):
        if np.count_nonzero(sel) < 3:
            break
        gram = (rows.T * sel) @ rows
        coef = _plane_fit(gram, design, z, sel)
        sel = np.abs(design @ coef - z) < 0.15
    return float(coef[2])


def _quantile_linear(v: np.ndarray, q: float) -> float:
    """``np.quantile(v, q)`` (its default linear method, the same lerp) of a float64 (n,) array from
    a partition around the two order statistics it interpolates (np.quantile's own bookkeeping
    costs several times the partition on a few thousand values)."""
    n = v.shape[0]
    pos = q * (n - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, n - 1)
    part = np.partition(v, [lo, hi])
    a, b, t = part[lo], part[hi], pos - lo
    diff = b - a
    return float(b - diff * (1.0 - t) if t >= 0.5 else a + diff * t)


def _plane_fit(gram: np.ndarray, design: np.ndarray, z: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """Least-squares plane ``z ~= a x + b y + c`` of the selected returns from their normal
    equations, given ``gram`` = R^T R (float64 (4, 4)) for the selected rows R = (x, y, 1, z), solved
    by Cramer's rule in Python floats (np.linalg.solve's call costs ~5x the arithmetic here); a
    (nearly) rank-deficient selection (returns on one line) falls back to np.linalg.lstsq's
    minimum-norm fit of ``design[sel]`` (rows x, y, 1) to ``z[sel]``."""
    (a, b, c, p), (_, e, f, q), (_, _, i, t) = gram.tolist()[:3]
    d, g, h = b, c, f  # symmetric
    ei_fh, di_fg, dh_eg = e * i - f * h, d * i - f * g, d * h - e * g
    det = a * ei_fh - b * di_fg + c * dh_eg
    if not abs(det) > 1e-12 * abs(a * e * i):  # also NaN
        coef, *_ = np.linalg.lstsq(design[sel], z[sel], rcond=None)
        return np.asarray(coef)
    x = (p * ei_fh - b * (q * i - f * t) + c * (q * h - e * t)) / det
    y = (a * (q * i - f * t) - p * di_fg + c * (d * t - q * g)) / det
    w = (a * (e * t - q * h) - b * (d * t - q * g) + p * dh_eg) / det
    return np.array([x, y, w])
