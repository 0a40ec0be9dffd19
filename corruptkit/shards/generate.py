"""Generate a dataset: plan the shards, skip what a previous run finished, build the rest.

:func:`build_shard` is the one shard function every engine runs (in this process, in local worker
processes, or as Ray tasks): it computes the rows of shard ``j`` from the config alone and writes
the file atomically. :func:`generate` owns the manifest and the resume logic:

- a fresh folder gets a manifest (status ``in_progress``) before any shard;
- a folder with a manifest of the *same* config resumes: stray temporary files are deleted, shards
  the manifest lists are checked (size and sha256), shards renamed into place after the manifest was
  last written are re-read and adopted, anything unreadable is rebuilt;
- a folder with a different config, or files but no manifest, is refused with the reason.
"""

from __future__ import annotations

import contextlib
import gc
import json
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

from corruptkit.shards import accounting
from corruptkit.shards.manifest import (
    BINDING_VERSIONS,
    MANIFEST,
    new_manifest,
    read_manifest,
    versions,
    write_manifest,
)
from corruptkit.shards.plan import GenerateConfig, RowMaker, open_frames
from corruptkit.shards.progress import Progress
from corruptkit.shards.schema import LAYOUT, arrow_schema
from corruptkit.shards.writer import TMP_SUFFIX, Written, remove_stale_temporaries, rows_to_table, sha256_of, write_shard, write_tables

__all__ = ["ENGINES", "build_shard", "build_rows", "generate", "shard_schema"]

ENGINES = ("local", "ray")


def shard_schema(config: GenerateConfig, j: int) -> Any:
    """The schema of shard ``j``, with the generator version and config in its key-value metadata."""
    meta = {
        "corruptkit": json.dumps(
            {"layout": LAYOUT, "config": config.to_dict(), "versions": versions(), "shard": j,
             "shard_count": config.shard_count},
            sort_keys=True,
        )
    }
    return arrow_schema(recipe_only=config.recipe_only, with_clean=config.with_clean, metadata=meta, points=config.lidar_form == "both")


def build_shard(config: GenerateConfig | dict[str, Any], j: int, out: str, on_row: Any = None) -> dict[str, Any]:
    """Compute and write shard ``j`` of ``config`` into folder ``out``; return its manifest entry.

    Raises:
        OSError: the shard cannot be written (the message names the shard); no partial file is left
            under its final name.
    """
    if isinstance(config, dict):
        config = GenerateConfig.from_dict(config)
    name = config.shard_names()[j]
    path = Path(out) / name
    maker = _maker(config)
    try:
        written = write_shard(path, shard_schema(config, j), maker.rows(config.shard_rows(j), on_row), config.row_group_rows)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write shard {path}: {exc.strerror or exc}") from None
    return _entry(j, name, written)


def _entry(j: int, name: str, written: Written) -> dict[str, Any]:
    """The manifest entry of shard ``j`` (size and sha256 as hashed while it was written)."""
    return {"index": j, "name": name, "rows": written.rows, "bytes": written.bytes, "sha256": written.sha256}


#: This worker process's row makers, by config (a worker builds many row groups of one config).
_MAKERS: dict[str, RowMaker] = {}


def _maker(config: GenerateConfig) -> RowMaker:
    """The row maker of ``config``, kept for the next shard or row group of the same config."""
    key = json.dumps(config.to_dict(), sort_keys=True)
    maker = _MAKERS.get(key)
    if maker is None:
        _MAKERS.clear()
        maker = _MAKERS[key] = RowMaker(config)
    return maker


def build_rows(config: dict[str, Any], start: int, stop: int) -> Any:
    """Rows ``start`` to ``stop`` (one row group, inside one shard) of ``config`` as an Arrow table.

    What a local worker process computes when there are fewer shards than workers; the parent
    writes the tables of a shard in order, which gives the bytes :func:`build_shard` writes.
    """
    maker = _maker(GenerateConfig.from_dict(config))
    cfg = maker.config
    schema = shard_schema(cfg, start // cfg.rows_per_shard)
    return rows_to_table(list(maker.rows(range(start, stop))), schema)


#: This worker process's handle on the shared position in the list of shards to build.
_NEXT: Any = None


#: What the OS started this worker process at, and a usage snapshot once its imports were done.
_BORN: dict[str, Any] = {}
#: Environment a worker (and the fork server) starts with, unless the caller set them: one BLAS / OpenMP
#: thread, as a worker is one process per core, and no jemalloc background thread (pyarrow's bundled
#: jemalloc starts one at import; Arrow allocates from mimalloc here), so the fork server holds a single
#: thread when it forks.
_CHILD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
              "JE_ARROW_MALLOC_CONF": "background_thread:false"}
#: glibc ``mallopt`` settings of a worker: blocks up to 64 MiB come from the heap and up to 256 MiB
#: of freed heap stay mapped, so the arrays of each row (decoded image, cloud, BEV, mask, Parquet
#: buffers: the same sizes every row) reuse memory instead of being mapped and page-faulted afresh.
_MALLOPT = ((-3, 64 << 20), (-1, 256 << 20))  # M_MMAP_THRESHOLD, M_TRIM_THRESHOLD


def _worker_init(parent_pid: int, counter: Any = None) -> None:
    # what the worker inherited from the fork server stays out of its garbage collections: a
    # collection that walked those objects would write to (and so copy) every page they sit on
    gc.freeze()
    # one process per core: keep OpenCV from starting its own thread pool in every worker
    import cv2

    global _NEXT
    cv2.setNumThreads(1)
    _NEXT = counter
    reuse_freed_memory()
    _exit_with_parent(parent_pid)
    _BORN.update(start=accounting.process_start(), ready=accounting.usage())


def reuse_freed_memory() -> None:
    """Apply :data:`_MALLOPT` to this process (glibc only; elsewhere a no-op). For processes that do
    nothing but generate (the workers, the ``corruptkit generate`` command): it changes the
    allocator of the whole process, so :func:`generate` never calls it on its caller's behalf."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None)
        for param, value in _MALLOPT:
            libc.mallopt(param, value)
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        pass


def _take(counter: Any, n: int) -> int | None:
    """The next position in a list of ``n`` shards (shared by every process of a run), or None."""
    with counter.get_lock():
        k = counter.value
        if k >= n:
            return None
        counter.value = k + 1
        return int(k)


def _shard_loop(config: dict[str, Any], todo: list[int], out: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """A worker's share of a run: build the next unclaimed shard of ``todo`` until none is left.

    Returns:
        The manifest entries of its shards, and its accounting (:func:`_process_stats`).
    """
    entries = []
    first = accounting.usage()
    while (k := _take(_NEXT, len(todo))) is not None:
        entries.append(build_shard(config, todo[k], out))
    return entries, _process_stats("worker", first, accounting.usage(), entries)


def _process_stats(role: str, first: dict[str, Any], last: dict[str, Any], entries: list[dict[str, Any]]) -> dict[str, Any]:
    """One process's accounting of a run, from :func:`accounting.usage` snapshots ``first`` (before
    its first shard) and ``last`` (after its last):

    - ``startup_cpu_s``: CPU time from the process's start to ``first`` (interpreter and imports;
      for the parent, everything it did before this run as well);
    - ``work``: what happened between ``first`` and ``last`` (wall, CPU, page faults, ...);
    - ``start`` / ``first`` / ``last``: wall-clock times (``time.time()``) of the process's start
      (from /proc; None elsewhere) and of the two snapshots;
    - ``rows``, ``shards``: what it built; ``threads``: its thread count at the end.
    """
    return {"role": role, "pid": os.getpid(), "rows": sum(e["rows"] for e in entries), "shards": len(entries),
            "startup_cpu_s": round(first["cpu_s"], 4), "start": _BORN.get("start") or accounting.process_start(),
            "first": first["wall"], "last": last["wall"], "threads": accounting.threads(),
            "work": accounting.rounded(accounting.since(first, last))}


def _exit_with_parent(parent_pid: int) -> None:
    """End this worker process as soon as its parent is gone (a SIGKILLed parent cannot stop it).

    A worker forked from the fork server (its parent process is the server): on Linux
    ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, so the kernel kills it with the server (which exits when
    the process that started it is gone), and a daemon thread blocks on the parent sentinel of
    :mod:`multiprocessing` (for a server that died before the prctl).

    A worker the generating process started itself (spawned, on POSIX): neither. The kernel sends
    PR_SET_PDEATHSIG when the *thread* that started the child ends, and :func:`_run_shards` starts
    its workers from a short-lived thread; and a spawned child's sentinel is the pipe its start-up
    data came through, which reads as closed once the parent's end of it is closed, not only when
    the parent dies (CI twice saw a spawned worker end silently mid-run; this is the one silent exit
    left that does not need the parent gone). A daemon thread polls the parent pid instead: an
    orphan is re-parented, so it changes exactly when the parent is gone. On Windows (no re-parenting) the
    sentinel is the parent's process handle, which is what it waits on there.
    """
    spawned_here = os.getppid() == parent_pid
    if sys.platform.startswith("linux") and not spawned_here:
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    parent = mp.parent_process() if (not spawned_here or os.name == "nt") else None

    def watch() -> None:
        if parent is not None:
            from multiprocessing.connection import wait as wait_for

            wait_for([parent.sentinel])
        else:  # poll: an orphan is re-parented
            while os.getppid() == parent_pid:
                time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="corruptkit-exit-with-parent", daemon=True).start()


#: Lock file of a running generation (readers skip names starting with "_").
LOCK = "_generate.lock"


def _refuse_foreign(out: Path) -> None:
    """Refuse a folder that holds files but no corruptkit manifest: only our lock file may be there,
    and beside it the temporaries of a run killed before its first manifest."""
    if (out / MANIFEST).exists():
        return
    ours = (out / LOCK).exists()
    foreign = sorted(p.name for p in out.iterdir()
                     if p.name != LOCK and not (ours and p.name.startswith(".") and p.name.endswith(TMP_SUFFIX)))
    if foreign:
        raise ValueError(f"{out} is not empty ({', '.join(foreign[:3])}{', ...' if len(foreign) > 3 else ''}) and holds no corruptkit manifest; use an empty --out folder")


def _lock(out: Path) -> Any:
    """An exclusive lock on ``out``, so two generations never write one folder at once."""
    f = open(out / LOCK, "a")
    try:
        import fcntl

        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except ImportError:  # no flock on this platform: run without the guard
        pass
    except OSError:
        f.close()
        raise ValueError(f"another corruptkit generate is writing to {out}; wait for it or use another --out") from None
    return f


def _differences(manifest: dict[str, Any], config: GenerateConfig) -> list[str]:
    old = manifest.get("config", {})
    new = config.to_dict()
    diff = [f"{k}: {old.get(k)!r} there, {new[k]!r} now" for k in new if old.get(k) != new[k]]
    here = versions()
    diff += [
        f"{k} version {manifest.get('versions', {}).get(k)} there, {here[k]} now"
        for k in BINDING_VERSIONS
        if manifest.get("versions", {}).get(k) != here[k]
    ]
    return diff


def _adopt(out: Path, config: GenerateConfig, manifest: dict[str, Any]) -> dict[int, dict[str, Any]]:
    """The finished shards already in ``out``, checked; anything broken is deleted."""
    listed = {s["index"]: s for s in manifest.get("shards", [])}
    done: dict[int, dict[str, Any]] = {}
    for j, name in enumerate(config.shard_names()):
        path = out / name
        if not path.exists():
            continue
        entry = listed.get(j)
        if entry is not None and entry["name"] == name and path.stat().st_size == entry["bytes"] and sha256_of(path) == entry["sha256"]:
            done[j] = entry
            continue
        # renamed into place after the manifest was last written (or damaged since): re-read it
        import pyarrow.parquet as pq  # only when a file must be re-read (a fresh folder has none)

        expected = len(config.shard_rows(j))
        try:
            rows = pq.ParquetFile(path).metadata.num_rows
        except Exception:  # noqa: BLE001 - any unreadable file is rebuilt
            rows = -1
        if entry is None and rows == expected:
            done[j] = {"index": j, "name": name, "rows": rows, "bytes": path.stat().st_size, "sha256": sha256_of(path)}
        else:
            path.unlink()
    return done


def generate(
    config: GenerateConfig,
    out: str | Path,
    *,
    workers: int = 1,
    engine: str = "local",
    progress: bool = True,
) -> dict[str, Any]:
    """Write the dataset of ``config`` into folder ``out`` (resuming a killed run of the same config).

    Args:
        config: the dataset recipe.
        out: output folder (created if missing).
        workers: processes in all, this one included (local engine: it builds shards beside
            ``workers - 1`` worker processes, see :func:`_context`), or Ray CPUs (ray engine, when this call starts Ray).
        engine: ``"local"`` (this process for 1 worker, local worker processes beside it otherwise) or ``"ray"``.
        progress: draw a progress bar on stderr.

    Returns:
        A summary: folder, rows, shards, bytes, rows written now, resumed shards, rate, engine,
        workers, and ``accounting`` (where the time went, per process: :func:`_run_accounting`).

    Raises:
        ValueError: a different dataset (or foreign files) in ``out``; bad workers or engine.
        OSError: the folder or a shard cannot be written.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {list(ENGINES)}; got {engine!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1; got {workers!r}")
    if len(open_frames(config)) == 0:  # a bad --source fails here, before anything is written
        raise ValueError(f"source {config.source!r} holds no frames")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if not os.access(out, os.W_OK):
        raise PermissionError(13, f"output folder {out} is not writable")
    _refuse_foreign(out)  # before the lock file exists: a refused run leaves the folder as it was
    lock = _lock(out)  # held until this call returns; the OS drops it if the process dies
    try:
        return _generate_locked(config, out, workers, engine, progress)
    finally:
        _MAKERS.clear()  # the source and its cached frame stay with the run, not with the caller
        lock.close()


#: Least seconds between two manifest rewrites while shards finish (each is a write and two
#: fsyncs, tens of ms on a slow disk, paid by this process between its own shards). A shard renamed
#: into place after the last rewrite is adopted by the next run (see :func:`_adopt`), so a kill
#: loses nothing; the final manifest is always written.
MANIFEST_INTERVAL_S = 1.0


class _Recorder:
    """The manifest of a run: :meth:`add` a finished shard, rewritten at most every
    :data:`MANIFEST_INTERVAL_S` seconds, :meth:`flush` to write what is pending now."""

    def __init__(self, out: Path, manifest: dict[str, Any], bar: Progress) -> None:
        self.out, self.manifest, self.bar = out, manifest, bar
        self.pending = False
        self.last = time.perf_counter()

    def add(self, entry: dict[str, Any], count_rows: bool) -> None:
        self.manifest["shards"].append(entry)
        self.pending = True
        if time.perf_counter() - self.last >= MANIFEST_INTERVAL_S:
            self.flush()
        if count_rows:
            self.bar.update(entry["rows"])

    def flush(self) -> None:
        if self.pending:
            write_manifest(self.out, self.manifest)
            self.pending = False
            self.last = time.perf_counter()


def _generate_locked(config: GenerateConfig, out: Path, workers: int, engine: str, progress: bool) -> dict[str, Any]:
    t0 = accounting.usage()
    remove_stale_temporaries(out)
    fresh = False
    if (out / MANIFEST).exists():
        manifest = read_manifest(out)
        diff = _differences(manifest, config)
        if diff:
            raise ValueError(f"{out} holds a different dataset ({'; '.join(diff)}); use an empty --out folder or the original command")
    else:
        _refuse_foreign(out)
        manifest = new_manifest(config.to_dict(), config.shard_names(), config.rows, list(shard_schema(config, 0).names))
        write_manifest(out, manifest)
        fresh = True
    done = _adopt(out, config, manifest)
    if not (fresh and not done):  # a fresh folder's manifest was written just now
        manifest["shards"] = list(done.values())
        manifest["status"] = "in_progress"
        write_manifest(out, manifest)
    todo = [j for j in range(config.shard_count) if j not in done]
    bar = Progress(config.rows, f"generate {config.split}", enabled=progress)
    bar.skip(sum(e["rows"] for e in done.values()))
    rec = _Recorder(out, manifest, bar)
    stats: list[dict[str, Any]] = []  # the accounting of every local process of the run

    groups = row_groups(config, todo)
    try:
        if engine == "ray":
            _run_ray(config, todo, out, workers, lambda e: rec.add(e, True))
        elif workers == 1 or len(groups) <= 1:
            first, mine = accounting.usage(), []
            for j in todo:
                mine.append(build_shard(config, j, str(out), on_row=bar.update))
                rec.add(mine[-1], False)
            stats.append(_process_stats("parent", first, accounting.usage(), mine))
        elif len(todo) >= workers:  # every worker builds and writes whole shards
            _run_shards(config, todo, out, workers, lambda e: rec.add(e, False), bar.update, stats)
        else:  # fewer shards than workers: they share the row groups, this process writes
            _run_groups(config, groups, out, min(workers, len(groups)), lambda e: rec.add(e, False), bar.update, stats)
    except BaseException:
        with contextlib.suppress(OSError):  # what finished before the error stays listed
            rec.flush()
        raise
    rows = sum(s["rows"] for s in manifest["shards"])
    if rows != config.rows or len(manifest["shards"]) != config.shard_count:
        raise RuntimeError(f"{out}: {rows} rows in {len(manifest['shards'])} shards, expected {config.rows} in {config.shard_count}")
    manifest["status"] = "complete"
    write_manifest(out, manifest)
    bar.close()
    return {
        "out": str(out),
        "split": config.split,
        "rows": rows,
        "shards": config.shard_count,
        "bytes": sum(s["bytes"] for s in manifest["shards"]),
        "written_now": sum(s["rows"] for s in manifest["shards"] if s["index"] in set(todo)),
        "resumed_shards": len(done),
        "samples_per_s": round(bar.rate(), 2),
        "engine": engine,
        "workers": workers,
        "accounting": _run_accounting(t0, accounting.usage(), stats),
    }


def _run_accounting(t0: dict[str, Any], t1: dict[str, Any], stats: list[dict[str, Any]]) -> dict[str, Any]:
    """Where a run's time went: ``wall_s`` of the whole call; ``setup_s`` (call start to the first
    process's first shard: manifest, resume checks) and ``finish_s`` (the last process's last shard
    to the return: collecting results, final manifest); per process (``processes``, see
    :func:`_process_stats`) its times made relative to the call's start, and ``idle_at_end_s``, how
    long it waited for the last one to finish. Empty lists where the engine is Ray."""
    procs = []
    for p in stats:
        q = dict(p)
        for k in ("start", "first", "last"):
            q[k] = None if q[k] is None else round(q[k] - t0["wall"], 4)
        procs.append(q)
    out: dict[str, Any] = {"wall_s": round(t1["wall"] - t0["wall"], 4), "processes": procs}
    if procs:
        end = max(p["last"] for p in procs)
        out["setup_s"] = min(p["first"] for p in procs)
        out["finish_s"] = round(out["wall_s"] - end, 4)
        for p in procs:
            p["idle_at_end_s"] = round(end - p["last"], 4)
    return out


def row_groups(config: GenerateConfig, shards: list[int]) -> list[tuple[int, int, int]]:
    """(shard, first row, end row) of every row group of ``shards``: the unit local workers share,
    so two workers both have work even when the dataset is a single shard."""
    G = config.row_group_rows
    out = []
    for j in shards:
        rows = config.shard_rows(j)
        out += [(j, r, min(r + G, rows.stop)) for r in range(rows.start, rows.stop, G)]
    return out


def _context(config: GenerateConfig) -> Any:
    """How local workers start: forked from multiprocessing's fork server on Linux, else spawned
    (macOS has a fork server too, but forking a process that has loaded its system frameworks is
    unsafe there, which is why spawn is its default). The server is a fresh interpreter started once per process
    (the first run with workers pays its start-up; its environment is :data:`_CHILD_ENV`, so it
    holds a single thread and forks safely) that imports :mod:`corruptkit.shards._preload` and the
    source's reader (for the synthetic source, open3d's compiled module too); every worker of
    every later run forks from it with all of that loaded, so a worker's first row comes
    milliseconds after its start instead of after a spawn's imports. A process that generates from
    another source later keeps the first server: its workers import that reader themselves."""
    if not sys.platform.startswith("linux") or "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    reader = {"kitti": "corruptkit.datasets.kitti", "nuscenes": "corruptkit.datasets.nuscenes",
              "transfuser": "corruptkit.datasets.transfuser", "synthetic": "corruptkit.shards._preload_synthetic"}
    ctx.set_forkserver_preload(["__main__", "corruptkit.shards._preload", reader.get(config.source.split(":")[0], "corruptkit.datasets.generic")])
    return ctx


def _pool(ctx: Any, workers: int, counter: Any = None) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                               initargs=(os.getpid(), counter))


def start_fork_server(config: GenerateConfig) -> None:
    """Start the fork server the local workers of ``config`` fork from (:func:`_context`) now, so
    its start-up runs beside this process's own instead of delaying the first worker; a no-op where
    workers are spawned or the server runs already. The ``corruptkit generate`` command calls it
    first thing when it has ``--workers`` above 1."""
    if _context(config).get_start_method() != "forkserver":
        return
    from multiprocessing import forkserver

    with _child_environment():
        forkserver.ensure_running()  # starts the server process and returns; it imports in the background


@contextlib.contextmanager
def _child_environment() -> Iterator[None]:
    """:data:`_CHILD_ENV` in the environment that processes started meanwhile inherit (variables the
    caller set are kept); restored after."""
    added = {k: v for k, v in _CHILD_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """While workers start and run: :func:`_child_environment`, and one OpenCV thread in this
    process, which computes beside them (each process is one core's work; OpenCV's pool would put
    two threads on a core). Restored after."""
    import cv2

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with _child_environment():
            yield
    finally:
        cv2.setNumThreads(threads)


def _run_shards(config: GenerateConfig, todo: list[int], out: Path, workers: int,
                record: Callable[[dict[str, Any]], None], on_row: Callable[[int], None], stats: list[dict[str, Any]]) -> None:
    """Whole shards built and written by ``workers`` processes: this one (which has its imports and
    source open already, so it starts at once, while a background thread starts the others) and
    ``workers - 1`` worker processes, each claiming the next unbuilt shard from a shared counter
    until none is left. Their accounting goes to ``stats``."""
    ctx = _context(config)
    counter = ctx.Value("q", 0)
    ex = _pool(ctx, workers - 1, counter)
    cfg = config.to_dict()
    # starting a worker can wait for the fork server's own start-up: this process builds meanwhile
    starting = _in_background(lambda: [ex.submit(_shard_loop, cfg, todo, str(out)) for _ in range(workers - 1)])
    try:
        with _worker_environment():
            first, mine = accounting.usage(), []
            while (k := _take(counter, len(todo))) is not None:
                mine.append(build_shard(config, todo[k], str(out), on_row=on_row))
                record(mine[-1])
                failed = [f for f in (starting.result() if starting.done() else []) if f.done() and f.exception() is not None]
                if failed:
                    raise failed[0].exception()  # type: ignore[misc]
            stats.append(_process_stats("parent", first, accounting.usage(), mine))
            futures = starting.result()  # within the environment the workers are started in
        for f in futures:
            entries, worker_stats = f.result()
            stats.append(worker_stats)
            for entry in entries:
                record(entry)
                on_row(entry["rows"])
    except BaseException:
        with counter.get_lock():  # the workers stop after the shard they are on
            counter.value = len(todo)
        raise
    finally:
        with contextlib.suppress(BaseException):
            starting.result()  # no submit left in flight when the pool shuts down
        ex.shutdown(wait=True, cancel_futures=True)


def _in_background(fn: Callable[[], Any]) -> Future[Any]:
    """``fn()`` run in a daemon thread; its result (or exception) in the returned future."""
    fut: Future[Any] = Future()

    def run() -> None:
        try:
            fut.set_result(fn())
        except BaseException as exc:  # noqa: BLE001 - handed to whoever waits on the future
            fut.set_exception(exc)

    threading.Thread(target=run, name="corruptkit-start-workers", daemon=True).start()
    return fut


def _run_groups(config: GenerateConfig, groups: list[tuple[int, int, int]], out: Path, workers: int,
                record: Callable[[dict[str, Any]], None], on_row: Callable[[int], None], stats: list[dict[str, Any]]) -> None:
    """Row groups computed by ``workers`` worker processes; this process writes each shard's groups
    in order (a window of 2 groups per worker in flight), so memory stays at a few row groups.
    ``stats`` gets this process's accounting (it writes; the workers compute)."""
    cfg = config.to_dict()
    ex = _pool(_context(config), workers)
    pending: deque[Future[Any]] = deque()
    queue = iter(groups)

    def top_up() -> None:
        while len(pending) < 2 * workers and (g := next(queue, None)) is not None:
            pending.append(ex.submit(build_rows, cfg, g[1], g[2]))

    def tables(count: int) -> Iterator[Any]:
        for _ in range(count):
            table = pending.popleft().result()
            top_up()
            on_row(table.num_rows)
            yield table

    try:
        with _worker_environment():
            top_up()
        first, mine = accounting.usage(), []
        names = config.shard_names()
        for j in dict.fromkeys(g[0] for g in groups):
            path = out / names[j]
            count = sum(1 for g in groups if g[0] == j)
            try:
                written = write_tables(path, shard_schema(config, j), tables(count), config.row_group_rows)
            except OSError as exc:
                raise OSError(exc.errno, f"cannot write shard {path}: {exc.strerror or exc}") from None
            mine.append(_entry(j, names[j], written))
            record(mine[-1])
        stats.append(_process_stats("parent (writer)", first, accounting.usage(), mine))
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def _run_ray(config: GenerateConfig, todo: list[int], out: Path, workers: int, record: Any) -> None:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--engine ray needs ray: pip install 'corruptkit[ray]'") from None
    started = False
    if not ray.is_initialized():
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        task = ray.remote(num_cpus=1)(build_shard)
        pending = [task.remote(config.to_dict(), j, str(out)) for j in todo]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            try:
                record(ray.get(ready[0]))
            except ray.exceptions.RayTaskError as exc:
                for p in pending:
                    ray.cancel(p)
                cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                raise cause from None
    finally:
        if started:
            ray.shutdown()
