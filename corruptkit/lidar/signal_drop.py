"""LiDAR ``signal_drop``: frame-wide jamming; true returns replaced by spurious ones.

Physical fault: an interfering emitter (another LiDAR, a jammer) swamps the receiver, so each true
echo is lost with probability ``s`` (the jamming strength) anywhere in the frame, and the receiver
reports the interferer's pulses instead. Those spurious returns lie on the victim's own rays: a
foreign pulse train drifts slowly against the victim's, so over a run of consecutive azimuth steps
the pulses arrive at the same delay and read as one false range, an arc about the sensor (Kim,
Eom & Park, ITNG 2015, "An experiment of mutual interference between automotive LIDAR scanners";
Diehm et al., SPIE 2018, crosstalk in multi-LiDAR setups). Each ray
(:data:`RAYS_AZIMUTH` azimuth steps over the BEV's half-plane x :data:`BEAMS` beams) carries a
spurious return with the range-modulated Bernoulli probability ``peak * (1 - r_arc) * s``
(:mod:`corruptkit.lidar.bernoulli`, peak 1-3 %), ``r_arc`` the normalised false range of its run,
so arcs are denser near the sensor and at higher strength (a superset of the same rays).

Mask: uniform ``s`` over the grid (a global, sensor-wide fault): the probability that a true return
is lost. K = 100 * s; the training K of 100 means every true return is gone and only spurious
returns remain; a lower target sets a partial strength.

Points (N, 4+): each return is lost with probability ``s``; a cell is emptied when all its returns
are, decided by one per-cell uniform (:func:`corruptkit.lidar._points.keep_points`); one spurious
point is added in every cell a spurious ray lands in. ``point_damage`` is ``s`` for surviving true
points and 1 for spurious ones.
BEV (2, 256, 256): the emulation: an occupied cell at range r holding ``n(r)`` returns
(:func:`corruptkit.lidar._points.expected_returns`) is emptied when the same per-cell uniform falls
below ``s ** n(r)``; spurious cells (the same as the point form's) are overwritten with a spurious
height and intensity.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from corruptkit._kernels import new_noise_seed
from corruptkit.datasets.bev import GRID_SIZE, MAX_RANGE_M, PX_PER_M, occupancy_of
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns, bernoulli
from corruptkit.mode import ApplyResult, Mode
from corruptkit.params import Int, Num, Opt
from corruptkit.registry import register_mode
from corruptkit.rng import make_rng
from corruptkit.severity import draw_target, uniform_mask, unit_strength

#: Virtual rays of the interfered sensor over the BEV's half-plane: azimuth steps (0.18 deg) x beams.
RAYS_AZIMUTH = 1024
BEAMS = 64
#: Mean length of a run of azimuth steps sharing one false range (an arc), steps (~5.6 deg).
ARC_STEPS = 32
#: Normalised false ranges of the arcs are uniform in this interval.
ARC_R = (0.03, 1.0)
# sub-streams of params["noise_seed"]
_DROP, _CELLS, _LOOK, _POINT, _ARCS = 1, 2, 3, 4, 5


def _arc_ranges(seed: int) -> np.ndarray:
    """float64 (RAYS_AZIMUTH,): the normalised false range of each azimuth step (runs of a shared value)."""
    rng = make_rng([seed, _ARCS])  # the library's PCG64 stream of that seed sequence
    lengths = rng.geometric(1.0 / ARC_STEPS, size=RAYS_AZIMUTH)  # more than enough runs
    starts = np.cumsum(lengths) - lengths
    n_runs = int(np.searchsorted(starts, RAYS_AZIMUTH))
    values = rng.uniform(*ARC_R, size=n_runs)
    run_of_step = np.searchsorted(starts[:n_runs], np.arange(RAYS_AZIMUTH), side="right") - 1
    return values[run_of_step]


@functools.cache
def _step_azimuth() -> tuple[np.ndarray, np.ndarray]:
    az = -math.pi / 2 + (np.arange(RAYS_AZIMUTH) + 0.5) * (math.pi / RAYS_AZIMUTH)
    return np.cos(az), np.sin(az)


def spurious_cells(params: dict[str, Any], s: float) -> np.ndarray:
    """Flat cells (int64, sorted, unique) where a spurious ray lands, for strength ``s``."""
    seed = int(params["noise_seed"])
    r_step = _arc_ranges(seed)
    # ray (step, beam), step-major, lies at its step's false range
    hit = bernoulli.draw_sparse(RAYS_AZIMUTH * BEAMS, lambda rays: r_step[rays // BEAMS], params["peak"], [seed, _CELLS], weight=s)
    # all beams of a step land in the same cell: the distinct steps, from the ascending rays in one
    # pass (np.unique's sort is not needed)
    step = hit // BEAMS
    step = step[np.concatenate([[True], step[1:] != step[:-1]])] if step.size else step
    cos, sin = _step_azimuth()
    dist = r_step[step] * MAX_RANGE_M
    x, y = dist * cos[step], dist * sin[step]
    row = GRID_SIZE - 1 - np.floor(x * PX_PER_M)  # as the encoder bins: row = 255 - floor(8 x)
    col = np.floor(GRID_SIZE // 2 - y * PX_PER_M)
    ok = (row >= 0) & (row < GRID_SIZE) & (col >= 0) & (col < GRID_SIZE)
    return np.unique(row[ok].astype(np.int64) * GRID_SIZE + col[ok].astype(np.int64))


def _no_cells(n: int) -> _points.Cells:
    # the cells of a cloud none of whose points is kept: none are needed
    empty = np.zeros(0, np.intp)
    return _points.Cells(np.zeros(n, bool), empty, empty)


@register_mode("lidar/signal_drop")
class SignalDrop(Mode):
    params_schema = {
        "strength": Num(0.0, 1.0),
        "peak": Num(*bernoulli.PEAK_RANGE),
        "noise_seed": Int(0, 2**63 - 1),
        "returns_10m": Num(*_points.RETURNS_10M_RANGE),
        "ground_z": Opt(Num(-100.0, 100.0)),
    }

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None, ground_z: float | None = None) -> dict[str, Any]:
        peak = bernoulli.draw_peak(rng)
        noise_seed = new_noise_seed(rng)
        K = draw_target(SignalDrop.spec.train_K, rng, K_target)
        points = is_points(x)
        return {
            "strength": K / 100.0,
            "peak": peak,
            "noise_seed": noise_seed,
            # the cell loss s^n only depends on n below full strength
            "returns_10m": _points.estimate_returns_10m(x) if points and K < 100.0 else _points.RETURNS_10M,
            "ground_z": _points.ground_of(x, ground_z) if points else None,
        }

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> ApplyResult:
        s = np.float32(unit_strength(params))  # decisions read the strength as the mask holds it
        seed = int(params["noise_seed"])
        mask = uniform_mask((GRID_SIZE, GRID_SIZE), float(s))  # K known without reading 65536 cells
        cells = spurious_cells(params, float(s)) if s > 0 else np.zeros(0, np.int64)
        look_seed = [seed, _LOOK]
        if is_points(x):
            if params["ground_z"] is None:
                raise ValueError("params['ground_z'] must be a number for a point cloud (z of the ground in the sensor frame); got None")
            ground_z = float(params["ground_z"])
            if s == 1:  # every return is lost: nothing to bin
                pts = _points.checked_points(x)
                keep = np.zeros(pts.shape[0], bool)
                return _points.finish(pts, keep, 1.0, cells, look_seed, _returns.SPURIOUS, ground_z, mask, cells=_no_cells(pts.shape[0]))
            cols = _points.columns(x)  # x and y are read for the cells, z and intensity for the encoding
            pts = _points.checked_points(x, cols)
            cells_pts = _points.cells_of(pts, cols)
            if s == 0:
                keep = np.ones(pts.shape[0], bool)
                kept = _points.survivors_of(keep, cells_pts, np.ones(cells_pts.ins.size, bool))
            else:
                kept = _points.survivors(float(s), cells_pts, [seed, _DROP], [seed, _POINT])
            return _points.finish(pts, kept.keep, float(s), cells, look_seed, _returns.SPURIOUS, ground_z, mask, cells=cells_pts, kept=kept, cols=cols)
        if s == 0:
            return x.copy(), mask
        occ = np.flatnonzero(occupancy_of(x))
        if s == 1:  # every return is lost: lose_cells empties every occupied cell (P = 1), no draw needed
            out = x.copy()
            flat = out.reshape(2, -1)
            flat[0, occ] = 0.0
            flat[1, occ] = 0.0
        else:
            out = _points.lose_cells(x, occ, float(s), float(params["returns_10m"]), [seed, _DROP])
        _returns.write_cells(out, cells, look_seed, _returns.SPURIOUS)
        return out, mask
