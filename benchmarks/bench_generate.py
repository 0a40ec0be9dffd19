"""End-to-end dataset generation: a KITTI-layout source and the synthetic source, 1 and 2 workers.

One sample is one row: a camera frame brought to 160 x 704 (``--size 160x704``) or a 2 x 256 x 256
LiDAR BEV (each frame gives one of each), corrupted once, written to zstd Parquet. Reported per
source: wall-clock samples/s of ``generate`` with 1 and 2 workers (process start-up included; the
runs alternate 1, 2, 1, 2, ... and the medians are kept), the speed-up, CPU seconds per sample over
all processes, bytes per sample, where one core spends a sample's time, and how long a fresh worker
process takes to reach its first sample (with the heaviest imports from ``python -X importtime``).

    .venv/bin/python benchmarks/bench_generate.py [--kitti-frames 200] [--synthetic-frames 160]
        [--repeat 1] [--phase 3] [--json PATH]

The KITTI-layout source is built at run time in a temporary folder from the one real KITTI frame in
../shared/data/real (copied under ``--kitti-frames`` names: velodyne/, image_2/, calib/, label_2/)
and deleted afterwards. Shards are sized so both workers have work: rows / 8 per shard, 8 shards
(the one to finish last leaves the other process idle for at most half a shard).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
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


def kitti_layout(folder: Path, frames: int) -> str:
    """A KITTI object-layout folder of ``frames`` copies of the real frame; returns its source spec."""
    names = {"velodyne": ("velodyne.bin", ".bin"), "image_2": ("image_2.png", ".png"), "calib": ("calib.txt", ".txt"),
             "label_2": ("label_2.txt", ".txt")}
    for sub, (src, ext) in names.items():
        (folder / sub).mkdir(parents=True, exist_ok=True)
        for i in range(frames):
            shutil.copyfile(REAL / src, folder / sub / f"{i:06d}{ext}")
    return f"kitti:{folder}"


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _config(source: str, n: int, phase: int, per_frame: int = 1) -> Any:
    from corruptkit.shards import GenerateConfig

    return GenerateConfig(source=source, split="train", n=n, seed=123, phase=phase, rows_per_shard=max(1, 2 * n // 8),
                          corruptions_per_frame=per_frame, size=SIZE)


def _run(cfg: Any, workers: int) -> tuple[float, int, int, float]:
    from corruptkit.shards import generate

    with tempfile.TemporaryDirectory() as d:
        c, t = _cpu(), time.perf_counter()
        s = generate(cfg, Path(d) / "out", workers=workers, progress=False)
        dt, dc = time.perf_counter() - t, _cpu() - c
    return dt, s["rows"], s["bytes"], dc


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
print(time.perf_counter() - t0, sorted(m for m in ("pandas", "scipy.special", "open3d") if m in sys.modules))
"""


def first_sample(cfg: Any) -> dict[str, Any]:
    """Seconds from a fresh interpreter's start to its first finished row (as a spawned worker), and
    the heaviest imports on the way (``-X importtime``)."""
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


def bench_source(name: str, source: str, frames: int, repeat: int, phase: int, per_frame: int = 0) -> dict[str, Any]:
    cfg = _config(source, frames, phase)
    _run(_config(source, 2, phase), 1)  # warm-up: imports, scene caches, page cache
    runs: dict[int, list[tuple[float, int, int, float]]] = {1: [], 2: []}
    for _ in range(repeat):
        for w in (1, 2):
            runs[w].append(_run(cfg, w))
    out: dict[str, Any] = {"source": name, "frames": frames, "samples": cfg.rows, "size": list(SIZE),
                           "rows_per_shard": cfg.rows_per_shard, "shards": cfg.shard_count}
    for w, rs in runs.items():
        out[f"samples_per_s_{w}w"] = statistics.median(rows / dt for dt, rows, _, _ in rs)
        out[f"cpu_ms_per_sample_{w}w"] = statistics.median(1e3 * dc / rows for _, rows, _, dc in rs)
    out["speedup_2w"] = out["samples_per_s_2w"] / out["samples_per_s_1w"]
    out["bytes_per_sample"] = runs[1][0][2] / runs[1][0][1]
    if per_frame > 1:  # consecutive samples sharing one clean frame amortise its read or render
        dt, rows, _, dc = _run(_config(source, frames, phase, per_frame), 1)
        out["corruptions_per_frame"] = per_frame
        out["samples_per_s_1w_per_frame"] = rows / dt
        out["cpu_ms_per_sample_1w_per_frame"] = 1e3 * dc / rows
    out["stages_1core"] = _stages(source, min(frames, 24), phase)
    out["first_sample"] = first_sample(cfg)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti-frames", type=int, default=200, help="frames of the KITTI-layout source (2 samples each)")
    ap.add_argument("--synthetic-frames", type=int, default=160, help="synthetic frames (2 samples each; 0: skip)")
    ap.add_argument("--repeat", type=int, default=1, help="alternating 1- and 2-worker runs per source")
    ap.add_argument("--phase", type=int, default=3, help="curriculum phase (3: uniform mode mix)")
    ap.add_argument("--per-frame", type=int, default=8,
                    help="also time the synthetic source with --corruptions-per-frame K on one worker (0: skip)")
    ap.add_argument("--json", dest="json_path", default=None, help="also write the results to this JSON file")
    args = ap.parse_args()

    import cv2

    cv2.setNumThreads(1)  # one worker = one core, as in the spawned workers
    result: dict[str, Any] = {"cpus": os.cpu_count(), "loadavg_1min_at_start": os.getloadavg()[0], "sources": []}
    with tempfile.TemporaryDirectory() as d:
        if args.kitti_frames and REAL.exists():
            spec = kitti_layout(Path(d) / "kitti", args.kitti_frames)
            result["sources"].append(bench_source(f"KITTI layout, {args.kitti_frames} frames", spec, args.kitti_frames,
                                                  args.repeat, args.phase))
    if args.synthetic_frames:
        result["sources"].append(bench_source("synthetic", "synthetic", args.synthetic_frames, args.repeat, args.phase,
                                              args.per_frame))
    result["loadavg_1min_at_end"] = os.getloadavg()[0]
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps(result, indent=2))
    print(f"Generation at --size {SIZE[0]}x{SIZE[1]}, one corruption per sample "
          f"[{result['cpus']} CPUs, load average {result['loadavg_1min_at_start']:.1f} at start, {result['loadavg_1min_at_end']:.1f} at end]\n")
    print("| source | samples | 1 worker, samples/s | 2 workers, samples/s | speed-up | CPU ms/sample (1w / 2w) | kB/sample | "
          "one core: read or render / corrupt / write, ms | worker start to first sample, s |")
    print("|---|---:|---:|---:|---:|---:|---:|---|---:|")
    for s in result["sources"]:
        st, fs = s["stages_1core"], s["first_sample"]
        first = f"{fs['process_start_to_first_row_s']:.2f}" if "process_start_to_first_row_s" in fs else fs.get("error", "-")
        print(f"| {s['source']} | {s['samples']} | {s['samples_per_s_1w']:.1f} | {s['samples_per_s_2w']:.1f} | x{s['speedup_2w']:.2f} | "
              f"{s['cpu_ms_per_sample_1w']:.1f} / {s['cpu_ms_per_sample_2w']:.1f} | {s['bytes_per_sample'] / 1e3:.0f} | "
              f"{st['read_or_render_ms']:.1f} / {st['corrupt_ms']:.1f} / {st['encode_write_ms']:.1f} | {first} |")
    for s in result["sources"]:
        if "corruptions_per_frame" in s:
            print(f"\n{s['source']}, --corruptions-per-frame {s['corruptions_per_frame']}, 1 worker: "
                  f"{s['samples_per_s_1w_per_frame']:.1f} samples/s ({1e3 / s['cpu_ms_per_sample_1w_per_frame']:.0f} per CPU-second)")
        fs = s["first_sample"]
        if "top_imports_s" in fs:
            tops = ", ".join(f"{m} {t:.2f} s" for t, m in fs["top_imports_s"])
            print(f"\n{s['source']}: heaviest imports of a fresh worker: {tops}; loaded of pandas / scipy.special / open3d: "
                  f"{fs['heavy_modules_loaded'] or 'none'}")


if __name__ == "__main__":
    main()
