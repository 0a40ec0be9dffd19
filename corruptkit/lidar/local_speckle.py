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

Mask: the probability that the ray to the cell is intercepted by dust, ``1 - exp(-tau)``, inside the
clouds and on occupied cells of their shadows; 0 elsewhere (in front of the dust, and on empty
cells of the shadow, which hold nothing to hide). Every cell is damaged with exactly its mask value:
one uniform per cell, an echo when it falls below the in-cloud part, the return hidden when it falls
below the shadow part. ``tau`` is computed on a polar lattice (128 azimuths x 96 ranges, the ray
integral is a cumulative sum along range) and mapped to the grid by one fixed bilinear remap, so K
is linear in the lattice values and the blobs' common size is solved exactly on the lattice.

Departure from Table S2: the paper gates its dust to empty cells and thins it with the
range-modulated Bernoulli rule (peak 1-3 %); dust is a scatterer with an optical depth, not
range-modulated noise, so here its echoes follow Beer-Lambert and it also hides what is behind it.

BEV (2, 256, 256): echo cells get a dust return (``_returns.DUST``), hidden cells are emptied.
Points (N, 4+): the same cells, decided on the clean cloud's occupancy: every point in an echo or a
hidden cell is dropped, an echo cell gets one dust point; ``point_damage`` is M at each kept
point's cell and 1 for dust.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import new_noise_seed
from corruptkit.datasets.bev import MAX_RANGE_M, PX_PER_M, _work_cells, occupancy_of
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns
from corruptkit.lidar._grid import GRID_SIZE, N_CELLS
from corruptkit.params import Int, Num, Opt, Seq
from corruptkit.registry import register_mode
from corruptkit.errors import SeverityError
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
_STRIDE = 4  # the polar lattice is resampled to a 64 x 64 block lattice, then upsampled 4x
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
def _polar_to_blocks() -> tuple[np.ndarray, np.ndarray]:
    """Bilinear resampling of the polar lattice at the 64 x 64 block centres: for every block its
    four polar nodes (flat indices, intp (4096, 4)) and weights (float32 (4096, 4), summing to 1)."""
    c = (np.arange(GRID_SIZE // _STRIDE) * _STRIDE + _STRIDE / 2 - 0.5).astype(np.float64)
    x = ((GRID_SIZE - 0.5 - c) / PX_PER_M)[:, None].repeat(c.size, 1)
    y = ((GRID_SIZE / 2 - 0.5 - c) / PX_PER_M)[None, :].repeat(c.size, 0)
    fr = np.clip(np.hypot(x, y) / _D_R - 0.5, 0.0, N_RANGE - 1.0).ravel()
    fa = np.clip((np.arctan2(y, x) + 0.5 * math.pi) / _D_AZ - 0.5, 0.0, N_AZ - 1.0).ravel()
    r0, a0 = np.floor(fr).astype(np.intp), np.floor(fa).astype(np.intp)
    tr, ta = fr - r0, fa - a0
    r1, a1 = np.minimum(r0 + 1, N_RANGE - 1), np.minimum(a0 + 1, N_AZ - 1)
    idx = np.stack([r0 * N_AZ + a0, r0 * N_AZ + a1, r1 * N_AZ + a0, r1 * N_AZ + a1], -1)
    w = np.stack([(1 - tr) * (1 - ta), (1 - tr) * ta, tr * (1 - ta), tr * ta], -1).astype(np.float32)
    return idx, w


def _up(parts: np.ndarray) -> np.ndarray:
    """Polar lattice values (C, N_RANGE, N_AZ) -> the grid, float32 (256, 256, C): resampled at the
    block centres, then upsampled 4x bilinearly (cv2, half-pixel centres, replicated border)."""
    idx, w = _polar_to_blocks()
    flat = parts.reshape(parts.shape[0], -1)
    blocks = np.einsum("cbk,bk->bc", flat[:, idx], w).reshape(GRID_SIZE // _STRIDE, GRID_SIZE // _STRIDE, -1)
    up = cv2.resize(blocks, (GRID_SIZE, GRID_SIZE), interpolation=cv2.INTER_LINEAR)
    return up.reshape(GRID_SIZE, GRID_SIZE, -1)


#: Bilinear weights (cv2's half-pixel convention) of the 4 cells of a block for the block centre of
#: its own, the one above and the one below (rows 4j..4j+3 sit at j - 3/8, -1/8, +1/8, +3/8).
_PHASE_W = np.array([[0.625, 0.375, 0.0], [0.875, 0.125, 0.0], [0.875, 0.0, 0.125], [0.625, 0.0, 0.375]], np.float32)


def _adjoint_rows(a: np.ndarray) -> np.ndarray:
    """Transpose of the 4x bilinear upsampling (cv2 INTER_LINEAR, replicated border) along axis 0:
    ``sum(up(E) * A) == sum(E * adjoint(A))`` for this axis."""
    p = a.reshape(GRID_SIZE // _STRIDE, _STRIDE, -1).transpose(0, 2, 1)  # (64, C, 4)
    w = p @ _PHASE_W  # (64, C, 3): to the block row itself, the one above, the one below
    w, down, up = w[..., 0], w[..., 1], w[..., 2]
    w[:-1] += down[1:]
    w[0] += down[0]
    w[1:] += up[:-1]
    w[-1] += up[-1]
    return w


def _adjoint(cells: np.ndarray) -> np.ndarray:
    """Polar lattice weights W with ``sum(up(L) * cells) == dot(W, L)``, float32 (N_RANGE * N_AZ,),
    for a (256, 256) weight map ``cells`` (the occupancy, or ones)."""
    blocks = _adjoint_rows(_adjoint_rows(cells.astype(np.float32)).T).T.ravel()
    idx, w = _polar_to_blocks()
    return np.bincount(idx.ravel(), weights=(w * blocks[:, None]).ravel(), minlength=N_RANGE * N_AZ).astype(np.float32)


@functools.cache
def _adjoint_all() -> np.ndarray:
    return _adjoint(np.ones((GRID_SIZE, GRID_SIZE), np.float32))


def _lattice_q(blobs: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_blob_lattice` of the blobs (cached: the sampler and the kernel ask for the same ones)."""
    return _blob_lattice(tuple(tuple(float(v) for v in blob) for blob in blobs))


@functools.lru_cache(maxsize=8)
def _blob_lattice(blobs: tuple[tuple[float, ...], ...]) -> tuple[np.ndarray, np.ndarray]:
    """Unit-scale squared Mahalanobis distance of every lattice node to every blob, float32
    (n, N_RANGE, N_AZ), and the blobs' amplitudes divided by the bump's normaliser, float32 (n,)."""
    b = np.array([_blob_axes(blob) for blob in blobs], np.float64).reshape(-1, 6)
    row, col = _nodes()
    f = lambda v: v.astype(np.float32)[:, None, None]  # noqa: E731
    dr = row[None] - f(b[:, 0])
    dc = col[None] - f(b[:, 1])
    ca, sa = np.cos(b[:, 4]), np.sin(b[:, 4])
    u = dr * f(ca / b[:, 2]) + dc * f(sa / b[:, 2])
    v = dc * f(ca / b[:, 3]) - dr * f(sa / b[:, 3])
    u *= u
    v *= v
    u += v
    amp = (b[:, 5] / (1.0 - _E_T)).astype(np.float32)
    u.setflags(write=False)
    amp.setflags(write=False)
    return u, amp


def _density(q: np.ndarray, amp: np.ndarray, scale: float) -> np.ndarray:
    """Dust density min(1, sum_k amp_k * bump(q_k / scale^2)) on the lattice, float32 (N_RANGE, N_AZ)."""
    if scale <= 0:
        return np.zeros(q.shape[1:], np.float32)
    t = np.multiply(q, np.float32(-0.5 / scale**2))
    np.exp(t, out=t)
    t -= np.float32(_E_T)
    np.maximum(t, 0.0, out=t)
    e = (amp @ t.reshape(len(amp), -1)).reshape(q.shape[1:])
    return np.minimum(e, 1.0, out=e)


def interception(rho: np.ndarray, beta: float) -> np.ndarray:
    """``1 - exp(-tau)`` at every lattice node, ``tau = beta * integral rho dR`` from the sensor to
    the node (midpoint rule along each azimuth), float32 of ``rho``'s shape (N_RANGE, N_AZ)."""
    tau = np.cumsum(rho, axis=0, dtype=np.float32)
    tau -= np.float32(0.5) * rho
    tau *= np.float32(-beta * _D_R)
    np.expm1(tau, out=tau)
    np.negative(tau, out=tau)
    return tau


def _split(q: np.ndarray, amp: np.ndarray, scale: float, beta: float) -> np.ndarray:
    """The interception probability on the lattice split into the part inside the dust (echoes)
    and the part behind it (shadow), float32 (2, N_RANGE, N_AZ): each node holds one of the two."""
    rho = _density(q, amp, scale)
    m = interception(rho, beta)
    parts = np.zeros((2, *m.shape), np.float32)
    dust = rho > 0
    np.copyto(parts[0], m, where=dust)
    np.copyto(parts[1], m, where=~dust)
    return parts


def speckle_mask(params: dict[str, Any], occupied: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mask and its in-cloud part (the echo probability), float32 (256, 256) each.

    Args:
        params: the mode's params (``blobs``, ``scale``, ``beta``).
        occupied: bool (256, 256), cells of the clean frame holding a return.
    """
    q, amp = _lattice_q(params["blobs"])
    up = _up(_split(q, amp, float(params["scale"]), float(params["beta"])))
    echo = np.ascontiguousarray(up[..., 0])
    mask = up[..., 1] * occupied
    mask += echo
    np.minimum(mask, 1.0, out=mask)  # each node holds one part and the weights sum to 1
    return mask, echo


def _solve(blobs: list[list[float]], beta: float, occupied: np.ndarray, K: float) -> float:
    """The blob scale whose mask has K within the solver tolerance.

    K is linear in the two lattice parts, ``K = 100 / N * (dot(W_all, d) + dot(W_occ, s))`` with
    ``W`` the adjoint of the lattice -> grid map over all cells and over the occupied ones, so each
    solver step costs one lattice evaluation and no full-grid pass.
    """
    q, amp = _lattice_q(blobs)
    w_occ = _adjoint(occupied) * np.float32(100.0 / N_CELLS)
    w_dust = _adjoint_all() * np.float32(100.0 / N_CELLS) - w_occ

    def K_of(area: float) -> float:  # solved in scale^2: K is close to linear in it until blobs merge
        rho = _density(q, amp, math.sqrt(area))
        m = interception(rho, beta)
        k = float(np.dot(w_occ, m.ravel()))
        m *= rho > 0
        return k + float(np.dot(w_dust, m.ravel()))

    minor = min(float(blob[3]) for blob in blobs)
    top = min(SCALE_MAX, 1.05 * math.hypot(GRID_SIZE, GRID_SIZE) / (TRUNCATE * minor)) ** 2
    # Two secant steps through the origin (K ~ area while the blobs stay apart) from the area at
    # which the blobs' footprints alone would cover K narrow the bracket the regula falsi starts from.
    footprint = math.pi * TRUNCATE**2 * sum(float(b[2]) * float(b[3]) for b in blobs)
    lo, k_lo, hi, k_hi = 0.0, 0.0, top, None
    area = min(K / 100.0 * N_CELLS / footprint, top)
    for _ in range(2):
        k = K_of(area)
        if abs(k - K) <= SOLVE_TOLERANCE:
            return math.sqrt(area)
        if k < K:
            lo, k_lo = area, k
        else:
            hi, k_hi = area, k
        area = min(area * K / max(k, 1e-6), top)
        if not lo < area < hi:
            break
    if k_hi is None:
        k_hi = K_of(top)
        if K > k_hi + SOLVE_TOLERANCE:
            raise SeverityError(LocalSpeckle.qualified, K, (0.0, k_hi))
    return math.sqrt(solve_strength(K_of, K, lo, hi, mode=LocalSpeckle.qualified, K_lo=k_lo, K_hi=k_hi))


def _decide(mask: np.ndarray, echo: np.ndarray, occupied: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the echo cells and of the hidden cells, from one 16-bit uniform per cell:
    ``u < echo`` gives a dust echo, ``echo <= u < M`` on an occupied cell hides its return."""
    u = _points.uniform16(N_CELLS, [seed, _CELLS])
    live = np.flatnonzero(mask)
    uu = u[live].astype(np.float32)
    is_echo = uu < echo.ravel()[live] * np.float32(65536.0)
    hit = uu < mask.ravel()[live] * np.float32(65536.0)
    hidden = hit & ~is_echo & occupied.ravel()[live]
    return live[is_echo], live[hidden]


def _point_cells(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat cell of the in-grid points (int64) and their row indices in ``pts``: the encoder's own
    binning, so every decision lands in the cell the BEV of the cloud puts the point in."""
    flat, inside = _work_cells(pts)
    return flat.astype(np.int64), inside


def _occupancy(x: np.ndarray) -> np.ndarray:
    if is_points(x):
        occ = np.zeros(N_CELLS, bool)
        occ[_point_cells(x)[0]] = True
        return occ.reshape(GRID_SIZE, GRID_SIZE)
    return occupancy_of(x)


def _ground(x: np.ndarray, known: float | None) -> float | None:
    """The ground z a point form records (the caller's, else fitted); None for a BEV."""
    if not is_points(x):
        return None
    return float(known) if known is not None else _points.ground_of(x)


@register_mode("lidar/local_speckle")
class LocalSpeckle:
    accepts_points = True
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
        blobs = []
        for _ in range(n):
            a_major = float(rng.uniform(0.6, 1.4))
            blobs.append(
                [
                    float(rng.uniform(24.0, GRID_SIZE - 24.0)),  # row
                    float(rng.uniform(24.0, GRID_SIZE - 24.0)),  # col
                    a_major,
                    a_major * float(rng.uniform(0.5, 1.0)),  # minor axis
                    float(rng.uniform(0.0, math.pi)),  # orientation
                    float(rng.uniform(0.6, 1.0)),  # peak dust density
                ]
            )
        beta = float(rng.uniform(*BETA_RANGE))
        noise_seed = new_noise_seed(rng)
        K = draw_target(LocalSpeckle.spec.train_K, rng, K_target)
        return {
            "blobs": blobs,
            "scale": _solve(blobs, beta, _occupancy(x), K),
            "beta": beta,
            "noise_seed": noise_seed,
            "ground_z": _ground(x, ground_z),
        }

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, ...]:
        seed = int(params["noise_seed"])
        look = [seed, _LOOK]
        if is_points(x):
            pts = _points.checked_points(x)
            g = params["ground_z"]
            if g is None:
                raise ValueError("params['ground_z'] must be a finite number for a point cloud (z of the ground in the sensor frame); got None")
            flat, inside = _point_cells(pts)
            occ = np.zeros(N_CELLS, bool)
            occ[flat] = True
            occ = occ.reshape(GRID_SIZE, GRID_SIZE)
            mask, echo = speckle_mask(params, occ)
            echo_cells, hidden_cells = _decide(mask, echo, occ, seed)
            struck = np.zeros(N_CELLS, bool)
            struck[echo_cells] = True
            struck[hidden_cells] = True
            keep = np.ones(pts.shape[0], bool)
            keep[inside[struck[flat]]] = False  # the cell's surface is replaced by dust or hidden
            damage = np.zeros(pts.shape[0], np.float32)
            damage[inside] = mask.ravel()[flat]
            return _points.finish(pts, keep, damage, echo_cells, look, _returns.DUST, float(g), mask)
        occ = occupancy_of(x)
        mask, echo = speckle_mask(params, occ)
        echo_cells, hidden_cells = _decide(mask, echo, occ, seed)
        out = x.copy()
        out.reshape(2, -1)[:, hidden_cells] = 0.0
        _returns.write_cells(out, echo_cells, look, _returns.DUST)
        return out, mask
