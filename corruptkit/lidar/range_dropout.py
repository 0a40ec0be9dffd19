"""LiDAR ``range_dropout``: returns lost with a probability rising with distance (rain, fog, absorption).

Physical fault: an attenuating medium (rain, fog, spray) weakens the echo on its way out and back, so
far returns fall below the detection threshold first. A return at normalised range r is lost with

    p(r) = 1 - exp(-(beta * r) ** gamma),

``beta`` the medium's optical depth over the grid (the strength solved for K) and ``gamma`` in
[1, 2] its shape (1: pure exponential extinction; 2: a sharper visibility horizon). Droplets right at
the dome also scatter the pulse back: near-sensor false returns drawn as range-modulated Bernoulli
noise, weighted by the medium density ``p(1)``.

Mask: ``M = p(r)`` on every cell of the grid, occupied or not (a global fault: the medium degrades
any reading at that range), so K = 100 * mean(p(r)) reaches its training range on every frame.

BEV (2, 256, 256): each occupied cell is emptied when its per-cell draw falls below p(r); backscatter
cells are overwritten with a weak, low false return.
Points (N, 4+): each point is dropped with p of its own range (r > 1 beyond the grid's corners);
backscatter points are added in the same cells as the BEV form. ``point_damage`` is p(r) for surviving
points and 1 for backscatter.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from corruptkit._kernels import new_noise_seed, scratch
from corruptkit.datasets.bev import MAX_RANGE_M
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns, bernoulli
from corruptkit.lidar._grid import grid
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, solve_strength

GAMMA_RANGE = (1.0, 2.0)
#: Optical depth over the grid at which the drop probability saturates everywhere but the first cells.
BETA_MAX = 60.0
_DROP, _CELLS, _LOOK = 1, 2, 3


def drop_probability(r: np.ndarray, beta: float, gamma: float) -> np.ndarray:
    """p(r) = 1 - exp(-(beta r)^gamma), float32 of ``r``'s shape."""
    t = np.asarray(r, np.float32) * np.float32(beta)
    if gamma != 1.0:
        np.power(t, np.float32(gamma), out=t)
    np.negative(t, out=t)
    np.expm1(t, out=t)
    np.negative(t, out=t)
    return t


def _point_drop_probability(pts: np.ndarray, beta: float, gamma: float) -> np.ndarray:
    """p of every point's own planar range (r > 1 beyond the grid's corners), float32 (N,), in a
    per-thread work array (valid until the next call on this thread).

    Same as ``drop_probability(point_range(pts), ...)`` up to rounding, from the squared range
    (no square root: (beta r)^gamma = (beta^2 r^2)^(gamma / 2)).
    """
    n = pts.shape[0]
    t = np.multiply(pts[:, 0], pts[:, 0], out=scratch("range_dropout.p", (n,), np.float32))
    t += np.multiply(pts[:, 1], pts[:, 1], out=scratch("range_dropout.y2", (n,), np.float32))
    t *= np.float32((beta / MAX_RANGE_M) ** 2)
    np.power(t, np.float32(0.5 * gamma), out=t)
    np.negative(t, out=t)
    np.expm1(t, out=t)
    np.negative(t, out=t)
    return t


def _K_of(beta: float, gamma: float) -> float:
    # mean of p(r) over the grid from a fine radial histogram (~10 us; error << 0.01 pp)
    g = grid()
    return float(100.0 * np.dot(g.radial_w, -np.expm1(-((beta * g.radial_r) ** gamma))))


def _shape(params: dict[str, Any]) -> tuple[float, float]:
    beta, gamma = float(params["beta"]), float(params["gamma"])
    if not 0.0 <= beta <= BETA_MAX:
        raise ValueError(f"params['beta'] must be in [0, {BETA_MAX}]; got {beta}")
    if not GAMMA_RANGE[0] <= gamma <= GAMMA_RANGE[1]:
        raise ValueError(f"params['gamma'] must be in {list(GAMMA_RANGE)}; got {gamma}")
    return beta, gamma


def _backscatter_cells(params: dict[str, Any], beta: float, gamma: float, mask: np.ndarray) -> np.ndarray:
    fog = float(-np.expm1(-(beta**gamma)))  # p at r = 1: how dense the medium is
    cells = np.flatnonzero(bernoulli.draw(grid().r, params["peak"], [int(params["noise_seed"]), _CELLS], weight=fog))
    return cells[mask.ravel()[cells] > 0]  # never where M underflowed to 0 (honesty)


@register_mode("lidar/range_dropout")
class RangeDropout:
    accepts_points = True

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        gamma = float(rng.uniform(*GAMMA_RANGE))
        peak = bernoulli.draw_peak(rng)
        noise_seed = new_noise_seed(rng)
        K_lo, K_hi = 0.0, _K_of(BETA_MAX, gamma)
        K = draw_target(RangeDropout.spec.train_K, rng, K_target, (K_lo, K_hi))
        beta = solve_strength(lambda b: _K_of(b, gamma), K, 0.0, BETA_MAX, mode=RangeDropout.qualified, K_lo=K_lo, K_hi=K_hi)
        params: dict[str, Any] = {"beta": beta, "gamma": gamma, "peak": peak, "noise_seed": noise_seed}
        if is_points(x):
            params["ground_z"] = _points.ground_of(x)
        return params

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, ...]:
        beta, gamma = _shape(params)
        seed = int(params["noise_seed"])
        mask = drop_probability(grid().r, beta, gamma)
        if is_points(x):
            pts = _points.checked_points(x)
            p = _point_drop_probability(pts, beta, gamma)
            threshold = np.multiply(p, np.float32(65536.0), out=scratch("range_dropout.t", p.shape, np.float32))
            keep = _points.uniform16(pts.shape[0], [seed, _DROP]) >= threshold
            cells = _backscatter_cells(params, beta, gamma, mask) if beta > 0 else np.zeros(0, np.int64)
            return _points.finish(pts, keep, p, cells, [seed, _LOOK], _returns.BACKSCATTER, float(params["ground_z"]), mask)
        if beta == 0.0:
            return x.copy(), mask
        out = _points.drop_returns(x, mask, [seed, _DROP])
        _returns.write_cells(out, _backscatter_cells(params, beta, gamma, mask), [seed, _LOOK], _returns.BACKSCATTER)
        return out, mask
