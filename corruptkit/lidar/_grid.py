"""Per-grid constants every LiDAR mode shares, computed once from :mod:`corruptkit.datasets.bev`.

The BEV geometry (cell centres, normalised range) is defined in one place, the encoder; this module
only derives what the fault kernels need from it (azimuth of every cell, its angular width, a radial
histogram for cheap severity solving) and caches it, so no kernel recomputes trigonometry per call.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from corruptkit.datasets.bev import GRID_SIZE, PX_PER_M, cell_centres, normalised_range

__all__ = ["Grid", "grid", "near_cells", "radial_values", "left_half", "mirror_gather", "N_CELLS", "GRID_SIZE", "PX_PER_M"]

N_CELLS = GRID_SIZE * GRID_SIZE
_RADIAL_BINS = 1024


@dataclass(frozen=True)
class Grid:
    """Read-only per-cell constants of the 256 x 256 BEV grid.

    Attributes:
        r: float32 (256, 256) normalised range of each cell centre, in (0, 1).
        r_flat: float32 (65536,) the same, raveled.
        azimuth: float32 (256, 256) angle of the cell centre from straight ahead, radians, positive
            to the left (atan2(y, x)), in (-pi/2, pi/2).
        ang_width: float32 (256, 256) angle the cell subtends at the sensor (one cell side over its
            distance, capped at pi), radians; the width of an anti-aliased angular edge there.
        radial_r, radial_w: float64 (B,) mean normalised range and cell fraction of each bin of a
            fine radial histogram: ``mean(f(r)) ~= sum(radial_w * f(radial_r))`` for smooth ``f``.
    """

    r: np.ndarray
    r_flat: np.ndarray
    azimuth: np.ndarray
    ang_width: np.ndarray
    radial_r: np.ndarray
    radial_w: np.ndarray


@functools.cache
def grid() -> Grid:
    """The cached :class:`Grid` (built on first use, ~5 ms)."""
    x, y = cell_centres()
    r = normalised_range()
    az = np.arctan2(y, x).astype(np.float32)
    dist_cells = np.hypot(x, y) * PX_PER_M
    width = np.minimum(1.0 / dist_cells, np.pi).astype(np.float32)
    rf = r.astype(np.float64).ravel()
    bins = np.minimum((rf * _RADIAL_BINS).astype(np.int64), _RADIAL_BINS - 1)
    counts = np.bincount(bins, minlength=_RADIAL_BINS).astype(np.float64)
    sums = np.bincount(bins, weights=rf, minlength=_RADIAL_BINS)
    keep = counts > 0
    arrays = [r, r.ravel(), az, width]
    for a in arrays:
        a.setflags(write=False)
    return Grid(
        r=r,
        r_flat=r.ravel(),
        azimuth=az,
        ang_width=width,
        radial_r=sums[keep] / counts[keep],
        radial_w=counts[keep] / N_CELLS,
    )


@functools.cache
def near_cells(radius_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cells whose centre lies within ``radius_m`` of the sensor: flat indices (intp, ascending),
    normalised range (float32) and distance in metres (float64), read-only. Draws of false returns
    that physics confines to the first metres (fog backscatter, mud on the dome) run over these."""
    from corruptkit.datasets.bev import MAX_RANGE_M

    g = grid()
    idx = np.flatnonzero(g.r_flat.astype(np.float64) * MAX_RANGE_M < radius_m)
    r = g.r_flat[idx].copy()
    dist = r.astype(np.float64) * MAX_RANGE_M
    for a in (idx, r, dist):
        a.setflags(write=False)
    return idx, r, dist


@functools.cache
def radial_values() -> tuple[np.ndarray, np.ndarray]:
    """The distinct normalised ranges of the cell centres (float32, ascending: 15,393 of 65,536, the
    grid is symmetric about its centre line and many cells share a distance) and the index of each
    cell's among them, intp (65536,), read-only: ``f(values)[index]`` is ``f(grid().r_flat)`` for
    any elementwise ``f`` at a quarter of the cost."""
    values, index = np.unique(grid().r_flat, return_inverse=True)
    index = index.ravel().astype(np.intp)
    for a in (values, index):
        a.setflags(write=False)
    return values, index


def left_half(index: np.ndarray) -> np.ndarray:
    """The left half of a per-cell index, intp (256, 128), read-only, for :func:`mirror_gather`.

    Args:
        index: (65536,) index of every cell into a table of a function of the cell's range.

    Raises:
        AssertionError: the index is not mirror-symmetric about the grid's centre line (the grid's
            ranges are, by construction: column c and 255 - c lie at the same distance).
    """
    full = index.reshape(GRID_SIZE, GRID_SIZE)
    left = np.ascontiguousarray(full[:, : GRID_SIZE // 2])
    if not np.array_equal(left[:, ::-1], full[:, GRID_SIZE // 2 :]):
        raise AssertionError("BEV grid ranges are not mirror-symmetric about the centre line")
    left.setflags(write=False)
    return left


def mirror_gather(values: np.ndarray, left: np.ndarray, mode: Literal["raise", "wrap", "clip"] = "raise") -> np.ndarray:
    """``values[index]`` as a fresh float32 (256, 256) grid, for ``left = left_half(index)``: the
    left half gathered (``np.take`` with ``mode``), the right half its mirror image (cv2.flip),
    ~1.7x faster than gathering all 65,536 cells."""
    half = np.take(values, left, mode=mode)
    out = np.empty((GRID_SIZE, GRID_SIZE), np.float32)
    out[:, : GRID_SIZE // 2] = half
    cv2.flip(half, 1, dst=out[:, GRID_SIZE // 2 :])
    return out
