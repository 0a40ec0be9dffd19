"""Local worker processes of ``generate``: they share row groups (so a one-shard run uses them too),
write the bytes one process writes, and die with their parent (kill -9 leaves no orphan)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from corruptkit.shards import GenerateConfig, generate
from corruptkit.shards.generate import row_groups


def _shas(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.glob("*.parquet"))}


def test_row_groups_cover_every_row_of_every_shard_once():
    cfg = GenerateConfig(source="synthetic", split="train", n=50, seed=1, phase=3, rows_per_shard=40, row_group_rows=16)
    groups = row_groups(cfg, [0, 2])
    assert groups == [(0, 0, 16), (0, 16, 32), (0, 32, 40), (2, 80, 96), (2, 96, 100)]


def test_many_shards_with_two_workers_write_the_bytes_of_one_worker(tmp_path):
    import cv2

    cfg = GenerateConfig(source="synthetic", split="train", n=9, seed=2, phase=3, rows_per_shard=4)
    assert cfg.shard_count == 5  # this process and one spawned worker claim them in turn
    keys = sys.modules["corruptkit.shards.generate"]._CHILD_ENV
    env, threads = {k: os.environ.get(k) for k in keys}, cv2.getNumThreads()
    one = generate(cfg, tmp_path / "one", workers=1, progress=False)
    two = generate(cfg, tmp_path / "two", workers=2, progress=False)
    assert one["rows"] == two["rows"] == 18 and two["shards"] == 5
    assert _shas(tmp_path / "one") == _shas(tmp_path / "two")
    assert {k: os.environ.get(k) for k in keys} == env and cv2.getNumThreads() == threads  # the workers' settings stay theirs
    # the accounting: every process, what it built, where its time went
    for summary, roles in ((one, ["parent"]), (two, ["parent", "worker"])):
        acc = summary["accounting"]
        procs = acc["processes"]
        assert [p["role"] for p in procs] == roles
        assert sum(p["rows"] for p in procs) == 18 and sum(p["shards"] for p in procs) == 5
        assert len({p["pid"] for p in procs}) == len(procs)
        for p in procs:
            assert 0 <= p["first"] <= p["last"] <= acc["wall_s"] and p["idle_at_end_s"] >= 0
            assert p["startup_cpu_s"] >= 0 and (p["work"]["cpu_s"] > 0 if p["rows"] else p["work"]["cpu_s"] >= 0)
        assert min(p["idle_at_end_s"] for p in procs) == 0 and acc["setup_s"] >= 0 and acc["finish_s"] >= 0
    worker = two["accounting"]["processes"][1]
    # /proc gives the start in clock ticks (10 ms): allow for its rounding
    assert worker["pid"] != os.getpid() and worker["start"] is not None and worker["start"] <= worker["first"] + 0.05


def test_spawned_workers_where_there_is_no_fork_server_write_the_same_bytes(tmp_path, monkeypatch):
    import multiprocessing as mp

    gen = sys.modules["corruptkit.shards.generate"]
    cfg = GenerateConfig(source="synthetic", split="train", n=3, seed=4, phase=3, rows_per_shard=2, modalities=("lidar",))
    one = generate(cfg, tmp_path / "one", workers=1, progress=False)
    linux = sys.platform.startswith("linux") and "forkserver" in mp.get_all_start_methods()
    assert gen._context(cfg).get_start_method() == ("forkserver" if linux else "spawn")
    monkeypatch.setattr(mp, "get_all_start_methods", lambda: ["spawn"])  # as on Windows
    assert gen._context(cfg).get_start_method() == "spawn"
    two = generate(cfg, tmp_path / "two", workers=2, progress=False)
    assert one["rows"] == two["rows"] == 3 and _shas(tmp_path / "one") == _shas(tmp_path / "two")


def test_a_spawned_worker_outlives_the_thread_that_started_it():
    # Linux sends PR_SET_PDEATHSIG when the *thread* that started a child ends; the generator starts
    # its workers from a short-lived thread, so a spawned worker must not ask for that signal
    import multiprocessing as mp
    import threading
    from concurrent.futures import ProcessPoolExecutor

    gen = sys.modules["corruptkit.shards.generate"]
    ex = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=gen._worker_init, initargs=(os.getpid(), None))
    try:
        first: list[int] = []
        starter = threading.Thread(target=lambda: first.append(ex.submit(os.getpid).result(timeout=60)))
        starter.start()
        starter.join()  # the worker is initialised and the thread that started it has ended
        time.sleep(0.3)
        assert first and ex.submit(os.getpid).result(timeout=60) == first[0]
    finally:
        ex.shutdown(wait=True, cancel_futures=True)


def test_the_manifest_is_rewritten_at_most_once_a_second_and_lists_what_finished_before_an_error(tmp_path, monkeypatch):
    gen = sys.modules["corruptkit.shards.generate"]
    cfg = GenerateConfig(source="synthetic", split="train", n=6, seed=2, phase=3, rows_per_shard=2, modalities=("lidar",))
    writes = []
    real_write, real_build = gen.write_manifest, gen.build_shard
    monkeypatch.setattr(gen, "write_manifest", lambda out, m: (writes.append(len(m["shards"])), real_write(out, m)))

    def third_fails(config, j, out, on_row=None):
        if j == 2:
            raise OSError(28, "No space left on device")
        return real_build(config, j, out, on_row)

    monkeypatch.setattr(gen, "MANIFEST_INTERVAL_S", 1e9)
    monkeypatch.setattr(gen, "build_shard", third_fails)
    with pytest.raises(OSError, match="No space"):
        generate(cfg, tmp_path / "o", workers=1, progress=False)
    assert writes == [0, 2]  # created, then the two finished shards once, at the error
    listed = json.loads((tmp_path / "o" / "_manifest.json").read_text())["shards"]
    assert [s["index"] for s in listed] == [0, 1]
    monkeypatch.setattr(gen, "build_shard", real_build)
    writes.clear()
    summary = generate(cfg, tmp_path / "o", workers=1, progress=False)
    assert summary["resumed_shards"] == 2 and summary["rows"] == 6 and writes == [2, 3]  # resumed, then final


def test_one_shard_run_with_two_workers_writes_the_bytes_of_one_worker(tmp_path):
    # 2 x 20 rows in one shard of 3 row groups: the workers share the groups of the single shard
    cfg = GenerateConfig(source="synthetic", split="train", n=20, seed=3, phase=4, row_group_rows=16,
                         modalities=("camera", "lidar"))
    assert cfg.shard_count == 1 and len(row_groups(cfg, [0])) == 3
    one = generate(cfg, tmp_path / "one", workers=1, progress=False)
    two = generate(cfg, tmp_path / "two", workers=2, progress=False)
    assert one["rows"] == two["rows"] == 40
    assert _shas(tmp_path / "one") == _shas(tmp_path / "two")


def _children(pid: int) -> list[int]:
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # a zombie has exited (nothing reaps orphans in some containers)


def _descendants(pid: int) -> list[int]:
    kids = _children(pid)
    return kids + [d for k in kids for d in _descendants(k)]


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return b""


def _workers(pid: int) -> list[int]:
    """The worker processes of generate ``pid``: spawned children, or children of its fork server."""
    out = []
    for k in _children(pid):
        if b"spawn_main" in _cmdline(k):
            out.append(k)
        elif b"multiprocessing.forkserver" in _cmdline(k):
            out += _children(k)
    return out


_SPAWNING_PARENT = """
import multiprocessing as mp, os, sys, time
from concurrent.futures import ProcessPoolExecutor
import corruptkit.shards.generate
gen = sys.modules["corruptkit.shards.generate"]
if __name__ == "__main__":
    ex = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=gen._worker_init, initargs=(os.getpid(), None))
    print(ex.submit(os.getpid).result(timeout=60), flush=True)
    ex.submit(time.sleep, 120)
    time.sleep(120)
"""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to see the worker; POSIX re-parenting")
def test_kill_9_of_the_parent_ends_a_spawned_worker_within_seconds(tmp_path):
    # a spawned worker (no fork server) watches its parent's pid: killed parent, worker gone
    script = tmp_path / "parent.py"
    script.write_text(_SPAWNING_PARENT)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    worker = 0
    try:
        assert proc.stdout is not None
        worker = int(proc.stdout.readline())
        assert worker != proc.pid and _alive(worker)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 10
        while time.time() < deadline and _alive(worker):
            time.sleep(0.05)
        assert not _alive(worker), "the spawned worker outlived its killed parent"
    finally:
        if proc.poll() is None:
            proc.kill()
        if worker and _alive(worker):
            os.kill(worker, signal.SIGKILL)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc to find the worker processes")
def test_kill_9_of_the_parent_ends_its_workers_within_seconds(tmp_path):
    # --workers 3 on 4 shards: this process and two worker processes share the shards
    cmd = [sys.executable, "-c", "from corruptkit.cli.main import main; main()", "generate", "--source", "synthetic",
           "--split", "train", "--n", "400", "--phase", "3", "--seed", "5", "--workers", "3", "--no-progress",
           "--out", str(tmp_path / "out")]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    family: list[int] = []
    try:
        deadline = time.time() + 120
        workers: list[int] = []
        while time.time() < deadline and proc.poll() is None:
            workers = _workers(proc.pid)
            if len(workers) == 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None and len(workers) == 2, "the two worker processes never started"
        family = _descendants(proc.pid)  # the workers, and the fork server and resource tracker with them
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.time() + 10
        while time.time() < deadline and any(_alive(w) for w in family):
            time.sleep(0.05)
        assert not [w for w in workers if _alive(w)], "workers outlived their killed parent"
        assert not [w for w in family if _alive(w)], "helper processes outlived their killed parent"
    finally:
        for w in family + (_descendants(proc.pid) if proc.poll() is None else []):
            if _alive(w):
                os.kill(w, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()


def test_a_failing_shard_stops_the_run_with_its_error(tmp_path, monkeypatch):
    gen = sys.modules["corruptkit.shards.generate"]
    cfg = GenerateConfig(source="synthetic", split="train", n=9, seed=2, phase=3, rows_per_shard=4)

    def failing(config, j, out, on_row=None):  # the first shard, which this process claims before the worker starts
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(gen, "build_shard", failing)
    with pytest.raises(OSError, match="No space"):
        generate(cfg, tmp_path / "o", workers=2, progress=False)
    assert not list((tmp_path / "o").glob(".*.tmp"))


def test_the_fork_server_preload_loads_what_a_worker_needs():
    # the fork server skips a preload module that fails to import: a broken one would make every worker slow
    import importlib

    importlib.import_module("corruptkit.shards._preload")
    from corruptkit import registry

    assert "pyarrow.parquet" in sys.modules and "corruptkit.shards.generate" in sys.modules and registry._LOADED


def test_the_fork_server_holds_one_thread_when_it_forks(tmp_path):
    # in the environment workers start with, the preloaded server has no BLAS or jemalloc thread
    gen = sys.modules["corruptkit.shards.generate"]
    script = ("import os, corruptkit.shards._preload, corruptkit.shards._preload_synthetic; "
              "print(len(os.listdir('/proc/self/task')))")
    env = dict(os.environ) | gen._CHILD_ENV
    if not Path("/proc/self/task").exists():
        pytest.skip("needs /proc to count threads")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "1"
