"""LiDAR ``range_dropout``: fog, rain or spray; returns lost when their echo falls below threshold.

Physical fault (Hahner et al., ICCV 2021, "Fog simulation on real LiDAR point clouds"): a medium of
extinction coefficient alpha attenuates a return's power on its way out and back by exp(-2 alpha R);
a return is lost when that attenuated power falls below the receiver's detection threshold, so dark
targets go first and far targets before near ones; the survivors come back dimmed by the same
factor; and the medium itself scatters some pulse energy back from the first metres in front of the
dome, where its echo is strongest, as weak false returns on the beam whose true echo it took.

Model. Each return's clear-weather link margin mu (how far its power exceeds the threshold, in
nepers) is lost when ``mu < 2 alpha R``. Margins spread like a Weibull law of shape ``gamma`` and
scale :data:`MARGIN_NEPERS`; with ``beta = 2 alpha R_max / MARGIN_NEPERS`` a return at normalised
range r is lost with probability

    p(r) = 1 - exp(-(beta * r) ** gamma),

``beta`` the medium's optical depth over the grid (the strength solved for K), ``gamma`` in [1, 2]
its shape. Which returns hold the small margins is set by their reflectivity: a return's margin rank
is its intensity rank in the cloud (the probability-integral transform against the cloud's own
intensity histogram, mid-bin, so ranks are uniform up to ties), blurred by :data:`SPECKLE` of
pulse-to-pulse fading. A return of intensity rank q is lost
with ``p_j = clip((T^-1(p(r)) - (1 - SPECKLE) q) / SPECKLE, 0, 1)`` (T the CDF of the blurred rank),
which averages to exactly p(r) over the ranks. Survivors' intensity is multiplied by
``exp(-2 alpha R) = exp(-MARGIN_NEPERS * beta * r)``. Both are read from tables over range every
1 cm (:func:`_range_tables`), the same for both forms.

Mask: ``M = p(r)`` on every cell of the grid, occupied or not (a global fault: the medium degrades
any reading at that range), r the cell centre's range rounded to the tables' 1 cm step (the range
its loss and fade are read at; p moves < 1e-3 within a step): the probability that a return at the
cell's range is lost, so K = 100 * mean(p(r)) reaches its training range on every frame.

Points (N, 4+): each return is lost with its p_j; a cell is emptied when all its returns are, decided
by one per-cell uniform (:func:`corruptkit.lidar._points.keep_points`). Backscatter: range-modulated
Bernoulli cells (:mod:`corruptkit.lidar.bernoulli`, weight ``p(1) * exp(-(R / BACKSCATTER_M) ** 2)``:
the fog's echo fades within a few metres) each receive one weak false return, placed on the beam of a
lost return at that azimuth. ``point_damage`` is p_j for survivors and 1 for backscatter.
BEV (2, 256, 256): the emulation of that per-point process. A cell at range r holding ``n(r)``
returns (:func:`corruptkit.lidar._points.expected_returns`, ``params['returns_10m']``: estimated from
the cloud in the point form, the HDL-64E's value for a bare BEV) of the cell's mean intensity rank is
emptied when the same per-cell uniform falls below ``E[p_cell ** N]``, N geometric with mean n(r)
(:func:`corruptkit.lidar._points.lose_cells`); survivors' intensity is
attenuated at the cell centre's range; backscatter cells are the same as in the point form, with a
drawn weak, low false return.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import new_noise_seed, scratch
from corruptkit.datasets.bev import MAX_RANGE_M
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns, bernoulli
from corruptkit.lidar._grid import grid, left_half, mirror_gather, near_cells
from corruptkit.mode import ApplyResult, Mode
from corruptkit.params import Int, Num, Opt
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, solve_strength

GAMMA_RANGE = (1.0, 2.0)
#: Optical depth over the grid at which the drop probability saturates everywhere but the first cells.
BETA_MAX = 60.0
#: Scale of the clear-weather link margins, nepers: a median return about 4x over the threshold
#: (the range of echo strengths a spinning LiDAR digitises spans ~2 orders of magnitude).
MARGIN_NEPERS = 2.0
#: Share of a return's margin rank set by pulse-to-pulse fading rather than its reflectivity.
SPECKLE = 0.5
#: Range scale of the fog's backscatter echo, metres (its false returns lie within ~3 m).
BACKSCATTER_M = 1.5
#: Intensity histogram bins of the rank transform.
_BINS = 256
_DROP, _CELLS, _LOOK, _POINT = 1, 2, 3, 4


def drop_probability(r: np.ndarray, beta: float, gamma: float) -> np.ndarray:
    """p(r) = 1 - exp(-(beta r)^gamma), float32 of ``r``'s shape (as :func:`_drop_of_log` of
    ``log r``, which the kernels read from a cache)."""
    return _drop_of_log(_log32(np.asarray(r, np.float32)), beta, gamma)


def _log32(r: np.ndarray) -> np.ndarray:
    """log of float32 ranges (taken in float64, rounded to float32; -inf at 0)."""
    with np.errstate(divide="ignore"):
        return np.log(r.astype(np.float64)).astype(np.float32)


def _drop_of_log(log_r: np.ndarray, beta: float, gamma: float) -> np.ndarray:
    """:func:`drop_probability` from the normalised ranges' logarithms (float32, cached per fixed
    range set: :func:`_table_logs`): ``(beta r)^gamma = exp(gamma (log r + log beta))``, two vectorised
    exponentials instead of a scalar ``powf`` per value (the same p to a few float32 ULP)."""
    log_beta = math.log(beta) if beta > 0.0 else -math.inf
    t = np.add(log_r, np.float32(log_beta))
    t *= np.float32(gamma)
    np.exp(t, out=t)
    np.negative(t, out=t)
    np.expm1(t, out=t)
    np.negative(t, out=t)
    return t


@functools.cache
def _table_logs() -> np.ndarray:
    """log of the tables' normalised ranges (:func:`_table_ranges`), float32, read-only (-inf at 0)."""
    out = _log32(_table_ranges()[1])
    out.setflags(write=False)
    return out


def _blur_inverse(p: np.ndarray) -> np.ndarray:
    """T^-1(p) in place (float32): T the CDF of (1 - SPECKLE) U1 + SPECKLE U2, U uniform."""
    k = np.float32(SPECKLE)
    c = np.float32(2.0 * SPECKLE * (1.0 - SPECKLE))
    t_lo = np.float32(SPECKLE / (2.0 * (1.0 - SPECKLE)))
    low, high = p < t_lo, p > np.float32(1.0) - t_lo
    mid = p * np.float32(1.0 - SPECKLE) + np.float32(0.5) * k
    out = np.where(low, np.sqrt(c * p), mid)
    np.copyto(out, np.float32(1.0) - np.sqrt(c * (np.float32(1.0) - p)), where=high)
    return out.astype(np.float32, copy=False)


def _loss_given_rank(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """p_j = clip((T^-1(p) - (1 - SPECKLE) q) / SPECKLE, 0, 1): loss of a return of intensity rank q
    where a return of random rank is lost with p (float32)."""
    a = _blur_inverse(p)
    a -= np.float32(1.0 - SPECKLE) * q
    a *= np.float32(1.0 / SPECKLE)
    return np.clip(a, 0.0, 1.0, out=a)


def _rank_bins(intensity: np.ndarray, slot: str) -> tuple[np.ndarray, np.ndarray]:
    """Intensity bin of every value (uint8, in a work array ``slot``) and the rank table: the
    probability-integral transform of each bin against the values' own histogram (mid-bin), scaled
    by (1 - SPECKLE) / SPECKLE, float32 (:data:`_BINS`,). Ranks are uniform up to ties within a bin;
    the histogram is taken on a strided eighth of a large cloud (its shape, not its count, matters)."""
    n = intensity.shape[0]
    b = scratch(slot, (n,), np.uint8)  # 256 bins: one byte a return, read through cv2.LUT
    # a float32 product cast on the way out; intensity in [0, 1]: truncation is the floor, <= _BINS - 1
    np.multiply(intensity, np.float32(_BINS - 1e-3), out=b, casting="unsafe")
    hist = np.bincount(b[:: max(1, n // 16384)], minlength=_BINS).astype(np.float64)
    total = max(hist.sum(), 1.0)
    rank = (np.cumsum(hist) - 0.5 * hist) / total
    return b, (rank * ((1.0 - SPECKLE) / SPECKLE)).astype(np.float32)


#: Range step of the per-point tables, metres, and their reach (farther returns read the last entry).
_TABLE_STEP_M = 0.01
_TABLE_REACH_M = 4.0 * MAX_RANGE_M
_TABLE_SIZE = int(_TABLE_REACH_M / _TABLE_STEP_M) + 1


@functools.cache
def _table_ranges() -> tuple[np.ndarray, np.ndarray]:
    """The tables' planar ranges, metres (float64 (T,)), and the same normalised, float32 (read-only)."""
    dist = np.arange(_TABLE_SIZE, dtype=np.float64) * _TABLE_STEP_M
    r = (dist / MAX_RANGE_M).astype(np.float32)  # what drop_probability reads them as
    for v in (dist, r):
        v.setflags(write=False)
    return dist, r


def _range_tables(beta: float, gamma: float, size: int = _TABLE_SIZE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tables over planar range every 1 cm (p moves < 1e-3 within a step), float32 (T,): p(R)
    itself (the mask's values, :func:`_cell_map`), ``T^-1(p(R)) / SPECKLE`` (the loss of a rank-0
    return, before the rank term) and the survivors' fade ``exp(-2 alpha R)``, so each return or
    cell needs one table index instead of a power, two exponentials and the piecewise inverse.
    ``size``: only the first entries (the cell centres read a quarter of the table; each entry is
    computed on its own, so a prefix holds the same values)."""
    p = _drop_of_log(_table_logs()[:size], beta, gamma)
    a = _blur_inverse(p)
    a *= np.float32(1.0 / SPECKLE)
    fade = np.multiply(_table_ranges()[1][:size], np.float32(-MARGIN_NEPERS * beta))
    return p, a, np.exp(fade, out=fade)


def _point_index(cols: np.ndarray) -> np.ndarray:
    """Index of every point's planar range into :func:`_range_tables`, intp (N,) in a work array
    (r > 1 beyond the grid's corners; farther than the tables reach: the last entry), from the
    cloud's contiguous columns (:func:`corruptkit.lidar._points.columns`): the range by numpy's
    squares, sum and root (not cv2.magnitude, whose rounding depends on the buffers' alignment),
    scaled to table steps and rounded to int32 in one pass (cv2.multiply, which saturates rather
    than overflows), then clamped and widened."""
    n = cols.shape[1]
    # (at least 5 values: OpenCV reads an array of up to 4 as a scalar; the padding is never read)
    m = max(n, 5)
    d = scratch("range_dropout.d", (m,), np.float32)
    d[n:] = 0.0
    # the range by numpy's squares, sum and root (IEEE operations: the same bits wherever the
    # arrays lie; cv2.magnitude rounds differently with the buffers' alignment)
    np.square(cols[0], out=d[:n])
    d[:n] += np.square(cols[1], out=scratch("range_dropout.y2", (n,), np.float32))
    np.sqrt(d, out=d)
    narrow = cv2.multiply(d, 1.0 / _TABLE_STEP_M, scratch("range_dropout.index32", (m,), np.int32), dtype=cv2.CV_32S)[:n]
    np.minimum(narrow, np.int32(_TABLE_SIZE - 1), out=narrow)
    index = scratch("range_dropout.index", (n,), np.intp)
    np.copyto(index, narrow)
    return index


def _point_tables(index: np.ndarray, a_table: np.ndarray, fade_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_range_tables` read at every return's planar range (``index``, :func:`_point_index`):
    the loss before the rank term and the fade, float32 (N,) each, in work arrays. (One gather of
    interleaved pairs runs fewer instructions but, split again, ~4 % slower.)"""
    n = index.shape[0]
    p = np.take(a_table, index, out=scratch("range_dropout.p", (n,), np.float32), mode="clip")
    fade = np.take(fade_table, index, out=scratch("range_dropout.fade", (n,), np.float32), mode="clip")
    return p, fade


@functools.lru_cache(maxsize=8)
def _returns_table(returns_10m: float) -> np.ndarray:
    """:func:`corruptkit.lidar._points.expected_returns` over the tables' ranges (the entries the
    cell centres read), float32, read-only: a BEV call gathers it at its cells' table index."""
    out = _points.expected_returns(_table_ranges()[1][: _cell_table_size()], returns_10m)
    out.setflags(write=False)
    return out


def _occupied(x: np.ndarray) -> np.ndarray:
    """Flat indices of the occupied cells of a checked (2, 256, 256) BEV (any channel non-zero, as
    :func:`corruptkit.datasets.bev.occupancy_of`), through work arrays."""
    occ = np.not_equal(x[0], 0.0, out=scratch("range_dropout.occ", x.shape[1:], np.bool_))
    occ |= np.not_equal(x[1], 0.0, out=scratch("range_dropout.occ1", x.shape[1:], np.bool_))
    return np.flatnonzero(occ)


@functools.cache
def _cell_index() -> np.ndarray:
    """Index of every cell centre's planar range into :func:`_range_tables`, intp (65536,)."""
    idx = np.round(grid().r_flat.astype(np.float64) * MAX_RANGE_M / _TABLE_STEP_M).astype(np.intp)
    idx.setflags(write=False)
    return idx


@functools.cache
def _cell_table_size() -> int:
    """Entries of :func:`_range_tables` the cell centres read (the farthest one's index + 1)."""
    return int(_cell_index().max()) + 1


def _cell_map(table: np.ndarray) -> np.ndarray:
    """A range table (:func:`_range_tables`) read at every cell centre's 1 cm step, float32
    (256, 256) fresh (:func:`corruptkit.lidar._grid.mirror_gather`: the grid's ranges are
    symmetric about its centre line)."""
    return mirror_gather(table, _left_cell_index(), mode="clip")


@functools.cache
def _left_cell_index() -> np.ndarray:
    """:func:`_cell_index` of the grid's left half, intp (256, 128), read-only."""
    return left_half(_cell_index())


def _drop_mask(beta: float, gamma: float) -> np.ndarray:
    """The mask: ``drop_probability`` at every cell centre's range rounded to the tables' 1 cm step
    (the range the cell's loss and fade are read at), float32 (256, 256)."""
    return _cell_map(_range_tables(beta, gamma, _cell_table_size())[0])


def _K_of(beta: float, gamma: float) -> float:
    # mean of p(r) over the grid from a fine radial histogram (error << 0.01 pp), (beta r)^gamma as
    # exp(gamma (log r + log beta)) with log r cached: vectorised, unlike a float64 power
    if beta <= 0.0:
        return 0.0
    t = _log_radial_r() + math.log(beta)
    t *= gamma
    np.exp(t, out=t)
    np.negative(t, out=t)
    np.expm1(t, out=t)
    return float(-100.0 * np.dot(grid().radial_w, t))


@functools.cache
def _log_radial_r() -> np.ndarray:
    """log of :func:`corruptkit.lidar._grid.grid`'s radial histogram ranges, float64 (read-only)."""
    out = np.log(grid().radial_r)
    out.setflags(write=False)
    return out


#: Curvature of the strength scale the solver walks (:func:`_beta_of`).
_SOLVE_CURVE = 4.0


def _beta_of(s: float) -> float:
    """beta at solver coordinate s in [0, 1]: ``BETA_MAX * expm1(c s) / expm1(c)``, on which K is
    closer to linear than on beta itself (K saturates): ~4.7 evaluations a solve instead of ~7."""
    return BETA_MAX if s >= 1.0 else BETA_MAX * math.expm1(_SOLVE_CURVE * s) / math.expm1(_SOLVE_CURVE)


def _backscatter_cells(params: dict[str, Any], beta: float, gamma: float, mask: np.ndarray) -> np.ndarray:
    """Flat cells of the fog's false returns: range-modulated Bernoulli with the medium's density
    p(1) times the backscatter echo's fall-off ``exp(-(R / BACKSCATTER_M) ** 2)``, drawn over the cells
    within 4 BACKSCATTER_M (beyond, the echo is below 1e-7 of its peak)."""
    if beta == 0.0:
        return np.zeros(0, np.intp)
    fog = float(-np.expm1(-(beta**gamma)))  # p at r = 1: how dense the medium is
    idx, r, profile = _echo_profile()
    # draw_sparse: draw()'s candidates without its dense result over the ~3.6k cells
    hit = bernoulli.draw_sparse(r.size, r.__getitem__, params["peak"], [int(params["noise_seed"]), _CELLS], fog * profile)
    cells = idx[hit]
    return cells[mask.ravel()[cells] > 0]  # never where M underflowed to 0 (honesty)


@functools.cache
def _echo_profile() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx, r, dist = near_cells(4.0 * BACKSCATTER_M)
    prof = np.exp(-((dist / BACKSCATTER_M) ** 2))
    prof.setflags(write=False)
    return idx, r, prof


def _untouched(mask: np.ndarray, cells: _points.Cells) -> np.ndarray | None:
    """bool (N,): returns in cells whose M is 0 (only at vanishing beta), or None when there are none."""
    if mask.min() > 0:
        return None
    zero = np.zeros(cells.inside.shape[0], bool)
    zero[cells.ins] = mask.ravel()[cells.flat] == 0
    return zero


@register_mode("lidar/range_dropout")
class RangeDropout(Mode):
    params_schema = {
        "beta": Num(0.0, BETA_MAX),
        "gamma": Num(*GAMMA_RANGE),
        "peak": Num(*bernoulli.PEAK_RANGE),
        "noise_seed": Int(0, 2**63 - 1),
        "returns_10m": Num(*_points.RETURNS_10M_RANGE),
        "ground_z": Opt(Num(-100.0, 100.0)),
    }

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None, ground_z: float | None = None) -> dict[str, Any]:
        gamma = float(rng.uniform(*GAMMA_RANGE))
        peak = bernoulli.draw_peak(rng)
        noise_seed = new_noise_seed(rng)
        K_lo, K_hi = 0.0, _K_of(BETA_MAX, gamma)
        K = draw_target(RangeDropout.spec.train_K, rng, K_target, (K_lo, K_hi))
        s = solve_strength(lambda s: _K_of(_beta_of(s), gamma), K, 0.0, 1.0, mode=RangeDropout.qualified, K_lo=K_lo, K_hi=K_hi)
        beta = _beta_of(s)
        points = is_points(x)
        return {
            "beta": beta,
            "gamma": gamma,
            "peak": peak,
            "noise_seed": noise_seed,
            "returns_10m": _points.estimate_returns_10m(x) if points else _points.RETURNS_10M,
            "ground_z": _points.ground_of(x, ground_z) if points else None,
        }

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> ApplyResult:
        beta, gamma = float(params["beta"]), float(params["gamma"])
        seed = int(params["noise_seed"])
        look_seed = [seed, _LOOK]
        size = _cell_table_size()  # the table entries the cell centres read
        if is_points(x):
            if params["ground_z"] is None:
                raise ValueError("params['ground_z'] must be a number for a point cloud (z of the ground in the sensor frame); got None")
            cols = _points.columns(x)  # x, y and intensity are each read more than once
            pts = _points.checked_points(x, cols)
            ground_z = float(params["ground_z"])
            index = _point_index(cols)
            size = max(size, int(index.max()) + 1 if index.size else 0)  # and those the returns read
        p_table, a_table, fade_table = _range_tables(beta, gamma, size)
        mask = _cell_map(p_table)  # the same values as _drop_mask(beta, gamma)
        cells = _backscatter_cells(params, beta, gamma, mask)
        if is_points(x):
            cells_pts = _points.cells_of(pts, cols)
            p, fade = _point_tables(index, a_table, fade_table)
            b, rank = _rank_bins(cols[3], "range_dropout.bins")
            # p_j = clip((T^-1(p(R_j)) - (1 - SPECKLE) q_j) / SPECKLE, 0, 1)
            p -= cv2.LUT(b, rank, dst=scratch("range_dropout.q", (pts.shape[0],), np.float32))  # rank[b], 8-bit gather
            np.clip(p, 0.0, 1.0, out=p)
            untouched = _untouched(mask, cells_pts)
            if untouched is not None:  # cells where M underflowed to 0 keep every return as it was
                p[untouched] = 0.0
                fade[untouched] = 1.0  # (the table's fade at range 0)
            kept = _points.survivors(p, cells_pts, [seed, _DROP], [seed, _POINT])
            fake = _returns.false_points(cells, look_seed, _returns.BACKSCATTER, ground_z, pts.shape[1])
            _points.beam_heights(fake, pts, ~kept.keep)
            return _points.finish(
                pts, kept.keep, p, cells, look_seed, _returns.BACKSCATTER, ground_z, mask,
                cells=cells_pts, fake=fake, fake_in_cells=True, scale=fade, kept=kept, cols=cols,
            )
        if beta == 0.0:
            return x.copy(), mask
        occ = _occupied(x)
        b, rank = _rank_bins(np.take(x[1].ravel(), occ), "range_dropout.cell_bins")
        at = np.take(_cell_index(), occ)
        p_occ = np.take(a_table, at, mode="clip")
        p_occ -= cv2.LUT(b, rank)  # rank[b]
        np.clip(p_occ, 0.0, 1.0, out=p_occ)
        fade = np.take(fade_table, at, mode="clip")
        if mask.min() == 0:  # where M underflowed to 0 nothing is lost or dimmed
            zero = np.take(mask.ravel(), occ) == 0
            p_occ[zero] = 0.0
            fade[zero] = 1.0
        returns_10m = float(params["returns_10m"])
        n_occ = np.take(_returns_table(returns_10m), at, mode="clip")  # n(r), tabled like p and the fade
        out = _points.lose_cells(x, occ, p_occ, returns_10m, [seed, _DROP], returns=n_occ)
        intensity = out[1].ravel()
        intensity[occ] *= fade
        _returns.write_cells(out, cells, look_seed, _returns.BACKSCATTER)
        return out, mask
