"""Export corrupted frames in the folder layouts benchmark users know (Robo3D's KITTI-C / nuScenes-C,
ImageNet-C): one folder per modality, mode and level, with the damage mask and the replay recipe.

    OUT/camera/<mode>/<level>/image_2/<frame_id>.png    corrupted camera frame, the input's size
    OUT/lidar/<mode>/<level>/velodyne/<frame_id>.bin     KITTI float32 (N, 4) x, y, z, reflectance
    OUT/lidar/<mode>/<level>/velodyne/<frame_id>.pcd.bin nuScenes sources: float32 (N, 5) x, y, z,
                                                         intensity 0-255, ring, in LIDAR_TOP axes
    OUT/<modality>/<mode>/<level>/mask/<frame_id>.png    16-bit PNG, round(M * 65535); LiDAR: the
                                                         (256, 256) BEV grid mask, row 0 = far
    OUT/<modality>/<mode>/<level>/params.jsonl           one line per frame: frame_id, frame_index,
                                                         seed, level, K_target, K, params
    OUT/manifest.json                                    config, versions, every file's SHA-256,
                                                         unreachable targets

Determinism: the draw of frame i and mode m uses the seed ``SeedSequence([seed, i, modality code,
mode code])`` (the mode code is the first 8 bytes of SHA-256 of the qualified name), the same for
every level, so levels are level-stable (rising level = the same damage growing) and every file is a
pure function of (source, frame, mode, level, seed): the bytes do not depend on ``workers``.
Resumable: every file is written atomically (:func:`corruptkit.fileio.atomic_write`); a frame's
record goes to ``OUT/.export-work/`` last, so a killed export re-does only unfinished frames; the
``params.jsonl`` files and the manifest are built from those records once every frame is done.

LiDAR exports use each mode's point form (the corrupted cloud); a mode without one (none of the
five LiDAR modes today; the catalog's ``inputs`` says) is left out and listed in the manifest.
A level a frame cannot reach (e.g. a ceiling of the mode on that frame) writes no file for that
(frame, mode, level); it is counted and listed in the manifest's ``unreachable`` and by the CLI.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing as mp
import re
import shutil
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from corruptkit.fileio import atomic_write, png_bytes
from corruptkit.levels import LEVELS, check_level

__all__ = [
    "ExportConfig",
    "export",
    "verify_export",
    "frame_seed",
    "clean_input",
    "resolve_modes",
    "mask_png",
    "read_mask_png",
    "MANIFEST",
    "FORMAT",
]

MANIFEST = "manifest.json"
FORMAT = "corruptkit-export/1"
WORK = ".export-work"
LOCK = ".export.lock"
_SAFE_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class ExportConfig:
    """What to export.

    Attributes:
        source: a source spec, ``"synthetic"``, ``"kitti:DIR"``, ``"nuscenes:DIR"`` (see
            :func:`corruptkit.datasets.open_source`).
        modes: qualified mode names, in catalog order.
        levels: benchmark levels 1-5.
        n: the first ``n`` frames of the source (None: all).
        seed: the export's seed.
    """

    source: str
    modes: tuple[str, ...]
    levels: tuple[int, ...] = LEVELS
    n: int | None = None
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["modes"], d["levels"] = list(self.modes), list(self.levels)
        return d


def resolve_modes(names: list[str] | tuple[str, ...] | None) -> tuple[tuple[str, ...], list[dict[str, str]]]:
    """The modes to export and the ones left out (with why).

    Args:
        names: mode names (qualified or unique bare), or ``"camera"`` / ``"lidar"`` for all of a
            modality; None or empty for every mode.

    Returns:
        (qualified names in catalog order, [{"mode", "why"}] left out of a whole-modality request).

    Raises:
        ValueError: an unknown mode, or a LiDAR mode without a point form named explicitly.
    """
    import corruptkit as ck

    registered = ck.modes()
    wanted: set[str] = set()
    explicit: set[str] = set()
    for name in names or ("camera", "lidar"):
        for part in str(name).split(","):
            part = part.strip()
            if not part:
                continue
            if part in ("camera", "lidar"):
                wanted.update(q for q in registered if q.startswith(part + "/"))
            else:
                q = ck.resolve_name(part)
                wanted.add(q)
                explicit.add(q)
    chosen, left_out = [], []
    for q in registered:
        if q not in wanted:
            continue
        if q.startswith("lidar/") and not _has_point_form(registered[q]):
            why = "no point form (it acts on BEV feature channels), so no velodyne .bin to write"
            if q in explicit:
                raise ValueError(f"{q} cannot be exported: {why}")
            left_out.append({"mode": q, "why": why})
            continue
        chosen.append(q)
    if not chosen:
        raise ValueError(f"no mode to export among {list(names or [])}")
    return tuple(chosen), left_out


def _has_point_form(cls: type) -> bool:
    """Whether a LiDAR mode corrupts point clouds (the catalog's ``inputs``)."""
    return "points" in cls.spec.inputs  # type: ignore[attr-defined]


def _mode_code(qualified: str) -> int:
    # stable across processes, platforms and catalog re-orderings (never Python's salted hash())
    return int.from_bytes(hashlib.sha256(qualified.encode()).digest()[:8], "little")


def frame_seed(seed: int, index: int, mode: str) -> int:
    """The seed of frame ``index`` under ``mode`` (shared by all levels): a 63-bit int from
    ``SeedSequence([seed, index, modality code, mode code])``."""
    from corruptkit.rng import MODALITY_CODES

    ss = np.random.SeedSequence([int(seed), int(index), MODALITY_CODES[mode.split("/")[0]], _mode_code(mode)])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def mask_png(mask: np.ndarray) -> bytes:
    """A float32 (H, W) mask in [0, 1] as a 16-bit grey PNG of round(M * 65535)."""
    import cv2

    q = np.rint(mask.astype(np.float64) * 65535.0).astype(np.uint16)
    ok, buf = cv2.imencode(".png", q)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def read_mask_png(path: str | Path) -> np.ndarray:
    """A mask PNG back as float32 (H, W) in [0, 1] (within 1 / 131070 of the mask written)."""
    import cv2

    q = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if q is None or q.dtype != np.uint16 or q.ndim != 2:
        raise ValueError(f"{path}: not a 16-bit grey mask PNG")
    return (q.astype(np.float64) / 65535.0).astype(np.float32)


# ---------------------------------------------------------------------------------------------------
# sources and inputs

_SOURCES: dict[str, Any] = {}


def _source(spec: str) -> Any:
    if spec not in _SOURCES:
        from corruptkit.datasets import open_source

        _SOURCES[spec] = open_source(spec)
    return _SOURCES[spec]


def _is_nuscenes(src: Any) -> bool:
    return getattr(src, "name", "") == "nuscenes"


def _ring(src: Any, index: int, n: int) -> np.ndarray:
    """The ring index column of a nuScenes scan (the reader drops it), zeros where it cannot be read back."""
    pairs = getattr(src, "_pairs", None)
    if pairs is not None:
        from corruptkit.datasets._io import read_bin

        raw = read_bin(pairs[index][0], 5)
        if raw.shape[0] == n and np.isfinite(raw).all():
            return raw[:, 4:5].astype(np.float32)
    return np.zeros((n, 1), np.float32)


def _inputs(src: Any, frame: Any, index: int) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    if frame.image is not None:
        out["camera"] = frame.image
    if frame.points is not None:
        pts = frame.points
        if _is_nuscenes(src):  # carry the ring index through the corruption (false returns get 0)
            pts = np.concatenate([pts, _ring(src, index, pts.shape[0])], axis=1)
        out["lidar"] = np.ascontiguousarray(pts, np.float32)
    return out


def clean_input(source: str, index: int, modality: str) -> np.ndarray:
    """The exact clean array an export corrupted for frame ``index``: what ``ck.replay`` needs.

    Camera: the uint8 (H, W, 3) RGB frame. LiDAR: float32 (N, 4) x, y, z, intensity in the SPEC
    sensor frame (x forward, y left, z up, intensity in [0, 1]); for nuScenes sources (N, 5) with the
    ring index as a fifth column.
    """
    src = _source(source)
    x = _inputs(src, src[index], index).get(modality)
    if x is None:
        raise ValueError(f"frame {index} of {source} has no {modality} input")
    return x


def _lidar_bytes(points: np.ndarray, nuscenes: bool) -> bytes:
    if not nuscenes:
        return np.ascontiguousarray(points[:, :4], np.float32).tobytes()
    out = np.empty((points.shape[0], 5), np.float32)  # inverse of datasets.nuscenes.to_spec_frame
    out[:, 0] = -points[:, 1]
    out[:, 1] = points[:, 0]
    out[:, 2] = points[:, 2]
    out[:, 3] = points[:, 3] * np.float32(255.0)
    out[:, 4] = points[:, 4] if points.shape[1] > 4 else 0.0
    return out.tobytes()


def _folder(modality_mode: str, level: int) -> str:
    return f"{modality_mode}/{level}"


def _data_name(modality: str, frame_id: str, nuscenes: bool) -> str:
    if modality == "camera":
        return f"image_2/{frame_id}.png"
    return f"velodyne/{frame_id}.pcd.bin" if nuscenes else f"velodyne/{frame_id}.bin"


# ---------------------------------------------------------------------------------------------------
# one frame


def export_frame(config: dict[str, Any], index: int, out: str) -> dict[str, Any]:
    """Corrupt frame ``index`` with every (mode, level) of ``config`` and write its files.

    Returns the frame's record (also written to ``OUT/.export-work/<index>.json``, last):
    ``{"index", "frame_id", "entries": [{"mode", "level", "seed", "K_target", "K", "params",
    "files": {name: sha256}} | {"mode", "level", "seed", "unreachable", "feasible"} | {"mode",
    "missing"}]}``.
    """
    import corruptkit as ck

    root = Path(out)
    src = _source(config["source"])
    frame = src[index]
    fid = str(frame.frame_id)
    if not _SAFE_ID.match(fid):
        raise ValueError(f"frame id {fid!r} of {config['source']} frame {index} is not a safe file name")
    nus = _is_nuscenes(src)
    xs = _inputs(src, frame, index)
    entries: list[dict[str, Any]] = []
    for mode in config["modes"]:
        modality, name = mode.split("/")
        x = xs.get(modality)
        if x is None:
            entries.append({"mode": mode, "missing": f"frame {fid} has no {modality} input"})
            continue
        seed = frame_seed(config["seed"], index, mode)
        # the source's known ground height (KITTI -1.73 m, nuScenes -1.84 m) instead of an estimate
        ground = {"ground_z": frame.ground_z} if modality == "lidar" and frame.ground_z is not None else {}
        for level in config["levels"]:
            try:
                r = ck.corrupt(x, mode, level=level, seed=seed, **ground)
            except ck.SeverityError as exc:
                err = exc.with_context(frame=fid)
                entries.append({"mode": mode, "level": level, "seed": seed, "unreachable": str(err), "feasible": list(err.feasible)})
                continue
            folder = root / modality / name / str(level)
            payload = {
                _data_name(modality, fid, nus): png_bytes(r.data) if modality == "camera" else _lidar_bytes(r.data, nus),
                f"mask/{fid}.png": mask_png(r.mask),
            }
            files = {}
            for rel, data in payload.items():
                path = folder / rel
                path.parent.mkdir(parents=True, exist_ok=True)
                atomic_write(path, data)
                files[rel] = hashlib.sha256(data).hexdigest()
            entries.append({"mode": mode, "level": level, "seed": seed, "K_target": r.K_target, "K": r.K, "params": r.params, "files": files})
    record = {"index": index, "frame_id": fid, "entries": entries}
    atomic_write(root / WORK / f"{index:08d}.json", json.dumps(record, sort_keys=True).encode())
    return record


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)


# ---------------------------------------------------------------------------------------------------
# the whole export


def versions() -> dict[str, str]:
    """Versions that decide the bytes: corruptkit, numpy, OpenCV (PNG encoder), the BitGenerator."""
    import cv2

    from corruptkit._version import __version__
    from corruptkit.rng import BIT_GENERATOR

    return {"corruptkit": __version__, "numpy": np.__version__, "opencv": cv2.__version__, "bit_generator": BIT_GENERATOR}


def _remove_temporaries(root: Path) -> None:
    for p in root.rglob(".*.tmp"):
        p.unlink(missing_ok=True)


def export(
    config: ExportConfig,
    out: str | Path,
    *,
    workers: int = 1,
    progress: bool = True,
    left_out: list[dict[str, str]] | None = None,
) -> dict[str, Any]:
    """Run (or finish) an export into ``out``.

    Args:
        config: what to export.
        out: the output folder; a folder holding another export's work is refused.
        workers: worker processes (the bytes are the same for any number).
        progress: a progress line on stderr.
        left_out: modes left out by :func:`resolve_modes`, recorded in the manifest.

    Returns:
        A summary: out, frames, files, written_now (frames), resumed (frames), unreachable (list of
        {"frame_id", "mode", "level", "feasible"}), left_out, frames_per_s.

    Raises:
        ValueError: ``out`` holds a different export (or another export is writing to it), the
            source is empty, or a frame id is unsafe.
    """
    for lv in config.levels:
        check_level(lv, "levels")
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    with _locked(root):
        return _export(config, root, workers=workers, progress=progress, left_out=left_out)


@contextlib.contextmanager
def _locked(root: Path) -> Iterator[None]:
    """An exclusive lock on ``root`` for the run, so two exports never write one folder at once."""
    f = open(root / LOCK, "a")
    try:
        try:
            import fcntl

            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # no flock on this platform: run without the guard
            pass
        except OSError:
            raise ValueError(f"another corruptkit export is writing to {root}; wait for it or use another --out") from None
        yield
        (root / LOCK).unlink(missing_ok=True)  # a finished run leaves no lock behind (a killed one may)
    finally:
        f.close()


def _export(config: ExportConfig, root: Path, *, workers: int, progress: bool, left_out: list[dict[str, str]] | None) -> dict[str, Any]:
    import time

    from corruptkit.shards.progress import Progress

    cfg = config.to_dict()
    here = versions()
    manifest_path = root / MANIFEST
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("config") == cfg and old.get("versions") == here:
            return _summary(root, old, written=0, resumed=len(old["frames"]), rate=0.0)
        raise ValueError(f"{root} already holds a finished export of another config; use another --out")
    work = root / WORK
    work.mkdir(exist_ok=True)
    cfg_path = work / "config.json"
    state = {"config": cfg, "versions": here}
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        if old != state:
            diff = [f"{k}: {old.get('config', {}).get(k)!r} there, {cfg[k]!r} now" for k in cfg if old.get("config", {}).get(k) != cfg[k]]
            diff += [f"{k} {old.get('versions', {}).get(k)} there, {here[k]} now" for k in here if old.get("versions", {}).get(k) != here[k]]
            raise ValueError(f"{root} holds an unfinished export of another config ({'; '.join(diff)}); rerun that command or use another --out")
    elif any(p.name not in (WORK, LOCK) for p in root.iterdir()):
        raise ValueError(f"{root} is not empty and holds no export; use an empty or new --out")
    else:
        atomic_write(cfg_path, json.dumps(state, sort_keys=True).encode())
    _remove_temporaries(root)
    src = _source(config.source)
    total = len(src) if config.n is None else min(config.n, len(src))
    if total == 0:
        raise ValueError(f"source {config.source} has no frames")
    done = {int(p.stem) for p in work.glob("[0-9]*.json") if int(p.stem) < total}
    todo = [i for i in range(total) if i not in done]
    bar = Progress(total, "export", enabled=progress, unit="frames")
    bar.skip(len(done))
    t0 = time.perf_counter()
    if workers <= 1 or len(todo) <= 1:
        for i in todo:
            export_frame(cfg, i, str(root))
            bar.update(1)
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_worker_init) as ex:
            futures = {ex.submit(export_frame, cfg, i, str(root)) for i in todo}
            while futures:
                finished, futures = wait(futures, return_when=FIRST_EXCEPTION)
                for f in finished:
                    if f.exception() is not None:
                        for g in futures:
                            g.cancel()
                        raise f.exception()  # type: ignore[misc]
                    bar.update(1)
    elapsed = time.perf_counter() - t0
    manifest = _finish(root, cfg, here, total, left_out or [])
    bar.close()
    return _summary(root, manifest, written=len(todo), resumed=len(done), rate=len(todo) / elapsed if elapsed > 0 else 0.0)


def _finish(root: Path, cfg: dict[str, Any], here: dict[str, str], total: int, left_out: list[dict[str, str]]) -> dict[str, Any]:
    """Build every params.jsonl and the manifest from the frame records, then drop the work folder."""
    work = root / WORK
    records = [json.loads((work / f"{i:08d}.json").read_text()) for i in range(total)]
    ids = [r["frame_id"] for r in records]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"source {cfg['source']} repeats frame ids {dup[:5]}; exported files would overwrite each other")
    folders: dict[str, dict[str, Any]] = {}
    lines: dict[str, list[str]] = {}
    unreachable, missing = [], []
    for mode in cfg["modes"]:
        for lv in cfg["levels"]:
            folders[_folder(mode, lv)] = {"mode": mode, "level": lv, "frames": 0, "files": {}}
            lines[_folder(mode, lv)] = []
    for rec in records:
        for e in rec["entries"]:
            if "missing" in e:
                missing.append({"frame_id": rec["frame_id"], "mode": e["mode"], "why": e["missing"]})
                continue
            key = _folder(e["mode"], e["level"])
            if "unreachable" in e:
                unreachable.append({"frame_id": rec["frame_id"], "mode": e["mode"], "level": e["level"], "feasible": e["feasible"], "error": e["unreachable"]})
                continue
            line = {"frame_id": rec["frame_id"], "frame_index": rec["index"], "seed": e["seed"], "level": e["level"],
                    "K_target": e["K_target"], "K": e["K"], "params": e["params"]}
            lines[key].append(json.dumps(line, sort_keys=True))
            folders[key]["frames"] += 1
            folders[key]["files"].update(e["files"])
    for key, ls in lines.items():
        if not ls:
            continue
        data = ("\n".join(ls) + "\n").encode()
        folder = root / key
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(folder / "params.jsonl", data)
        folders[key]["files"]["params.jsonl"] = hashlib.sha256(data).hexdigest()
    manifest = {
        "format": FORMAT,
        "config": cfg,
        "versions": here,
        "layout": {
            "camera": "camera/<mode>/<level>/image_2/<frame_id>.png",
            "lidar": "lidar/<mode>/<level>/velodyne/<frame_id>.bin (nuScenes: .pcd.bin)",
            "mask": "<modality>/<mode>/<level>/mask/<frame_id>.png, 16-bit round(M * 65535)",
            "params": "<modality>/<mode>/<level>/params.jsonl",
        },
        "frames": ids,
        "folders": folders,
        "unreachable": unreachable,
        "missing_inputs": missing,
        "left_out": left_out,
    }
    atomic_write(root / MANIFEST, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())
    shutil.rmtree(work, ignore_errors=True)
    return manifest


def _summary(root: Path, manifest: dict[str, Any], *, written: int, resumed: int, rate: float) -> dict[str, Any]:
    return {
        "out": str(root),
        "frames": len(manifest["frames"]),
        "files": sum(len(f["files"]) for f in manifest["folders"].values()),
        "written_now": written,
        "resumed": resumed,
        "unreachable": manifest["unreachable"],
        "missing_inputs": manifest["missing_inputs"],
        "left_out": manifest["left_out"],
        "frames_per_s": round(rate, 3),
    }


def verify_export(out: str | Path) -> dict[str, Any]:
    """Check an export against its manifest: every listed file present with its SHA-256, one
    params.jsonl line per exported frame, the counts adding up, no stray data file.

    Returns:
        ``{"ok": bool, "folders": int, "files": int, "problems": [str, ...]}``.

    Raises:
        ValueError: ``out`` holds no finished export (no manifest.json).
    """
    root = Path(out)
    path = root / MANIFEST
    if not path.exists():
        raise ValueError(f"{root} holds no finished export (no {MANIFEST}); finish it by rerunning the export command")
    manifest = json.loads(path.read_text())
    if manifest.get("format") != FORMAT:
        raise ValueError(f"{path}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    problems: list[str] = []
    n_files = 0
    n_frames = len(manifest["frames"])
    for key, f in manifest["folders"].items():
        folder = root / key
        listed = f["files"]
        for rel, digest in listed.items():
            n_files += 1
            p = folder / rel
            if not p.is_file():
                problems.append(f"{key}/{rel}: missing")
            elif _sha256(p) != digest:
                problems.append(f"{key}/{rel}: SHA-256 differs from the manifest")
        if folder.is_dir():
            present = {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}
            for extra in sorted(present - set(listed)):
                problems.append(f"{key}/{extra}: not in the manifest")
        n_lines = 0
        if (folder / "params.jsonl").is_file():
            n_lines = sum(1 for line in (folder / "params.jsonl").read_text().splitlines() if line.strip())
        n_unreach = sum(1 for u in manifest["unreachable"] if _folder(u["mode"], u["level"]) == key)
        n_missing = sum(1 for m in manifest["missing_inputs"] if m["mode"] == f["mode"])
        if not (n_lines == f["frames"] == sum(1 for r in listed if r != "params.jsonl") // 2):
            problems.append(f"{key}: {n_lines} params lines, {f['frames']} frames listed, {len(listed)} files")
        if f["frames"] + n_unreach + n_missing != n_frames:
            problems.append(f"{key}: {f['frames']} exported + {n_unreach} unreachable + {n_missing} missing != {n_frames} frames")
    return {"ok": not problems, "folders": len(manifest["folders"]), "files": n_files, "problems": problems}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
