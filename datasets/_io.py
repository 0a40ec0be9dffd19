"""File readers shared by the scene sources. Each either returns a complete array or raises one
:class:`~corruptkit.datasets.frame.DataError` naming the file and the problem."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from corruptkit.datasets.frame import DataError

__all__ = ["read_image", "read_bin", "read_npy_points", "require_dir", "require_file", "finite_points", "stems"]


def require_dir(path: str | Path, what: str = "folder") -> Path:
    p = Path(path)
    if not p.exists():
        raise DataError(p, f"{what} does not exist")
    if not p.is_dir():
        raise DataError(p, f"expected a {what}, found a file")
    return p


def require_file(path: str | Path, what: str = "file") -> Path:
    p = Path(path)
    if not p.is_file():
        raise DataError(p, f"{what} does not exist" if not p.exists() else f"{what} is not a regular file")
    return p


def read_image(path: str | Path) -> np.ndarray:
    """uint8 RGB (H, W, 3) from a .png/.jpg (grey images are expanded to 3 channels)."""
    p = require_file(path, "image")
    data = np.fromfile(p, np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise DataError(p, f"unreadable image ({data.size} bytes; not a valid PNG/JPEG)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_bin(path: str | Path, width: int) -> np.ndarray:
    """float32 (N, width) from a raw little-endian float32 file (KITTI .bin, nuScenes .pcd.bin)."""
    p = require_file(path, "point cloud")
    size = p.stat().st_size
    row = 4 * width
    if size == 0:
        raise DataError(p, "empty point cloud file (0 bytes)")
    if size % row:
        raise DataError(
            p,
            f"size {size} bytes is not a multiple of {row} ({width} float32 per point): truncated file or wrong "
            f"column count (pass columns= to say how many values each point has)",
        )
    return np.fromfile(p, "<f4").reshape(-1, width)


def read_npy_points(path: str | Path, min_columns: int = 4) -> np.ndarray:
    """float32 (N, C >= min_columns) from a .npy holding a numeric 2-D array (no pickles)."""
    p = require_file(path, "point cloud")
    try:
        arr = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise DataError(p, f"not a readable .npy array ({str(exc).splitlines()[0]})") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu" or arr.ndim != 2 or arr.shape[1] < min_columns:
        got = f"{arr.dtype} {arr.shape}" if isinstance(arr, np.ndarray) else type(arr).__name__
        raise DataError(p, f"expected a numeric (N, {min_columns}+) array x, y, z, intensity; got {got}")
    if arr.shape[0] == 0:
        raise DataError(p, "point cloud is empty (0 points)")
    return arr.astype(np.float32, copy=False)


def finite_points(pts: np.ndarray, path: str | Path) -> np.ndarray:
    """Drop nothing silently: non-finite coordinates are an error naming the file."""
    bad = ~np.isfinite(pts[:, :4]).all(axis=1)
    if bad.any():
        raise DataError(path, f"{int(bad.sum())} of {len(pts)} points have NaN/Inf coordinates or intensity")
    return pts


def stems(folder: Path, suffix: str) -> dict[str, Path]:
    """{stem: path} of the files in ``folder`` ending in ``suffix`` (the full suffix, e.g. '.pcd.bin')."""
    out = {}
    for f in folder.iterdir():
        if f.is_file() and f.name.endswith(suffix):
            out[f.name[: -len(suffix)]] = f
    return out
