"""LiDAR ``local_speckle``: clouds of airborne dust or insects giving false returns in empty space.

Physical fault: 2-5 drifting clouds of dust (or a swarm of insects) sit in the field of view; each
is an oriented Gaussian density, and where the beam crosses one it may echo off a particle instead
of travelling on. Echoes only add returns where there was nothing (a cell that already holds a
surface is left as it is), and they are sparse: false returns are range-modulated Bernoulli noise
(:mod:`corruptkit.lidar.bernoulli`) whose probability is further weighted by the local dust density.

Mask: the dust density at the cell on empty cells, 0 on occupied ones:
``M = min(1, sum_k A_k * bump_k) * empty``, with ``bump_k`` an oriented Gaussian of the blob's
shape, cut to compact support at 2 sigma (shifted so it reaches 0 continuously: the support is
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

import cv2
import numpy as np

from corruptkit._kernels import new_noise_seed
from corruptkit.datasets.bev import encode_bev, occupancy_of, point_occupancy
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns, bernoulli
from corruptkit.lidar._grid import GRID_SIZE, grid
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, solve_strength

N_BLOBS = (2, 5)
#: Blob envelope is cut at this many standard deviations.
TRUNCATE = 2.0
#: Largest common blob scale (cells per unit of a blob's relative sigma): covers the whole grid.
SCALE_MAX = 2048.0
_E_T = math.exp(-0.5 * TRUNCATE**2)
_STRIDE = 4  # lattice stride of the envelope, cells
_CELLS, _LOOK = 2, 3


def _blob_axes(blob: list[float]) -> tuple[float, float, float, float, float, float]:
    row, col, a_major, a_minor, angle, amp = (float(v) for v in blob)
    if not (a_major > 0 and a_minor > 0 and 0 < amp <= 1):
        raise ValueError(f"params['blobs'] entries must be [row, col, a_major > 0, a_minor > 0, angle, 0 < amp <= 1]; got {blob}")
    return row, col, a_major, a_minor, angle, amp


def _lattice_q(blobs: list[list[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Unit-scale squared Mahalanobis distance of every lattice point to every blob, float32
    (n, 64, 64), and the blobs' amplitudes divided by the bump's normaliser, float32 (n,)."""
    b = np.array([_blob_axes(blob) for blob in blobs], np.float64).reshape(-1, 6)
    c = _lattice()
    ca, sa = np.cos(b[:, 4]), np.sin(b[:, 4])
    dr = (c[None, :] - b[:, 0:1].astype(np.float32))[:, :, None]  # (n, 64, 1)
    dc = (c[None, :] - b[:, 1:2].astype(np.float32))[:, None, :]  # (n, 1, 64)
    f = lambda v: v.astype(np.float32)[:, None, None]  # noqa: E731
    u = dr * f(ca / b[:, 2]) + dc * f(sa / b[:, 2])
    v = dc * f(ca / b[:, 3]) - dr * f(sa / b[:, 3])
    u *= u
    v *= v
    u += v
    return u, (b[:, 5] / (1.0 - _E_T)).astype(np.float32)


def _lattice_envelope(q: np.ndarray, amp: np.ndarray, scale: float) -> np.ndarray:
    """min(1, sum_k amp_k * bump(q_k / scale^2)) on the lattice, float32 (64, 64)."""
    if scale <= 0:
        return np.zeros(q.shape[1:], np.float32)
    t = np.multiply(q, np.float32(-0.5 / scale**2))
    np.exp(t, out=t)
    t -= np.float32(_E_T)
    np.maximum(t, 0.0, out=t)
    e = (amp @ t.reshape(len(amp), -1)).reshape(q.shape[1:])
    return np.minimum(e, 1.0, out=e)


def envelope(blobs: list[list[float]], scale: float) -> np.ndarray:
    """The dust density of the blobs at blob scale ``scale``, float32 (256, 256) in [0, 1].

    Evaluated on a 64 x 64 lattice (the centres of 4 x 4 cell blocks) and upsampled bilinearly:
    dust clouds are metres wide, and the lattice makes the severity solver exact and cheap.
    """
    q, amp = _lattice_q(blobs)
    return cv2.resize(_lattice_envelope(q, amp, scale), (GRID_SIZE, GRID_SIZE), interpolation=cv2.INTER_LINEAR)


def speckle_mask(blobs: list[list[float]], scale: float, empty: np.ndarray) -> np.ndarray:
    """float32 (256, 256) mask: the envelope on empty cells, 0 on occupied ones."""
    m = envelope(blobs, scale)
    m *= empty
    return m


@functools.cache
def _lattice() -> np.ndarray:
    return np.arange(_STRIDE / 2 - 0.5, GRID_SIZE, _STRIDE, dtype=np.float32)  # block centres


#: Bilinear weights (cv2's half-pixel convention) of the 4 cells of a block for the lattice point at
#: its own centre, the one above and the one below (rows 4j..4j+3 sit at j - 3/8, -1/8, +1/8, +3/8).
_PHASE_W = np.array([[0.625, 0.375, 0.0], [0.875, 0.125, 0.0], [0.875, 0.0, 0.125], [0.625, 0.0, 0.375]], np.float32)


def _adjoint(a: np.ndarray) -> np.ndarray:
    """Transpose of the 4x bilinear upsampling (cv2 INTER_LINEAR, replicated border) along axis 0:
    ``sum(up(E) * A) == sum(E * adjoint(A))`` for this axis."""
    p = a.reshape(GRID_SIZE // _STRIDE, _STRIDE, -1).transpose(0, 2, 1)  # (64, C, 4)
    w = p @ _PHASE_W  # (64, C, 3): to the lattice row itself, the one above, the one below
    w, down, up = w[..., 0], w[..., 1], w[..., 2]
    w[:-1] += down[1:]
    w[0] += down[0]
    w[1:] += up[:-1]
    w[-1] += up[-1]
    return w


def _solve(blobs: list[list[float]], empty: np.ndarray, K: float) -> float:
    """The blob scale whose mask has K within the solver tolerance.

    K is linear in the lattice envelope, ``K = 100 / 65536 * sum(E_lattice * W)`` with ``W`` the
    adjoint of the upsampling applied to the empty-cell grid, so each solver step costs a 64 x 64
    evaluation and no full-grid pass.
    """
    q, amp = _lattice_q(blobs)
    w = _adjoint(_adjoint(empty.astype(np.float32)).T).T.ravel() * np.float32(100.0 / empty.size)

    def K_of(area: float) -> float:  # solved in scale^2: K is close to linear in it until blobs merge
        return float(np.dot(_lattice_envelope(q, amp, math.sqrt(area)).ravel(), w))

    # this scale covers the whole grid: K_hi is the empty fraction (dust lands nowhere else)
    minor = min(float(blob[3]) for blob in blobs)
    s_hi = min(SCALE_MAX, 1.05 * math.hypot(GRID_SIZE, GRID_SIZE) / (TRUNCATE * minor))
    area = solve_strength(K_of, K, 0.0, s_hi**2, mode=LocalSpeckle.qualified, K_lo=0.0)
    return math.sqrt(area)


def _empty(x: np.ndarray) -> np.ndarray:
    if is_points(x):
        # the encoder's authoritative occupancy (a cell with >= 1 return), without encoding heights
        return ~point_occupancy(x)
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
                    a_major * float(rng.uniform(0.5, 1.0)),  # minor axis
                    float(rng.uniform(0.0, math.pi)),  # orientation
                    float(rng.uniform(0.6, 1.0)),  # peak dust density
                ]
            )
        peak = bernoulli.draw_peak(rng)
        noise_seed = new_noise_seed(rng)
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
        seed = int(params["noise_seed"])
        if is_points(x):
            # Nothing is dropped and dust lands only in empty cells, one point each, so the encoded
            # corrupted cloud is the clean encoding with the dust cells written in (bit-identical).
            pts = _points.checked_points(x)
            g = float(params["ground_z"])
            bev, occ = encode_bev(pts, ground_z=g, checked=True)
            mask = speckle_mask(params["blobs"], scale, ~occ)
            cells = np.flatnonzero(bernoulli.draw(grid().r, params["peak"], [seed, _CELLS], weight=mask))
            fake = _returns.false_points(cells, [seed, _LOOK], _returns.DUST, g, pts.shape[1])
            data = np.concatenate([pts, fake])
            flat = bev.reshape(2, -1)
            flat[0, cells] = (fake[:, 2] - np.float32(g)).clip(0.0)
            flat[1, cells] = fake[:, 3]
            occ.ravel()[cells] = True
            dmg = np.zeros(data.shape[0], np.float32)
            dmg[pts.shape[0] :] = 1.0
            keep = np.ones(pts.shape[0], bool)
            return data, mask, {"bev": bev, "occupancy": occ, "point_damage": dmg, "kept": keep}
        mask = speckle_mask(params["blobs"], scale, _empty(x))
        cells = np.flatnonzero(bernoulli.draw(grid().r, params["peak"], [seed, _CELLS], weight=mask))
        out = x.copy()
        _returns.write_cells(out, cells, [seed, _LOOK], _returns.DUST)
        return out, mask
