"""End-to-end dataset generation: a KITTI-layout source and the synthetic source, 1 and 2 workers,
with the accounting of where the time goes.

One sample is one row: a camera frame brought to 160 x 704 (``--size 160x704``) or a 2 x 256 x 256
LiDAR BEV (each frame gives one of each), corrupted once, written to zstd Parquet, in shards sized
so both workers have work: KITTI 40 shards of 10 rows (20 per worker of the 2-worker run: the two
processes' rows cost differently, 12-15 CPU ms, and claiming shards from a shared counter evens that
out only in steps of one shard; with 16 shards of 25 rows the faster one sat idle 0.3 s of a 3 s
run), synthetic one street (8
frames, 16 rows) per shard, 20 shards (a shard that split a street between two workers would have
them both build it). Reported per source:

- wall-clock samples/s of ``generate()`` called in this process with 1 and 2 workers (the runs
  alternate 1, 2, 1, 2, ... and the medians are kept; a warm-up run of each came first, so imports
  are done and the fork server the workers fork from is running, as in any process that generates
  more than once), and the speed-up;
- the same for the ``corruptkit generate`` command in a fresh process (interpreter start, imports
  and the fork server's start included), the speed-up a user sees on one short run;
- beside each wall figure, in brackets, the same from CPU time (:func:`cpu_bound_wall`: the wall time
  with a core to each process, which other load moves much less), and the speed-up from it;
- the accounting of the median runs, from each process's own ``getrusage`` (the ``accounting`` of
  the summary): CPU ms per sample over all processes (1w / 2w: what running two costs extra), and
  per process its rows, CPU ms per row, start-up CPU, when its first shard started, how long it
  sat idle at the end waiting for the last shard, page faults per row; the serial time (before the
  first shard: manifest, resume checks; after the last: results, final manifest);
- bytes per sample, where one core spends a sample's time, and how long a fresh interpreter takes
  to reach its first sample (with the heaviest imports from ``python -X importtime``).

    .venv/bin/python benchmarks/bench_generate.py [--kitti-frames 200] [--synthetic-frames 160]
        [--repeat 1] [--phase 3] [--no-cli] [--json PATH]

Each source is measured in a process of its own (the script runs itself once per source), so the fork
server its in-process runs reuse has that source's reader loaded.

The KITTI-layout source is built at run time in a temporary folder from the one real KITTI frame in
../shared/data/real (copied under ``--kitti-frames`` names: velodyne/, image_2/, calib/, label_2/)
and deleted afterwards.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "kitti" / "000000"
SIZE = (160, 704)
#: Shards per dataset (KITTI): 20 per worker of the 2-worker run.
SHARDS = 40
#: Rows per synthetic shard: one street (8 frames of camera + LiDAR), so no street is split between workers.
SYNTHETIC_ROWS_PER_SHARD = 16


def kitti_layout(folder: Path, frames: int) -> str:
    """A KITTI object-layout folder of ``frames`` copies of the real frame; returns its source spec."""
    names = {"velodyne": ("velodyne.bin", ".bin"), "image_2": ("image_2.png", ".png"), "calib": ("calib.txt", ".txt"),
             "label_2": ("label_2.txt", ".txt")}
    for sub, (src, ext) in names.items():
        (folder / sub).mkdir(parents=True, exist_ok=True)
        for i in range(frames):
            shutil.copyfile(REAL / src, folder / sub / f"{i:06d}{ext}")
    return f"kitti:{folder}"


def _own_cpu() -> float:
    """This process's CPU seconds (user + system), as the generate summary's accounting reads them."""
    from corruptkit.shards.accounting import usage

    return usage()["cpu_s"]


def _config(source: str, n: int, phase: int, per_frame: int = 1, shards: int = SHARDS) -> Any:
    from corruptkit.shards import GenerateConfig

    rows = SYNTHETIC_ROWS_PER_SHARD if source == "synthetic" and shards == SHARDS else max(1, -(-2 * n // shards))
    return GenerateConfig(source=source, split="train", n=n, seed=123, phase=phase, rows_per_shard=rows,
                          corruptions_per_frame=per_frame, size=SIZE)


def _run(cfg: Any, workers: int) -> dict[str, Any]:
    """One in-process ``generate()``: wall, rows, bytes, CPU of every process, its accounting. The
    synthetic street cache is emptied first: this process starts each run as cold as a new worker."""
    from corruptkit.shards import generate

    if "corruptkit.datasets._layout" in sys.modules:
        sys.modules["corruptkit.datasets._layout"].layout.cache_clear()
    with tempfile.TemporaryDirectory() as d:
        c, t = _own_cpu(), time.perf_counter()
        s = generate(cfg, Path(d) / "out", workers=workers, progress=False)
        dt, dc = time.perf_counter() - t, _own_cpu() - c
    acc = s["accounting"]
    # this process: all its CPU during the call; a worker: from its start to its last shard
    cpu = dc + sum(p["startup_cpu_s"] + p["work"]["cpu_s"] for p in acc["processes"] if p["role"] == "worker")
    return {"wall_s": dt, "rows": s["rows"], "bytes": s["bytes"], "cpu_s": cpu, "accounting": acc}


def _run_cli(cfg: Any, workers: int) -> dict[str, Any]:
    """One ``corruptkit generate`` in a fresh process: wall from before the process starts to its
    exit, and the accounting of its summary (the parent's start-up CPU includes its imports)."""
    with tempfile.TemporaryDirectory() as d:
        args = ["generate", "--source", cfg.source, "--split", cfg.split, "--n", str(cfg.n), "--phase", str(cfg.phase),
                "--seed", str(cfg.seed), "--rows-per-shard", str(cfg.rows_per_shard), "--size", f"{SIZE[0]}x{SIZE[1]}",
                "--workers", str(workers), "--out", str(Path(d) / "out"), "--json", "--no-progress"]
        t = time.perf_counter()
        res = subprocess.run([sys.executable, "-c", "from corruptkit.cli.main import main; main()", *args],
                             capture_output=True, text=True, timeout=600, cwd=d)
        dt = time.perf_counter() - t
    if res.returncode:
        raise RuntimeError(f"corruptkit generate failed: {res.stderr.strip().splitlines()[-1]}")
    s = json.loads(res.stdout)
    acc = s["accounting"]
    cpu = sum(p["startup_cpu_s"] + p["work"]["cpu_s"] for p in acc["processes"])
    return {"wall_s": dt, "rows": s["rows"], "bytes": s["bytes"], "cpu_s": cpu, "accounting": acc, "cli": True}


def _stages(source: str, frames: int, phase: int) -> dict[str, float]:
    """Per-sample milliseconds of each stage on one core: reading or rendering (with the BEV), corrupting, writing."""
    from corruptkit.shards.generate import shard_schema
    from corruptkit.shards.plan import RowMaker, open_frames
    from corruptkit.shards.writer import write_shard

    cfg = _config(source, frames, phase)
    src = open_frames(cfg)
    t = time.perf_counter()
    cache = [src[i % len(src)] for i in range(frames)]
    for f in cache:
        f.bev()
    read = time.perf_counter() - t
    maker = RowMaker(cfg, source=cache)
    t = time.perf_counter()
    rows = [maker.row(r) for r in range(cfg.rows)]
    corrupt = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        write_shard(Path(d) / "s.parquet", shard_schema(cfg, 0), rows, cfg.row_group_rows)
        write = time.perf_counter() - t
    n = cfg.rows
    return {"read_or_render_ms": 1e3 * read / n, "corrupt_ms": 1e3 * corrupt / n, "encode_write_ms": 1e3 * write / n}


_FIRST = """
import time, sys, tempfile
t0 = time.perf_counter()
from corruptkit.shards.generate import build_rows
from corruptkit.shards.plan import GenerateConfig
cfg = GenerateConfig.from_dict({cfg!r})
build_rows(cfg.to_dict(), 0, 1)
print(time.perf_counter() - t0, sorted(m for m in ("pandas", "scipy.special", "open3d", "open3d.pybind", "open3d.visualization") if m in sys.modules))
"""


def first_sample(cfg: Any) -> dict[str, Any]:
    """Seconds from a fresh interpreter's start to its first finished row (what the ``corruptkit
    generate`` process, or a spawned worker, pays), and the heaviest imports on the way (``-X importtime``)."""
    t = time.perf_counter()
    res = subprocess.run([sys.executable, "-X", "importtime", "-c", _FIRST.format(cfg=cfg.to_dict())],
                         capture_output=True, text=True, timeout=300, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - t
    if res.returncode:
        return {"error": res.stderr.strip().splitlines()[-1]}
    after_imports_start, mods = res.stdout.split(" ", 1)
    imports = []
    for line in res.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[1].strip().isdigit() and not parts[2].startswith("  "):
            imports.append((int(parts[1]) / 1e6, parts[2].strip()))  # top-level imports, cumulative seconds
    imports.sort(reverse=True)
    return {"process_start_to_first_row_s": wall, "script_start_to_first_row_s": float(after_imports_start),
            "heavy_modules_loaded": json.loads(mods.replace("'", '"')), "top_imports_s": imports[:5]}


def accounting(run: dict[str, Any]) -> dict[str, Any]:
    """The accounting of one run, per sample and per process (see the module docstring)."""
    acc = run["accounting"]
    procs = []
    for p in acc["processes"]:
        rows, work = max(p["rows"], 1), p["work"]
        procs.append({"role": p["role"], "rows": p["rows"], "shards": p["shards"],
                      "cpu_ms_per_row": 1e3 * work["cpu_s"] / rows, "sys_share": work["sys_s"] / max(work["cpu_s"], 1e-9),
                      "startup_cpu_s": p["startup_cpu_s"], "started_at_s": p["start"], "first_shard_at_s": p["first"],
                      "idle_at_end_s": p["idle_at_end_s"], "page_faults_per_row": work["minflt"] / rows,
                      "threads": p["threads"]})
    return {"wall_s": run["wall_s"], "cpu_bound_wall_s": cpu_bound_wall(run), "cpu_ms_per_sample": 1e3 * run["cpu_s"] / run["rows"],
            "serial_s": acc.get("setup_s", 0.0) + acc.get("finish_s", 0.0), "setup_s": acc.get("setup_s"),
            "finish_s": acc.get("finish_s"), "processes": procs}


def cpu_bound_wall(run: dict[str, Any]) -> float:
    """The run's wall time as it would be with a core to each process: each process ends at its first
    shard's start plus its CPU time from there (CPU time does not grow while another program holds
    the core), the run at the last of them plus the time after; for the command, plus the parent's
    CPU before the run (interpreter, imports). An estimate that other load moves much less than the
    wall clock; the first shards' start times and the split of shards between the processes are the
    ones that happened (under load a worker starts late, so its estimate errs high)."""
    acc = run["accounting"]
    procs = acc["processes"]
    before = next(p["startup_cpu_s"] for p in procs if p["role"].startswith("parent")) if run.get("cli") else 0.0
    return before + max(p["first"] + p["work"]["cpu_s"] for p in procs) + acc.get("finish_s", 0.0)


def _median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    return sorted(runs, key=lambda r: r["wall_s"])[len(runs) // 2]


def bench_source(name: str, source: str, frames: int, repeat: int, phase: int, per_frame: int = 0,
                 cli: bool = True) -> dict[str, Any]:
    cfg = _config(source, frames, phase)
    _run(_config(source, 2, phase), 1)  # warm-up: imports, scene caches, page cache
    _run(_config(source, 2, phase, shards=2), 2)  # ... and the fork server the workers fork from
    runs: dict[int, list[dict[str, Any]]] = {1: [], 2: []}
    cli_runs: dict[int, list[dict[str, Any]]] = {1: [], 2: []}
    for _ in range(repeat):
        for w in (1, 2):
            runs[w].append(_run(cfg, w))
        for w in (1, 2) if cli else ():
            cli_runs[w].append(_run_cli(cfg, w))
    out: dict[str, Any] = {"source": name, "frames": frames, "samples": cfg.rows, "size": list(SIZE),
                           "rows_per_shard": cfg.rows_per_shard, "shards": cfg.shard_count}
    for w, rs in runs.items():
        out[f"samples_per_s_{w}w"] = statistics.median(r["rows"] / r["wall_s"] for r in rs)
        out[f"cpu_ms_per_sample_{w}w"] = statistics.median(1e3 * r["cpu_s"] / r["rows"] for r in rs)
        out[f"accounting_{w}w"] = accounting(_median_run(rs))
    out["speedup_2w"] = out["samples_per_s_2w"] / out["samples_per_s_1w"]
    out["speedup_2w_cpu_bound"] = statistics.median(cpu_bound_wall(r) for r in runs[1]) / statistics.median(
        cpu_bound_wall(r) for r in runs[2])
    if cli:
        c: dict[str, Any] = {}
        for w, rs in cli_runs.items():
            c[f"samples_per_s_{w}w"] = statistics.median(r["rows"] / r["wall_s"] for r in rs)
            c[f"accounting_{w}w"] = accounting(_median_run(rs))
        c["speedup_2w"] = c["samples_per_s_2w"] / c["samples_per_s_1w"]
        c["speedup_2w_cpu_bound"] = statistics.median(cpu_bound_wall(r) for r in cli_runs[1]) / statistics.median(
            cpu_bound_wall(r) for r in cli_runs[2])
        out["cli"] = c
    out["bytes_per_sample"] = runs[1][0]["bytes"] / runs[1][0]["rows"]
    if per_frame > 1:  # consecutive samples sharing one clean frame amortise its read or render
        r = _run(_config(source, frames, phase, per_frame), 1)
        out["corruptions_per_frame"] = per_frame
        out["samples_per_s_1w_per_frame"] = r["rows"] / r["wall_s"]
        out["cpu_ms_per_sample_1w_per_frame"] = 1e3 * r["cpu_s"] / r["rows"]
    out["stages_1core"] = _stages(source, min(frames, 24), phase)
    out["first_sample"] = first_sample(cfg)
    return out


def _print_accounting(s: dict[str, Any]) -> None:
    print(f"\n{s['source']}, {s['samples']} samples in {s['shards']} shards of {s['rows_per_shard']} rows: accounting of the median runs")
    print("| run | wall s (from CPU time) | CPU ms/sample, all processes | serial s (before first / after last shard) | process | "
          "rows (shards) | CPU ms/row | start-up CPU s | first shard at s | idle at end s | page faults/row | threads |")
    print("|---|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|")
    blocks = [("in-process", s)] + ([("CLI", s["cli"])] if "cli" in s else [])
    for label, block in blocks:
        for w in (1, 2):
            a = block[f"accounting_{w}w"]
            for k, p in enumerate(a["processes"]):
                head = (f"| {label}, {w}w | {a['wall_s']:.2f} ({a['cpu_bound_wall_s']:.2f}) | {a['cpu_ms_per_sample']:.1f} | "
                        f"{a['serial_s']:.3f} ({a['setup_s']:.3f} / {a['finish_s']:.3f}) ") if k == 0 else "| | | | "
                print(f"{head}| {p['role']} | {p['rows']} ({p['shards']}) | {p['cpu_ms_per_row']:.1f} | {p['startup_cpu_s']:.2f} | "
                      f"{p['first_shard_at_s']:.2f} | {p['idle_at_end_s']:.2f} | {p['page_faults_per_row']:.0f} | {p['threads']} |")


def run_sources(args: Any, kitti: bool) -> list[dict[str, Any]]:
    """The measurements of the sources ``args`` asks for, in this process."""
    import cv2

    from corruptkit.shards.generate import reuse_freed_memory

    cv2.setNumThreads(1)  # one worker = one core, as in the worker processes
    reuse_freed_memory()  # the allocator settings of the command and its workers
    out = []
    with tempfile.TemporaryDirectory() as d:
        if kitti:
            spec = kitti_layout(Path(d) / "kitti", args.kitti_frames)
            out.append(bench_source(f"KITTI layout, {args.kitti_frames} frames", spec, args.kitti_frames, args.repeat,
                                    args.phase, cli=args.cli))
    if args.synthetic_frames:
        out.append(bench_source("synthetic", "synthetic", args.synthetic_frames, args.repeat, args.phase, args.per_frame,
                                cli=args.cli))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti-frames", type=int, default=200, help="frames of the KITTI-layout source (2 samples each)")
    ap.add_argument("--synthetic-frames", type=int, default=160, help="synthetic frames (2 samples each; 0: skip)")
    ap.add_argument("--repeat", type=int, default=1, help="alternating 1- and 2-worker runs per source")
    ap.add_argument("--phase", type=int, default=3, help="curriculum phase (3: uniform mode mix)")
    ap.add_argument("--per-frame", type=int, default=8,
                    help="also time the synthetic source with --corruptions-per-frame K on one worker (0: skip)")
    ap.add_argument("--no-cli", dest="cli", action="store_false", help="skip the runs of the command in a fresh process")
    ap.add_argument("--json", dest="json_path", default=None, help="also write the results to this JSON file")
    ap.add_argument("--sources-json", default=None, help=argparse.SUPPRESS)  # internal: this process runs one source
    args = ap.parse_args()

    result: dict[str, Any] = {"cpus": os.cpu_count(), "loadavg_1min_at_start": os.getloadavg()[0], "sources": []}
    kitti = bool(args.kitti_frames and REAL.exists())
    if args.sources_json is None and kitti and args.synthetic_frames:
        # each source in a process of its own: its in-process runs get a fork server that preloaded its reader
        common = ["--repeat", str(args.repeat), "--phase", str(args.phase), "--per-frame", str(args.per_frame)]
        common += [] if args.cli else ["--no-cli"]
        with tempfile.TemporaryDirectory() as d:
            for k, job in enumerate((["--synthetic-frames", "0", "--kitti-frames", str(args.kitti_frames)],
                                     ["--kitti-frames", "0", "--synthetic-frames", str(args.synthetic_frames)])):
                path = Path(d) / f"{k}.json"
                subprocess.run([sys.executable, __file__, *job, *common, "--sources-json", str(path)], check=True,
                               stdout=subprocess.DEVNULL)
                result["sources"] += json.loads(path.read_text())
    else:
        result["sources"] = run_sources(args, kitti)
        if args.sources_json is not None:
            Path(args.sources_json).write_text(json.dumps(result["sources"]))
            return
    result["loadavg_1min_at_end"] = os.getloadavg()[0]
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps(result, indent=2))
    shards = ", ".join(f"{s['source']}: {s['shards']} of {s['rows_per_shard']} rows" for s in result["sources"])
    print(f"Generation at --size {SIZE[0]}x{SIZE[1]}, one corruption per sample, shards ({shards}) "
          f"[{result['cpus']} CPUs, load average {result['loadavg_1min_at_start']:.1f} at start, {result['loadavg_1min_at_end']:.1f} at end]\n")
    print("| source | samples | 1 worker, samples/s | 2 workers, samples/s | speed-up (from CPU time) | CLI speed-up, fresh process "
          "(from CPU time) | CPU ms/sample (1w / 2w) | kB/sample | one core: read or render / corrupt / write, ms | "
          "fresh process to first sample, s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    for s in result["sources"]:
        st, fs = s["stages_1core"], s["first_sample"]
        first = f"{fs['process_start_to_first_row_s']:.2f}" if "process_start_to_first_row_s" in fs else fs.get("error", "-")
        cli = f"x{s['cli']['speedup_2w']:.2f} (x{s['cli']['speedup_2w_cpu_bound']:.2f})" if "cli" in s else "-"
        print(f"| {s['source']} | {s['samples']} | {s['samples_per_s_1w']:.1f} | {s['samples_per_s_2w']:.1f} | "
              f"x{s['speedup_2w']:.2f} (x{s['speedup_2w_cpu_bound']:.2f}) | "
              f"{cli} | {s['cpu_ms_per_sample_1w']:.1f} / {s['cpu_ms_per_sample_2w']:.1f} | {s['bytes_per_sample'] / 1e3:.0f} | "
              f"{st['read_or_render_ms']:.1f} / {st['corrupt_ms']:.1f} / {st['encode_write_ms']:.1f} | {first} |")
    for s in result["sources"]:
        _print_accounting(s)
    for s in result["sources"]:
        if "corruptions_per_frame" in s:
            print(f"\n{s['source']}, --corruptions-per-frame {s['corruptions_per_frame']}, 1 worker: "
                  f"{s['samples_per_s_1w_per_frame']:.1f} samples/s ({1e3 / s['cpu_ms_per_sample_1w_per_frame']:.0f} per CPU-second)")
        fs = s["first_sample"]
        if "top_imports_s" in fs:
            tops = ", ".join(f"{m} {t:.2f} s" for t, m in fs["top_imports_s"])
            print(f"\n{s['source']}: heaviest imports of a fresh process: {tops}; loaded of pandas / scipy.special / open3d (package, compiled module, visualization): "
                  f"{fs['heavy_modules_loaded'] or 'none'}")


if __name__ == "__main__":
    main()
