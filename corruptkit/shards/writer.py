"""Crash-safe file writing: every final name appears only once its bytes are complete and on disk.

A shard (or the manifest) is written to a hidden temporary file in the output folder, flushed and
fsync'ed, then :func:`os.replace`'d onto its final name and the folder fsync'ed. A kill at any
moment leaves either the old state or the new one, plus at most a stray ``.*.tmp`` file that the
next run deletes. On any error the temporary file is removed and the error re-raised.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, BinaryIO

__all__ = ["TMP_SUFFIX", "atomic_write", "write_shard", "sha256_of", "remove_stale_temporaries"]

TMP_SUFFIX = ".tmp"

#: Columns whose values repeat (dictionary-encode them); the binary payloads are never dictionary-encoded.
_DICT_COLUMNS = ["split", "source", "modality", "mode", "scope"]
#: Columns with min/max statistics in the footer (cheap scalars only, never the multi-MB payloads).
_STAT_COLUMNS = ["sample_id", "frame_index", "modality", "mode", "K", "K_target", "phase", "seed"]
ZSTD_LEVEL = 1


def _tmp_path(final: Path) -> Path:
    return final.with_name(f".{final.name}.{os.getpid()}{TMP_SUFFIX}")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # some platforms cannot open folders; the rename is still atomic
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(final: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Write ``final`` through ``write(fileobj)`` on a temporary sibling, fsync, rename into place."""
    final = Path(final)
    tmp = _tmp_path(final)
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, final)
    except BaseException:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(final.parent)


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


def remove_stale_temporaries(folder: str | Path) -> list[str]:
    """Delete the temporary files a killed run left behind; return their names."""
    gone = []
    for p in Path(folder).glob(f".*{TMP_SUFFIX}"):
        p.unlink(missing_ok=True)
        gone.append(p.name)
    return gone
