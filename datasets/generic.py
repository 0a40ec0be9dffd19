"""Generic files: point clouds (.pcd, .ply, .npy, .bin, .pcd.bin) and images (.png, .jpg, .jpeg).

``GenericSource(path, columns=None)`` reads one file or every supported file of a folder (sorted by
name, one frame each). Point clouds are assumed to be in SPEC's sensor frame already (x forward,
y left, z up) except ``.pcd.bin``, read as a nuScenes LIDAR_TOP scan (5 columns, axes converted);
``ground_z`` is left None, so the BEV estimates it.

Columns: ``.bin`` is KITTI's 4 float32 per point and ``.pcd.bin`` nuScenes' 5, unless ``columns``
says otherwise: an int (values per point; the first four are x, y, z, intensity) or a sequence of
names, one per column, containing "x", "y", "z" and optionally "intensity" (extra names ignored).
``.npy`` arrays use their own width with the same column meaning.

Intensity, per file: kept when it lies in [0, 1]; divided by 255 when its maximum is in (1, 255]
(8-bit sensors), by 65535 when in (255, 65535] (16-bit); a file without intensity (a .ply or .pcd
without that field, a 3-column .npy, columns without "intensity") gets 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from corruptkit.datasets._io import check_image_size, finite_points, read_bin, read_image, read_npy_points, require_file
from corruptkit.datasets.frame import DataError, Frame, Source
from corruptkit.datasets.nuscenes import read_lidar_top

__all__ = ["GenericSource", "read_points", "POINT_SUFFIXES", "IMAGE_SUFFIXES", "suffix_of"]

POINT_SUFFIXES = (".pcd.bin", ".pcd", ".ply", ".npy", ".bin")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")

Columns = int | Sequence[str] | None


def suffix_of(path: Path) -> str:
    name = path.name.lower()
    for s in POINT_SUFFIXES + IMAGE_SUFFIXES:
        if name.endswith(s):
            return s
    return ""


def _normalise_intensity(i: np.ndarray, path: Path) -> np.ndarray:
    if i.size == 0:
        return i.astype(np.float32)
    lo, hi = float(i.min()), float(i.max())
    if lo < 0:
        raise DataError(path, f"negative intensity ({lo:g}); cannot normalise to [0, 1]")
    scale = 1.0 if hi <= 1.0 else 255.0 if hi <= 255.0 else 65535.0 if hi <= 65535.0 else None
    if scale is None:
        raise DataError(path, f"intensity up to {hi:g} is neither [0, 1], 8-bit nor 16-bit; cannot normalise")
    return (i / np.float32(scale)).astype(np.float32)


def _assemble(xyz: np.ndarray, intensity: np.ndarray | None, path: Path) -> np.ndarray:
    n = xyz.shape[0]
    if n == 0:
        raise DataError(path, "point cloud is empty (0 points)")
    out = np.zeros((n, 4), np.float32)
    out[:, :3] = xyz
    if intensity is not None:
        out[:, 3] = _normalise_intensity(np.asarray(intensity, np.float32).reshape(-1), path)
    return finite_points(out, path)


def _by_columns(arr: np.ndarray, columns: Columns, path: Path) -> np.ndarray:
    if columns is None or isinstance(columns, int):
        if arr.shape[1] < 3:
            raise DataError(path, f"need at least x, y, z columns; got {arr.shape[1]}")
        return _assemble(arr[:, :3], arr[:, 3] if arr.shape[1] > 3 else None, path)
    names = [str(c).lower() for c in columns]
    if len(names) != arr.shape[1]:
        raise DataError(path, f"columns= names {len(names)} columns but the file has {arr.shape[1]}")
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise DataError(path, f"columns= lacks {', '.join(missing)} (got {names})")
    xyz = arr[:, [names.index(c) for c in "xyz"]]
    key = next((k for k in ("intensity", "reflectance", "i") if k in names), None)
    return _assemble(xyz, arr[:, names.index(key)] if key else None, path)


def _header(path: Path, end: bytes, limit: int = 4096) -> tuple[list[str], int]:
    """The text lines of a .pcd/.ply header up to and including ``end``, and the header's byte length."""
    with open(path, "rb") as fh:
        head = fh.read(limit)
    lines, pos = [], 0
    for raw in head.splitlines(keepends=True):
        pos += len(raw)
        line = raw.decode("ascii", "replace").strip()
        lines.append(line)
        if line.lower().startswith(end.decode()):
            return lines, pos
    raise DataError(path, f"header is incomplete (no {end.decode()!r} line in the first {limit} bytes)")


def _declared_points(path: Path, suffix: str) -> int:
    """Validate a .pcd/.ply header (and, for binary data, the file size); return its point count.

    open3d's tensor reader does not fail on a broken header: it can return garbage or billions of
    points, so the header is checked here first."""
    if suffix == ".pcd":
        lines, hlen = _header(path, b"data")
        kv = {ln.split()[0].upper(): ln.split()[1:] for ln in lines if ln and not ln.startswith("#")}
        for key in ("FIELDS", "SIZE", "TYPE", "POINTS", "DATA"):
            if key not in kv:
                raise DataError(path, f"PCD header lacks {key}")
        try:
            n = int(kv["POINTS"][0])
            sizes = [int(v) for v in kv["SIZE"]]
            counts = [int(v) for v in kv.get("COUNT", ["1"] * len(sizes))]
        except (ValueError, IndexError):
            raise DataError(path, "PCD header has a non-integer POINTS, SIZE or COUNT") from None
        if kv["DATA"][0].lower() == "binary":
            need = hlen + n * sum(s * c for s, c in zip(sizes, counts))
            if path.stat().st_size < need:
                raise DataError(path, f"truncated binary PCD: {path.stat().st_size} bytes, header promises {need}")
        return n
    lines, hlen = _header(path, b"end_header")
    if not lines or lines[0].lower() != "ply":
        raise DataError(path, "not a PLY file (first line is not 'ply')")
    n, row, in_vertex, fmt = None, 0, False, ""
    for ln in lines:
        f = ln.split()
        if len(f) >= 2 and f[0] == "format":
            fmt = f[1]
        elif len(f) == 3 and f[0] == "element":
            in_vertex = f[1] == "vertex"
            if in_vertex:
                try:
                    n = int(f[2])
                except ValueError:
                    break
        elif in_vertex and len(f) >= 3 and f[0] == "property":
            row = -1 if f[1] == "list" or row < 0 else row + _PLY_SIZES.get(f[1], 0)
    if n is None:
        raise DataError(path, "PLY header declares no 'element vertex N'")
    size = path.stat().st_size
    if fmt.startswith("binary") and row > 0 and size < hlen + n * row:
        raise DataError(path, f"truncated binary PLY: {size} bytes, header promises at least {hlen + n * row}")
    return n


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def _read_open3d(path: Path, suffix: str) -> np.ndarray:
    if path.stat().st_size == 0:
        raise DataError(path, "empty point cloud file (0 bytes)")
    n = _declared_points(path, suffix)
    import open3d as o3d  # heavy (~1.4 s); only for .pcd / .ply

    try:
        pcd = o3d.t.io.read_point_cloud(str(path))
    except RuntimeError as exc:
        raise DataError(path, f"open3d cannot read it ({str(exc).splitlines()[0]})") from None
    got = pcd.point.positions.shape[0] if "positions" in pcd.point else 0
    if got == 0 or got != n:
        raise DataError(path, f"read {got} points but the header declares {n} (corrupt or empty file)")
    xyz = pcd.point.positions.numpy().astype(np.float32)
    inten = None
    for key in ("intensity", "intensities", "reflectance", "scalar_intensity"):
        if key in pcd.point:
            inten = pcd.point[key].numpy()
            break
    return _assemble(xyz, inten, path)


def read_points(path: str | Path, columns: Columns = None) -> np.ndarray:
    """Any supported point-cloud file as float32 (N, 4) x, y, z, intensity in [0, 1] (module docstring)."""
    p = require_file(path, "point cloud")
    suffix = suffix_of(p)
    if suffix == ".pcd.bin" and columns is None:
        return read_lidar_top(p)
    if suffix in (".bin", ".pcd.bin"):
        width = columns if isinstance(columns, int) else 4 if columns is None else len(columns)
        if width < 3:
            raise DataError(p, f"columns must give at least 3 values per point (x, y, z); got {width}")
        return _by_columns(read_bin(p, width), columns, p)
    if suffix == ".npy":
        return _by_columns(read_npy_points(p, min_columns=3), columns, p)
    if suffix in (".pcd", ".ply"):
        return _read_open3d(p, suffix)
    raise DataError(p, f"unsupported point-cloud suffix (supported: {', '.join(POINT_SUFFIXES)})")


class GenericSource(Source):
    """Frames from one file or a folder of supported files (see the module docstring)."""

    name = "generic"

    def __init__(self, path: str | Path, *, columns: Columns = None, image_size: tuple[int, int] | None = None) -> None:
        self.image_size = check_image_size(image_size)
        p = Path(path)
        if not p.exists():
            raise DataError(p, "file or folder does not exist")
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.is_file() and suffix_of(f))
            if not files:
                raise DataError(p, f"no supported files ({', '.join(POINT_SUFFIXES + IMAGE_SUFFIXES)}) in this folder")
        else:
            if not suffix_of(p):
                raise DataError(p, f"unsupported file type (supported: {', '.join(POINT_SUFFIXES + IMAGE_SUFFIXES)})")
            files = [p]
        self.files, self.columns = files, columns
        super().__init__([f.name for f in files])

    def _load(self, i: int) -> Frame:
        f = self.files[i]
        calib: dict[str, Any] = {"path": str(f)}
        if suffix_of(f) in IMAGE_SUFFIXES:
            return Frame(source="generic", frame_id=self.ids[i], image=read_image(f, self.image_size), calib=calib, sequence=str(f.parent))
        return Frame(source="generic", frame_id=self.ids[i], points=read_points(f, self.columns), calib=calib,
                     sequence=str(f.parent))
