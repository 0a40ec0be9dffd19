"""Shared plumbing of the point-level LiDAR modes: ground plane, per-point uniforms, the result.

A point-level mode drops some of the cloud's points, appends false returns, and reports

- ``data``: the corrupted cloud, float32 (N', C) with the input's column count: kept input points
  first (in input order), then the false returns (extra columns 0);
- ``mask``: the BEV-grid damage mask, float32 (256, 256), with the same meaning as the mode's
  BEV-level mask, so K is comparable between the two forms;
- ``extras``: ``bev`` / ``occupancy`` (the corrupted cloud encoded with
  :func:`corruptkit.datasets.bev.encode_bev` at the recorded ``ground_z``), ``point_damage``
  (float32 (N',): the fault's damage at each output point, 1 for a false return) and ``kept``
  (bool (N,): which input points survive).

Losing returns honestly in both forms. A fault that loses returns (jamming, fog) acts on each pulse,
so in the point form each return j is lost with its own probability p_j, and a cell is emptied only
when all its returns are. The BEV form, which holds one reading per cell, emulates that per-point
process: a cell at range r is emptied with probability p^n(r), n(r) the number of returns an
occupied cell holds there, averaged over the scan-line statistics of that count
(:func:`expected_returns`, :func:`lose_cells`). Both forms decide a cell's fate from the same
per-cell uniform (``u_c < P_c``), so on the same params they lose nearly the same cells
(:func:`keep_points`, :func:`lose_cells`).

One binning per call. A mode bins its cloud once (:func:`cells_of`, the encoder's own
:func:`corruptkit.datasets.bev.point_cells`, read from the cloud's contiguous :func:`columns`);
:func:`survivors` (or :func:`survivors_of` for a mode that decides per cell) hands the kept
in-grid returns' cells and per-cell counts on, and :func:`finish` encodes the output from them and
the false returns' known cells: the BEV ``encode_bev(data)`` would give, bit for bit, without
binning the output again. A mode that decides per cell (every in-grid return of a cell kept or all
dropped) needs no survivors: :func:`finish` (``emptied``) encodes all in-grid returns and clears
the dropped cells.
"""

from __future__ import annotations

import functools
import math
import threading
import weakref
from collections.abc import Callable
from typing import Any, NamedTuple

import cv2
import numpy as np

from corruptkit._kernels import scratch
from corruptkit.datasets.bev import GRID_SIZE, MAX_RANGE_M, PX_PER_M, check_points, estimate_ground_z, point_cells
from corruptkit.lidar._grid import grid
from corruptkit.lidar._returns import Appearance, false_points
from corruptkit.rng import make_rng

__all__ = [
    "ground_of",
    "uniform16",
    "finish",
    "checked_points",
    "Cells",
    "cells_of",
    "columns",
    "cell_rows",
    "encode_cells",
    "expected_returns",
    "estimate_returns_10m",
    "returns_10m_of_columns",
    "keep_points",
    "Survivors",
    "survivors",
    "survivors_of",
    "lose_cells",
    "beam_heights",
    "RETURNS_10M",
    "OUTSIDE",
    "Handoff",
]

_N_CELLS = GRID_SIZE * GRID_SIZE
#: The flat "cell" of a point outside the grid in :func:`cell_rows` (a spare bin one past the grid).
OUTSIDE = _N_CELLS
#: Returns an occupied cell holds at 10 m for a 64-beam spinning LiDAR (HDL-64E, 0.09 deg azimuth
#: steps at 10 Hz): a 0.125 m cell at 10 m spans 8 azimuth steps, and a ring crosses an occupied
#: cell over about half its side on average. The BEV form's default when no cloud is known.
RETURNS_10M = 4.0
#: Bounds of the per-cell return density at 10 m (params['returns_10m']).
RETURNS_10M_RANGE = (0.5, 64.0)

#: Points used to fit the ground plane (a strided subset: a plane is pinned by 2k returns; on the
#: KITTI scan the fit moves by 0.5 mm against the full cloud).
_GROUND_SAMPLE = 2048
_ONE_BITS = int(np.float32(1.0).view(np.uint32))
_X6_BITS = np.uint32(np.float32(6.0).view(np.uint32))
_X14_BITS = np.uint32(np.float32(14.0).view(np.uint32))


def checked_points(points: np.ndarray, cols: np.ndarray | None = None) -> np.ndarray:
    """The cloud, checked for what the encoder needs beyond :func:`corruptkit.inputs.check_lidar`
    (which ``corrupt`` and ``replay`` have already run): intensity in [0, 1]. ``cols``: its
    :func:`columns`, where the mode has them.

    Raises:
        ValueError: intensity (column 3) outside [0, 1], e.g. nuScenes' raw 0-255.
    """
    # One pass instead of min and max: a finite float32 lies in [+0, 1] iff its bit pattern is at
    # most 1.0's (negative values have the sign bit set); -0.0 takes the slow path, which accepts it.
    if int((points[:, 3] if cols is None else cols[3]).view(np.uint32).max()) > _ONE_BITS:
        check_points(points, name="lidar")  # raises its one-line message with the fix
    return points


def ground_of(points: np.ndarray, known: float | None = None) -> float:
    """z of the ground plane in the sensor frame: ``known`` where the source knows it (KITTI -1.73,
    nuScenes -1.84; ``ck.corrupt(..., ground_z=...)``), else fitted deterministically on a strided
    subset.

    Clouds too sparse for the plane fit (fewer than 50 returns 2.5-30 m from the sensor) take the
    lowest return as the ground. The value is stored in params, so replay never refits.

    Raises:
        ValueError: ``known`` is not a finite number.
    """
    if known is not None:
        g = float(known)
        if not np.isfinite(np.float32(g)):
            raise ValueError(f"ground_z must be a finite number (z of the ground in the sensor frame, e.g. -1.73); got {known!r}")
        return g
    stride = max(1, points.shape[0] // _GROUND_SAMPLE)
    try:
        return float(estimate_ground_z(points[::stride]))
    except ValueError:
        return float(points[:, 2].min())


def uniform16(n: int, seed: Any) -> np.ndarray:
    """n uniform uint16 values from ``seed`` (raw PCG64 output: ~5x faster than ``rng.random``)."""
    raw = make_rng(seed).bit_generator.random_raw((n + 3) // 4)
    return raw.view(np.uint16)[:n]


class Cells(NamedTuple):
    """Where a cloud's points fall on the grid (:func:`cells_of`).

    Attributes:
        inside: bool (N,), the point lies in the grid.
        ins: intp (m,), the rows of the in-grid points, ascending.
        flat: intp (m,), their flat cells (row * 256 + col).
    """

    inside: np.ndarray
    ins: np.ndarray
    flat: np.ndarray

    def rows(self) -> np.ndarray:
        """The flat cell of every point, intp (N,), :data:`OUTSIDE` outside the grid."""
        rows = np.full(self.inside.shape[0], OUTSIDE, np.intp)
        rows[self.ins] = self.flat
        return rows


def columns(points: np.ndarray) -> np.ndarray:
    """The cloud's columns, contiguous: float32 (C, N) (``cols[0]`` is x ...), one blocked transpose
    (cv2.transpose). Each ufunc pass over a strided column of an (N, C) cloud reads the whole cloud
    and runs unvectorised; a mode that reads several columns reads them from here instead."""
    return cv2.transpose(points)


def cells_of(points: np.ndarray, cols: np.ndarray | None = None) -> Cells:
    """The BEV cells of a cloud's points (:class:`Cells`), binned by the encoder's own function
    (:func:`corruptkit.datasets.bev.point_cells`), computed once per call so a mode can both decide
    per cell and encode its result (:func:`finish`) without binning the cloud twice. ``cols``: the
    cloud's :func:`columns` where the mode has them (the same values, read contiguously)."""
    x, y = (points[:, 0], points[:, 1]) if cols is None else (cols[0], cols[1])
    return Cells(*point_cells(x, y))


def cell_rows(points: np.ndarray) -> np.ndarray:
    """Flat BEV cell of every point, intp (N,); :data:`OUTSIDE` (65536, a spare bin one past the
    grid) for points outside it (``cells_of(points).rows()``)."""
    return cells_of(points).rows()


def _encode(
    flat: np.ndarray,
    h: np.ndarray,
    i: np.ndarray,
    counts: np.ndarray | None = None,
    extra: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    emptied: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The BEV of in-grid returns given as flat cells, heights above ground (float32, clamped here
    to >= 0, in place) and intensities (float32), in the encoder's order: max height, mean
    intensity from float64 sums in input order (bit-identical to :func:`corruptkit.datasets.bev.encode_bev`).

    ``counts``: ``bincount(flat)`` where the caller has it. ``extra``: further returns (flat, h, i)
    that follow these in the cloud (false returns, few): accumulated after them, as the encoder
    would, without concatenating the arrays. ``emptied``: bool (65536,), cells whose returns are
    all dropped: they are cleared before ``extra`` is added (the returns of every other cell are
    all kept, so their sums are those of the kept returns alone, bit for bit).
    """
    bev = np.zeros((2, _N_CELLS), np.float32)
    np.maximum(h, np.float32(0.0), out=h)
    np.maximum.at(bev[0], flat, h)
    w = scratch("points.w", (i.size,), np.float64)
    np.copyto(w, i)
    if counts is None:
        counts = np.bincount(flat, minlength=_N_CELLS)
    # (bincount of no points is int64 whatever the weights; np.add.at into a reused array, the
    # same sums, measured 1-2 % slower here)
    sums = np.bincount(flat, weights=w, minlength=_N_CELLS) if flat.size else np.zeros(_N_CELLS)
    # the divisor in float64 (counts are exact there): one unbuffered float64 divide and one cast
    # to float32, the same values as dividing by the int64 counts straight into float32 (which
    # runs through a buffered, mixed-type loop at ~3x the cost); ``counts`` may be the caller's
    total = scratch("points.total", (_N_CELLS,), np.float64)
    np.copyto(total, counts)
    if emptied is not None:
        # max(0, h), the sums of intensities and the counts are finite and >= +0: times 1 they keep
        # their bits, times 0 they are +0 (plain multiplies: a masked copyto is ~10x slower)
        kept32 = np.logical_not(emptied, out=scratch("points.kept32", (_N_CELLS,), np.float32), casting="unsafe")
        kept64 = scratch("points.kept64", (_N_CELLS,), np.float64)
        np.copyto(kept64, kept32)
        bev[0] *= kept32
        sums *= kept64
        total *= kept64
    if extra is not None and extra[0].size:
        e_flat, e_h, e_i = extra
        np.maximum.at(bev[0], e_flat, np.maximum(e_h, np.float32(0.0)))
        np.add.at(total, e_flat, 1.0)
        np.add.at(sums, e_flat, e_i.astype(np.float64))  # sequential float64 adds, as bincount's
    occupied = total > 0.0
    np.maximum(total, 1.0, out=total)
    np.divide(sums, total, out=sums)
    np.copyto(bev[1], sums, casting="unsafe")
    return bev.reshape(2, GRID_SIZE, GRID_SIZE), occupied.reshape(GRID_SIZE, GRID_SIZE)


def encode_cells(points: np.ndarray, cells: Cells, ground_z: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`corruptkit.datasets.bev.encode_bev` of a checked cloud whose :class:`Cells` are known:
    bit-identical output without binning the cloud again."""
    m = cells.ins.size
    h = np.take(points[:, 2], cells.ins, out=scratch("points.h", (m,), np.float32), mode="clip")
    h -= np.float32(ground_z)
    return _encode(cells.flat, h, np.take(points[:, 3], cells.ins, out=scratch("points.i", (m,), np.float32), mode="clip"))


def expected_returns(r: np.ndarray, returns_10m: float) -> np.ndarray:
    """n(r): returns an occupied cell holds at normalised range ``r``, float32 of ``r``'s shape.

    A spinning LiDAR's azimuth steps are a fixed angle, so the returns a surface leaves in one cell
    fall as 1 / range: ``n = max(1, returns_10m * 10 m / R)`` (an occupied cell holds at least one).
    """
    dist = np.maximum(np.asarray(r, np.float32) * np.float32(MAX_RANGE_M), np.float32(1e-3))
    return np.maximum(np.float32(10.0 * returns_10m) / dist, np.float32(1.0))


def estimate_returns_10m(points: np.ndarray) -> float:
    """The cloud's returns per occupied cell scaled to 10 m (what :func:`expected_returns` takes):
    mean of ``count * R / 10 m`` over the occupied cells of the box 6-14 m ahead, |y| < 6 m, from the
    returns in that box only. :data:`RETURNS_10M` where the box is empty."""
    points = np.ascontiguousarray(points, np.float32)  # the bit test reads float32 patterns
    n = points.shape[0]
    if n == 0:
        return RETURNS_10M
    # x as one contiguous copy (each pass over a strided column reads the whole cloud)
    idx = _ahead_6_14(cv2.extractChannel(points.reshape(n, 1, points.shape[1]), 0).reshape(n), overwrite=True)
    if idx is None:
        return RETURNS_10M
    sub = np.take(points, idx, axis=0, mode="clip")  # a row gather (a strided y would be copied whole first)
    return _box_estimate(sub[:, 0], sub[:, 1])


def returns_10m_of_columns(cols: np.ndarray) -> float:
    """:func:`estimate_returns_10m` of a cloud given as its contiguous columns, float32 (C, N)
    (``cols[0]`` x, ``cols[1]`` y): the same value bit for bit, for a mode that has them already."""
    if cols.shape[1] == 0:
        return RETURNS_10M
    idx = _ahead_6_14(cols[0])
    if idx is None:
        return RETURNS_10M
    return _box_estimate(np.take(cols[0], idx, mode="clip"), np.take(cols[1], idx, mode="clip"))


def _ahead_6_14(x: np.ndarray, overwrite: bool = False) -> np.ndarray | None:
    """Positions of the returns with 6 < x < 14 in a contiguous float32 (N,) x, or None if none.

    One unsigned test of x's bit pattern (positive floats order as their patterns; negative ones,
    sign bit set, read as huge): the pattern minus 6.0's next one is below the span up to 14.0's
    previous one. cv2.findNonZero lists them (the box holds a small share of the cloud, which it
    skips 16 bytes at a time). ``overwrite``: ``x`` is the caller's own copy, tested in place (a
    cloud-sized array fewer through the cache: ~5 % of the estimate on 120k points)."""
    n = x.shape[0]
    x_bits = np.subtract(x.view(np.uint32), _X6_BITS + np.uint32(1), out=x.view(np.uint32) if overwrite else scratch("points.x_bits", (n,), np.uint32))
    box = np.less(x_bits, _X14_BITS - _X6_BITS - np.uint32(1), out=scratch("points.box", (n,), np.bool_))
    cand = cv2.findNonZero(box.view(np.uint8).reshape(1, n))
    return None if cand is None else np.asarray(cand).reshape(-1, 2)[:, 0]  # (column, row) pairs of a 1 x n image


def _box_estimate(x: np.ndarray, y: np.ndarray) -> float:
    """:func:`estimate_returns_10m` from the x and y, float32 (M,), of the returns with 6 < x < 14."""
    near = np.flatnonzero(np.abs(y) < np.float32(6.0))
    if near.size == 0:
        return RETURNS_10M
    # 6 < x < 14 puts every return in rows 144-207 (row = 255 - floor(8 x), 8 x exact) and
    # |y| < 6 in columns 80-175: count over those 64 rows only, binned as point_cells bins (the
    # same float32 products and sums, positive here, so truncation is the floor)
    # (indexing, not np.take: it reads a strided x or y in place, np.take copies it whole first)
    v = np.trunc(x[near] * np.float32(PX_PER_M))
    u = y[near] * np.float32(-PX_PER_M)
    u += np.float32(GRID_SIZE // 2)
    np.trunc(u, out=u)
    rel = (111 - v.astype(np.intp)) * GRID_SIZE  # row - 144
    rel += u.astype(np.intp)
    first = (GRID_SIZE - 1 - 111) * GRID_SIZE
    counts = np.bincount(rel, minlength=64 * GRID_SIZE)
    occ = np.flatnonzero(counts != 0)  # (on a bool array: ~3x faster than on the int64 counts)
    counts = counts[occ]
    occ += first
    per_cell = counts * grid().r_flat[occ].astype(np.float64) * (MAX_RANGE_M / 10.0)
    est = float(per_cell.sum()) / per_cell.size  # np.mean's own sum and division, without its wrapper
    return float(min(max(est, RETURNS_10M_RANGE[0]), RETURNS_10M_RANGE[1]))


class Survivors(NamedTuple):
    """The returns a loss process keeps (:func:`survivors`), with what encoding them needs.

    Attributes:
        keep: bool (N,), the input returns that survive.
        kept_in: intp (k,), positions in ``cells.ins`` of the surviving in-grid returns, each cell's
            in input order (ascending, but for returns a rescue appended, each alone in its cell).
        flat: intp (k,), their flat cells.
        counts: int64 (65536,), surviving in-grid returns per cell (``bincount(flat)``).
    """

    keep: np.ndarray
    kept_in: np.ndarray
    flat: np.ndarray
    counts: np.ndarray


def survivors_of(keep: np.ndarray, cells: Cells, kept_in_grid: np.ndarray | None = None) -> Survivors:
    """:class:`Survivors` of a known ``keep`` (bool (N,)); ``kept_in_grid``: ``keep[cells.ins]``
    where the mode has it (a mode that decides per cell)."""
    kin = np.take(keep, cells.ins, out=scratch("points.kin", (cells.ins.size,), np.bool_), mode="clip") if kept_in_grid is None else kept_in_grid
    kept_in = np.flatnonzero(kin)
    flat = np.take(cells.flat, kept_in, mode="clip")
    return Survivors(keep, kept_in, flat, np.bincount(flat, minlength=_N_CELLS))


def survivors(p: np.ndarray | float, cells: Cells, cell_seed: Any, point_seed: Any) -> Survivors:
    """Which returns survive when each return j is lost with probability ``p[j]`` (:class:`Survivors`).

    Per cell c, the probability that all its returns are lost is ``P_c = prod_j p_j``; the cell is
    emptied when its uniform ``u_c`` (16-bit, stream ``cell_seed``, one per grid cell: the same
    uniforms the BEV form's :func:`lose_cells` reads) falls below ``P_c``. Otherwise each of its
    returns is lost independently with the conditional probability ``(p_j - P_c) / (1 - P_c)``
    (stream ``point_seed``); should all be lost by chance, the one with the smallest ``p_j`` (the
    strongest echo; the first in input order among equals) is kept, so the cell's fate stays the one
    ``u_c`` decided. Returns outside the grid are lost with ``p_j``. Marginals are ``p_j`` up to
    that rare rescue.

    Args:
        p: float32 (N,) loss probability of each return, in [0, 1], or one probability for all.
        cells: where the returns fall on the grid (:func:`cells_of`).
    """
    n = cells.inside.shape[0]
    scalar = np.ndim(p) == 0
    u = uniform16(n, point_seed)
    # outside the grid: plain independent loss
    if scalar:  # u < t for integer u is u < ceil(t): one 16-bit comparison instead of a cast per return
        threshold = math.ceil(float(np.float32(p) * np.float32(65536.0)))
        lost = u < np.uint16(threshold) if threshold < 65536 else np.ones(n, bool)
    else:
        # the uniforms as float32 u / 65536 (exact), compared with p itself: the same outcomes as
        # u < 65536 p (both sides scaled by a power of two), each a same-type vector comparison
        # where uint16 against float32 runs a buffered cast (and no scaled copy of p)
        uf = scratch("points.uf", (n,), np.float32)
        np.copyto(uf, u)
        uf *= np.float32(1.0 / 65536.0)
        lost = uf < p
    ins, f = cells.ins, cells.flat
    m = ins.size
    if m == 0:
        empty = np.zeros(0, np.intp)
        return Survivors(~lost, empty, empty, np.zeros(_N_CELLS, np.int64))
    # A lost cell's returns are all lost: their conditional threshold is NaN, which the test below,
    # written as not(u >= threshold), reads as lost (one gather per return fewer than a separate
    # gather of the cells' fate).
    nan = np.float32(np.nan)
    if scalar:  # one probability: P_c = p ** count, the conditional one per cell, tabled by count
        counts_in = np.bincount(f, minlength=_N_CELLS)
        power = np.power(np.float32(p), np.arange(int(counts_in.max()) + 1, dtype=np.float32))
        cond_of = (np.float32(p) - power) / np.maximum(np.float32(1.0) - power, np.float32(1e-30))
        cond_of *= np.float32(65536.0)
        prod = np.take(power, counts_in, mode="clip")
        cell_lost = uniform16(_N_CELLS, cell_seed) < prod * np.float32(65536.0)
        cond_cell = np.take(cond_of, counts_in, mode="clip")
        np.putmask(cond_cell, cell_lost, nan)  # (a masked copyto is ~1.7x slower)
        cond = np.take(cond_cell, f, out=scratch("points.cond", (m,), np.float32), mode="clip")
        pin = None
    else:
        pin = np.take(p, ins, out=scratch("points.pin", (m,), np.float32), mode="clip")
        prod = scratch("points.prod", (_N_CELLS,), np.float32)
        prod[:] = 1.0
        np.multiply.at(prod, f, pin)
        cell_lost = uniform16(_N_CELLS, cell_seed) < prod * np.float32(65536.0)
        P = np.take(np.where(cell_lost, nan, prod), f, out=scratch("points.P", (m,), np.float32), mode="clip")
        # conditional loss given the cell survives; P == 1 only where every p is 1 (the cell is lost)
        cond = np.subtract(pin, P, out=scratch("points.cond", (m,), np.float32))
        np.subtract(np.float32(1.0), P, out=P)
        np.maximum(P, np.float32(1e-30), out=P)
        cond /= P  # compared with uf: in units of 1, not 1 / 65536
    if pin is None:
        lost_in = np.take(u, ins, out=scratch("points.uin", (m,), np.uint16), mode="clip") >= cond
    else:
        lost_in = np.take(uf, ins, out=scratch("points.ufin", (m,), np.float32), mode="clip") >= cond
    np.logical_not(lost_in, out=lost_in)
    kept_in = np.flatnonzero(~lost_in)
    flat = np.take(f, kept_in, mode="clip")
    counts = np.bincount(flat, minlength=_N_CELLS)
    # rescue: a surviving cell whose returns all fell by chance keeps its strongest one
    rescue = counts == 0
    rescue &= ~cell_lost
    rescue &= prod < np.float32(1.0)  # cells without returns have P = 1 (and those whose returns all have p = 0 lose none)
    cand = np.flatnonzero(np.take(rescue, f, mode="clip")) if rescue.any() else np.zeros(0, np.intp)
    if cand.size:
        key = np.zeros(cand.size, np.float32) if pin is None else pin[cand]
        order = np.lexsort((cand, key, f[cand]))
        c = f[cand][order]
        first = np.ones(c.size, bool)
        first[1:] = c[1:] != c[:-1]
        saved = cand[order[first]]
        lost_in[saved] = False
        # each is the only survivor of its cell, so appending them keeps every cell's returns in
        # input order, all the encoding needs (Survivors)
        kept_in = np.concatenate([kept_in, saved])
        flat = np.concatenate([flat, f[saved]])
        counts[f[saved]] = 1
    lost[cells.inside] = lost_in  # a boolean-mask assignment: ~1.5x faster than through ins
    return Survivors(~lost, kept_in, flat, counts)


def keep_points(p: np.ndarray | float, cells: Cells, cell_seed: Any, point_seed: Any) -> np.ndarray:
    """Which returns survive when each return j is lost with probability ``p[j]``, bool (N,):
    ``survivors(p, cells, cell_seed, point_seed).keep`` (:func:`survivors`)."""
    return survivors(p, cells, cell_seed, point_seed).keep


def lose_cells(
    bev: np.ndarray, occ: np.ndarray, p: float | np.ndarray, returns_10m: float, seed: Any, returns: np.ndarray | None = None
) -> np.ndarray:
    """The BEV form of losing returns (the emulation of :func:`keep_points`): a copy of ``bev``
    with each occupied cell emptied when its uniform ``u_c`` falls below ``E[p ** N]``.

    Args:
        bev: float32 (2, 256, 256).
        occ: flat indices of its occupied cells.
        p: the loss probability of one of a cell's returns: a scalar or one per ``occ`` cell.
        returns_10m: the sensor's returns per occupied cell at 10 m (:func:`expected_returns`).
        seed: the per-cell uniforms' stream (the one :func:`keep_points` reads as ``cell_seed``).
        returns: float32 (len(occ),), ``n(r)`` of each ``occ`` cell where the caller has it (e.g.
            tabled over range), else :func:`expected_returns` at the cell centres; overwritten.

    ``N``, the number of returns a cell holds, is not recorded by a BEV: it is taken as geometric with
    mean ``n(r)`` (:func:`expected_returns`), the law of a surface crossed by a random stretch of a
    scan line (real scans: the share of single-return cells is ~1 / mean), so
    ``E[p ** N] = p / (n (1 - p) + p)``.
    """
    out = bev.copy()
    p_occ = np.full(occ.size, p, np.float32) if np.ndim(p) == 0 else np.asarray(p, np.float32)
    if returns is None:
        n = np.divide(np.float32(10.0 * returns_10m), np.take(_cell_distance(), occ))  # expected_returns
        np.maximum(n, np.float32(1.0), out=n)
    else:
        n = returns
    n *= np.float32(1.0) - p_occ
    n += p_occ  # >= 1: n(r) >= 1
    P = np.divide(p_occ, n, out=n)
    P *= np.float32(65536.0)
    lost = occ[np.take(uniform16(_N_CELLS, seed), occ) < P]
    flat = out.reshape(2, -1)
    flat[0, lost] = 0.0
    flat[1, lost] = 0.0
    return out


@functools.cache
def _cell_distance() -> np.ndarray:
    """float32 (65536,): the planar distance of each cell centre, metres, as :func:`expected_returns`
    computes it (read-only)."""
    dist = np.maximum(grid().r_flat * np.float32(MAX_RANGE_M), np.float32(1e-3))
    dist.setflags(write=False)
    return dist


def beam_heights(fake: np.ndarray, points: np.ndarray, lost: np.ndarray, bins: int = 1024) -> np.ndarray:
    """Put false returns on the beams of lost returns, in place: z of each false return ``fake``
    (float32 (n, 4+), x and y set) becomes the z of the ray from the sensor through a lost return
    (``points[lost]``, ``lost`` bool (N,)) in the same azimuth bin (``bins`` over the full circle), at
    the false return's range: ``z = z_lost * R_fake / R_lost``. False returns with no lost return in
    their bin keep their z.

    A fog droplet or a mud film answers on the beam whose echo it took, at its own short range.
    """
    if fake.shape[0] == 0:
        return fake
    step = max(1, lost.shape[0] // 16384)  # a strided subset of the rays: 16k fill 1k bins
    idx = np.flatnonzero(lost[::step]) * step
    if idx.size == 0:
        return fake
    src = np.take(points, idx, axis=0, mode="clip")[:, :3]  # a row gather: ~5x faster than points[idx, :3]
    two_pi = np.float32(2.0 * np.pi)
    b_src = ((np.arctan2(src[:, 1], src[:, 0]) + np.float32(np.pi)) / two_pi * bins).astype(np.intp) % bins
    pick = np.full(bins, -1, np.intp)
    pick[b_src] = np.arange(src.shape[0])  # the last ray in each bin
    b_fake = ((np.arctan2(fake[:, 1], fake[:, 0]) + np.float32(np.pi)) / two_pi * bins).astype(np.intp) % bins
    j = pick[b_fake]
    has = j >= 0
    ray = src[j[has]]
    r_ray = np.hypot(ray[:, 0], ray[:, 1])
    r_fake = np.hypot(fake[has, 0], fake[has, 1])
    fake[has, 2] = ray[:, 2] * (r_fake / np.maximum(r_ray, np.float32(1e-3)))
    return fake


def finish(
    points: np.ndarray,
    keep: np.ndarray,
    damage: np.ndarray | float | Callable[[np.ndarray, np.ndarray, np.ndarray], Any],
    false_cells: np.ndarray,
    look_seed: Any,
    look: Appearance,
    ground_z: float,
    mask: np.ndarray,
    *,
    cells: Cells | None = None,
    fake: np.ndarray | None = None,
    scale: np.ndarray | None = None,
    kept: Survivors | None = None,
    cols: np.ndarray | None = None,
    fake_in_cells: bool = False,
    emptied: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Assemble a point-level result.

    Args:
        points: the clean cloud (N, C) float32, checked (:func:`checked_points`).
        keep: bool (N,), input points that survive.
        damage: the fault's damage at every input point, (N,) or a scalar; or a function
            ``damage(kept_idx, kept_points, out)`` writing it for the kept points only (their input
            indices and rows) into ``out`` (k,) float32, for damage that only survivors need.
        false_cells: flat BEV cell indices that receive one false return each.
        look_seed, look: seed and appearance of the false returns.
        ground_z: ground plane z used for the false returns' height and for the encoding.
        mask: the (256, 256) float32 grid mask.
        cells: the input points' :class:`Cells` when the mode has them already; the encoding of the
            kept points then reuses them instead of binning the cloud again.
        fake: the false returns as points (n, C), when the mode built them itself (e.g. on beams,
            :func:`beam_heights`); by default :func:`corruptkit.lidar._returns.false_points` of
            ``false_cells``.
        scale: float32 (N,): the kept points' intensity is multiplied by ``scale[j]`` (e.g. the
            fog's attenuation at each return's range).
        kept: the :class:`Survivors` of ``keep`` where the mode has them (:func:`survivors`,
            :func:`survivors_of`); the encoding then reuses their cells and counts.
        cols: the cloud's :func:`columns` where the mode has them (read instead of strided columns).
        fake_in_cells: ``fake`` holds one return in each of ``false_cells``, in that order (as
            :func:`corruptkit.lidar._returns.false_points` builds them, whatever their z): their
            cells are then known without binning them (always so when ``fake`` is None).
        emptied: for a mode that decides per cell (``keep`` drops every in-grid return of these
            cells and keeps every other in-grid return): bool (65536,) of the dropped cells. The BEV
            is then encoded from all in-grid returns' cells (``cells``) with those cells cleared,
            which needs no :class:`Survivors` (``kept`` is ignored).

    The BEV is encoded from the kept in-grid returns' known cells (``kept``) and the false returns
    after them, in the order :func:`corruptkit.datasets.bev.encode_bev` would read the output
    cloud: bit-identical to encoding ``data`` from scratch, without binning it again.

    Raises:
        ValueError: ``ground_z`` not finite in float32.
    """
    if not np.isfinite(np.float32(ground_z)):
        raise ValueError(f"params['ground_z'] must be a finite number (z of the ground in the sensor frame); got {ground_z!r}")
    if cells is None:
        cells = cells_of(points, cols)
    if kept is None and emptied is None:
        kept = survivors_of(keep, cells)
    kept_idx = np.flatnonzero(keep)
    k = kept_idx.size
    if fake is None:
        fake = false_points(false_cells, look_seed, look, ground_z, points.shape[1])
        fake_in_cells = True
    data = np.empty((k + fake.shape[0], points.shape[1]), np.float32)
    # np.take with out= is buffered (slow) in its default mode="raise"; the indices are in range
    np.take(points, kept_idx, axis=0, out=data[:k], mode="clip")
    data[k:] = fake
    intensity = points[:, 3] if cols is None else cols[3]
    if scale is not None:
        # the scaled intensity of every return, contiguous: the kept rows and the encoding read it
        intensity = np.multiply(intensity, scale, out=scratch("points.scale", (points.shape[0],), np.float32))
        data[:k, 3] = np.take(intensity, kept_idx, out=scratch("points.scale_k", (k,), np.float32), mode="clip")
    dmg = np.empty(data.shape[0], np.float32)
    if callable(damage):
        damage(kept_idx, data[:k], dmg[:k])
    elif isinstance(damage, np.ndarray):
        np.take(damage, kept_idx, out=dmg[:k], mode="clip")
    else:
        dmg[:k] = damage
    dmg[k:] = 1.0
    # the kept in-grid returns in input order (as data holds them), then the false returns
    if kept is not None and emptied is None:
        m = kept.kept_in.size
        ins_k = np.take(cells.ins, kept.kept_in, out=scratch("points.ins_k", (m,), np.intp), mode="clip")
        flat_k, counts_k = kept.flat, kept.counts
    else:  # every in-grid return, the emptied cells cleared in the encoding
        m, ins_k, flat_k, counts_k = cells.ins.size, cells.ins, cells.flat, None
    h, i = scratch("points.h", (m,), np.float32), scratch("points.i", (m,), np.float32)
    if cols is not None:
        np.take(cols[2], ins_k, out=h, mode="clip")
    elif m:  # a row gather: np.take of a strided column first copies the whole column
        rows = np.take(points, ins_k, axis=0, out=scratch("points.rows", (m, points.shape[1]), np.float32), mode="clip")
        h[:] = rows[:, 2]
        if scale is None:
            i[:] = rows[:, 3]
    h -= np.float32(ground_z)
    if cols is not None or scale is not None:
        np.take(intensity, ins_k, out=i, mode="clip")
    if fake_in_cells:  # false_points puts each inside its cell, 0.05 cell or more from its edges
        fake_flat, fake_rows = np.asarray(false_cells, np.intp), fake
    else:
        fc = cells_of(fake)
        fake_flat, fake_rows = fc.flat, np.take(fake, fc.ins, axis=0, mode="clip")
    h_fake = fake_rows[:, 2] - np.float32(ground_z)
    bev, occupancy = _encode(flat_k, h, i, counts_k, (fake_flat, h_fake, fake_rows[:, 3]), emptied)
    return data, mask, {"bev": bev, "occupancy": occupancy, "point_damage": dmg, "kept": keep}


class Handoff:
    """A per-thread, one-entry hand-off from a point mode's ``sample`` to the ``apply`` that
    ``ck.corrupt`` runs right after it on the same array: work derived from the cloud (its
    contiguous columns, its binning) kept in this thread's work arrays, so the kernel need not
    redo it.

    :meth:`take` hands it back only for the very array it was given for (the same object, buffer,
    shape, strides and a strided sample of 512 rows) and the same params' ``noise_seed``, and only
    while the work arrays still hold it (:meth:`made` counts every overwrite); taken once. A miss
    returns None and the kernel recomputes the same values, so ``apply`` stays a pure function of
    (x, params).
    """

    def __init__(self) -> None:
        self._local = threading.local()

    def made(self) -> None:
        """The work arrays were overwritten (a new transpose or binning on this thread)."""
        self._local.made = getattr(self._local, "made", 0) + 1

    def drop(self) -> None:
        """Forget what was given (a sampler that will not give this time)."""
        self._local.entry = None

    def give(self, pts: np.ndarray, noise_seed: int, value: Any) -> None:
        self._local.entry = (weakref.ref(pts), _layout(pts), noise_seed, value, getattr(self._local, "made", 0))

    def take(self, pts: np.ndarray, noise_seed: int) -> Any:
        """What :meth:`give` handed over for ``pts`` and ``noise_seed``, or None."""
        last, self._local.entry = getattr(self._local, "entry", None), None
        if last is None or last[0]() is not pts or last[2] != noise_seed or last[4] != getattr(self._local, "made", 0):
            return None
        (ptr, shape, strides, sample), now = last[1], _layout(pts)
        if (ptr, shape, strides) == now[:3] and np.array_equal(sample, now[3]):
            return last[3]
        return None


def _layout(pts: np.ndarray) -> tuple[Any, ...]:
    """Where and how a cloud's buffer lies, and a strided sample of its rows (512)."""
    sample = pts[:: max(1, pts.shape[0] // 512)].copy()
    return pts.__array_interface__["data"][0], pts.shape, pts.strides, sample
