"""LiDAR ``local_speckle``: clouds of airborne dust or insects giving false returns in empty space.

Physical fault: 2-5 drifting clouds of dust (or a swarm of insects) sit in the field of view; each
is an oriented Gaussian density, and where the beam crosses one it may echo off a particle instead
of travelling on. Echoes only add returns where there was nothing (a cell that already holds a
surface is left as it is), and they are sparse: false returns are range-modulated Bernoulli noise
(:mod:`corruptkit.lidar.bernoulli`) whose probability is further weighted by the local dust density.

Mask: the dust density at the cell on empty cells, 0 on occupied ones:
``M = min(1, sum_k A_k * bump_k) * empty``, with ``bump_k`` an oriented Gaussian of the blob's
shape, cut to compact support at 3 sigma (shifted so it reaches 0 continuously: the support is
geometrically bounded, a local fault). The blob shapes are drawn first; one scalar, the blobs'
common size, is solved for K.

BEV (2, 256, 256): false cells (only where M > 0, hence only empty cells) get a faint dust return.
Points (N, 4+): the same cells, from the clean cloud's occupancy, get one dust point each; no point
is removed; ``point_damage`` is 0 for the input points (their cells are occupied, M = 0) and 1 for dust.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from corruptkit.camera._ops import new_noise_seed
from corruptkit.datasets.bev import cell_index, occupancy_of
from corruptkit.errors import SeverityError
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns, bernoulli
from corruptkit.lidar._grid import GRID_SIZE, grid
from corruptkit.registry import register_mode
from corruptkit.severity import SOLVE_TOLERANCE, draw_target, solve_strength

N_BLOBS = (2, 5)
#: Blob envelope is cut at this many standard deviations.
TRUNCATE = 3.0
#: Largest common blob scale (cells per unit of a blob's relative sigma): covers the whole grid.
SCALE_MAX = 512.0
_E_T = math.exp(-0.5 * TRUNCATE**2)
_COARSE = 4  # the solver's grid stride
_CELLS, _LOOK = 2, 3


def _blob_axes(blob: list[float]) -> tuple[float, float, float, float, float, float]:
    row, col, a_major, a_minor, angle, amp = (float(v) for v in blob)
    if not (a_major > 0 and a_minor > 0 and 0 < amp <= 1):
        raise ValueError(f"params['blobs'] entries must be [row, col, a_major > 0, a_minor > 0, angle, 0 < amp <= 1]; got {blob}")
    return row, col, a_major, a_minor, angle, amp


def envelope(blobs: list[list[float]], scale: float, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Dust density min(1, sum of blobs) at cell coordinates ``rows`` (R,) x ``cols`` (C,), float32 (R, C).

    Each blob is evaluated only inside the bounding box of its support.
    """
    out = np.zeros((rows.size, cols.size), np.float32)
    if scale <= 0:
        return out
    for blob in blobs:
        r0, c0, a1, a2, ang, amp = _blob_axes(blob)
        s1, s2 = scale * a1, scale * a2
        ca, sa = math.cos(ang), math.sin(ang)
        half_r = TRUNCATE * math.hypot(s1 * ca, s2 * sa)
        half_c = TRUNCATE * math.hypot(s1 * sa, s2 * ca)
        i0, i1 = np.searchsorted(rows, [r0 - half_r, r0 + half_r])
        j0, j1 = np.searchsorted(cols, [c0 - half_c, c0 + half_c])
        if i0 >= i1 or j0 >= j1:
            continue
        dr = (rows[i0:i1] - np.float32(r0))[:, None]
        dc = (cols[j0:j1] - np.float32(c0))[None, :]
        u = dr * np.float32(ca / s1) + dc * np.float32(sa / s1)
        v = dc * np.float32(ca / s2) - dr * np.float32(sa / s2)
        q = u * u
        q += v * v
        q *= np.float32(-0.5)
        np.exp(q, out=q)
        q -= np.float32(_E_T)
        np.maximum(q, 0.0, out=q)
        out[i0:i1, j0:j1] += q * np.float32(amp / (1.0 - _E_T))
    return np.minimum(out, 1.0, out=out)


@functools.cache
def _coords() -> tuple[np.ndarray, np.ndarray]:
    full = np.arange(GRID_SIZE, dtype=np.float32)
    coarse = np.arange(_COARSE / 2 - 0.5, GRID_SIZE, _COARSE, dtype=np.float32)  # block centres
    return full, coarse


def speckle_mask(blobs: list[list[float]], scale: float, empty: np.ndarray) -> np.ndarray:
    """float32 (256, 256) mask: the envelope on empty cells, 0 on occupied ones."""
    full, _ = _coords()
    m = envelope(blobs, scale, full, full)
    m *= empty
    return m


def _solve(blobs: list[list[float]], empty: np.ndarray, K: float) -> float:
    """The blob scale whose mask has K within the solver tolerance: coarse solve, exact correction."""
    full, coarse = _coords()
    blk = _COARSE
    frac = empty.reshape(GRID_SIZE // blk, blk, GRID_SIZE // blk, blk).mean(axis=(1, 3), dtype=np.float32)

    def K_coarse(s: float) -> float:
        return float(100.0 * np.mean(envelope(blobs, s, coarse, coarse) * frac, dtype=np.float64))

    def K_exact(s: float) -> float:
        return float(100.0 * np.mean(speckle_mask(blobs, s, empty), dtype=np.float64))

    K_hi = float(100.0 * np.mean(empty, dtype=np.float64))  # at SCALE_MAX every empty cell is covered
    if K > K_hi + SOLVE_TOLERANCE:
        raise SeverityError(LocalSpeckle.qualified, K, (0.0, K_hi), why="dust only lands on empty cells")
    if K <= SOLVE_TOLERANCE:
        return 0.0
    aim = K
    for _ in range(4):
        s = solve_strength(K_coarse, min(max(aim, 1e-3), K_hi), 0.0, SCALE_MAX, mode=LocalSpeckle.qualified, K_lo=0.0, K_hi=K_hi)
        err = K_exact(s) - K
        if abs(err) <= SOLVE_TOLERANCE:
            return s
        aim -= err
    return solve_strength(K_exact, K, 0.0, SCALE_MAX, mode=LocalSpeckle.qualified, K_lo=0.0, K_hi=K_hi)


def _empty(x: np.ndarray) -> np.ndarray:
    if is_points(x):
        rows, cols, valid = cell_index(x)
        occ = np.zeros(GRID_SIZE * GRID_SIZE, bool)
        occ[rows[valid] * GRID_SIZE + cols[valid]] = True
        return ~occ.reshape(GRID_SIZE, GRID_SIZE)
    return ~occupancy_of(x)


@register_mode("lidar/local_speckle")
class LocalSpeckle:
    accepts_points = True

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        n = int(rng.integers(N_BLOBS[0], N_BLOBS[1] + 1))
        blobs = []
        for _ in range(n):
            a_major = float(rng.uniform(0.6, 1.4))
            blobs.append(
                [
                    float(rng.uniform(24.0, GRID_SIZE - 24.0)),  # row
                    float(rng.uniform(24.0, GRID_SIZE - 24.0)),  # col
                    a_major,
                    a_major * float(rng.uniform(0.35, 1.0)),  # minor axis
                    float(rng.uniform(0.0, math.pi)),  # orientation
                    float(rng.uniform(0.6, 1.0)),  # peak dust density
                ]
            )
        peak = bernoulli.draw_peak(rng)
        noise_seed = new_noise_seed(rng)
        if is_points(x):
            x = _points.checked_points(x)
        empty = _empty(x)
        K = draw_target(LocalSpeckle.spec.train_K, rng, K_target, (0.0, float(100.0 * empty.mean())))
        params: dict[str, Any] = {"blobs": blobs, "scale": _solve(blobs, empty, K), "peak": peak, "noise_seed": noise_seed}
        if is_points(x):
            params["ground_z"] = _points.ground_of(x)
        return params

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, ...]:
        scale = float(params["scale"])
        if not 0.0 <= scale <= SCALE_MAX:
            raise ValueError(f"params['scale'] must be in [0, {SCALE_MAX}]; got {scale}")
        pts = _points.checked_points(x) if is_points(x) else None
        mask = speckle_mask(params["blobs"], scale, _empty(x))
        seed = int(params["noise_seed"])
        cells = np.flatnonzero(bernoulli.draw(grid().r, params["peak"], [seed, _CELLS], weight=mask))
        if pts is not None:
            keep = np.ones(pts.shape[0], bool)
            return _points.finish(pts, keep, 0.0, cells, [seed, _LOOK], _returns.DUST, float(params["ground_z"]), mask)
        out = x.copy()
        _returns.write_cells(out, cells, [seed, _LOOK], _returns.DUST)
        return out, mask
