"""Parquet shard writing. Every shard (and the manifest) goes through
:func:`corruptkit.fileio.atomic_write`: a hidden temporary sibling, fsync, rename into place, so a
kill at any moment leaves either the old state or the new one."""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any, BinaryIO

from corruptkit.fileio import TMP_SUFFIX, atomic_write, remove_stale_temporaries

__all__ = ["TMP_SUFFIX", "atomic_write", "write_shard", "sha256_of", "remove_stale_temporaries"]

#: Columns whose values repeat (dictionary-encode them); the binary payloads are never dictionary-encoded.
_DICT_COLUMNS = ["split", "source", "modality", "mode", "scope"]
#: Columns with min/max statistics in the footer (cheap scalars only, never the multi-MB payloads).
_STAT_COLUMNS = ["sample_id", "sample_index", "frame_index", "modality", "mode", "K", "K_target", "phase", "seed"]
ZSTD_LEVEL = 1


def write_shard(final: str | Path, schema: Any, rows: Iterable[dict[str, Any]], row_group_rows: int) -> int:
    """Write ``rows`` (dicts of column values) to the Parquet file ``final`` atomically.

    Rows are buffered one row group at a time, so memory stays at one row group.

    Returns:
        the number of rows written.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = schema.names
    count = 0

    def write(f: BinaryIO) -> None:
        nonlocal count
        with pq.ParquetWriter(
            f,
            schema,
            compression="zstd",
            compression_level=ZSTD_LEVEL,
            use_dictionary=[c for c in _DICT_COLUMNS if c in names],
            write_statistics=[c for c in _STAT_COLUMNS if c in names],
        ) as w:
            batch: list[dict[str, Any]] = []
            for row in rows:
                batch.append(row)
                if len(batch) == row_group_rows:
                    w.write_table(pa.Table.from_pylist(batch, schema=schema), row_group_size=row_group_rows)
                    count += len(batch)
                    batch = []
            if batch:
                w.write_table(pa.Table.from_pylist(batch, schema=schema), row_group_size=row_group_rows)
                count += len(batch)

    atomic_write(final, write)
    return count


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
