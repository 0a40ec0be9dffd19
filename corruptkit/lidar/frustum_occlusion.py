"""LiDAR ``frustum_occlusion``: an angular wedge from the sensor fully blocked (mud or debris on the dome).

Physical fault: a patch of mud on the rotating sensor's dome blocks every beam leaving through it, so
an azimuth wedge ``|azimuth - azimuth0| < half_width`` is empty at every range; light scattered by
the mud itself gives sparse false returns inside the wedge, denser near the sensor (range-modulated
Bernoulli noise, :mod:`corruptkit.lidar.bernoulli`).

Mask: the coverage of each cell by the wedge, anti-aliased over the cell's angular width ``a``
(one cell side over its distance): ``M = clip((half_width - |azimuth - azimuth0|) / a + 1/2, 0, 1)``.
M is 1 well inside, 0 outside, and ramps across the edge, so K is continuous in ``half_width`` and
every K up to 100 % (Table II's 64 % included) is reached exactly by solving one scalar.

Mud false returns: light the mud scatters straight back answers within a couple of metres of the
dome, so the range-modulated Bernoulli draw (:mod:`corruptkit.lidar.bernoulli`) is weighted by the
blocked cells times ``exp(-(R / MUD_M) ** 2)`` (nearly all within 2 m).

BEV (2, 256, 256): cells whose centre lies in the wedge (M > 1/2) are emptied, then mud false
returns are written into some of them; cells with M <= 1/2 keep their reading bit for bit.
Points (N, 4+): decided per cell, as the BEV: every return whose cell has M > 1/2 is dropped, every
other in-grid return kept (returns outside the grid by their own azimuth), so the encoded BEV of
each M <= 1/2 cell is bit-identical; mud returns go to the same cells as the BEV form, on the beam
of a dropped return at that azimuth. ``point_damage`` is M at each surviving return's cell (0
outside the wedge, at most 1/2 on the edge ramp; 0 for returns outside the grid, which no cell
claims) and 1 for mud returns.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from corruptkit._kernels import new_noise_seed
from corruptkit.inputs import is_points
from corruptkit.lidar import _points, _returns, bernoulli
from corruptkit.lidar._grid import N_CELLS, grid, near_cells
from corruptkit.mode import ApplyResult, Mode
from corruptkit.params import Int, Num, Opt
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, solve_strength

#: Azimuth range of the wedge's centre, radians (the BEV sees the front half-plane).
AZIMUTH_RANGE = (-math.radians(75.0), math.radians(75.0))
#: Widest half-width: pi blocks every direction.
HALF_WIDTH_MAX = math.pi
#: Cells narrower than this (radians, i.e. farther than 32 cells) have a hard-edged count outside
#: a window of half this width around each wedge edge; nearer cells are always summed exactly.
_FAR_WIDTH = 1.0 / 32.0
#: Range scale of the mud's own echo, metres (its false returns lie within ~2 m of the dome).
MUD_M = 1.0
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


def _in_wedge(x: np.ndarray, y: np.ndarray, azimuth0: float, half_width: float) -> np.ndarray:
    """bool: which points (float32 coordinates ``x``, ``y``) lie in the wedge |azimuth - azimuth0| <
    half_width (wrapping round behind the sensor), from cos(angle) against cos(half_width), without
    an arctangent."""
    dot = x * np.float32(math.cos(azimuth0))
    dot += y * np.float32(math.sin(azimuth0))  # R cos(angle)
    c = np.float32(math.cos(half_width))
    d2 = x * x
    d2 += y * y
    d2 *= c * c  # (R cos(half_width))^2
    if c >= 0:  # angle < half_width <= pi/2: in front of the wedge's axis and within the cone
        hit = dot > 0
        np.multiply(dot, dot, out=dot)
        hit &= dot > d2
        return hit
    hit = dot < 0  # wider than pi/2: everything but the back cone
    np.multiply(dot, dot, out=dot)
    hit &= dot >= d2
    return ~hit


def _out_of_grid_kept(cols: np.ndarray, inside: np.ndarray, azimuth0: float, half_width: float) -> np.ndarray:
    """bool (N,): the returns outside the wedge at their own azimuth (what decides the returns outside
    the grid; the caller overwrites the in-grid ones with their cells' decision), from the cloud's
    contiguous columns. A wedge in the front half-plane misses x <= 0, so only the out-of-grid
    returns ahead of the sensor (beyond 32 m or 16 m to a side: a small share of a scan) are
    tested; a wider wedge is tested on every return."""
    x, y = cols[0], cols[1]
    if abs(azimuth0) + half_width >= 0.5 * math.pi:
        return np.logical_not(_in_wedge(x, y, azimuth0, half_width))
    ahead = np.greater(x, np.float32(0.0))
    ahead &= ~inside
    at = np.flatnonzero(ahead)
    keep = np.ones(x.shape[0], bool)
    keep[at] = ~_in_wedge(np.take(x, at, mode="clip"), np.take(y, at, mode="clip"), azimuth0, half_width)
    return keep


@functools.cache
def _mud_profile() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx, r, dist = near_cells(4.0 * MUD_M)  # beyond, the mud's echo is below 1e-7 of its peak
    prof = np.exp(-((dist / MUD_M) ** 2))
    prof.setflags(write=False)
    return idx, r, prof


def _false_cells(params: dict[str, Any], blocked: np.ndarray) -> np.ndarray:
    idx, r, profile = _mud_profile()
    hit = bernoulli.draw(r, params["peak"], [int(params["noise_seed"]), _CELLS], weight=profile * blocked.ravel()[idx])
    return idx[hit]


def _cell_kinds(mask: np.ndarray, blocked: np.ndarray, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What the cell of each in-grid return (flat cells ``flat``) decides, from one gather of a byte
    per cell (0 blocked: M > 1/2; 1 kept, M == 0; 2 kept on the edge ramp, 0 < M <= 1/2): which
    returns are kept, bool (m,), and the positions of those in ramp cells, intp (few)."""
    kept_cells = ~blocked.ravel()
    kind = kept_cells.view(np.uint8) + (mask.ravel() > 0).view(np.uint8)  # 0, 1 or 2 (blocked cells have M > 0)
    kind &= kept_cells.view(np.uint8) * np.uint8(3)  # blocked: 0
    at = np.take(kind, flat, mode="clip")
    return at != 0, np.flatnonzero(at == 2)


def _ramp_damage(mask: np.ndarray, cells: _points.Cells, ramp_at: np.ndarray, kept_idx: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """``point_damage`` of the surviving returns (finish's callable form): M at the cell of an
    in-grid return, 0 outside the grid. Survivors' cells have M <= 1/2, and M > 0 only on the
    wedge's edge ramp, so only the returns in those few cells (positions ``ramp_at`` among the
    in-grid returns, :func:`_cell_kinds`) are looked up."""
    out.fill(0.0)
    if ramp_at.size:
        out[np.searchsorted(kept_idx, cells.ins[ramp_at])] = mask.ravel()[cells.flat[ramp_at]]


@register_mode("lidar/frustum_occlusion")
class FrustumOcclusion(Mode):
    params_schema = {
        "azimuth": Num(*AZIMUTH_RANGE),
        "half_width": Num(0.0, HALF_WIDTH_MAX),
        "peak": Num(*bernoulli.PEAK_RANGE),
        "noise_seed": Int(0, 2**63 - 1),
        "ground_z": Opt(Num(-100.0, 100.0)),
    }

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None, ground_z: float | None = None) -> dict[str, Any]:
        azimuth0 = float(rng.uniform(*AZIMUTH_RANGE))
        peak = bernoulli.draw_peak(rng)
        noise_seed = new_noise_seed(rng)
        K_lo, K_hi = _K_of(azimuth0, 0.0), _K_of(azimuth0, HALF_WIDTH_MAX)
        K = draw_target(FrustumOcclusion.spec.train_K, rng, K_target, (K_lo, K_hi))
        w = solve_strength(
            lambda hw: _K_of(azimuth0, hw), K, 0.0, HALF_WIDTH_MAX, mode=FrustumOcclusion.qualified, K_lo=K_lo, K_hi=K_hi
        )
        ground = _points.ground_of(x, ground_z) if is_points(x) else None
        return {"azimuth": azimuth0, "half_width": w, "peak": peak, "noise_seed": noise_seed, "ground_z": ground}

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> ApplyResult:
        mask = wedge_mask(params)
        blocked = mask > 0.5
        cells = _false_cells(params, blocked)
        look_seed = [int(params["noise_seed"]), _LOOK]
        if is_points(x):
            if params["ground_z"] is None:
                raise ValueError("params['ground_z'] must be a number for a point cloud (z of the ground in the sensor frame); got None")
            cols = _points.columns(x)  # x and y are read for the cells, z and intensity for the encoding
            pts = _points.checked_points(x, cols)
            ground_z = float(params["ground_z"])
            cells_pts = _points.cells_of(pts, cols)
            # in the grid the cell decides (M > 1/2 blocked), so M <= 1/2 cells keep every return;
            # outside it the wedge at the return's own azimuth does
            kept_in_grid, ramp_at = _cell_kinds(mask, blocked, cells_pts.flat)
            keep = _out_of_grid_kept(cols, cells_pts.inside, float(params["azimuth"]), float(params["half_width"]))
            keep[cells_pts.inside] = kept_in_grid
            fake = _returns.false_points(cells, look_seed, _returns.MUD, ground_z, pts.shape[1])
            _points.beam_heights(fake, pts, ~keep)
            damage = functools.partial(_ramp_damage, mask, cells_pts, ramp_at)
            # a kept cell keeps all its returns: the BEV is the clean cells' encoding, the blocked
            # ones cleared (no gather of the survivors' cells)
            return _points.finish(
                pts, keep, damage, cells, look_seed, _returns.MUD, ground_z, mask,
                cells=cells_pts, fake=fake, fake_in_cells=True, cols=cols, emptied=blocked.ravel(),
            )
        out_bev = x * ~blocked  # exact copy outside the wedge (x * 1), zeros inside
        _returns.write_cells(out_bev, cells, look_seed, _returns.MUD)
        return out_bev, mask
