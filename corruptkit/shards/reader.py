"""Reading a generated dataset: :func:`open_dataset` -> :class:`ShardDataset`.

>>> ds = open_dataset("out/train")                        # doctest: +SKIP
>>> len(ds), ds.row_groups[0]                             # rows; (file, row group, rows)
>>> rows = ds.read_row_group(0)                           # list of decoded dicts
>>> rows[0]["data"].shape, rows[0]["params"]["mode"]      # numpy arrays, params as dict

A row group is the unit to hand a DataLoader worker: it is read with one call and holds
``row_group_rows`` rows (32 by default).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from corruptkit.shards.manifest import find_manifests, read_manifest
from corruptkit.shards.schema import ARRAY_COLUMNS, decode_row

__all__ = ["ShardDataset", "open_dataset"]


class ShardDataset:
    """The shards of one or more dataset folders (each with a manifest), in shard order.

    Attributes:
        folders: the dataset folders read.
        manifests: their manifests.
        files: the shard paths, in order.
        row_groups: ``(file, row_group_index, num_rows)`` for every row group of every shard.
    """

    def __init__(self, path: str | Path, columns: list[str] | None = None) -> None:
        import pyarrow.parquet as pq

        self.folders = find_manifests(path)
        self.manifests = [read_manifest(f) for f in self.folders]
        for folder, m in zip(self.folders, self.manifests):
            if m.get("status") != "complete":
                raise ValueError(f"{folder}: the dataset is not complete (status {m.get('status')!r}); rerun its generate command")
        self.files = [folder / s["name"] for folder, m in zip(self.folders, self.manifests) for s in m["shards"]]
        self.columns = columns
        self.row_groups: list[tuple[str, int, int]] = []
        for f in self.files:
            md = pq.ParquetFile(f).metadata
            self.row_groups += [(str(f), i, md.row_group(i).num_rows) for i in range(md.num_row_groups)]
        self._files: dict[str, Any] = {}

    def __len__(self) -> int:
        return sum(n for _, _, n in self.row_groups)

    def __repr__(self) -> str:
        return f"<ShardDataset {len(self)} rows in {len(self.files)} shards, {len(self.row_groups)} row groups>"

    def _file(self, path: str) -> Any:
        import pyarrow.parquet as pq

        if path not in self._files:  # opened lazily, per process (the dataset pickles without handles)
            self._files[path] = pq.ParquetFile(path)
        return self._files[path]

    def read_row_group(self, i: int, columns: list[str] | None = None) -> list[dict[str, Any]]:
        """Rows of row group ``i``, decoded: numpy arrays for data/mask/clean, dicts for params/labels."""
        path, rg, _ = self.row_groups[i]
        cols = columns or self.columns
        if cols is not None:  # an array column needs its shape and dtype companions
            cols = list(dict.fromkeys(c for name in cols for c in _with_companions(name)))
        table = self._file(path).read_row_group(rg, columns=cols)
        return [decode_row(r) for r in table.to_pylist()]

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for i in range(len(self.row_groups)):
            yield from self.read_row_group(i)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_files"] = {}
        return state


def _with_companions(name: str) -> tuple[str, ...]:
    return (name, f"{name}_shape", f"{name}_dtype") if name in ARRAY_COLUMNS else (name,)


def open_dataset(path: str | Path, columns: list[str] | None = None) -> ShardDataset:
    """Open a generated dataset folder (or a folder of dataset folders) for reading.

    Args:
        path: the ``--out`` folder of ``corruptkit generate``, or its parent holding several.
        columns: read only these columns (default: all).

    Raises:
        FileNotFoundError: no manifest found. ValueError: an incomplete dataset.
    """
    return ShardDataset(path, columns)
