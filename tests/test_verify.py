"""verify bounds itself whatever the manifest says, and checks what a resealed manifest hides.

Each tampering below rewrites a shard and then *reseals* the manifest (its sha256 and byte count
updated to the edited file), so only the recipe checks can find it: labels re-derived from the
source frame, every row's position in the plan, and the folder's file list.
"""

from __future__ import annotations

import json
import shutil
import tracemalloc
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from corruptkit.shards import GenerateConfig, generate, verify_dataset
from corruptkit.shards.manifest import MANIFEST
from corruptkit.shards.verify import MAX_MANIFEST_BYTES, MAX_PROBLEMS
from corruptkit.shards.writer import sha256_of

SHARD = "train-00000-of-00002.parquet"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("verify")
    cfg = GenerateConfig(source="synthetic", split="train", n=2, seed=5, phase=3, rows_per_shard=3, row_group_rows=2,
                         recipe_only=True)
    generate(cfg, out, progress=False)
    (rep,) = verify_dataset(out, progress=False)
    assert rep.ok, rep.problems
    return out


@pytest.fixture
def copy(dataset, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(dataset, dst)
    return dst


def _manifest(folder: Path) -> dict:
    return json.loads((folder / MANIFEST).read_text())


def _write_manifest(folder: Path, m: dict) -> None:
    (folder / MANIFEST).write_text(json.dumps(m))


def _rewrite(folder: Path, name: str, edit) -> list[dict]:
    """Rewrite shard ``name`` with ``edit(rows)`` applied, then reseal the manifest."""
    path = folder / name
    table = pq.read_table(path)
    rows = table.to_pylist()
    edit(rows)
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), path, compression="zstd")
    m = _manifest(folder)
    for s in m["shards"]:
        if s["name"] == name:
            s["sha256"], s["bytes"] = sha256_of(path), path.stat().st_size
    _write_manifest(folder, m)
    return rows


def test_edited_labels_are_found(copy):
    victim = {}

    def edit(rows):
        labels = json.loads(rows[1]["labels"])
        key = sorted(labels)[0]
        labels[key] = [] if isinstance(labels[key], list) else None
        rows[1]["labels"] = json.dumps(labels, sort_keys=True)
        victim["id"] = rows[1]["sample_id"]

    _rewrite(copy, SHARD, edit)
    (rep,) = verify_dataset(copy, progress=False)
    assert not rep.ok
    assert [why for what, why in rep.problems] == ["labels differ from the regenerated source frame's"]
    assert rep.bad_ids == [victim["id"]]


def test_rows_reordered_inside_a_shard_are_found(copy):
    order = {}

    def edit(rows):
        rows[0], rows[2] = rows[2], rows[0]
        order["ids"] = [r["sample_id"] for r in rows]

    _rewrite(copy, SHARD, edit)
    (rep,) = verify_dataset(copy, progress=False)
    assert not rep.ok
    assert {what for what, _ in rep.problems} == {order["ids"][0], order["ids"][2]}
    assert all("the plan puts" in why for _, why in rep.problems)


def test_reordering_is_found_even_when_only_a_sample_is_rerendered(copy):
    _rewrite(copy, SHARD, lambda rows: rows.reverse())
    (rep,) = verify_dataset(copy, sample=1, progress=False)
    assert not rep.ok and rep.rerendered == 1
    assert any("the plan puts" in why for _, why in rep.problems)


def test_a_duplicated_row_is_found(copy):
    _rewrite(copy, SHARD, lambda rows: rows.__setitem__(2, dict(rows[1])))
    (rep,) = verify_dataset(copy, progress=False)
    assert not rep.ok
    whys = [why for _, why in rep.problems]
    assert any("the plan puts" in w for w in whys)


def test_extra_parquet_files_are_found(copy):
    shutil.copy(copy / SHARD, copy / "train-00002-of-00002.parquet")
    (copy / "extra").mkdir()
    shutil.copy(copy / SHARD, copy / "extra" / "more.parquet")
    (copy / "notes.txt").write_text("not a table")
    (rep,) = verify_dataset(copy, progress=False)
    assert not rep.ok
    assert rep.bad_ids == ["extra/more.parquet", "train-00002-of-00002.parquet"]
    assert all("not a shard of this dataset" in why for _, why in rep.problems)


def test_a_missing_shard_and_truncated_rows_are_listed(copy):
    (copy / "train-00001-of-00002.parquet").unlink()
    _rewrite(copy, SHARD, lambda rows: rows.pop())
    (rep,) = verify_dataset(copy, progress=False)
    whys = dict(rep.problems)
    assert whys["train-00001-of-00002.parquet"] == "shard file is missing"
    assert "2 rows, manifest 3, plan 3" in whys[SHARD]
    assert any(why == "planned row is missing" for _, why in rep.problems)


@pytest.mark.parametrize(
    "n, needle",
    [
        (10**12, "n must be at most"),
        (-3, "n must be an int >= 1"),
        (1.5, "n must be an int >= 1"),
        ("4", "n must be an int >= 1"),
        (True, "n must be an int >= 1"),
    ],
)
def test_absurd_configs_are_refused_in_one_line(copy, n, needle):
    m = _manifest(copy)
    m["config"]["n"] = n
    _write_manifest(copy, m)
    with pytest.raises(ValueError) as err:
        verify_dataset(copy, progress=False)
    msg = str(err.value)
    assert "\n" not in msg and needle in msg and MANIFEST in msg


def test_too_many_shards_and_a_foreign_config_are_refused(copy):
    m = _manifest(copy)
    m["config"]["rows_per_shard"] = 1
    m["config"]["n"] = 60_000
    _write_manifest(copy, m)
    with pytest.raises(ValueError, match="at most 99,999"):
        verify_dataset(copy, progress=False)
    m["config"] = {"surprise": 1}
    _write_manifest(copy, m)
    with pytest.raises(ValueError, match="config is not a corruptkit generate config"):
        verify_dataset(copy, progress=False)
    m["config"] = ["not", "a", "dict"]
    _write_manifest(copy, m)
    with pytest.raises(ValueError, match="config is not a corruptkit generate config"):
        verify_dataset(copy, progress=False)


def test_a_huge_manifest_is_refused_before_it_is_read(copy):
    with open(copy / MANIFEST, "r+b") as f:
        f.truncate(MAX_MANIFEST_BYTES + 1)
    with pytest.raises(ValueError, match="larger than"):
        verify_dataset(copy, progress=False)


def _peak_of(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_memory_does_not_follow_the_manifest(copy):
    """A plan far larger than the files: verify reports the gap, and its memory stays what it is for
    the honest manifest (one re-rendered row, a batch of rows), not a function of the plan."""
    honest = _peak_of(lambda: verify_dataset(copy, sample=1, progress=False))
    m = _manifest(copy)
    m["config"]["n"] = 700_000  # 1.4 M planned rows in two huge shards, under every cap
    m["config"]["rows_per_shard"] = 700_000
    _write_manifest(copy, m)
    reports = []
    peak = _peak_of(lambda: reports.extend(verify_dataset(copy, sample=1, progress=False)))
    (rep,) = reports
    assert not rep.ok
    assert peak < honest + 4 * 2**20, f"verify peaked at {peak / 2**20:.1f} MiB, {honest / 2**20:.1f} MiB for the honest manifest"
    assert len(rep.problems) == MAX_PROBLEMS + 1
    assert "more problems not listed" in rep.problems[-1][1]
