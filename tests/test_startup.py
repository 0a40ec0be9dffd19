"""What a generate worker pays before its first sample: no pandas, no scipy.special on the hot path,
and the same bytes as the code paths they replaced (scipy's ndtri tables, ``Table.from_pylist``)."""

from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from _frames import REAL

from corruptkit import _kernels
from corruptkit.shards.schema import arrow_schema, encode_array
from corruptkit.shards.writer import rows_to_table


def test_normal_tables_are_byte_identical_to_scipy_ndtri():
    from scipy.special import ndtri

    u = (np.arange(65536, dtype=np.float64) + 0.5) / 65536.0
    assert _kernels._normal_lut().tobytes() == ndtri(u).astype(np.float32).tobytes()
    u = (np.arange(256, dtype=np.float64) + 0.5) / 256.0
    z = ndtri(u)
    z = ((z - z.mean()) / z.std()).astype(np.float32).reshape(1, 256, 1)
    assert _kernels._normal_lut8().tobytes() == z.tobytes()


def _rows(n: int) -> list[dict]:
    rows = []
    for i in range(n):
        a = np.arange(i * 7, dtype=np.float32).reshape(i, 7) if i else np.zeros((0, 4), np.float32)
        rows.append({
            "sample_id": f"train-{i}-é", "sample_index": i, "split": "train", "source": "kitti:/d", "frame_index": i,
            "frame_id": "000001", "modality": "camera", "mode": "camera/signal_drop", "scope": "global",
            "seed": 2**62 + i, "params": json.dumps({"s": i}), "K_target": None if i % 2 else 1.5 * i, "K": 0.1 * i,
            "phase": None if i == 3 else i, "labels": None if i == 1 else '{"boxes": []}',
        } | encode_array("mask", a) | encode_array("data", a.astype(np.uint8)) | encode_array("clean", a[:1]))
    return rows


def _assert_same_table_and_parquet(ours: pa.Table, ref: pa.Table) -> None:
    """``ours`` is a valid table equal to ``ref`` (metadata included) and writes the same zstd Parquet bytes."""
    ours.validate(full=True)
    assert ours.equals(ref, check_metadata=True)
    a, b = io.BytesIO(), io.BytesIO()
    pq.write_table(ours, a, compression="zstd")
    pq.write_table(ref, b, compression="zstd")
    assert a.getvalue() == b.getvalue()


def test_rows_to_table_equals_from_pylist_and_writes_the_same_parquet_bytes():
    schema = arrow_schema(recipe_only=False, with_clean=True, metadata={"corruptkit": "{}"})
    for n in (1, 5):
        rows = _rows(n)
        _assert_same_table_and_parquet(rows_to_table(rows, schema), pa.Table.from_pylist(rows, schema=schema))


def test_array_cells_write_the_bytes_of_encoded_arrays():
    # the shard writer copies arrays straight into the column buffer: same table, same Parquet bytes
    from corruptkit.shards.schema import array_cells

    schema = arrow_schema(recipe_only=False, with_clean=True, metadata={"corruptkit": "{}"})
    encoded = _rows(5)
    as_arrays = []
    for i, row in enumerate(encoded):
        a = np.arange(i * 7, dtype=np.float32).reshape(i, 7) if i else np.zeros((0, 4), np.float32)
        strided = np.asfortranarray(a.astype(np.uint8))  # a non-C-order array is written in C order
        as_arrays.append(row | array_cells("mask", a) | array_cells("data", strided) | array_cells("clean", a[:1]))
        assert as_arrays[-1]["data"].flags.c_contiguous and as_arrays[-1]["data_shape"] == row["data_shape"]
    _assert_same_table_and_parquet(rows_to_table(as_arrays, schema), rows_to_table(encoded, schema))


def test_rows_to_table_refuses_none_in_a_required_column():
    rows = _rows(2)
    rows[1]["mode"] = None
    try:
        rows_to_table(rows, arrow_schema(recipe_only=False, with_clean=True))
    except ValueError as exc:
        assert "'mode'" in str(exc)
    else:
        raise AssertionError("a None in a non-nullable column was written")


@pytest.mark.skipif(not (REAL / "kitti" / "000000").exists(), reason="real KITTI frame absent")
def test_a_kitti_shard_is_built_without_pandas_or_scipy_special(tmp_path):
    script = f"""
import sys
from corruptkit.shards.generate import build_shard
from corruptkit.shards.plan import GenerateConfig
cfg = GenerateConfig(source="kitti:{REAL / 'kitti' / '000000'}", split="train", n=2, seed=1, phase=3, rows_per_shard=4)
build_shard(cfg, 0, {str(tmp_path)!r})
print(sorted(m for m in ("pandas", "scipy.special", "open3d") if m in sys.modules))
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"
    assert len(list(tmp_path.glob("*.parquet"))) == 1
