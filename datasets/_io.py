"""File readers shared by the scene sources. Each either returns a complete array or raises one
:class:`~corruptkit.datasets.frame.DataError` naming the file and the problem."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from corruptkit.datasets.frame import DataError

__all__ = ["read_image", "read_image_sized", "image_dims", "reduced_flag", "check_image_size", "read_bin", "read_npy_points", "require_dir", "require_file",
           "read_bytes", "read_text", "finite_points", "stems", "max_pixels"]


def require_dir(path: str | Path, what: str = "folder") -> Path:
    p = Path(path)
    if not p.exists():
        raise DataError(p, f"{what} does not exist")
    if not p.is_dir():
        raise DataError(p, f"expected a {what}, found a file")
    return p


def require_file(path: str | Path, what: str = "file") -> Path:
    """``path`` as a Path when it is a regular file (a FIFO would block a read, a device never end)."""
    p = Path(path)
    if not p.is_file():
        raise DataError(p, f"{what} does not exist" if not p.exists() else f"{what} is not a regular file (a FIFO, device or folder)")
    return p


def read_bytes(path: str | Path, what: str = "file", count: int = -1) -> np.ndarray:
    """The bytes of a regular file as uint8 (at most ``count`` when >= 0); DataError when unreadable."""
    p = require_file(path, what)
    try:
        return np.fromfile(p, np.uint8, count=count)
    except OSError as exc:
        raise DataError(p, f"{what} cannot be read ({exc.strerror or type(exc).__name__})") from None


def read_text(path: str | Path, what: str = "file") -> str:
    """The text of a regular file; DataError when it cannot be read or is not text."""
    p = require_file(path, what)
    try:
        return p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        raise DataError(p, f"unreadable {what} ({why})") from None


def max_pixels() -> int:
    """The pixel cap in force: :data:`corruptkit.datasets.MAX_PIXELS` (set it, or CORRUPTKIT_MAX_PIXELS)."""
    return int(sys.modules[__package__].MAX_PIXELS)  # the parent package is imported before this module


def read_image(path: str | Path, size: tuple[int, int] | None = None) -> np.ndarray:
    """uint8 RGB (H, W, 3) from a .png/.jpg (grey images are expanded to 3 channels).

    Args:
        path: the image file.
        size: (H, W) to resize to, or None for the native size. When the target is at most half
            (a quarter, an eighth) of the native size in both axes the file is decoded reduced
            (``cv2.IMREAD_REDUCED_COLOR_2/4/8``: a JPEG decodes its DCT at that scale, several times
            faster), then resized: cv2.INTER_AREA when shrinking both axes, else cv2.INTER_LINEAR.
    """
    return read_image_sized(path, size)[0]


def read_image_sized(path: str | Path, size: tuple[int, int] | None = None) -> tuple[np.ndarray, tuple[int, int]]:
    """:func:`read_image` and the file's native (H, W) from its header, from one read of the file."""
    p = Path(path)
    data = read_bytes(p, "image")
    dims = image_dims(data) if data.size else None
    if dims is None:
        raise DataError(p, f"unreadable image ({data.size} bytes; not a valid PNG/JPEG: no PNG IHDR or JPEG frame header)")
    cap = max_pixels()
    if dims[0] * dims[1] > cap:
        raise DataError(p, f"image header claims {dims[0]:,} x {dims[1]:,} = {dims[0] * dims[1]:,} pixels, over the cap of "
                           f"{cap:,} (corruptkit.datasets.MAX_PIXELS / CORRUPTKIT_MAX_PIXELS); not decoded")
    flag = cv2.IMREAD_COLOR if size is None else reduced_flag(dims, size)
    bgr = cv2.imdecode(data, flag)
    if bgr is None:
        raise DataError(p, f"unreadable image ({data.size} bytes; not a valid PNG/JPEG)")
    if size is not None and bgr.shape[:2] != tuple(size):
        shrink = bgr.shape[0] >= size[0] and bgr.shape[1] >= size[1]
        bgr = cv2.resize(bgr, (int(size[1]), int(size[0])), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dims


def check_image_size(size: object) -> tuple[int, int] | None:
    """A camera target size (H, W) of two ints >= 1, or None."""
    if size is None:
        return None
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 16384 for v in size)):
        raise ValueError(f"image_size must be (H, W), two ints in 1..16384; got {size!r}")
    return int(size[0]), int(size[1])


_REDUCED = ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4), (2, cv2.IMREAD_REDUCED_COLOR_2))


def reduced_flag(native: tuple[int, int], size: tuple[int, int]) -> int:
    """The cv2.imdecode flag that decodes an image of ``native`` (H, W) at the smallest power-of-two
    reduction still at least ``size`` (H, W) in both axes (``IMREAD_COLOR`` when none is)."""
    for f, flag in _REDUCED:
        if native[0] // f >= size[0] and native[1] // f >= size[1]:
            return flag
    return cv2.IMREAD_COLOR


def image_dims(data: np.ndarray | bytes) -> tuple[int, int] | None:
    """(H, W) from a PNG or JPEG header without decoding it, or None when the header is not one."""
    b = bytes(data[:8]) if isinstance(data, np.ndarray) else data[:8]
    if b == b"\x89PNG\r\n\x1a\n":
        if bytes(data[12:16]) != b"IHDR":  # the first chunk of every PNG
            return None
        head = bytes(data[16:24])
        h, w = int.from_bytes(head[4:8], "big"), int.from_bytes(head[0:4], "big")
        return (h, w) if len(head) == 8 and 0 < h < 2**31 and 0 < w < 2**31 else None
    if b[:2] != b"\xff\xd8":
        return None
    buf = memoryview(data if isinstance(data, bytes) else data.tobytes())
    i = 2
    while i + 9 < len(buf):
        if buf[i] != 0xFF:
            return None
        marker = buf[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        length = int.from_bytes(buf[i + 2 : i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start-of-frame segment
            h, w = int.from_bytes(buf[i + 5 : i + 7], "big"), int.from_bytes(buf[i + 7 : i + 9], "big")
            return (h, w) if h and w else None
        i += 2 + length
    return None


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
    try:
        return np.fromfile(p, "<f4").reshape(-1, width)
    except (OSError, ValueError) as exc:  # unreadable, or changed size while being read
        raise DataError(p, f"point cloud cannot be read ({getattr(exc, 'strerror', None) or str(exc).splitlines()[0]})") from None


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
    if np.isfinite(pts[:, :4]).all():  # the common case, 30x cheaper than counting rows
        return pts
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
