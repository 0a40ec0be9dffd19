"""Parquet shard writing. Every shard (and the manifest) goes through
:func:`corruptkit.fileio.atomic_write`: a hidden temporary sibling, fsync, rename into place, so a
kill at any moment leaves either the old state or the new one."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from corruptkit.fileio import TMP_SUFFIX, atomic_write, remove_stale_temporaries

__all__ = ["TMP_SUFFIX", "Written", "atomic_write", "write_shard", "write_tables", "rows_to_table", "sha256_of", "remove_stale_temporaries"]

#: Columns whose values repeat (dictionary-encode them); the binary payloads are never dictionary-encoded.
_DICT_COLUMNS = ["split", "source", "modality", "mode", "scope"]
#: Columns with min/max statistics in the footer (cheap scalars only, never the multi-MB payloads).
_STAT_COLUMNS = ["sample_id", "sample_index", "frame_index", "modality", "mode", "K", "K_target", "phase", "seed"]
ZSTD_LEVEL = 1


@dataclass(frozen=True)
class Written:
    """What a shard writer wrote: ``rows``, the file's ``bytes`` and its ``sha256`` (hex), the last
    two hashed as the bytes went out, so the finished file is never read back."""

    rows: int
    bytes: int
    sha256: str


class _HashingFile:
    """A write-only binary file that hashes (sha256) and counts what passes through to ``f``."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self.hash = hashlib.sha256()
        self.size = 0

    def write(self, data: Any) -> int:
        self.hash.update(data)
        n = self._f.write(data)
        self.size += n
        return n

    def tell(self) -> int:
        return self.size

    def flush(self) -> None:
        self._f.flush()

    @property
    def closed(self) -> bool:
        return self._f.closed

    def writable(self) -> bool:
        return True


def write_shard(final: str | Path, schema: Any, rows: Iterable[dict[str, Any]], row_group_rows: int) -> Written:
    """Write ``rows`` (dicts of column values) to the Parquet file ``final`` atomically.

    Rows are buffered one row group at a time, so memory stays at one row group.

    Returns:
        the rows written, the file's size and sha256.
    """
    return write_tables(final, schema, _row_groups(rows, schema, row_group_rows), row_group_rows)


def _row_groups(rows: Iterable[dict[str, Any]], schema: Any, row_group_rows: int) -> Iterator[Any]:
    batch: list[dict[str, Any]] = []
    for row in rows:
        batch.append(row)
        if len(batch) == row_group_rows:
            yield rows_to_table(batch, schema)
            batch = []
    if batch:
        yield rows_to_table(batch, schema)


def write_tables(final: str | Path, schema: Any, tables: Iterable[Any], row_group_rows: int) -> Written:
    """Write Arrow tables of ``schema`` (one row group each, from :func:`rows_to_table`) to the Parquet
    file ``final`` atomically; the same bytes as :func:`write_shard` of their rows.

    Returns:
        the rows written, the file's size and sha256.
    """
    import pyarrow.parquet as pq

    names = schema.names
    count = 0
    out: _HashingFile | None = None

    def write(f: BinaryIO) -> None:
        nonlocal count, out
        out = _HashingFile(f)
        with pq.ParquetWriter(
            out,
            schema,
            compression="zstd",
            compression_level=ZSTD_LEVEL,
            use_dictionary=[c for c in _DICT_COLUMNS if c in names],
            write_statistics=[c for c in _STAT_COLUMNS if c in names],
        ) as w:
            for table in tables:
                w.write_table(table, row_group_size=row_group_rows)
                count += table.num_rows

    atomic_write(final, write)
    assert out is not None
    return Written(count, out.size, out.hash.hexdigest())


_NUMPY_TYPES = {"int64": np.int64, "int32": np.int32, "double": np.float64, "float": np.float32, "uint8": np.uint8}


def _column(values: list[Any], field: Any) -> Any:
    """One Arrow array of ``field``'s type built straight from buffers.

    ``pa.array`` and ``Table.from_pylist`` ask pandas whether each value is a Series, which imports
    pandas (~3 s of a worker's start-up under load); these buffers hold the same values, so the
    Parquet bytes are the same.
    """
    import pyarrow as pa

    n = len(values)
    t = field.type
    validity, nulls = None, 0
    if field.nullable:
        valid = np.fromiter((v is not None for v in values), bool, n)
        nulls = n - int(valid.sum())
        if nulls:
            validity = pa.py_buffer(np.packbits(valid, bitorder="little"))
            values = [v if ok else None for v, ok in zip(values, valid)]
    elif any(v is None for v in values):
        raise ValueError(f"column {field.name!r} is not nullable but a row holds None")
    if pa.types.is_string(t) or pa.types.is_binary(t):
        arrays = any(isinstance(v, np.ndarray) for v in values)  # payloads of schema.array_cells
        if arrays:
            views = [_byte_view(v) for v in values]
            lengths = np.fromiter((v.size for v in views), np.int64, n)
        else:
            cells = [b"" if v is None else v.encode() if isinstance(v, str) else bytes(v) for v in values]
            lengths = np.fromiter(map(len, cells), np.int64, n)
        offsets = np.zeros(n + 1, np.int64)
        np.cumsum(lengths, out=offsets[1:])
        if offsets[-1] > np.iinfo(np.int32).max:
            raise ValueError(f"column {field.name!r}: {offsets[-1]} bytes in one row group; use fewer rows per group")
        data = np.concatenate(views) if arrays else b"".join(cells)  # the one copy of an array payload
        return pa.Array.from_buffers(t, n, [validity, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(data)], nulls)
    if pa.types.is_list(t):
        lens = np.fromiter(map(len, values), np.int64, n)
        offsets = np.zeros(n + 1, np.int32)
        np.cumsum(lens, out=offsets[1:])
        flat = [x for v in values for x in v]
        child = _column(flat, pa.field("item", t.value_type, nullable=False))
        return pa.Array.from_buffers(t, n, [validity, pa.py_buffer(offsets)], nulls, children=[child])
    dtype = _NUMPY_TYPES.get(str(t))
    if dtype is None:
        raise TypeError(f"column {field.name!r}: no buffer encoding for Arrow type {t}")
    data = np.array([0 if v is None else v for v in values], dtype)
    return pa.Array.from_buffers(t, n, [validity, pa.py_buffer(data)], nulls)


def _byte_view(v: Any) -> np.ndarray:
    """A binary cell as a flat uint8 array: an array's C-order bytes (a view, no copy), or the bytes given."""
    if v is None:
        return np.zeros(0, np.uint8)
    if isinstance(v, np.ndarray):
        return np.ascontiguousarray(v).reshape(-1).view(np.uint8)
    return np.frombuffer(v.encode() if isinstance(v, str) else v, np.uint8)


def rows_to_table(rows: list[dict[str, Any]], schema: Any) -> Any:
    """``pa.Table.from_pylist(rows, schema=schema)`` for the shard column types, without pandas."""
    import pyarrow as pa

    return pa.Table.from_arrays([_column([r.get(f.name) for r in rows], f) for f in schema], schema=schema)


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
