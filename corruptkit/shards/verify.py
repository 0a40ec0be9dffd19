"""Check a generated dataset against its recipes, in memory bounded whatever the manifest says.

For every dataset folder: the manifest is small enough to read (:data:`MAX_MANIFEST_BYTES`), complete,
and its config a valid one within the caps of :class:`~corruptkit.shards.plan.GenerateConfig` (else
a one-line ``ValueError``); every planned shard exists with the manifest's size, sha256 and row count;
no other ``*.parquet`` file lies in the folder or below it (readers that glob it would read them);
each shard's schema is the layout's and its key-value metadata carries the manifest's config. Every
row of every shard is at its planned position: row ``k`` of shard ``j`` must be planned row
``j * rows_per_shard + k`` (its sample_id, sample_index, frame_index and modality), which finds
reordered, duplicated, moved, missing and foreign rows. Then rows (all, or a deterministic sample)
are re-rendered from their recipe: the clean frame is regenerated from the source, ``params`` are
replayed on it, and the result must match the stored ``data`` and ``mask`` bit for bit, the recorded
K must equal 100 * mean(stored mask) to 1e-9, the mode and seed must be what the curriculum /
held-out protocol draws for that index, and every other column (split, source, frame_id, scope,
phase, labels, K_target) what the generator writes for it.

The sha256 of a shard catches any change of its bytes unless the manifest was resealed after the
edit; the recipe checks above are what find an edit then.

Memory: shards are read in batches of :data:`SCAN_ROWS` rows of the position columns and of
:data:`DECODE_ROWS` full rows (the re-render pass), never whole; nothing is allocated from a count
the manifest states; at most :data:`MAX_PROBLEMS` problems are listed (then their number).
"""

from __future__ import annotations

import bisect
import dataclasses
import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from corruptkit.protocol import replay
from corruptkit.rng import VERIFY_ROOT, make_rng
from corruptkit.severity import K_TOLERANCE, severity_of
from corruptkit.shards.manifest import MANIFEST, find_manifests, read_manifest
from corruptkit.shards.plan import GenerateConfig, RowMaker, frame_input, lidar_bev_of
from corruptkit.shards.progress import Progress
from corruptkit.shards.schema import arrow_schema, decode_array, labels_json
from corruptkit.shards.writer import sha256_of

__all__ = ["VerifyReport", "verify_dataset", "K_TOL", "MAX_MANIFEST_BYTES", "MAX_PROBLEMS", "SCAN_ROWS", "DECODE_ROWS"]

#: Recorded K against 100 * mean(stored mask).
K_TOL = 1e-9
#: Largest manifest verify reads: an entry per shard is ~200 bytes, and a dataset has <= 99,999 shards.
MAX_MANIFEST_BYTES = 64 * 2**20
#: Problems listed per dataset folder; past it only their number is reported.
MAX_PROBLEMS = 1000
#: Rows of the position columns read at a time.
SCAN_ROWS = 4096
#: Rows read at a time, arrays included, by the re-render pass.
DECODE_ROWS = 4
_POSITION_COLUMNS = ["sample_id", "sample_index", "frame_index", "modality"]


@dataclass
class VerifyReport:
    folder: str
    rows: int = 0
    shards: int = 0
    rerendered: int = 0
    problems: list[tuple[str, str]] = field(default_factory=list)
    unlisted: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def full(self) -> bool:
        return len(self.problems) >= MAX_PROBLEMS

    def add(self, what: str, why: str, count: int = 1) -> None:
        """Record a problem; past :data:`MAX_PROBLEMS` only count them (the last entry says how many)."""
        if len(self.problems) < MAX_PROBLEMS:
            self.problems.append((what, why))
            count -= 1
            if not count:
                return
        self.unlisted += count
        summary = (self.folder, f"... and {self.unlisted} more problems not listed")
        if len(self.problems) == MAX_PROBLEMS:
            self.problems.append(summary)
        else:
            self.problems[-1] = summary

    @property
    def bad_ids(self) -> list[str]:
        return sorted({what for what, _ in self.problems})

    def to_dict(self) -> dict[str, Any]:
        return {"folder": self.folder, "ok": self.ok, "rows": self.rows, "shards": self.shards,
                "rerendered": self.rerendered, "mismatches": [{"id": a, "problem": b} for a, b in self.problems]}


def _read_config(folder: Path) -> tuple[dict[str, Any], GenerateConfig]:
    """The manifest and its config, or a one-line ValueError naming the manifest."""
    path = folder / MANIFEST
    size = path.stat().st_size
    if size > MAX_MANIFEST_BYTES:
        raise ValueError(f"{path}: {size:,} bytes, larger than any manifest ({MAX_MANIFEST_BYTES:,} bytes at most)")
    manifest = read_manifest(folder)
    raw = manifest.get("config")
    try:
        if not isinstance(raw, dict):
            raise TypeError(f"expected a dict, got {type(raw).__name__}")
        config = GenerateConfig.from_dict(raw)
    except (TypeError, ValueError, KeyError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"{path}: config is not a corruptkit generate config: {first}") from None
    if not isinstance(manifest.get("shards", []), list):
        raise ValueError(f"{path}: 'shards' must be a list of shard entries")
    return manifest, config


def _check_files(folder: Path, manifest: dict[str, Any], config: GenerateConfig, rep: VerifyReport) -> list[tuple[int, Path]]:
    import pyarrow.parquet as pq

    if manifest.get("status") != "complete":
        rep.add(str(folder), f"dataset is not complete (status {manifest.get('status')!r})")
    entries = {s.get("name"): s for s in manifest.get("shards", []) if isinstance(s, dict)}
    expected = arrow_schema(recipe_only=config.recipe_only, with_clean=config.with_clean, points=config.lidar_form == "both")
    names = config.shard_names()
    planned = set(names)
    for path in sorted(folder.rglob("*.parquet")):
        rel = path.relative_to(folder).as_posix()
        if rel not in planned:
            rep.add(rel, "extra Parquet file: not a shard of this dataset (readers that glob *.parquet would read it)")
    files = []
    for j, name in enumerate(names):
        path = folder / name
        entry = entries.get(name)
        if not path.is_file():
            rep.add(name, "shard file is missing")
            continue
        if entry is None:
            rep.add(name, "shard is not listed in the manifest")
            continue
        files.append((j, path))
        rep.shards += 1
        if path.stat().st_size != entry.get("bytes") or sha256_of(path) != entry.get("sha256"):
            rep.add(name, "sha256 differs from the manifest")
        try:
            pf = pq.ParquetFile(path)
        except Exception as exc:  # noqa: BLE001 - report any unreadable file
            rep.add(name, f"unreadable Parquet: {exc}")
            continue
        planned_rows = len(config.shard_rows(j))
        if pf.metadata.num_rows != entry.get("rows") or entry.get("rows") != planned_rows:
            rep.add(name, f"{pf.metadata.num_rows} rows, manifest {entry.get('rows')}, plan {planned_rows}")
        schema = pf.schema_arrow
        if not schema.remove_metadata().equals(expected):
            rep.add(name, "schema differs from the shard layout")
        meta = json.loads((schema.metadata or {}).get(b"corruptkit", b"{}"))
        if meta.get("config") != manifest["config"]:
            rep.add(name, "key-value metadata config differs from the manifest")
    return files


def _batches(path: Path, columns: list[str] | None, batch_rows: int,
             wanted: set[int] | None = None) -> Iterator[tuple[int, list[dict[str, Any]]]]:
    """(index of the first row, rows) of a shard, ``batch_rows`` at a time (never a whole row group
    in memory); with ``wanted`` (row indices) only the row groups that hold one are read."""
    import pyarrow.parquet as pq

    with pq.ParquetFile(path) as pf:
        starts, k = [], 0
        for g in range(pf.metadata.num_row_groups):
            starts.append(k)
            k += pf.metadata.row_group(g).num_rows
        ends = [*starts[1:], k]
        picks = sorted(wanted) if wanted is not None else []
        groups = [g for g in range(len(starts)) if wanted is None
                  or bisect.bisect_left(picks, ends[g]) > bisect.bisect_left(picks, starts[g])]
        for g in groups:
            k = starts[g]
            for batch in pf.iter_batches(batch_size=batch_rows, row_groups=[g], columns=columns, use_threads=False):
                yield k, batch.to_pylist()
                k += batch.num_rows


def _check_positions(maker: RowMaker, config: GenerateConfig, j: int, path: Path, rep: VerifyReport) -> int:
    """Every row of shard ``j`` is at its planned position; returns the number of rows read."""
    plan = config.shard_rows(j)
    k = 0
    try:
        for _, rows in _batches(path, _POSITION_COLUMNS, SCAN_ROWS):
            for row in rows:
                sid = str(row["sample_id"])
                if k >= len(plan):
                    rep.add(sid, f"row {k} of {path.name} was never planned (the shard's plan ends at {len(plan)} rows)")
                else:
                    i, modality = maker.position(plan[k])
                    want = maker.sample_id(i, modality)
                    got = (row["sample_index"], row["frame_index"], row["modality"])
                    if sid != want or got != (i, config.frame_of(i), modality):
                        rep.add(sid, f"row {k} of {path.name} holds {sid} (sample {got[0]}, frame {got[1]}, {got[2]}) "
                                     f"but the plan puts {want} there (rows reordered, moved, duplicated or foreign)")
                k += 1
    except Exception as exc:  # noqa: BLE001 - an unreadable batch is a problem of that shard
        rep.add(path.name, f"unreadable rows after row {k}: {type(exc).__name__}: {exc}")
    missing = range(k, len(plan))
    for done, m in enumerate(missing):
        if rep.full:  # count the rest without naming them (the plan may be far larger than the files)
            rep.add(path.name, "planned row is missing", count=len(missing) - done)
            break
        rep.add(maker.sample_id(*maker.position(plan[m])), "planned row is missing")
    return k


def verify_dataset(path: str | Path, *, sample: int | None = None, seed: int = 0, progress: bool = True) -> list[VerifyReport]:
    """Verify every dataset folder at ``path``; see the module docstring.

    Args:
        path: a dataset folder (with ``_manifest.json``) or a folder of them.
        sample: re-render this many rows per folder (a deterministic choice from ``seed``); None: all.
            The file and position checks always cover every row.

    Raises:
        ValueError: a manifest that is too large or not JSON, or whose config is invalid or beyond
            the caps of :class:`~corruptkit.shards.plan.GenerateConfig` (one line naming the manifest).
    """
    return [_verify_folder(folder, sample, seed, progress) for folder in find_manifests(path)]


def sample_positions(rows: int, sample: int, seed: int) -> np.ndarray:
    """The sorted positions (among ``rows``) of the ``sample`` rows verify re-renders: distinct, drawn
    from the stream ``[VERIFY_ROOT, seed]`` (:mod:`corruptkit.rng`), so a seed always picks the same rows."""
    return np.sort(make_rng([VERIFY_ROOT, int(seed)]).choice(rows, size=sample, replace=False))


def _verify_folder(folder: Path, sample: int | None, seed: int, progress: bool) -> VerifyReport:
    manifest, config = _read_config(folder)
    rep = VerifyReport(str(folder))
    files = _check_files(folder, manifest, config, rep)
    maker = RowMaker(config)
    counts = [_check_positions(maker, config, j, f, rep) for j, f in files]
    rep.rows = sum(counts)
    chosen: np.ndarray | None = None  # sorted positions among the rows read; None: every row
    if sample is not None and sample < rep.rows:
        chosen = sample_positions(rep.rows, sample, seed)
    bar = Progress(rep.rows if chosen is None else len(chosen), f"verify {config.split}", enabled=progress)
    offset = 0
    for (j, f), n in zip(files, counts):
        want = None if chosen is None else set((chosen[(chosen >= offset) & (chosen < offset + n)] - offset).tolist())
        offset += n
        if want is not None and not want:
            continue
        planned = len(config.shard_rows(j))
        for start, rows in _batches(f, None, DECODE_ROWS, want):
            for k, row in enumerate(rows, start):
                if (want is None or k in want) and k < planned:
                    _check_row(maker, config, row, rep)
                    rep.rerendered += 1
                    bar.update()
    bar.close()
    return rep


def _check_row(maker: RowMaker, config: GenerateConfig, row: dict[str, Any], rep: VerifyReport) -> None:
    sid = row["sample_id"]

    def bad(why: str) -> None:
        rep.add(sid, why)

    try:
        params = json.loads(row["params"])
        i, modality = int(row["sample_index"]), row["modality"]
        if int(row["frame_index"]) != config.frame_of(i):
            return bad(f"frame_index {row['frame_index']} but sample {i} uses source frame {config.frame_of(i)}")
        if params.get("mode") != row["mode"]:
            return bad(f"mode {row['mode']!r} but params say {params.get('mode')!r}")
        # the recipe: mode and seed are what the sampler draws for this index
        if config.split == "train":
            mode, mode_seed = maker.augs[modality].choose(i)
        else:
            start = (i // config.frames_per_route) * config.frames_per_route
            mode, _, mode_seed = maker.protocol.choose(modality, seed=maker.root, index=start)
        if (mode, mode_seed) != (row["mode"], row["seed"]):
            return bad(f"recipe drew {mode} seed {mode_seed}, row has {row['mode']} seed {row['seed']}")
        frame = maker.frame(i)
        x = frame_input(frame, modality, config.lidar_form)
        r = replay(x, params)
        expected = {"split": config.split, "source": config.source, "frame_id": str(frame.frame_id),
                    "scope": r.scope, "phase": maker.phase}
        for column, value in expected.items():
            if row[column] != value:
                bad(f"{column} {row[column]!r} but the generator writes {value!r}")
        if row["labels"] != labels_json(getattr(frame, "labels", None)):
            bad("labels differ from the regenerated source frame's")
        if config.split == "train" and row["K_target"] is not None:
            bad(f"K_target {row['K_target']!r} but the curriculum samples K (K_target null)")
        if config.split == "eval" and not (row["K_target"] is not None and abs(r.K - row["K_target"]) <= K_TOLERANCE):
            bad(f"K_target {row['K_target']!r} but the replay reaches K={r.K!r}")
        if modality == "lidar" and config.lidar_form == "both" and "mask" in config.array_columns():
            points = decode_array(row["points"], row["points_shape"], row["points_dtype"])
            if points.dtype != r.data.dtype or points.shape != r.data.shape or points.tobytes() != r.data.tobytes():
                bad("points differ from the replay")
            r = dataclasses.replace(r, data=lidar_bev_of(r, frame))
        if "clean" in config.array_columns():
            if decode_array(row["clean"], row["clean_shape"], row["clean_dtype"]).tobytes() != x.tobytes():
                bad("stored clean frame differs from the regenerated source frame")
        if "mask" in config.array_columns():
            mask = decode_array(row["mask"], row["mask_shape"], row["mask_dtype"])
            data = decode_array(row["data"], row["data_shape"], row["data_dtype"])
            if mask.dtype != r.mask.dtype or mask.shape != r.mask.shape or mask.tobytes() != r.mask.tobytes():
                bad("mask differs from the replay")
            if data.dtype != r.data.dtype or data.shape != r.data.shape or data.tobytes() != r.data.tobytes():
                bad("data differs from the replay")
            if not abs(severity_of(mask) - row["K"]) <= K_TOL:
                bad(f"K {row['K']!r} != 100*mean(stored mask) {severity_of(mask)!r}")
        if not abs(r.K - row["K"]) <= K_TOL:
            bad(f"K {row['K']!r} != K of the replay {r.K!r}")
    except Exception as exc:  # noqa: BLE001 - a row that cannot be replayed is a mismatch, reported by id
        bad(f"cannot re-render: {type(exc).__name__}: {exc}")
