"""The shard table layout (SPEC section 7) and the row codec.

Layout decision. Arrays are stored as a ``binary`` column of their raw C-order bytes plus two
self-describing companions, ``<name>_shape`` (``list<int32>``) and ``<name>_dtype`` (a NumPy dtype
string with explicit byte order, ``"|u1"``, ``"<f4"``), all zstd-compressed. Measured against every
reader the README names: pyarrow.dataset, pandas, polars, DuckDB and Hugging Face ``datasets`` 5.x
all read this layout natively, while Arrow's ``fixed_shape_tensor`` extension type is rejected by HF
``datasets`` and nested ``list<list<...>>`` columns cost several times more to decode. Any reader
rebuilds an array with ``np.frombuffer(row["data"], row["data_dtype"]).reshape(row["data_shape"])``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

__all__ = [
    "LAYOUT",
    "SCALAR_COLUMNS",
    "ARRAY_COLUMNS",
    "arrow_schema",
    "encode_array",
    "array_cells",
    "decode_array",
    "decode_row",
    "labels_json",
]

#: Name and version of the storage layout, recorded in every shard's key-value metadata.
LAYOUT = "corruptkit-binary-shape-dtype/1"

#: (name, arrow type name, nullable) of the columns every shard has, in order.
SCALAR_COLUMNS: tuple[tuple[str, str, bool], ...] = (
    ("sample_id", "string", False),
    ("sample_index", "int64", False),
    ("split", "string", False),
    ("source", "string", False),
    ("frame_index", "int64", False),
    ("frame_id", "string", False),
    ("modality", "string", False),
    ("mode", "string", False),
    ("scope", "string", False),
    ("seed", "int64", False),
    ("params", "string", False),
    ("K_target", "float64", True),
    ("K", "float64", False),
    ("phase", "int32", True),
    ("labels", "string", True),
)

#: Array columns: the mask and the corrupted data (absent when recipe-only), the clean frame (optional),
#: and with ``--lidar-form both`` the corrupted point cloud beside the BEV in ``data``.
ARRAY_COLUMNS = ("mask", "data", "clean", "points")

#: Label arrays larger than this (dense maps: depth, semantics, BEV segmentation) stay out of the
#: ``labels`` JSON column; regenerate them from the source.
MAX_LABEL_ELEMENTS = 4096


def array_columns(*, recipe_only: bool, with_clean: bool, points: bool = False) -> tuple[str, ...]:
    cols = () if recipe_only else ("mask", "data") + (("points",) if points else ())
    return cols + (("clean",) if with_clean else ())


def arrow_schema(*, recipe_only: bool, with_clean: bool, metadata: dict[str, str] | None = None, points: bool = False) -> Any:
    """The pyarrow schema of a shard; ``metadata`` goes into the schema's key-value metadata."""
    import pyarrow as pa

    types = {"string": pa.string(), "int64": pa.int64(), "int32": pa.int32(), "float64": pa.float64()}
    fields = [pa.field(n, types[t], nullable=nullable) for n, t, nullable in SCALAR_COLUMNS]
    for name in array_columns(recipe_only=recipe_only, with_clean=with_clean, points=points):
        fields += [
            pa.field(name, pa.binary(), nullable=False),
            pa.field(f"{name}_shape", pa.list_(pa.int32()), nullable=False),
            pa.field(f"{name}_dtype", pa.string(), nullable=False),
        ]
    return pa.schema(fields, metadata=metadata)


def encode_array(name: str, a: np.ndarray) -> dict[str, Any]:
    """The three cells of an array column: raw bytes, shape, dtype string."""
    a = np.ascontiguousarray(a)
    return {name: a.tobytes(), f"{name}_shape": list(a.shape), f"{name}_dtype": a.dtype.str}


def array_cells(name: str, a: np.ndarray) -> dict[str, Any]:
    """:func:`encode_array` with the array itself (C-contiguous) in place of its bytes: the shard
    writer copies it once, straight into the column's buffer (same Parquet bytes, one copy fewer)."""
    a = np.ascontiguousarray(a)
    return {name: a, f"{name}_shape": list(a.shape), f"{name}_dtype": a.dtype.str}


def decode_array(buf: bytes, shape: list[int], dtype: str) -> np.ndarray:
    """A writable array from the three cells of an array column."""
    return np.frombuffer(buf, dtype=np.dtype(dtype)).reshape(tuple(shape)).copy()


def decode_row(row: dict[str, Any]) -> dict[str, Any]:
    """A stored row with its arrays rebuilt (numpy) and ``params`` / ``labels`` parsed (dicts)."""
    out: dict[str, Any] = {}
    for k, v in row.items():
        if k.endswith("_shape") or k.endswith("_dtype"):
            continue
        if k in ARRAY_COLUMNS:
            out[k] = decode_array(v, row[f"{k}_shape"], row[f"{k}_dtype"])
        elif k in ("params", "labels"):
            out[k] = None if v is None else json.loads(v)
        else:
            out[k] = v
    return out


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def labels_json(labels: dict[str, Any] | None) -> str | None:
    """The small labels of a frame (boxes, classes, waypoints, goal, ...) as a JSON string, or None."""
    if not labels:
        return None
    keep = {}
    for k in sorted(labels):
        v = labels[k]
        if isinstance(v, np.ndarray) and v.size > MAX_LABEL_ELEMENTS:
            continue
        keep[k] = _plain(v)
    return json.dumps(keep, sort_keys=True, allow_nan=False) if keep else None
