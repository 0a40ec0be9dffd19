"""Shared plumbing of the point-level LiDAR modes: ground plane, per-point uniforms, the result.

A point-level mode drops some of the cloud's points, appends false returns, and reports

- ``data``: the corrupted cloud, float32 (N', C) with the input's column count: kept input points
  first (in input order), then the false returns (extra columns 0);
- ``mask``: the BEV-grid damage mask, float32 (256, 256), with the same meaning as the mode's
  BEV-level mask, so K is comparable between the two forms;
- ``extras``: ``bev`` / ``occupancy`` (the corrupted cloud encoded with
  :func:`corruptkit.datasets.bev.encode_bev` at the recorded ``ground_z``), ``point_damage``
  (float32 (N',): the fault's damage at each output point, 1 for a false return) and ``kept``
  (bool (N,): which input points survive).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from corruptkit.datasets.bev import check_points, encode_bev, estimate_ground_z, occupancy_of
from corruptkit.lidar._returns import Appearance, false_points
from corruptkit.rng import make_rng

__all__ = ["ground_of", "uniform16", "finish", "checked_points"]

#: Points used to fit the ground plane (a strided subset: a plane is pinned by 2k returns; on the
#: KITTI scan the fit moves by 0.5 mm against the full cloud).
_GROUND_SAMPLE = 2048
_ONE_BITS = int(np.float32(1.0).view(np.uint32))


def checked_points(points: np.ndarray) -> np.ndarray:
    """The cloud, checked for what the encoder needs beyond :func:`corruptkit.inputs.check_lidar`
    (which ``corrupt`` and ``replay`` have already run): intensity in [0, 1].

    Raises:
        ValueError: intensity (column 3) outside [0, 1], e.g. nuScenes' raw 0-255.
    """
    # One pass instead of min and max: a finite float32 lies in [+0, 1] iff its bit pattern is at
    # most 1.0's (negative values have the sign bit set); -0.0 takes the slow path, which accepts it.
    if int(points[:, 3].view(np.uint32).max()) > _ONE_BITS:
        check_points(points, name="lidar")  # raises its one-line message with the fix
    return points


def ground_of(points: np.ndarray) -> float:
    """z of the ground plane in the sensor frame, fitted deterministically on a strided subset.

    Clouds too sparse for the plane fit (fewer than 50 returns 2.5-30 m from the sensor) take the
    lowest return as the ground. The value is stored in params, so replay never refits.
    """
    stride = max(1, points.shape[0] // _GROUND_SAMPLE)
    try:
        return float(estimate_ground_z(points[::stride]))
    except ValueError:
        return float(points[:, 2].min())


def uniform16(n: int, seed: Any) -> np.ndarray:
    """n uniform uint16 values from ``seed`` (raw PCG64 output: ~5x faster than ``rng.random``)."""
    raw = make_rng(seed).bit_generator.random_raw((n + 3) // 4)
    return raw.view(np.uint16)[:n]


def drop_returns(bev: np.ndarray, p: float | np.ndarray, seed: Any) -> np.ndarray:
    """The BEV form of losing returns: a copy of ``bev`` with each occupied cell emptied with
    probability ``p`` (a scalar, or a (256, 256) per-cell map), decided by the same 16-bit uniforms
    (:func:`uniform16` of ``seed``) the point variants use."""
    out = bev.copy()
    occ = np.flatnonzero(occupancy_of(bev))
    u = uniform16(occ.size, seed)
    threshold = np.float32(p * 65536.0) if np.isscalar(p) else p.ravel()[occ] * np.float32(65536.0)
    out.reshape(2, -1)[:, occ[u < threshold]] = 0.0
    return out


def finish(
    points: np.ndarray,
    keep: np.ndarray,
    damage: np.ndarray | float | Callable[[np.ndarray, np.ndarray, np.ndarray], Any],
    false_cells: np.ndarray,
    look_seed: Any,
    look: Appearance,
    ground_z: float,
    mask: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Assemble a point-level result.

    Args:
        points: the clean cloud (N, C) float32, checked (:func:`checked_points`).
        keep: bool (N,), input points that survive.
        damage: the fault's damage at every input point, (N,) or a scalar; or a function
            ``damage(kept_idx, kept_points, out)`` writing it for the kept points only (their input
            indices and rows) into ``out`` (k,) float32, for damage that only survivors need.
        false_cells: flat BEV cell indices that receive one false return each.
        look_seed, look: seed and appearance of the false returns.
        ground_z: ground plane z used for the false returns' height and for the encoding.
        mask: the (256, 256) float32 grid mask.

    Raises:
        ValueError: ``ground_z`` not finite in float32.
    """
    if not np.isfinite(np.float32(ground_z)):
        raise ValueError(f"params['ground_z'] must be a finite number (z of the ground in the sensor frame); got {ground_z!r}")
    kept_idx = np.flatnonzero(keep)
    k = kept_idx.size
    fake = false_points(false_cells, look_seed, look, ground_z, points.shape[1])
    data = np.empty((k + fake.shape[0], points.shape[1]), np.float32)
    # np.take with out= is buffered (slow) in its default mode="raise"; the indices are in range
    np.take(points, kept_idx, axis=0, out=data[:k], mode="clip")
    data[k:] = fake
    dmg = np.empty(data.shape[0], np.float32)
    if callable(damage):
        damage(kept_idx, data[:k], dmg[:k])
    elif isinstance(damage, np.ndarray):
        np.take(damage, kept_idx, out=dmg[:k], mode="clip")
    else:
        dmg[:k] = damage
    dmg[k:] = 1.0
    # data is a checked cloud plus false returns that are finite and in range by construction
    bev, occupancy = encode_bev(data, ground_z=ground_z, checked=True)
    return data, mask, {"bev": bev, "occupancy": occupancy, "point_damage": dmg, "kept": keep}
