"""LiDAR ``signal_drop``: frame-wide jamming; true returns replaced by spurious ones.

Physical fault: an interfering emitter (another LiDAR, a jammer) swamps the receiver, so a true echo
is lost with probability ``s`` (the jamming strength) anywhere in the frame, and the receiver reports
spurious returns instead, sparse and denser near the sensor (range-modulated Bernoulli noise,
:mod:`corruptkit.lidar.bernoulli`, with density ``s * peak * (1 - r)``).

Mask: uniform ``s`` over the grid (a global, sensor-wide fault): the probability that a cell's true
return is lost. K = 100 * s; the training K of 100 means every true return is gone and only spurious
returns remain; a lower target sets a partial strength.

BEV (2, 256, 256): occupied cells keep their reading unless their per-cell draw falls below ``s``
(then emptied); spurious cells are overwritten with a spurious height and intensity.
Points (N, 4+): each point is dropped with probability ``s``; one spurious point is added in every
spurious cell (the same cells as the BEV form). ``point_damage`` is ``s`` for surviving true points
and 1 for spurious ones.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from corruptkit._kernels import new_noise_seed
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns, bernoulli
from corruptkit.lidar._grid import GRID_SIZE, grid
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, unit_strength

# sub-streams of params["noise_seed"]
_DROP, _CELLS, _LOOK = 1, 2, 3


def _spurious_cells(params: dict[str, Any], s: float) -> np.ndarray:
    seed = int(params["noise_seed"])
    return np.flatnonzero(bernoulli.draw(grid().r, params["peak"], [seed, _CELLS], weight=s))


@register_mode("lidar/signal_drop")
class SignalDrop:
    accepts_points = True

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        peak = bernoulli.draw_peak(rng)
        noise_seed = new_noise_seed(rng)
        K = draw_target(SignalDrop.spec.train_K, rng, K_target)
        params: dict[str, Any] = {"strength": K / 100.0, "peak": peak, "noise_seed": noise_seed}
        if is_points(x):
            params["ground_z"] = _points.ground_of(x)
        return params

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, ...]:
        s = unit_strength(params)
        seed = int(params["noise_seed"])
        mask = np.full((GRID_SIZE, GRID_SIZE), s, np.float32)
        if is_points(x):
            pts = _points.checked_points(x)
            keep = _points.uniform16(pts.shape[0], [seed, _DROP]) >= np.float32(s * 65536.0)
            cells = _spurious_cells(params, s) if s > 0 else np.zeros(0, np.int64)
            return _points.finish(pts, keep, s, cells, [seed, _LOOK], _returns.SPURIOUS, float(params["ground_z"]), mask)
        if s == 0.0:
            return x.copy(), mask
        out = _points.drop_returns(x, s, [seed, _DROP])
        _returns.write_cells(out, _spurious_cells(params, s), [seed, _LOOK], _returns.SPURIOUS)
        return out, mask
