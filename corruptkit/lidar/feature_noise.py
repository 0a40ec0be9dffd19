"""LiDAR ``feature_noise``: range and angle measurement noise of a degraded receiver (points move).

Physical fault: the receiver's timing electronics get noisy (temperature, ageing, EMI, a weak laser),
so every return's measured range scatters about the true one, and the encoder / beam steering
jitters the measured direction. Range noise is radial and grows with range and as the echo weakens
(timing jitter scales with 1 / SNR, and the SNR falls with distance and with a darker target), as
measured on Velodyne-class sensors (Glennie & Lichti, Remote Sensing 2010, HDL-64E S2: range noise
of ~2 cm that grows with range and on low-reflectivity targets; angular jitter of hundredths of a
degree). The fault scales that up. Per return at range ``R`` (3-D, metres) with intensity ``I``:

    dR ~ N(0, (s * (S0 + S1 * R) * f(I))^2),   f(I) = clip(sqrt(I_REF / max(I, I_FLOOR)), F_MIN, F_MAX)
    d_azimuth, d_elevation ~ N(0, (s * ANGLE)^2)

with the fault severity ``s`` in [0, 1] (``S0`` = 5 cm, ``S1`` = 2 mm per metre, ``ANGLE`` = 0.2 deg
at s = 1; ``I_REF`` = 0.3, f in [0.5, 3]). The point is moved along its own ray and across it, so it can land in another BEV cell
(0.125 m): the BEV sees returns migrate along the ray, blur across it, and heights shift by the
vertical component of the move (centimetres), never the metre-scale height noise of a
feature-channel model. Intensity is not perturbed; a cell's mean intensity changes only as returns
enter and leave it.

Mask: the relative range-noise level at the cell for a reference target (``I = I_REF``),
``M = s * (S0 + S1 * R_cell) / (S0 + S1 * R_MAX)`` with ``R_cell`` the cell centre's distance and
``R_MAX`` the grid's far corner (35.8 m): a global, sensor-wide fault whose M spans the frame and
varies with range like the noise does. ``K = 100 * s * mean(g)``, solved exactly for ``s``; K up to
~70 % is reachable on any frame (s = 1).

Points (N, 4+): the jittered cloud (same rows, same order, extra columns unchanged), the grid mask,
extras ``bev`` / ``occupancy`` (the jittered cloud encoded at the recorded ``ground_z``),
``point_damage`` (M at each point's own planar range) and ``kept`` (all True).
BEV (2, 256, 256): an emulation of the same process: each occupied cell stands for the returns a
surface leaves in a cell at its range (``n(r) = returns_10m * 10 m / R``, at least 1, at most
``N_SUB_MAX`` = 3; ``returns_10m`` is the cloud's own when the params were drawn on points, else
:data:`corruptkit.lidar._points.RETURNS_10M`), spread over the cell, at its height above a ground
``SENSOR_HEIGHT`` below the sensor and with its intensity; they are jittered with the same noise
model (the range sigma from the cell's centre range, height and intensity; the elevation jitter's
horizontal part, under 1 cm, left out) and re-encoded (max height, mean intensity), so readings move
between neighbouring cells along and across the ray and a cell empties only when all its returns
leave it. What is random differs from the point form's draws, so the two forms agree in statistics
(occupancy growth, lost cells), not cell by cell.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import _normal_lut8, new_noise_seed, random_bytes, scratch
from corruptkit.datasets.bev import GRID_SIZE, MAX_RANGE_M, PX_PER_M, cell_centres, normalised_range
from corruptkit.errors import SeverityError
from corruptkit.inputs import is_points
from corruptkit.lidar import _points
from corruptkit.lidar._grid import grid
from corruptkit.mode import ApplyResult, Mode
from corruptkit.params import Int, Num, Opt
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target

#: Range noise at s = 1: sigma = S0 + S1 * R metres for a reference target.
S0, S1 = 0.05, 0.002
#: Angular (azimuth and elevation) jitter at s = 1, radians (0.2 deg).
ANGLE = math.radians(0.2)
#: Intensity factor f(I) = sqrt(I_REF / max(I, I_FLOOR)), clipped to [F_MIN, F_MAX].
I_REF, I_FLOOR, F_MIN, F_MAX = 0.3, 0.02, 0.5, 3.0
#: BEV form: height of the sensor above the ground (KITTI's HDL-64E: 1.73 m).
SENSOR_HEIGHT = 1.73
#: BEV form: an occupied cell stands for n(r) returns, the returns a surface leaves in a cell at that
#: range (:func:`corruptkit.lidar._points.expected_returns`, from the sensor's ``returns_10m``),
#: capped here: beyond 3 a cell hardly ever empties. On the ray-cast synthetic scene this cap matches
#: the jittered points' occupancy growth (1.20 / 1.20, 1.39 / 1.37 at K = 20, 40) and lost cells
#: (0.098 / 0.097 at K = 40) best (2 under-spreads, 4 over-spreads). A geometric N with mean n(r)
#: (range_dropout's law) matches the real scans' lost cells better (KITTI 0.060 against the points'
#: 0.077; round(n(r)): 0.029) but under-spreads on every frame (occupancy growth at K = 60: KITTI
#: 1.21, nuScenes 1.32, synthetic 1.27 against the points' 1.27, 1.45, 1.51; round(n(r)): 1.33,
#: 1.44, 1.43), so the rounded mean stays.
N_SUB_MAX = 3
def noise_level(r: np.ndarray) -> np.ndarray:
    """g(r) = min(1, (S0 + S1 R) / (S0 + S1 R_MAX)) of a normalised planar range ``r``, float32."""
    g = np.asarray(r, np.float32) * np.float32(S1 * MAX_RANGE_M / _NORM)
    g += np.float32(S0 / _NORM)
    return np.minimum(g, 1.0, out=g)


_NORM = S0 + S1 * MAX_RANGE_M  # the range-noise sigma at the grid's far corner at s = 1, metres


@functools.cache
def _level_grid() -> tuple[np.ndarray, float]:
    g = noise_level(normalised_range())
    g.setflags(write=False)
    return g, float(np.mean(g, dtype=np.float64))


@functools.cache
def _normal_lut() -> np.ndarray:
    return _normal_lut8().reshape(256)


def _normals(n: int, noise_seed: int, scales: tuple[float, float, float], out: Sequence[np.ndarray] | None = None) -> list[np.ndarray]:
    """Three (n,) float32 normal fields, each times its scale: one random byte per sample through a
    256-level inverse-CDF table (tails cut at 2.9 sigma, exact unit variance; ``cv2.LUT``), written
    into ``out`` (three float32 (1, n)) or per-thread work arrays."""
    bits = random_bytes(3 * n, noise_seed).reshape(3, 1, n)
    lut = _normal_lut()
    # per-thread work arrays: fresh cloud-sized temporaries cost more in page faults than the lookup
    dst = scratch("feature_noise.normals", (3, 1, n), np.float32) if out is None else out
    return [cv2.LUT(bits[k], (lut * np.float32(sc)).reshape(1, 256), dst=dst[k]).reshape(n) for k, sc in enumerate(scales)]


def _contiguous(v: np.ndarray, out: np.ndarray) -> np.ndarray:
    np.copyto(out, v)
    return out


def jitter(
    x: np.ndarray, y: np.ndarray, h: np.ndarray, intensity: np.ndarray, s: float, noise_seed: int, out: np.ndarray | None = None
) -> tuple[np.ndarray, ...]:
    """The measured positions of returns under the fault.

    Args:
        x, y, h: (n,) float32 true positions in the sensor frame (metres).
        intensity: (n,) float32 in [0, 1].
        s: severity in [0, 1].
        noise_seed: seed of the (3, n) normals (range, azimuth, elevation).
        out: float32 (3, n) rows to write x', y', z' into; row i may be the i-th of ``x``, ``y``,
            ``h`` itself (overwritten); by default per-thread work arrays.

    Returns:
        x', y', z' and the true planar range of each return, float32 (n,) each (work arrays valid
        until the next call on this thread, or the rows of ``out``).
    """
    n = x.shape[0]
    buf = lambda name: scratch(f"feature_noise.{name}", (n,), np.float32)  # noqa: E731
    # contiguous copies where strided: each coordinate is read several times, and a strided column
    # costs 3x a pass (each is last read before, or by, the operation that writes its primed value)
    x, y, h = (v if v.flags.c_contiguous else _contiguous(v, buf(name)) for v, name in ((x, "x"), (y, "y"), (h, "h")))
    z_r, d_az, d_el = _normals(n, noise_seed, (1.0, s * ANGLE, s * ANGLE))
    # planar and 3-D range by numpy's squares, sum and root: IEEE operations, so the same bits
    # wherever the arrays lie (cv2.magnitude, half the time, rounds differently with the buffers'
    # alignment: same seed, other bytes after another call; tests/test_determinism.py)
    rho = np.square(x, out=buf("rho"))
    t = buf("t")
    rho += np.square(y, out=t)
    k = np.square(h, out=buf("k"))
    k += rho
    np.sqrt(k, out=k)
    np.sqrt(rho, out=rho)
    np.maximum(k, np.float32(1e-3), out=k)
    # relative range error dR / R = z * f(I) * s * (S0 / R + S1): k = 1 + dR / R moves the point along its ray
    np.divide(np.float32(s * S0), k, out=k)
    k += np.float32(s * S1)
    # f(I) for I in [0, 1]: the floor at I_REF / F_MAX^2 (1/30) is the clip at F_MAX (and covers
    # I_FLOOR); the clip at F_MIN binds only above I = I_REF / F_MIN^2 = 1.2
    f = np.maximum(intensity, np.float32(I_REF / F_MAX**2), out=buf("f"))
    np.divide(np.float32(I_REF), f, out=f)
    np.sqrt(f, out=f)
    k *= f
    k *= z_r
    k += np.float32(1.0)
    # elevation jitter turns the ray in its vertical plane: its horizontal part is d_el * h / rho
    tilt = np.maximum(rho, np.float32(1e-3), out=f)
    np.divide(d_el, tilt, out=tilt)
    tilt *= h
    np.subtract(k, tilt, out=tilt)
    # x' = x tilt - d_az y, y' = y tilt + d_az x: both turns first (x and y may be overwritten by x', y')
    np.multiply(d_az, y, out=t)
    np.multiply(d_az, x, out=d_az)
    x2 = np.multiply(x, tilt, out=buf("x2") if out is None else out[0])
    x2 -= t
    y2 = np.multiply(y, tilt, out=tilt if out is None else out[1])
    y2 += d_az
    z2 = np.multiply(h, k, out=k if out is None else out[2])
    z2 += np.multiply(d_el, rho, out=t)
    return x2, y2, z2, rho


#: BEV form: where in its cell the j-th of a cell's n = 1, 2, 3 returns sits, in cells from its
#: centre (forward, left; spread over the cell), row n; slots a cell does not use sit far behind the
#: sensor, so they fall outside the grid.
_Q, _FAR = 0.25, -1.0e4
_SUB_X = np.array([[_FAR] * 3, [0, _FAR, _FAR], [_Q, -_Q, _FAR], [_Q, -_Q, 0]], np.float32)
_SUB_Y = np.array([[0] * 3, [0, 0, 0], [_Q, -_Q, 0], [_Q, 0, -_Q]], np.float32)
_PAD = GRID_SIZE + 2  # a one-cell border collects what leaves the grid


@functools.cache
def _centres() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell centres in cells (8 x, 8 y: forward, left) and their planar range in metres, float32 (65536,)."""
    cx, cy = cell_centres()
    return (PX_PER_M * cx).ravel().astype(np.float32), (PX_PER_M * cy).ravel().astype(np.float32), np.hypot(cx, cy).ravel().astype(np.float32)


@functools.lru_cache(maxsize=4)
def _returns_map(returns_10m: float) -> np.ndarray:
    """n(r) = min(N_SUB_MAX, round(expected returns)) of every cell, intp (65536,)."""
    n = np.rint(_points.expected_returns(grid().r_flat, returns_10m))
    return np.minimum(n, N_SUB_MAX).astype(np.intp)  # expected_returns is >= 1


@functools.lru_cache(maxsize=4)
def _cell_table(returns_10m: float) -> np.ndarray:
    """What a BEV call needs of every cell, one 32-byte row each, float32 (65536, 8) (read-only): the
    x of its N_SUB_MAX pseudo-return slots, then their y (in cells: the centre plus its n(r)'s in-cell
    offsets, unused slots far behind the sensor), the centre's planar range (metres) and its square.
    A call gathers the rows of its occupied cells (32-byte rows: numpy's fast copy path, ~5x a
    gather of 12-byte rows) and transposes them into slot-major rows."""
    n = _returns_map(returns_10m)
    cx, cy, rho = _centres()
    table = np.zeros((GRID_SIZE * GRID_SIZE, 8), np.float32)
    table[:, :N_SUB_MAX] = np.take(_SUB_X, n, axis=0) + cx[:, None]
    table[:, N_SUB_MAX : 2 * N_SUB_MAX] = np.take(_SUB_Y, n, axis=0) + cy[:, None]
    table[:, 6] = rho
    table[:, 7] = np.square(rho)
    table.setflags(write=False)
    return table


def _occupied(x: np.ndarray) -> np.ndarray:
    """Flat indices of the occupied cells of a checked (2, 256, 256) BEV (any channel non-zero, as
    :func:`corruptkit.datasets.bev.occupancy_of`): channel by channel into one work array."""
    occ = np.not_equal(x[0], 0.0, out=scratch("feature_noise.occ", (GRID_SIZE, GRID_SIZE), np.bool_))
    occ |= np.not_equal(x[1], 0.0, out=scratch("feature_noise.occ1", (GRID_SIZE, GRID_SIZE), np.bool_))
    return np.flatnonzero(occ)


def _bev_returns(x: np.ndarray, returns_10m: float) -> tuple[np.ndarray, ...]:
    """The pseudo-returns an occupied-cell BEV stands for, in N_SUB_MAX slots per occupied cell of
    which the first n = min(N_SUB_MAX, round(n(r))) are used (the others lie far outside the grid),
    slot-major: x, y in cells (8 x, 8 y), float32 (N_SUB_MAX, n_occ) each (column j: the j-th
    occupied cell's slots), then per cell (n_occ,): its z (ground at z = -SENSOR_HEIGHT), the flat
    cell index, the centre's planar range (metres) and its square. All but the cells are work arrays
    (valid until the next call on this thread)."""
    occ = _occupied(x)
    n = occ.size
    # np.take, not fancy indexing: ~6x faster for these row gathers (mode="clip": unbuffered with out=)
    rows = np.take(_cell_table(float(returns_10m)), occ, axis=0, out=scratch("feature_noise.rows", (n, 8), np.float32), mode="clip")
    t = cv2.transpose(rows, dst=scratch("feature_noise.table", (8, n), np.float32)) if n else rows.T
    pz = np.take(x.reshape(2, -1)[0], occ, out=scratch("feature_noise.pz", (n,), np.float32), mode="clip")
    pz -= np.float32(SENSOR_HEIGHT)
    return t[:N_SUB_MAX], t[N_SUB_MAX : 2 * N_SUB_MAX], pz, occ, t[6], t[7]


def _bev_form(x: np.ndarray, s: float, noise_seed: int, returns_10m: float) -> np.ndarray:
    """The BEV emulation: the pseudo-returns of :func:`_bev_returns` jittered with the noise model of
    :func:`jitter`, with the range sigma from their cell's centre range, height and intensity (so it
    is computed once per cell) and without the elevation jitter's horizontal part (under 1 cm), and
    re-encoded."""
    px, py, z, occ, rho, rho2 = _bev_returns(x, returns_10m)
    if occ.size == 0:
        return np.zeros((2, GRID_SIZE, GRID_SIZE), np.float32)
    intensity = np.take(x.reshape(2, -1)[1], occ)
    R = np.square(z)  # the cell's 3-D range, float32
    R += rho2
    np.sqrt(R, out=R)
    f = np.maximum(intensity, np.float32(I_FLOOR))
    np.divide(np.float32(I_REF), f, out=f)
    np.sqrt(f, out=f)
    np.clip(f, F_MIN, F_MAX, out=f)
    rel = np.divide(np.float32(s * S0), R, out=R)  # relative range sigma, per cell
    rel += np.float32(s * S1)
    rel *= f
    shape, size = px.shape, px.size
    # the normals' work array holds (d_az, d_el, z_r): once d_az and d_el are spent, their 8 bytes a
    # return hold the encoder's intp cells (fewer distinct work arrays: this form runs between
    # cloud-sized calls that evict them from the cache)
    work = scratch("feature_noise.bev_work", (3, 1, size), np.float32)
    z_r, d_az, d_el = (v.reshape(shape) for v in _normals(size, noise_seed, (1.0, s * ANGLE, s * ANGLE), out=(work[2], work[0], work[1])))
    # slot-major rows: per-cell values broadcast along each row; in place on the work arrays:
    # x' = x k - d_az y, y' = y k + d_az x, z' = k z + d_el rho
    k = np.multiply(z_r, rel, out=z_r)
    k += np.float32(1.0)
    turn_y = np.multiply(d_az, py, out=scratch("feature_noise.turn", shape, np.float32))
    np.multiply(d_az, px, out=d_az)  # d_az x, the turn's part along y
    mx = np.multiply(px, k, out=px)
    mx -= turn_y
    my = np.multiply(py, k, out=py)
    my += d_az
    mz = np.multiply(k, z, out=k)
    d_el *= rho
    mz += d_el
    return _encode(mx, my, mz, intensity, work[:2].reshape(-1).view(np.intp).reshape(shape))


def _encode(x8: np.ndarray, y8: np.ndarray, z: np.ndarray, intensity: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """The paper's BEV of returns at (x8, y8) cells forward / left and height z (ground at z =
    -SENSOR_HEIGHT), float32 (N_SUB_MAX, n_occ) each, column j carrying ``intensity[j]``: max height
    and mean intensity per cell, with the encoder's binning (row = 255 - floor(8 x), col =
    floor(128 - 8 y)). ``cell`` is an intp work array of their shape (overwritten)."""
    # padded row 1 + (255 - floor(x8)) = floor(257 - x8) and column 1 + floor(128 - y8) = floor(129 - y8)
    # (the two differ only where x8 or y8 is an integer exactly); truncation is floor on the grid and
    # whatever leaves the grid lands in the border: clipped to [0, 257] before the truncation, which
    # is the truncation clipped. The padded flat cell row * 258 + col is formed in float32 (integers
    # below 2^17: exact, so cv2.scaleAdd's one pass gives the same values) and converted once
    # (float32 -> intp conversions are the slow pass)
    np.subtract(np.float32(GRID_SIZE + 1), x8, out=x8)
    np.clip(x8, np.float32(0.0), np.float32(_PAD - 1), out=x8)
    np.trunc(x8, out=x8)
    np.subtract(np.float32(GRID_SIZE // 2 + 1), y8, out=y8)
    np.clip(y8, np.float32(0.0), np.float32(_PAD - 1), out=y8)
    np.trunc(y8, out=y8)
    flat = x8.reshape(1, -1)
    cv2.scaleAdd(flat, float(_PAD), y8.reshape(1, -1), dst=flat)
    np.copyto(cell, x8, casting="unsafe")
    h = np.add(z, np.float32(SENSOR_HEIGHT), out=z)  # heights below the ground count as 0: top starts at 0
    # accumulate into one reused grid-sized work array (np.add.at sums in input order, as np.bincount
    # does): the max height, copied out, then the counts; fresh grid-sized arrays every call cost
    # more in page faults than the sums
    acc = scratch("feature_noise.top", (_PAD * _PAD,), np.float32)
    acc[:] = 0.0
    cells = cell.reshape(-1)  # flat: numpy 2.4's ufunc.at broadcasts values over a 2-D index wrongly
    np.maximum.at(acc, cells, h.reshape(-1))
    bev = np.empty((2, GRID_SIZE, GRID_SIZE), np.float32)
    inner = (slice(1, -1), slice(1, -1))
    bev[0] = acc.reshape(_PAD, _PAD)[inner]
    counts = acc
    # an empty cell divides 0 by 1e-30 (0); c returns give c + 1e-30 = c exactly (far below half an ulp)
    counts[:] = np.float32(1e-30)
    np.add.at(counts, cells, np.float32(1.0))
    sums = scratch("feature_noise.sums", (_PAD * _PAD,), np.float32)
    sums[:] = 0.0
    for row in cell:  # slot by slot: the cells' intensities, in the order of the flat cells
        np.add.at(sums, row, intensity)
    # cv2.divide: the IEEE quotient (the same bits as np.divide), ~3x faster on the strided inner views
    cv2.divide(sums.reshape(_PAD, _PAD)[inner], counts.reshape(_PAD, _PAD)[inner], dst=bev[1])
    return bev


def _returns_10m(cols: np.ndarray) -> float:
    """:func:`corruptkit.lidar._points.estimate_returns_10m` of a cloud from its contiguous columns
    (float32 (C, N), ``cols[0]`` x; the columns :meth:`FeatureNoise.apply` jitters, made once for
    both): the same value bit for bit, without the strided copy of x."""
    return _points.returns_10m_of_columns(cols)


#: The cloud's columns the sampler made, handed to the kernel that follows it (:func:`_recall_columns`).
_HANDOFF = _points.Handoff()


def _columns(pts: np.ndarray) -> np.ndarray:
    """The cloud's columns, contiguous, float32 (C, N), in this thread's work array (one blocked
    transpose; strided column passes read the whole cloud)."""
    _HANDOFF.made()  # the work array's contents change
    return cv2.transpose(pts, dst=scratch("feature_noise.cols", pts.shape[::-1], np.float32))


def _recall_columns(pts: np.ndarray, noise_seed: int) -> np.ndarray:
    """:func:`_columns` of ``pts``: the sampler's (:class:`corruptkit.lidar._points.Handoff`), else
    transposed now; either way the same values. Taken once: ``apply`` overwrites them."""
    cols = _HANDOFF.take(pts, noise_seed)
    return _columns(pts) if cols is None else cols


@register_mode("lidar/feature_noise")
class FeatureNoise(Mode):
    params_schema = {
        "strength": Num(0.0, 1.0),
        "noise_seed": Int(0, 2**63 - 1),
        "returns_10m": Num(*_points.RETURNS_10M_RANGE),
        "ground_z": Opt(Num(-100.0, 100.0)),
    }

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None, ground_z: float | None = None) -> dict[str, Any]:
        noise_seed = new_noise_seed(rng)
        mean_g = _level_grid()[1]
        K = draw_target(FeatureNoise.spec.train_K, rng, K_target, (0.0, 100.0 * mean_g))
        s = K / (100.0 * mean_g)
        if s > 1.0 + 1e-9:
            raise SeverityError(FeatureNoise.qualified, K, (0.0, 100.0 * mean_g))
        _HANDOFF.drop()
        if not is_points(x):
            return {"strength": min(s, 1.0), "noise_seed": noise_seed, "returns_10m": _points.RETURNS_10M, "ground_z": None}
        cols = _columns(x)
        params = {
            "strength": min(s, 1.0),
            "noise_seed": noise_seed,
            # the sensor's returns per cell, which the BEV form's emulation needs (a BEV has the default)
            "returns_10m": _returns_10m(cols),
            "ground_z": _points.ground_of(x, ground_z),
        }
        # ck.corrupt applies these params to this array next: the kernel jitters these columns
        _HANDOFF.give(x, noise_seed, cols)
        return params

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> ApplyResult:
        s, seed = float(params["strength"]), int(params["noise_seed"])
        mask = _level_grid()[0] * np.float32(s)
        if is_points(x):
            # the cloud's columns, contiguous (the sampler's, or one blocked transpose): jitter reads
            # them and writes x', y', z' back over them, and the transpose back is the output cloud,
            # its other columns unchanged
            cols = _recall_columns(x, seed)
            pts = _points.checked_points(x, cols)
            g = params["ground_z"]
            if g is None:
                raise ValueError("params['ground_z'] must be a finite number for a point cloud (z of the ground in the sensor frame); got None")
            if s == 0.0:
                data = pts.copy()
                rho = np.hypot(pts[:, 0], pts[:, 1])
            else:
                *_, rho = jitter(cols[0], cols[1], cols[2], cols[3], s, seed, out=cols[:3])
                data = cv2.transpose(cols)
            # M at each return's own planar range
            damage = np.multiply(rho, np.float32(s * S1 / _NORM))
            damage += np.float32(s * S0 / _NORM)
            np.minimum(damage, np.float32(s), out=damage)
            # encode_bev(data)'s encoding, bit-identical, binned from the columns (contiguous: cols
            # holds data's columns, and cols.T is data with its columns contiguous)
            bev, occupancy = _points.encode_cells(cols.T, _points.cells_of(data, cols), float(g))
            keep = np.ones(pts.shape[0], bool)
            return data, mask, {"bev": bev, "occupancy": occupancy, "point_damage": damage, "kept": keep}
        if s == 0.0:
            return x.copy(), mask
        return _bev_form(x, s, seed, float(params["returns_10m"])), mask
