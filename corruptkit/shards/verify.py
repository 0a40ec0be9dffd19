"""Check a generated dataset against its recipes.

For every dataset folder: the manifest is complete; every planned shard exists with the manifest's
size, sha256 and row count; each shard's schema is the layout's and its key-value metadata carries
the manifest's config; sample ids are unique and exactly the planned ones. Then rows (all, or a
deterministic sample) are re-rendered from their recipe: the clean frame is regenerated from the
source, ``params`` are replayed on it, and the result must match the stored ``data`` and ``mask``
bit for bit, the recorded K must equal 100 * mean(stored mask) to 1e-9, and the mode and seed must be
what the curriculum / held-out protocol draws for that index.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from corruptkit.protocol import replay
from corruptkit.severity import severity_of
from corruptkit.shards.manifest import find_manifests, read_manifest
from corruptkit.shards.plan import GenerateConfig, RowMaker, frame_input, lidar_bev_of
from corruptkit.shards.progress import Progress
from corruptkit.shards.schema import arrow_schema, decode_array
from corruptkit.shards.writer import sha256_of

__all__ = ["VerifyReport", "verify_dataset", "K_TOL"]

#: Recorded K against 100 * mean(stored mask).
K_TOL = 1e-9


@dataclass
class VerifyReport:
    folder: str
    rows: int = 0
    shards: int = 0
    rerendered: int = 0
    problems: list[tuple[str, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def bad_ids(self) -> list[str]:
        return sorted({what for what, _ in self.problems})

    def to_dict(self) -> dict[str, Any]:
        return {"folder": self.folder, "ok": self.ok, "rows": self.rows, "shards": self.shards,
                "rerendered": self.rerendered, "mismatches": [{"id": a, "problem": b} for a, b in self.problems]}


def _check_files(folder: Path, manifest: dict[str, Any], config: GenerateConfig, rep: VerifyReport) -> list[Path]:
    import pyarrow.parquet as pq

    if manifest.get("status") != "complete":
        rep.problems.append((str(folder), f"dataset is not complete (status {manifest.get('status')!r})"))
    entries = {s["name"]: s for s in manifest.get("shards", [])}
    expected = arrow_schema(recipe_only=config.recipe_only, with_clean=config.with_clean, points=config.lidar_form == "both")
    files = []
    for j, name in enumerate(config.shard_names()):
        path = folder / name
        entry = entries.get(name)
        if not path.exists():
            rep.problems.append((name, "shard file is missing"))
            continue
        if entry is None:
            rep.problems.append((name, "shard is not listed in the manifest"))
            continue
        files.append(path)
        rep.shards += 1
        if sha256_of(path) != entry["sha256"]:
            rep.problems.append((name, "sha256 differs from the manifest"))
        try:
            pf = pq.ParquetFile(path)
        except Exception as exc:  # noqa: BLE001 - report any unreadable file
            rep.problems.append((name, f"unreadable Parquet: {exc}"))
            continue
        if pf.metadata.num_rows != entry["rows"] or entry["rows"] != len(config.shard_rows(j)):
            rep.problems.append((name, f"{pf.metadata.num_rows} rows, manifest {entry['rows']}, plan {len(config.shard_rows(j))}"))
        schema = pf.schema_arrow
        if not schema.remove_metadata().equals(expected):
            rep.problems.append((name, "schema differs from the shard layout"))
        meta = json.loads((schema.metadata or {}).get(b"corruptkit", b"{}"))
        if meta.get("config") != manifest["config"]:
            rep.problems.append((name, "key-value metadata config differs from the manifest"))
    return files


def verify_dataset(path: str | Path, *, sample: int | None = None, seed: int = 0, progress: bool = True) -> list[VerifyReport]:
    """Verify every dataset folder at ``path``; see the module docstring.

    Args:
        path: a dataset folder (with ``_manifest.json``) or a folder of them.
        sample: re-render this many rows per folder (a deterministic choice from ``seed``); None: all.
    """
    return [_verify_folder(folder, sample, seed, progress) for folder in find_manifests(path)]


def _verify_folder(folder: Path, sample: int | None, seed: int, progress: bool) -> VerifyReport:
    import pyarrow.parquet as pq

    manifest = read_manifest(folder)
    config = GenerateConfig.from_dict(manifest["config"])
    rep = VerifyReport(str(folder))
    files = _check_files(folder, manifest, config, rep)
    maker = RowMaker(config)
    planned = {maker.sample_id(*maker.position(r)) for r in range(config.rows)}
    ids: list[str] = []
    for f in files:
        ids += pq.read_table(f, columns=["sample_id"]).column(0).to_pylist()
    rep.rows = len(ids)
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        rep.problems += [(d, "sample_id appears more than once") for d in dup]
    rep.problems += [(m, "planned row is missing") for m in sorted(planned - set(ids))]
    rep.problems += [(x, "row was never planned") for x in sorted(set(ids) - planned)]
    chosen = set(range(len(ids)))
    if sample is not None and sample < len(ids):
        chosen = set(np.random.default_rng(seed).choice(len(ids), size=sample, replace=False).tolist())
    bar = Progress(len(chosen), f"verify {config.split}", enabled=progress)
    offset = 0
    for f in files:
        pf = pq.ParquetFile(f)
        for g in range(pf.metadata.num_row_groups):
            n = pf.metadata.row_group(g).num_rows
            want = [k - offset for k in range(offset, offset + n) if k in chosen]
            offset += n
            if not want:
                continue
            rows = pf.read_row_group(g).to_pylist()
            for k in want:
                _check_row(maker, config, rows[k], rep)
                rep.rerendered += 1
                bar.update()
    bar.close()
    return rep


def _check_row(maker: RowMaker, config: GenerateConfig, row: dict[str, Any], rep: VerifyReport) -> None:
    sid = row["sample_id"]

    def bad(why: str) -> None:
        rep.problems.append((sid, why))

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
