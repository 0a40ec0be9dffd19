"""Input validation for each modality (SPEC section 3). Errors name the argument, what was expected
and what came, in one line."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["check_image", "check_lidar", "BEV_SHAPE", "is_points", "describe", "VALIDATORS"]

#: The paper's LiDAR BEV grid: (channels, rows, columns).
BEV_SHAPE = (2, 256, 256)
#: Widest point record accepted (x, y, z, intensity plus ring, time, ...); wider 2-D arrays are grids.
MAX_POINT_COLUMNS = 16


def describe(x: Any) -> str:
    """``"float64 (160, 704)"`` for arrays, the type name otherwise."""
    if isinstance(x, np.ndarray):
        return f"{x.dtype} {tuple(x.shape)}"
    return type(x).__name__


def check_image(image: Any, name: str = "image") -> np.ndarray:
    """Validate a camera frame: uint8 RGB (H, W, 3) with H, W > 0.

    Raises:
        TypeError: not a numpy array, or not uint8.
        ValueError: wrong rank, channel count, or an empty frame.
    """
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{name} must be a numpy uint8 array (H, W, 3); got {describe(image)}")
    if image.dtype != np.uint8:
        raise TypeError(f"{name} must be uint8 (H, W, 3); got {describe(image)}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"{name} must be uint8 RGB (H, W, 3); got {describe(image)}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"{name} must be non-empty (H, W, 3) with H, W > 0; got {describe(image)}")
    return np.ascontiguousarray(image)


def is_points(x: np.ndarray) -> bool:
    """True for a point cloud (N, 4+), False for a BEV (2, 256, 256)."""
    return x.ndim == 2


def check_lidar(x: Any, name: str = "lidar") -> np.ndarray:
    """Validate a LiDAR input: a float32 BEV (2, 256, 256) or a float32 point cloud (N, 4+), finite.

    Raises:
        TypeError: not a numpy array, or not float32.
        ValueError: wrong shape, NaN/Inf values, or an empty point cloud.
    """
    if not isinstance(x, np.ndarray):
        raise TypeError(f"{name} must be a float32 BEV (2, 256, 256) or point cloud (N, 4+); got {describe(x)}")
    if x.dtype != np.float32:
        raise TypeError(f"{name} must be float32 (a BEV (2, 256, 256) or points (N, 4+)); got {describe(x)}")
    if x.ndim == 2:
        if x.shape[0] == 0:
            raise ValueError(f"{name} point cloud is empty; expected (N, 4+) with N > 0, got {describe(x)}")
        if x.shape[1] < 4:
            raise ValueError(f"{name} point cloud must be (N, 4+) x, y, z, intensity; got {describe(x)}")
        if x.shape[1] > MAX_POINT_COLUMNS:  # e.g. a single-channel (256, 256) grid, not a cloud
            raise ValueError(
                f"{name} must be a BEV {BEV_SHAPE} or a point cloud (N, 4-{MAX_POINT_COLUMNS}); got {describe(x)}"
            )
    elif x.shape != BEV_SHAPE:
        raise ValueError(f"{name} BEV must be float32 {BEV_SHAPE}; got {describe(x)}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or Inf values; expected finite float32")
    return np.ascontiguousarray(x)


#: The input validator of each modality, read by :func:`corruptkit.registry.validator`.
VALIDATORS: dict[str, Callable[[Any], np.ndarray]] = {"camera": check_image, "lidar": check_lidar}
