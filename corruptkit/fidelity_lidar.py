"""How honest the LiDAR masks are: the measurements of ``benchmarks/fidelity_lidar.py``, as functions.

Each takes a clean input and a :class:`corruptkit.Corruption` (or two) and returns plain numbers, so
the benchmark and the tests measure the same thing:

- :func:`bev_point_agreement`: a point-form corruption against the BEV form on the same params
  (replayed on the clean cloud's encoding): occupancy IoU of the two corrupted grids and the share of
  the clean occupied cells each form empties.
- :func:`changed_per_mass`: cells whose encoded reading changed, per unit of mask mass sum(M).
- :func:`m0_violations`: cells with M == 0 whose reading changed (must be 0 in both forms).
- :func:`false_return_ranges`: planar ranges of the false returns a corruption added (points after
  the kept ones in the point form; newly occupied cells in the BEV form), and
  :func:`share_within` of them inside a radius.

All grids are the paper's BEV (float32 (2, 256, 256)); "changed" compares cells bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from corruptkit.datasets.bev import MAX_RANGE_M, encode_bev, normalised_range, occupancy_of

__all__ = ["bev_point_agreement", "changed_per_mass", "m0_violations", "false_return_ranges", "share_within", "point_bev"]


def point_bev(result: Any) -> tuple[np.ndarray, np.ndarray]:
    """The encoded BEV and occupancy of a point-form result (``extras['bev']``, ``['occupancy']``)."""
    return result.extras["bev"], result.extras["occupancy"]


def _changed(clean: np.ndarray, out: np.ndarray) -> np.ndarray:
    return (clean.view(np.uint32) != out.view(np.uint32)).any(axis=0)


def changed_per_mass(clean_bev: np.ndarray, out_bev: np.ndarray, mask: np.ndarray) -> float:
    """Cells whose reading changed (bit for bit, either channel) per unit of sum(M); nan if M is 0."""
    mass = float(mask.sum(dtype=np.float64))
    return float(_changed(clean_bev, out_bev).sum()) / mass if mass > 0 else float("nan")


def m0_violations(clean_bev: np.ndarray, out_bev: np.ndarray, mask: np.ndarray) -> int:
    """Cells where M == 0 but the reading changed: the honesty rule says there are none."""
    return int((_changed(clean_bev, out_bev) & (mask == 0)).sum())


def false_return_ranges(clean: np.ndarray, result: Any) -> np.ndarray:
    """Planar ranges (m, float64) of the false returns ``result`` added to ``clean``.

    Point form (``clean`` (N, 4+)): the rows after the kept points. BEV form: cells occupied in the
    output but not in ``clean``, at their centre's range.
    """
    if clean.ndim == 2:
        k = int(result.extras["kept"].sum())
        fake = result.data[k:]
        return np.hypot(fake[:, 0], fake[:, 1]).astype(np.float64)
    new = occupancy_of(result.data) & ~occupancy_of(clean)
    return normalised_range()[new].astype(np.float64) * MAX_RANGE_M


def share_within(ranges: np.ndarray, radius_m: float) -> float:
    """Share of ``ranges`` below ``radius_m``; nan when there are none."""
    return float(np.mean(ranges < radius_m)) if ranges.size else float("nan")


def bev_point_agreement(points: np.ndarray, result: Any, ground_z: float) -> dict[str, float]:
    """Compare a point-form corruption of ``points`` with the BEV form on the same params.

    Args:
        points: the clean cloud (N, 4+) float32.
        result: ``ck.corrupt(points, mode, ...)``.
        ground_z: the ground z the clean cloud is encoded at (``result.params['ground_z']``).

    Returns:
        ``iou``: occupancy IoU of the point form's encoded output and the BEV form's output;
        ``lost_points`` / ``lost_bev``: share of the clean occupied cells each form empties;
        ``lost_rel_diff``: |lost_bev - lost_points| / lost_points (nan if nothing is lost);
        ``K_points`` / ``K_bev``: the two K values.
    """
    from corruptkit.core import replay
    from corruptkit.registry import get_mode

    clean_bev, clean_occ = encode_bev(points, ground_z=ground_z)
    params = dict(result.params)
    if "ground_z" in (getattr(get_mode(result.mode), "params_schema", None) or {}):
        params["ground_z"] = None  # a BEV has no ground to record
    else:
        params.pop("ground_z", None)
    bev = replay(clean_bev, params)
    occ_p = result.extras["occupancy"]
    occ_b = occupancy_of(bev.data)
    union = int((occ_p | occ_b).sum())
    n_clean = int(clean_occ.sum())
    lost_p = float((clean_occ & ~occ_p).sum()) / max(n_clean, 1)
    lost_b = float((clean_occ & ~occ_b).sum()) / max(n_clean, 1)
    return {
        "iou": float((occ_p & occ_b).sum()) / union if union else 1.0,
        "lost_points": lost_p,
        "lost_bev": lost_b,
        "lost_rel_diff": abs(lost_b - lost_p) / lost_p if lost_p > 0 else float("nan"),
        "K_points": float(result.K),
        "K_bev": float(bev.K),
    }
