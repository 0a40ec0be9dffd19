"""Shards through the Python API: layout, readers that know nothing of corruptkit, the reading API,
recipe-only rows, verify catching tampering, atomic writes under a full disk, the eval split."""

from __future__ import annotations

import errno
import json
import pickle
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest

from corruptkit.protocol import SeedPool, split_of
from corruptkit.shards import GenerateConfig, generate, open_dataset, verify_dataset
from corruptkit.shards.manifest import read_manifest
from corruptkit.shards.writer import sha256_of

SPEC_COLUMNS = ["sample_id", "source", "modality", "mode", "scope", "seed", "params", "K_target", "K", "mask", "data"]


def _arr(row, name):
    # how a reader without corruptkit rebuilds an array
    return np.frombuffer(row[name], dtype=row[f"{name}_dtype"]).reshape(row[f"{name}_shape"])


@pytest.fixture(scope="module")
def train_ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    cfg = GenerateConfig(source="synthetic", split="train", n=3, seed=2, phase=3, rows_per_shard=4, with_clean=True,
                         row_group_rows=2)
    summary = generate(cfg, out, progress=False)
    return out, cfg, summary


def test_layout_and_manifest(train_ds):
    out, cfg, summary = train_ds
    assert summary["rows"] == 6 and summary["shards"] == 2
    files = sorted(p.name for p in out.glob("*.parquet"))
    assert files == ["train-00000-of-00002.parquet", "train-00001-of-00002.parquet"]
    m = read_manifest(out)
    assert m["status"] == "complete" and m["config"] == cfg.to_dict()
    assert set(m["versions"]) >= {"corruptkit", "numpy", "pyarrow", "bit_generator"}
    assert m["versions"]["bit_generator"] == "PCG64"
    for s in m["shards"]:
        assert sha256_of(out / s["name"]) == s["sha256"] and (out / s["name"]).stat().st_size == s["bytes"]
    pf = pq.ParquetFile(out / files[0])
    meta = json.loads(pf.schema_arrow.metadata[b"corruptkit"])
    assert meta["config"] == cfg.to_dict() and meta["versions"]["numpy"] == np.__version__
    assert pf.metadata.row_group(0).column(0).compression == "ZSTD"
    assert pf.metadata.num_row_groups == 2  # row_group_rows=2 over 4 rows


def test_pyarrow_dataset_reads_arrays_with_shape_and_dtype(train_ds):
    out, _, _ = train_ds
    table = pads.dataset(str(out), format="parquet").to_table()
    assert set(SPEC_COLUMNS) <= set(table.column_names) and "clean" in table.column_names
    assert table.schema.field("data").type == pa.binary()
    rows = table.to_pylist()
    assert len({r["sample_id"] for r in rows}) == len(rows) == 6
    for r in rows:
        data, mask, clean = _arr(r, "data"), _arr(r, "mask"), _arr(r, "clean")
        if r["modality"] == "camera":
            assert data.shape == (160, 704, 3) and data.dtype == np.uint8 and mask.shape == (160, 704)
        else:
            assert data.shape == (2, 256, 256) and data.dtype == np.float32 and mask.shape == (256, 256)
        assert mask.dtype == np.float32 and clean.shape == data.shape
        assert abs(r["K"] - 100.0 * np.mean(mask, dtype=np.float64)) <= 1e-9
        assert (data[..., mask == 0] if r["modality"] == "lidar" else data[mask == 0]).tobytes() == (
            clean[..., mask == 0] if r["modality"] == "lidar" else clean[mask == 0]).tobytes()
        assert json.loads(r["params"])["mode"] == r["mode"]
        assert r["K_target"] is None and r["phase"] == 3 and r["source"] == "synthetic"


def test_pandas_reads_the_shards(train_ds):
    import pandas as pd

    out, _, _ = train_ds
    df = pd.read_parquet(out)
    assert len(df) == 6 and df["sample_id"].is_unique
    r = df.iloc[0]
    mask = np.frombuffer(r["mask"], dtype=r["mask_dtype"]).reshape(list(r["mask_shape"]))
    assert abs(r["K"] - 100 * mask.mean(dtype=np.float64)) <= 1e-9
    assert set(df["modality"]) == {"camera", "lidar"}


def test_reading_api(train_ds):
    out, _, _ = train_ds
    ds = open_dataset(out)
    assert len(ds) == 6 and sum(n for _, _, n in ds.row_groups) == 6 and len(ds.row_groups) == 3
    rows = ds.read_row_group(0)
    assert isinstance(rows[0]["data"], np.ndarray) and rows[0]["data"].flags.writeable
    assert isinstance(rows[0]["params"], dict) and "data_shape" not in rows[0]
    ids = [r["sample_id"] for r in ds]
    assert ids == sorted(ids) and len(ids) == 6
    clone = pickle.loads(pickle.dumps(ds))
    assert clone.read_row_group(2)[0]["sample_id"] == ds.read_row_group(2)[0]["sample_id"]
    only = ds.read_row_group(1, columns=["sample_id", "mask"])
    assert set(only[0]) == {"sample_id", "mask"}


def test_verify_passes_then_catches_tampering(train_ds, tmp_path):
    out, cfg, _ = train_ds
    (rep,) = verify_dataset(out, progress=False)
    assert rep.ok and rep.rerendered == 6 and rep.shards == 2
    # copy, flip one byte of one row's data, rewrite the shard under its name
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    name = "train-00001-of-00002.parquet"
    pf = pq.ParquetFile(bad / name)
    table = pf.read()
    rows = table.to_pylist()
    victim = rows[1]["sample_id"]
    buf = bytearray(rows[1]["data"])
    buf[1000] ^= 0xFF
    rows[1]["data"] = bytes(buf)
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), bad / name, compression="zstd")
    (rep,) = verify_dataset(bad, progress=False)
    assert not rep.ok
    assert victim in rep.bad_ids and name in rep.bad_ids
    assert {why for what, why in rep.problems if what == victim} == {"data differs from the replay"}


def test_recipe_only_stores_no_arrays_and_verifies(tmp_path):
    cfg = GenerateConfig(source="synthetic", split="train", n=2, seed=2, phase=3, rows_per_shard=4, recipe_only=True)
    generate(cfg, tmp_path, progress=False)
    t = pq.read_table(tmp_path / "train-00000-of-00001.parquet")
    assert "data" not in t.column_names and "mask" not in t.column_names
    assert t.num_rows == 4
    (rep,) = verify_dataset(tmp_path, progress=False)
    assert rep.ok and rep.rerendered == 4


def test_full_disk_leaves_no_partial_file(tmp_path, monkeypatch):
    calls = {"n": 0}
    real = pq.ParquetWriter.write_table

    def full(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 2:  # the second row group of the first shard hits a full disk
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, *a, **k)

    monkeypatch.setattr(pq.ParquetWriter, "write_table", full)
    cfg = GenerateConfig(source="synthetic", split="train", n=4, seed=1, phase=1, rows_per_shard=4, row_group_rows=2,
                         modalities=("lidar",))
    with pytest.raises(OSError, match="cannot write shard .*train-00000-of-00001.parquet: No space left on device"):
        generate(cfg, tmp_path, progress=False)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["_generate.lock", "_manifest.json"], names  # no shard under its final name, no temporary left
    monkeypatch.undo()
    summary = generate(cfg, tmp_path, progress=False)  # the same command finishes it
    assert summary["rows"] == 4 and summary["resumed_shards"] == 0


def test_eval_split_uses_disjoint_scenes_and_persistent_routes(tmp_path):
    ev = GenerateConfig(source="synthetic", split="eval", n=4, seed=2, rows_per_shard=8, frames_per_route=2,
                        modalities=("camera",))
    tr = GenerateConfig(source="synthetic", split="train", n=4, seed=2, phase=2, rows_per_shard=8, frames_per_route=2,
                        modalities=("camera",))
    generate(ev, tmp_path / "eval", progress=False)
    generate(tr, tmp_path / "train", progress=False)
    erows = pq.read_table(tmp_path / "eval" / "eval-00000-of-00001.parquet").to_pylist()
    trows = pq.read_table(tmp_path / "train" / "train-00000-of-00001.parquet").to_pylist()
    assert not {r["frame_id"] for r in erows} & {r["frame_id"] for r in trows}
    # one route = frames (0, 1) and (2, 3): one mode, one parameter set, one seed
    for a, b in ((0, 1), (2, 3)):
        assert erows[a]["params"] == erows[b]["params"] and erows[a]["seed"] == erows[b]["seed"]
        assert erows[a]["K_target"] == erows[b]["K_target"] is not None
    assert {r["phase"] for r in erows} == {None}
    assert split_of(SeedPool("eval", 2).root) == "eval"
    (rep,) = verify_dataset(tmp_path / "eval", progress=False)
    assert rep.ok, rep.problems
    both = open_dataset(tmp_path)  # a folder of dataset folders
    assert len(both) == 8 and {r["split"] for r in both} == {"train", "eval"}


def test_config_validation():
    with pytest.raises(ValueError, match="exactly one of --phase or --epoch"):
        GenerateConfig(source="synthetic", split="train", n=1, seed=0)
    with pytest.raises(ValueError, match="split must be one of"):
        GenerateConfig(source="synthetic", split="test", n=1, seed=0)
    with pytest.raises(ValueError, match="n must be an int >= 1"):
        GenerateConfig(source="synthetic", split="eval", n=0, seed=0)
    with pytest.raises(ValueError, match="modalities"):
        GenerateConfig(source="synthetic", split="eval", n=1, seed=0, modalities=("radar",))
    with pytest.raises(ValueError, match="eval_K must be 'table' or 'beyond'"):
        GenerateConfig(source="synthetic", split="eval", n=1, seed=0, eval_K="high")
    c = GenerateConfig(source="synthetic", split="eval", n=5, seed=0, rows_per_shard=3)
    assert c.rows == 10 and c.shard_count == 4 and list(c.shard_rows(3)) == [9]
    assert GenerateConfig.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    assert Path(c.shard_names()[0]).name == "eval-00000-of-00004.parquet"


def test_two_generations_never_share_a_folder(tmp_path):
    import fcntl

    from corruptkit.shards.generate import LOCK

    cfg = GenerateConfig(source="synthetic", split="eval", n=1, seed=0, modalities=("lidar",))
    with open(tmp_path / LOCK, "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(ValueError, match="another corruptkit generate is writing to"):
            generate(cfg, tmp_path, progress=False)
    assert generate(cfg, tmp_path, progress=False)["rows"] == 1  # lock released with its holder


def test_corruptions_per_frame_share_clean_frames_with_independent_draws(tmp_path):
    cfg = GenerateConfig(source="synthetic", split="train", n=5, seed=4, phase=3, rows_per_shard=4, with_clean=True,
                         corruptions_per_frame=3)
    assert cfg.frames == 2 and [cfg.frame_of(i) for i in range(5)] == [0, 0, 0, 1, 1]
    generate(cfg, tmp_path, progress=False)
    rows = pads.dataset(str(tmp_path), format="parquet").to_table().to_pylist()
    assert len(rows) == 10 and len({r["sample_id"] for r in rows}) == 10
    for modality in ("camera", "lidar"):
        mine = sorted((r for r in rows if r["modality"] == modality), key=lambda r: r["sample_index"])
        assert [r["sample_index"] for r in mine] == [0, 1, 2, 3, 4]
        assert [r["frame_index"] for r in mine] == [0, 0, 0, 1, 1]
        # the three samples of frame 0 corrupt the same clean frame with their own draws
        cleans = {_arr(r, "clean").tobytes() for r in mine[:3]}
        assert len(cleans) == 1 and _arr(mine[3], "clean").tobytes() not in cleans
        assert len({r["seed"] for r in mine}) == 5
    (rep,) = verify_dataset(tmp_path, progress=False)
    assert rep.ok and rep.rerendered == 10


def test_corruptions_per_frame_is_a_train_option():
    with pytest.raises(ValueError, match="train split"):
        GenerateConfig(source="synthetic", split="eval", n=4, seed=0, corruptions_per_frame=2)
    with pytest.raises(ValueError, match="corruptions_per_frame must be an int >= 1"):
        GenerateConfig(source="synthetic", split="train", n=4, seed=0, phase=1, corruptions_per_frame=0)
