"""LiDAR ``frustum_occlusion``: an angular wedge from the sensor fully blocked (mud or debris on the dome).

Physical fault: a patch of mud on the rotating sensor's dome blocks every beam leaving through it, so
an azimuth wedge ``|azimuth - azimuth0| < half_width`` is empty at every range; light scattered by
the mud itself gives sparse false returns inside the wedge, denser near the sensor (range-modulated
Bernoulli noise, :mod:`corruptkit.lidar.bernoulli`).

Mask: the coverage of each cell by the wedge, anti-aliased over the cell's angular width ``a``
(one cell side over its distance): ``M = clip((half_width - |azimuth - azimuth0|) / a + 1/2, 0, 1)``.
M is 1 well inside, 0 outside, and ramps across the edge, so K is continuous in ``half_width`` and
every K up to 100 % (Table II's 64 % included) is reached exactly by solving one scalar.

BEV (2, 256, 256): cells whose centre lies in the wedge (M > 1/2) are emptied, then mud false
returns are written into some of them; cells with M <= 1/2 keep their reading.
Points (N, 4+): points whose own azimuth lies in the wedge are dropped, mud false returns are added in
the same cells as the BEV form. ``point_damage`` is the wedge coverage at each surviving point's
position (0 outside, at most 1/2 on the edge ramp) and 1 for false returns.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from corruptkit._kernels import new_noise_seed, scratch
from corruptkit.datasets.bev import PX_PER_M
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns, bernoulli
from corruptkit.lidar._grid import N_CELLS, grid
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, solve_strength

#: Azimuth range of the wedge's centre, radians (the BEV sees the front half-plane).
AZIMUTH_RANGE = (-math.radians(75.0), math.radians(75.0))
#: Widest half-width: pi blocks every direction.
HALF_WIDTH_MAX = math.pi
#: Cells narrower than this (radians, i.e. farther than 32 cells) have a hard-edged count outside
#: a window of half this width around each wedge edge; nearer cells are always summed exactly.
_FAR_WIDTH = 1.0 / 32.0
_CELLS, _LOOK = 2, 3


def coverage(azimuth: np.ndarray, ang_width: np.ndarray, azimuth0: float, half_width: float) -> np.ndarray:
    """Anti-aliased wedge coverage in [0, 1] (float32 for float32 inputs)."""
    d = np.abs(azimuth - azimuth.dtype.type(azimuth0))
    c = (azimuth.dtype.type(half_width) - d) / ang_width
    c += azimuth.dtype.type(0.5)
    return np.clip(c, 0.0, 1.0, out=c)


@functools.cache
def _tables() -> tuple[np.ndarray, ...]:
    g = grid()
    az, aw = g.azimuth.ravel().astype(np.float64), g.ang_width.ravel().astype(np.float64)
    near = aw > _FAR_WIDTH
    order = np.argsort(az[~near], kind="stable")
    return az[near], aw[near], az[~near][order], aw[~near][order]


def _K_of(azimuth0: float, half_width: float) -> float:
    """K of the wedge mask, exactly up to float rounding, in ~30 us instead of a full-grid pass."""
    near_az, near_aw, far_az, far_aw = _tables()
    total = float(coverage(near_az, near_aw, azimuth0, half_width).sum())
    e1, e2, h = azimuth0 - half_width, azimuth0 + half_width, 0.5 * _FAR_WIDTH
    if half_width <= 2.0 * h:  # the two edge windows overlap: sum the whole span exactly
        a, b = np.searchsorted(far_az, [e1 - h, e2 + h])
        total += float(coverage(far_az[a:b], far_aw[a:b], azimuth0, half_width).sum())
    else:  # hard count between the edges, corrected by the exact ramp inside each edge window
        a, b = np.searchsorted(far_az, [e1, e2])
        total += float(b - a)
        for e in (e1, e2):
            a, b = np.searchsorted(far_az, [e - h, e + h])
            seg_az = far_az[a:b]
            inside = (seg_az >= e1) & (seg_az < e2)
            total += float(coverage(seg_az, far_aw[a:b], azimuth0, half_width).sum() - inside.sum())
    return 100.0 * total / N_CELLS


def wedge_mask(params: dict[str, Any]) -> np.ndarray:
    """float32 (256, 256) coverage mask of the wedge in ``params``."""
    g = grid()
    return coverage(g.azimuth, g.ang_width, float(params["azimuth"]), float(params["half_width"]))


def _check(params: dict[str, Any]) -> None:
    w = float(params["half_width"])
    if not 0.0 <= w <= HALF_WIDTH_MAX:
        raise ValueError(f"params['half_width'] must be in [0, pi] radians; got {w}")


def _false_cells(params: dict[str, Any], blocked: np.ndarray) -> np.ndarray:
    cells = bernoulli.draw(grid().r, params["peak"], [int(params["noise_seed"]), _CELLS], weight=blocked)
    return np.flatnonzero(cells)


@register_mode("lidar/frustum_occlusion")
class FrustumOcclusion:
    accepts_points = True

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        azimuth0 = float(rng.uniform(*AZIMUTH_RANGE))
        peak = bernoulli.draw_peak(rng)
        noise_seed = new_noise_seed(rng)
        K_lo, K_hi = _K_of(azimuth0, 0.0), _K_of(azimuth0, HALF_WIDTH_MAX)
        K = draw_target(FrustumOcclusion.spec.train_K, rng, K_target, (K_lo, K_hi))
        w = solve_strength(
            lambda hw: _K_of(azimuth0, hw), K, 0.0, HALF_WIDTH_MAX, mode=FrustumOcclusion.qualified, K_lo=K_lo, K_hi=K_hi
        )
        params: dict[str, Any] = {"azimuth": azimuth0, "half_width": w, "peak": peak, "noise_seed": noise_seed}
        if is_points(x):
            params["ground_z"] = _points.ground_of(x)
        return params

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, ...]:
        _check(params)
        mask = wedge_mask(params)
        blocked = mask > 0.5
        cells = _false_cells(params, blocked)
        look_seed = [int(params["noise_seed"]), _LOOK]
        if is_points(x):
            pts = _points.checked_points(x)
            n, hw = pts.shape[0], np.float32(params["half_width"])
            d = np.arctan2(pts[:, 1], pts[:, 0], out=scratch("frustum_occlusion.d", (n,), np.float32))
            d -= np.float32(params["azimuth"])
            np.abs(d, out=d)
            wrapped = np.subtract(np.float32(2.0 * math.pi), d, out=scratch("frustum_occlusion.w", (n,), np.float32))
            np.minimum(d, wrapped, out=d)  # points behind the sensor wrap round
            keep = d >= hw

            def damage(kept_idx: np.ndarray, kept: np.ndarray, out: np.ndarray) -> None:
                # coverage at the point, ramped over the angle one cell subtends there (as in the
                # mask); survivors only: dropped points carry no damage record
                dist = np.multiply(kept[:, 0], kept[:, 0], out=scratch("frustum_occlusion.r", (kept_idx.size,), np.float32))
                dist += np.multiply(kept[:, 1], kept[:, 1], out=out)
                np.sqrt(dist, out=dist)
                dist *= np.float32(PX_PER_M)  # 1 / angular width of a cell at this range (cells)
                np.maximum(dist, np.float32(1.0 / math.pi), out=dist)
                np.subtract(hw, np.take(d, kept_idx, out=out, mode="clip"), out=out)
                out *= dist
                out += np.float32(0.5)
                np.clip(out, 0.0, 1.0, out=out)

            return _points.finish(pts, keep, damage, cells, look_seed, _returns.MUD, float(params["ground_z"]), mask)
        out = x * ~blocked  # exact copy outside the wedge (x * 1), zeros inside
        _returns.write_cells(out, cells, look_seed, _returns.MUD)
        return out, mask
