"""LiDAR ``local_speckle``: clouds of airborne dust (or insects) that echo and hide what lies behind.

Physical fault: 2-5 drifting dust clouds sit in the field of view, each an oriented Gaussian
density ``rho`` in [0, 1] (cut to compact support at 2 sigma). A beam crossing dust is intercepted
by a particle with the Beer-Lambert probability ``1 - exp(-tau)``, ``tau`` the optical depth it has
crossed, ``tau(R) = beta * integral_0^R rho dR'`` along the ray from the sensor (``beta`` the dense
dust's extinction coefficient per metre; visibility ``~3 / beta``). Inside a cloud the beams that
cross a cell meet the dust it holds, so an intercepted cell there shows a weak dust echo (dense
clusters of faint returns where the cloud is optically thick); beyond the cloud an intercepted ray
never reaches the surface, so an occupied cell behind the dust loses its return (the shadow).
A single-return sensor reports the first echo: a dust echo replaces any true return of its cell.
The extinction is Beer-Lambert's, as in the fog model of Hahner et al. (ICCV 2021, "Fog simulation
on real LiDAR point clouds"); visibility 3 / beta follows Koschmieder's law (2.5-10 m here: dense dust).

Mask: the probability that the ray to the cell is intercepted by dust, ``1 - exp(-tau)``, inside the
clouds and on occupied cells of their shadows; 0 elsewhere (in front of the dust, and on empty
cells of the shadow, which hold nothing to hide). Every cell is damaged with exactly its mask value:
one uniform per cell, an echo when it falls below the in-cloud part, the return hidden when it falls
below the shadow part. ``tau`` is computed on a polar lattice (96 azimuths x 64 ranges, 1.9 deg x
0.56 m: the ray integral is a cumulative sum along range), resampled bilinearly at the centres of
4 x 4 cell blocks and upsampled 4x: the map is linear and fixed, so K is a dot product with the
lattice values and the blobs' common size is solved exactly on the lattice.

Departure from Table S2: the paper gates its dust to empty cells and thins it with the
range-modulated Bernoulli rule (peak 1-3 %); dust is a scatterer with an optical depth, not
range-modulated noise, so here its echoes follow Beer-Lambert and it also hides what is behind it.

BEV (2, 256, 256): echo cells get a dust return (height and intensity in ``_returns.DUST``'s
ranges), hidden cells are emptied.
Points (N, 4+): the same cells, decided on the clean cloud's occupancy: every point in an echo or a
hidden cell is dropped, an echo cell gets one dust point; ``point_damage`` is M at each kept
point's cell and 1 for dust.
"""

from __future__ import annotations

import functools
import math
import struct
from typing import Any, NamedTuple

import cv2
import numpy as np

from corruptkit._kernels import last_result, new_noise_seed, scratch
from corruptkit.datasets.bev import MAX_RANGE_M, PX_PER_M
from corruptkit.errors import SeverityError
from corruptkit.inputs import is_points
from corruptkit.lidar import _points
from corruptkit.lidar._grid import GRID_SIZE, N_CELLS
from corruptkit.lidar._returns import DUST
from corruptkit.mode import ApplyResult, Mode
from corruptkit.params import Int, Num, Opt, Seq
from corruptkit.registry import register_mode
from corruptkit.severity import SOLVE_TOLERANCE, draw_target, solve_strength

N_BLOBS = (2, 5)
#: Blob envelope is cut at this many standard deviations.
TRUNCATE = 2.0
#: Largest common blob scale (cells per unit of a blob's relative sigma): covers the whole grid.
SCALE_MAX = 2048.0
#: Extinction coefficient of the densest dust, per metre (visibility 3 / beta: 10 m down to 2.5 m).
BETA_RANGE = (0.3, 1.2)
#: Polar lattice: azimuths over the front half-plane, ranges out to the grid's far corners.
N_AZ, N_RANGE = 96, 64
_D_AZ, _D_R = math.pi / N_AZ, MAX_RANGE_M / N_RANGE
_E_T = math.exp(-0.5 * TRUNCATE**2)
_BLOCK = 4  # the polar lattice is resampled at the centres of 4 x 4 cell blocks, then upsampled 4x
_NB = GRID_SIZE // _BLOCK
_Q = 32  # cv2.remap resolves positions to 1/32 of a node: the block map is built on that grid
_CELLS, _LOOK = 2, 3


def _blob_axes(blob: list[float]) -> tuple[float, float, float, float, float, float]:
    row, col, a_major, a_minor, angle, amp = (float(v) for v in blob)
    if not (a_major > 0 and a_minor > 0 and 0 < amp <= 1):
        raise ValueError(f"params['blobs'] entries must be [row, col, a_major > 0, a_minor > 0, angle, 0 < amp <= 1]; got {blob}")
    return row, col, a_major, a_minor, angle, amp


@functools.cache
def _nodes() -> tuple[np.ndarray, np.ndarray]:
    """Grid (row, col) coordinates, in cells, of the polar lattice nodes, float32 (N_RANGE, N_AZ) each."""
    rng = (np.arange(N_RANGE) + 0.5) * _D_R
    az = -0.5 * math.pi + (np.arange(N_AZ) + 0.5) * _D_AZ
    x = rng[:, None] * np.cos(az)[None, :]
    y = rng[:, None] * np.sin(az)[None, :]
    row = (GRID_SIZE - 0.5 - PX_PER_M * x).astype(np.float32)  # cell centre of row i: x = (255.5 - i) / 8
    col = (GRID_SIZE / 2 - 0.5 - PX_PER_M * y).astype(np.float32)
    return row, col


@functools.cache
def _block_map() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where each 4 x 4 block centre lies on the polar lattice: cv2.remap maps (azimuth and range
    node coordinates, float32 (64, 64), multiples of 1/32 so cv2's bilinear weights are exact), and
    the four nodes (flat indices, intp (4096, 4)) and weights (float64 (4096, 4)) they blend."""
    c = np.arange(_NB) * _BLOCK + _BLOCK / 2 - 0.5
    x = ((GRID_SIZE - 0.5 - c) / PX_PER_M)[:, None].repeat(_NB, 1)
    y = ((GRID_SIZE / 2 - 0.5 - c) / PX_PER_M)[None, :].repeat(_NB, 0)
    fr = np.round(np.clip(np.hypot(x, y) / _D_R - 0.5, 0.0, N_RANGE - 1.0) * _Q) / _Q
    fa = np.round(np.clip((np.arctan2(y, x) + 0.5 * math.pi) / _D_AZ - 0.5, 0.0, N_AZ - 1.0) * _Q) / _Q
    r0, a0 = np.floor(fr).astype(np.intp).ravel(), np.floor(fa).astype(np.intp).ravel()
    tr, ta = fr.ravel() - r0, fa.ravel() - a0
    r1, a1 = np.minimum(r0 + 1, N_RANGE - 1), np.minimum(a0 + 1, N_AZ - 1)
    idx = np.stack([r0 * N_AZ + a0, r0 * N_AZ + a1, r1 * N_AZ + a0, r1 * N_AZ + a1], -1)
    w = np.stack([(1 - tr) * (1 - ta), (1 - tr) * ta, tr * (1 - ta), tr * ta], -1)
    return fa.astype(np.float32), fr.astype(np.float32), idx, w


@functools.cache
def _remap_maps() -> tuple[np.ndarray, np.ndarray]:
    """:func:`_block_map`'s cv2.remap maps in cv2's own fixed-point form (``cv2.convertMaps``: whole
    node and 1/32 fraction, which is what remap turns float maps into on every call): the same
    blocks, bit for bit, without the conversion."""
    map_a, map_r, _, _ = _block_map()
    return cv2.convertMaps(map_a, map_r, cv2.CV_16SC2)


def _up(parts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polar lattice values float32 (N_RANGE, N_AZ, 2) -> the grid, float32 (256, 256) per channel:
    resampled at the block centres, then upsampled 4x (both bilinear, cv2 half-pixel centres)."""
    nodes, fractions = _remap_maps()
    blocks = cv2.remap(parts, nodes, fractions, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    up = lambda b: cv2.resize(b, (GRID_SIZE, GRID_SIZE), interpolation=cv2.INTER_LINEAR)  # noqa: E731
    return up(np.ascontiguousarray(blocks[..., 0])), up(np.ascontiguousarray(blocks[..., 1]))


#: Bilinear weights of cv2's 4x upsampling (half-pixel centres): rows 4j..4j+3 sit at j - 3/8, -1/8,
#: +1/8, +3/8 of block j, so they weigh (5/8, 7/8, 7/8, 5/8) on block j, the first two 3/8 and 1/8
#: on block j - 1, the last two 1/8 and 3/8 on block j + 1 (columns: to itself, the one before, after).
_PHASE_W = np.array([[0.625, 0.375, 0.0], [0.875, 0.125, 0.0], [0.875, 0.0, 0.125], [0.625, 0.0, 0.375]], np.float32)


def _fold(t: np.ndarray, axis: int) -> np.ndarray:
    """Sum the (to itself, to the one before, to the one after) shares of ``t`` (..., 3 on ``axis``)
    into the blocks; the replicated border folds the missing neighbours' shares into the edge blocks."""
    w, down, up = (np.take(t, k, axis=axis) for k in range(3))
    w = w.copy()
    if axis == 1:
        w[:-1] += down[1:]
        w[0] += down[0]
        w[1:] += up[:-1]
        w[-1] += up[-1]
    else:
        w[:, :-1] += down[:, 1:]
        w[:, 0] += down[:, 0]
        w[:, 1:] += up[:, :-1]
        w[:, -1] += up[:, -1]
    return w


def _adjoint_blocks(cells: np.ndarray) -> np.ndarray:
    """Transpose of cv2's 4x bilinear upsampling (replicated border), float32 (256, 256) -> (64, 64):
    ``sum(up(E) * cells) == sum(E * _adjoint_blocks(cells))``."""
    rows = _fold(np.matmul(_PHASE_W.T, cells.reshape(_NB, _BLOCK, GRID_SIZE)), axis=1)  # (64, 256)
    return _fold(rows.reshape(_NB, _NB, _BLOCK) @ _PHASE_W, axis=2)


def _phase_sums(x0: np.ndarray, x1: np.ndarray, x2: np.ndarray, x3: np.ndarray, axis: int) -> np.ndarray:
    """:func:`_fold` of the four phases of a 0/1 map in eighths, as integers (int16): block j gets
    5, 7, 7, 5 of its own rows, 1, 3 of the last two of block j - 1, 3, 1 of the first two of j + 1."""
    own = x0 + x3
    own *= 5
    mid = x1 + x2
    mid *= 7
    own += mid
    down = x3 * 3  # to the block after
    down += x2
    up = x0 * 3  # to the block before
    up += x1
    a = (slice(None),) * axis
    own[(*a, slice(1, None))] += down[(*a, slice(None, -1))]
    own[(*a, slice(-1, None))] += down[(*a, slice(-1, None))]
    own[(*a, slice(None, -1))] += up[(*a, slice(1, None))]
    own[(*a, slice(0, 1))] += up[(*a, slice(0, 1))]
    return own


def _adjoint_blocks_of(occupied: np.ndarray) -> np.ndarray:
    """:func:`_adjoint_blocks` of a bool (256, 256) map in integer arithmetic (the weights are
    eighths, so every sum is a small integer in sixty-fourths): the same float32 values, exactly."""
    rows = occupied.view(np.uint8).reshape(_NB, _BLOCK, GRID_SIZE)
    # the row sums are at most 32 (5 + 7 + 7 + 5 + 3 + 1 + 3 + 1): uint8 holds them, on the grid's own bytes
    rows = _phase_sums(rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], axis=0).astype(np.int16)  # (64, 256)
    cols = rows.reshape(_NB, _NB, _BLOCK)
    blocks = _phase_sums(cols[..., 0], cols[..., 1], cols[..., 2], cols[..., 3], axis=1).astype(np.float32)
    blocks *= np.float32(1.0 / 64.0)
    return blocks


def _adjoint(cells: np.ndarray) -> np.ndarray:
    """Polar lattice weights W with ``sum(up(L) * cells) == dot(W, L)``, float32 (N_RANGE * N_AZ,),
    for a (256, 256) weight map ``cells`` (the occupancy, or ones)."""
    blocks = (_adjoint_blocks_of(cells) if cells.dtype == np.bool_ else _adjoint_blocks(cells.astype(np.float32))).ravel()
    idx, w = _block_corners()
    # each corner's share of every block (float64, as bincount sums), corner after corner
    return np.bincount(idx, weights=(w * blocks.astype(np.float64)).ravel(), minlength=N_RANGE * N_AZ).astype(np.float32)


@functools.cache
def _block_corners() -> tuple[np.ndarray, np.ndarray]:
    """:func:`_block_map`'s nodes and weights corner-major: flat intp (4 * 4096,) and float64 (4, 4096)."""
    _, _, idx, w = _block_map()
    return np.ascontiguousarray(idx.T).ravel(), np.ascontiguousarray(w.T)


@functools.cache
def _adjoint_all() -> np.ndarray:
    return _adjoint(np.ones((GRID_SIZE, GRID_SIZE), np.float32))


def _blob_key(blobs: list[list[float]]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in blob) for blob in blobs)


class _Blobs(NamedTuple):
    """The blobs on the polar lattice at unit scale (:func:`_blob_lattice`).

    Attributes:
        half_q: float32 (n_blobs * N_RANGE * N_AZ,), read-only: half the squared Mahalanobis distance
            of every lattice node to each blob at unit scale, blob after blob.
        log_amp: float32 (n_blobs,): the log of each amplitude over the bump's normaliser.
        amp_cut: float32 (n_blobs,): that amplitude times the cut level (the density subtracts it).
    """

    half_q: np.ndarray
    log_amp: np.ndarray
    amp_cut: np.ndarray


class _Support(NamedTuple):
    """The (blob, node) pairs that can hold dust up to a scale (:func:`_support`), blob after blob and
    node after node: each pair's ``half_q``, its blob's ``log_amp`` and ``amp_cut`` (float32), and
    its node (flat lattice index, intp)."""

    half_q: np.ndarray
    log_amp: np.ndarray
    amp_cut: np.ndarray
    node: np.ndarray
    area: float  # scale^2 up to which every pair with dust is held


@functools.lru_cache(maxsize=8)
def _blob_lattice(blobs: tuple[tuple[float, ...], ...]) -> _Blobs:
    """The blobs' :class:`_Blobs` (cached: the sampler and the kernel ask for the same ones)."""
    row, col = _nodes()
    axes = [_blob_axes(list(blob)) for blob in blobs]
    # all blobs at once (the same float32 operations per node, one pass each over the stack)
    coef = np.array([[r0, c0, math.cos(ang) / a_maj, math.sin(ang) / a_maj, math.cos(ang) / a_min, math.sin(ang) / a_min] for r0, c0, a_maj, a_min, ang, _ in axes], np.float32)
    coef = coef.T[:, :, None, None]  # (6, n_blobs, 1, 1)
    dr = np.subtract(row, coef[0])
    dc = np.subtract(col, coef[1])
    u = dr * coef[2]
    u += dc * coef[3]
    v = dc * coef[4]
    v -= dr * coef[5]
    u *= u
    v *= v
    u += v
    u *= np.float32(0.5)
    u = u.reshape(-1)
    u.setflags(write=False)
    amp = [v[5] / (1.0 - _E_T) for v in axes]
    return _Blobs(u, np.array([math.log(v) for v in amp], np.float32), np.array([v * _E_T for v in amp], np.float32))


def _support(blobs: _Blobs, area: float) -> _Support:
    """The (blob, node) pairs of ``blobs`` with dust at some scale^2 up to ``area``.

    A blob's bump is non-zero where ``q < (TRUNCATE s)^2``, i.e. ``half_q < 2 s^2``; pairs up to 0.1 %
    beyond are kept too (far more than float32 rounding can move the cut), so every pair with dust
    is held and the others add exact zeros."""
    sel = np.flatnonzero(blobs.half_q < np.float32(0.5 * TRUNCATE**2 * 1.001 * area))
    k, node = np.divmod(sel, N_RANGE * N_AZ)  # the blob and the node of each pair
    return _Support(blobs.half_q[sel], blobs.log_amp[k], blobs.amp_cut[k], node, area)


def _density(support: _Support, scale: float) -> tuple[np.ndarray, slice]:
    """Dust density min(1, sum_k amp_k * bump(q_k / scale^2)) on the lattice, float32 (N_RANGE, N_AZ),
    with ``q_k`` the squared Mahalanobis distance to blob k at unit scale, and the span of azimuth
    columns that hold any dust.

    Every blob at once on the pairs of ``support`` (which must hold ``scale``): the bumps where
    they can be non-zero, summed into their nodes (float64 sums in pair order, then float32), so the
    density is the same for every support that holds the scale; elsewhere it is exactly 0.
    """
    if scale <= 0:
        return np.zeros((N_RANGE, N_AZ), np.float32), slice(0, 0)
    if not scale**2 <= support.area:
        raise ValueError(f"the support holds scales up to {math.sqrt(support.area)}; got {scale}")
    t = np.multiply(support.half_q, np.float32(-1.0 / scale**2))
    t += support.log_amp  # amp * exp(-q / 2 s^2) as one exp
    np.exp(t, out=t)
    t -= support.amp_cut
    np.maximum(t, 0.0, out=t)
    rho = np.bincount(support.node, weights=t, minlength=N_RANGE * N_AZ).astype(np.float32).reshape(N_RANGE, N_AZ)
    live = np.flatnonzero(rho.any(axis=0))
    cols = slice(int(live[0]), int(live[-1]) + 1) if live.size else slice(0, 0)
    return np.minimum(rho, 1.0, out=rho), cols


@functools.cache
def _ray_integral() -> np.ndarray:
    """Lower-triangular (N_RANGE, N_RANGE) float32: ``L @ rho`` is the sum of ``rho`` from the
    sensor to each node along its azimuth, the node itself counted half (midpoint rule)."""
    L = np.tril(np.ones((N_RANGE, N_RANGE), np.float32))
    np.fill_diagonal(L, 0.5)
    return L


def interception(rho: np.ndarray, beta: float) -> np.ndarray:
    """``1 - exp(-tau)`` at every lattice node, ``tau = beta * integral rho dR`` from the sensor to
    the node (midpoint rule along each azimuth), float32 of ``rho``'s shape (N_RANGE, n_az)."""
    tau = _ray_integral() @ rho
    tau *= np.float32(-beta * _D_R)
    np.expm1(tau, out=tau)
    np.negative(tau, out=tau)
    return tau


#: The cloud binning the sampler hands to the kernel that follows it (:func:`_recall_cells`). The
#: solver's lattice evaluations are remembered by :func:`last_result` under "speckle.parts", keyed on
#: the params' exact bytes, so the kernel stays a pure function of its params.
_HANDOFF = _points.Handoff()


def _params_key(blobs: tuple[tuple[float, ...], ...] | bytes, scale: float, beta: float) -> bytes:
    """The exact bits of (blobs, scale, beta) (-0.0 and 0.0 differ); ``blobs`` may be given as
    :func:`_blobs_bytes` of them (a solver asks for many scales of the same blobs)."""
    head = blobs if isinstance(blobs, bytes) else _blobs_bytes(blobs)
    return head + _PAIR.pack(scale, beta)


def _blobs_bytes(blobs: tuple[tuple[float, ...], ...]) -> bytes:
    """The blobs' values as native float64 bytes, blob after blob."""
    return np.array([v for blob in blobs for v in blob], np.float64).tobytes()


_PAIR = struct.Struct("=dd")  # two native float64, as numpy lays them out


def _lattice_parts(support: _Support, scale: float, beta: float) -> tuple[np.ndarray, np.ndarray, slice]:
    """The interception probability ``m`` on the azimuth columns ``cols`` that hold dust, float32
    (N_RANGE, n_cols), its part inside the dust (``echo``, the same shape; ``m - echo`` lies behind
    it) and ``cols``, from the blobs' ``support`` (holding ``scale``)."""
    rho, cols = _density(support, scale)
    rho = rho[:, cols]  # the rays that cross no dust are not intercepted
    m = interception(rho, beta)
    return m, np.multiply(m, rho > 0), cols


def _parts(params: dict[str, Any]) -> np.ndarray:
    """The interception probability on the lattice split into the part inside the dust (echoes,
    channel 0) and the part behind it (shadow, channel 1), float32 (N_RANGE, N_AZ, 2): each node
    holds one of the two."""
    blobs, scale, beta = _blob_key(params["blobs"]), float(params["scale"]), float(params["beta"])
    m, echo, cols = last_result("speckle.parts", (), _params_key(blobs, scale, beta), lambda: _lattice_parts(_support(_blob_lattice(blobs), scale**2), scale, beta))
    parts = np.zeros((N_RANGE, N_AZ, 2), np.float32)
    parts[:, cols, 0] = echo
    np.subtract(m, echo, out=parts[:, cols, 1])
    return parts


def speckle_mask(params: dict[str, Any], occupied: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mask and its in-cloud part (the echo probability), float32 (256, 256) each.

    Args:
        params: the mode's params (``blobs``, ``scale``, ``beta``).
        occupied: bool (256, 256), cells of the clean frame holding a return.
    """
    echo, mask = _up(_parts(params))
    np.multiply(mask, occupied, out=mask)
    cv2.add(mask, echo, dst=mask)  # (cv2.add / cv2.min: the same float32 values as numpy's, faster on a grid)
    cv2.min(mask, 1.0, dst=mask)  # each node holds one part and the weights sum to 1
    return mask, echo


def _solve(blobs: list[list[float]], beta: float, occupied: np.ndarray, K: float) -> float:
    """The blob scale whose mask has K within the solver tolerance.

    K is linear in the two lattice parts, ``K = 100 / N * (dot(W_all, d) + dot(W_occ, s))`` with
    ``W`` the adjoint of the lattice -> grid map over all cells and over the occupied ones, so each
    solver step costs one lattice evaluation and no full-grid pass.
    """
    key = _blob_key(blobs)
    lattice = _blob_lattice(key)
    w_occ = (_adjoint(occupied) * np.float32(100.0 / N_CELLS)).reshape(N_RANGE, N_AZ)
    w_dust = _adjoint_all().reshape(N_RANGE, N_AZ) * np.float32(100.0 / N_CELLS) - w_occ

    head = _blobs_bytes(key)
    held: list[_Support] = []  # the pairs with dust up to 1.6x the area that needed them (steps rarely go further)

    def K_of(area: float) -> float:  # solved in scale^2: K is close to linear in it until blobs merge
        scale = math.sqrt(area)
        if not held or not scale**2 <= held[0].area:
            held[:] = [_support(lattice, 1.6 * scale**2)]
        # remembered: the kernel's, if this is the solution (the same density from any support holding it)
        m, echo, cols = last_result("speckle.parts", (), _params_key(head, scale, beta), lambda: _lattice_parts(held[0], scale, beta))
        k = float(np.einsum("ij,ij->", w_occ[:, cols], m))
        return k + float(np.einsum("ij,ij->", w_dust[:, cols], echo))

    minor = min(float(blob[3]) for blob in blobs)
    top = min(SCALE_MAX, 1.05 * math.hypot(GRID_SIZE, GRID_SIZE) / (TRUNCATE * minor)) ** 2
    # Secant steps on log K against log area (K ~ area^p over a wide range: p = 1 while the blobs stay
    # apart, less as they merge and saturate), kept inside the bracket, from the area at which the
    # blobs' footprints would cover K at the typical mean M of 0.55 inside them; they converge in 2-3
    # evaluations. Regula falsi otherwise.
    footprint = math.pi * TRUNCATE**2 * sum(float(b[2]) * float(b[3]) for b in blobs)
    lo, k_lo, hi, k_hi = 0.0, 0.0, top, None
    prev = None
    area = min(K / 100.0 * N_CELLS / (0.55 * footprint), top)
    for _ in range(6):
        k = K_of(area)
        if abs(k - K) <= SOLVE_TOLERANCE:
            return math.sqrt(area)
        if k < K:
            lo, k_lo = area, k
        else:
            hi, k_hi = area, k
        if k <= 0.0:
            step = 4.0 * area
        else:
            p = 1.0 if prev is None or prev[1] <= 0.0 or prev[1] == k else math.log(k / prev[1]) / math.log(area / prev[0])
            step = area * (K / k) ** (1.0 / p) if p > 0.05 else -1.0
        prev, area = (area, k), step
        if not lo < area < hi:
            break
    if k_hi is None:
        k_hi = K_of(top)
        if K > k_hi + SOLVE_TOLERANCE:
            raise SeverityError(LocalSpeckle.qualified, K, (0.0, k_hi))
    return math.sqrt(solve_strength(K_of, K, lo, hi, mode=LocalSpeckle.qualified, K_lo=k_lo, K_hi=k_hi))


def _decide(mask: np.ndarray, echo: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the echo cells and of the hidden cells, from one 16-bit uniform per cell:
    ``u < echo`` gives a dust echo, ``echo <= u < M`` hides the cell's return (M exceeds the echo
    part only on occupied cells)."""
    u = scratch("local_speckle.u", (N_CELLS,), np.float32)  # reused: no page faults a call
    np.multiply(_points.uniform16(N_CELLS, [seed, _CELLS]), np.float32(1.0 / 65536.0), out=u)
    # the struck cells (u < M) in one pass over the grid, then echo or hidden among those only
    struck = np.flatnonzero(np.less(u, mask.reshape(-1), out=scratch("local_speckle.hit", (N_CELLS,), np.bool_)))
    is_echo = np.take(u, struck) < np.take(echo.reshape(-1), struck)  # echo <= M: every echo cell is struck
    return struck[is_echo], struck[~is_echo]


def echo_values(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Heights above ground (m) and intensities of ``n`` dust echoes, uniform in ``DUST``'s ranges,
    float32 (n,) each, from 16-bit uniforms of the seed (the same in both forms)."""
    # the 16-bit values are exact in float32 and the scale a power of two: one exact pass
    u = np.multiply(_points.uniform16(2 * n, [seed, _LOOK]).reshape(2, n), np.float32(1.0 / 65536.0), dtype=np.float32)
    h = u[0] * np.float32(DUST.height[1] - DUST.height[0])
    h += np.float32(DUST.height[0])
    i = u[1] * np.float32(DUST.intensity[1] - DUST.intensity[0])
    i += np.float32(DUST.intensity[0])
    return h, i


def _dust_points(cells: np.ndarray, seed: int, ground_z: float, ncols: int) -> np.ndarray:
    """One dust return per echo cell, float32 (n, ncols): x, y inside the cell, z the echo height
    over the ground, column 3 its intensity, extra columns 0."""
    h, i = echo_values(cells.size, seed)
    offset = _points.uniform16(2 * cells.size, [seed, _LOOK, 1]).reshape(cells.size, 2).astype(np.float32)
    offset *= np.float32(0.9 / 65536.0)  # position inside the cell, in [-0.45, 0.45] cells
    offset -= np.float32(0.45)
    if cells.size == 0:
        return np.zeros((0, ncols), np.float32)
    # the columns as rows, then one blocked transpose. x = (255.5 - row + offset) / 8 in float32: the
    # half-integer minus the row is exact, the sum one rounding, the division by 8 exact, so each
    # value is the correctly rounded exact one (as from float64 arithmetic cast once)
    t = scratch("local_speckle.dust", (ncols, cells.size), np.float32)
    t[4:] = 0.0
    np.right_shift(cells, 8, out=t[0], casting="unsafe")  # the row (cells // 256)
    np.subtract(np.float32(GRID_SIZE - 0.5), t[0], out=t[0])
    t[0] += offset[:, 0]
    t[0] /= np.float32(PX_PER_M)
    np.bitwise_and(cells, GRID_SIZE - 1, out=t[1], casting="unsafe")  # the column (cells % 256)
    np.subtract(np.float32(GRID_SIZE // 2 - 0.5), t[1], out=t[1])
    t[1] += offset[:, 1]
    t[1] /= np.float32(PX_PER_M)
    np.add(np.float32(ground_z), h, out=t[2])
    t[3] = i
    return cv2.transpose(t)


def _cloud_cells(pts: np.ndarray) -> tuple[_points.Cells, np.ndarray, np.ndarray]:
    """The cloud's :class:`corruptkit.lidar._points.Cells`, its occupancy, bool (256, 256), and its
    columns, float32 (C, N) (:func:`corruptkit.lidar._points.columns`, in this thread's work array:
    binned from contiguous x and y, and the encoding gathers z and intensity from them)."""
    cols = cv2.transpose(pts, dst=scratch("local_speckle.cols", pts.shape[::-1], np.float32))
    _HANDOFF.made()  # the work array's contents change
    cells = _points.cells_of(pts, cols)
    occ = np.zeros(N_CELLS, bool)
    occ[cells.flat] = True
    return cells, occ.reshape(GRID_SIZE, GRID_SIZE), cols


def _recall_cells(pts: np.ndarray, noise_seed: int) -> tuple[_points.Cells, np.ndarray, np.ndarray]:
    """:func:`_cloud_cells` of ``pts``: the sampler's (:class:`corruptkit.lidar._points.Handoff`),
    else binned now; either way the same cells and columns."""
    got = _HANDOFF.take(pts, noise_seed)
    return _cloud_cells(pts) if got is None else got


def _occupancy(bev: np.ndarray) -> np.ndarray:
    """:func:`corruptkit.datasets.bev.occupancy_of` of a checked (C, 256, 256) BEV, bool (256, 256):
    channel by channel into one array (any(axis=0) builds and reduces a (C, 256, 256) temporary)."""
    occ = np.not_equal(bev[0], 0.0)
    tmp = scratch("local_speckle.occ", occ.shape, np.bool_)
    for channel in bev[1:]:
        occ |= np.not_equal(channel, 0.0, out=tmp)
    return occ


def _ground(x: np.ndarray, known: float | None) -> float | None:
    """The ground z a point form records (the caller's, else fitted); None for a BEV."""
    return _points.ground_of(x, known) if is_points(x) else None


@register_mode("lidar/local_speckle")
class LocalSpeckle(Mode):
    params_schema = {
        "blobs": Seq(Seq(Num(-1e4, 1e4), min_len=6, max_len=6), min_len=N_BLOBS[0], max_len=N_BLOBS[1]),
        "scale": Num(0.0, SCALE_MAX),
        "beta": Num(*BETA_RANGE),
        "noise_seed": Int(0, 2**63 - 1),
        "ground_z": Opt(Num(-100.0, 100.0)),
    }

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None, ground_z: float | None = None) -> dict[str, Any]:
        n = int(rng.integers(N_BLOBS[0], N_BLOBS[1] + 1))
        # per blob six doubles, then beta's, from one call: rng.uniform(lo, hi) is lo + (hi - lo) * the
        # double rng.random() draws, so these are the values n * 6 + 1 uniform calls gave (at a third
        # of the cost)
        u = rng.random(6 * n + 1).tolist()
        uniform = lambda v, lo, hi: lo + (hi - lo) * v  # noqa: E731
        blobs = []
        for k in range(n):
            a_major, row, col, minor, angle, amp = u[6 * k : 6 * k + 6]
            a_major = uniform(a_major, 0.6, 1.4)
            blobs.append(
                [
                    uniform(row, 24.0, GRID_SIZE - 24.0),
                    uniform(col, 24.0, GRID_SIZE - 24.0),
                    a_major,
                    a_major * uniform(minor, 0.5, 1.0),  # minor axis
                    uniform(angle, 0.0, math.pi),  # orientation
                    uniform(amp, 0.6, 1.0),  # peak dust density
                ]
            )
        beta = uniform(u[-1], *BETA_RANGE)
        noise_seed = new_noise_seed(rng)
        K = draw_target(LocalSpeckle.spec.train_K, rng, K_target)
        _HANDOFF.drop()
        binned = _cloud_cells(x) if is_points(x) else None
        params = {
            "blobs": blobs,
            "scale": _solve(blobs, beta, _occupancy(x) if binned is None else binned[1], K),
            "beta": beta,
            "noise_seed": noise_seed,
            "ground_z": _ground(x, ground_z),
        }
        if binned is not None:
            _HANDOFF.give(x, noise_seed, binned)
        return params

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> ApplyResult:
        seed = int(params["noise_seed"])
        if is_points(x):
            return _apply_points(x, params, seed)
        mask, echo = speckle_mask(params, _occupancy(x))
        echo_cells, hidden_cells = _decide(mask, echo, seed)
        out = x.copy()
        height, intensity = out.reshape(2, -1)  # row views: 4x faster scatters than out[:, cells]
        height[hidden_cells] = 0.0
        intensity[hidden_cells] = 0.0
        height[echo_cells], intensity[echo_cells] = echo_values(echo_cells.size, seed)  # the first echo is the dust's
        return out, mask


def _apply_points(pts: np.ndarray, params: dict[str, Any], seed: int) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The point form: every point of a struck cell dropped, one dust return per echo cell. The
    cells are the encoder's own binning (:func:`corruptkit.lidar._points.cells_of`), so every
    decision lands in the cell the BEV of the cloud puts the point in."""
    cells, occ, cols = _recall_cells(pts, seed)
    pts = _points.checked_points(pts, cols)
    g = params["ground_z"]
    if g is None:
        raise ValueError("params['ground_z'] must be a finite number for a point cloud (z of the ground in the sensor frame); got None")
    g = float(g)
    mask, echo = speckle_mask(params, occ)
    echo_cells, hidden_cells = _decide(mask, echo, seed)
    # per cell: M, or -1 where the cell is struck (its surface replaced by dust or hidden), so one
    # gather gives both each point's damage and whether it is kept (finish reads kept points' only)
    table = scratch("local_speckle.table", (N_CELLS,), np.float32)
    np.copyto(table, mask.reshape(-1))
    table[echo_cells] = -1.0
    table[hidden_cells] = -1.0
    at = np.take(table, cells.flat, out=scratch("local_speckle.at", (cells.ins.size,), np.float32), mode="clip")
    kept_in_grid = np.greater_equal(at, np.float32(0.0))
    damage = np.zeros(pts.shape[0], np.float32)
    damage[cells.inside] = at  # a boolean scatter: faster than by the indices
    keep = np.greater_equal(damage, np.float32(0.0))
    fake = _dust_points(echo_cells, seed, g, pts.shape[1])
    kept = _points.survivors_of(keep, cells, kept_in_grid)
    # each dust point lies in its own echo cell, 0.05 cell or more from its edges, in that order
    return _points.finish(pts, keep, damage, echo_cells, None, DUST, g, mask, cells=cells, fake=fake, kept=kept, fake_in_cells=True, cols=cols)
