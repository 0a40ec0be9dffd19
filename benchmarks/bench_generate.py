"""End-to-end dataset generation throughput: synthetic source -> corruptions -> zstd Parquet shards.

One sample is one row: a 160 x 704 camera frame or a 2 x 256 x 256 LiDAR BEV (each frame gives one
of each). Reports, for 1 and 2 workers, the median wall-clock samples/s of ``generate`` (process
start-up included), the speed-up, the bytes per sample on disk, and where a single core spends its
time (rendering the scene, corrupting, encoding + writing), so the end-to-end figure can be read.

    .venv/bin/python benchmarks/bench_generate.py [--frames 400] [--repeat 1] [--phase 3] [--json PATH]

Spawned workers each pay ~2 s of imports before their first row, so the 2-worker speed-up is only
meaningful for a run long enough to amortise it: the default of 400 frames (800 samples) takes
about 75 s in all on two cores.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path


def _cpu() -> float:
    # this process plus every finished (joined) worker process
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _run(frames: int, workers: int, phase: int, rows_per_shard: int, per_frame: int = 1) -> tuple[float, int, int, float]:
    from corruptkit.shards import GenerateConfig, generate

    cfg = GenerateConfig(source="synthetic", split="train", n=frames, seed=123, phase=phase, rows_per_shard=rows_per_shard,
                         corruptions_per_frame=per_frame)
    with tempfile.TemporaryDirectory() as d:
        c, t = _cpu(), time.perf_counter()
        s = generate(cfg, Path(d) / "out", workers=workers, progress=False)
        dt, dc = time.perf_counter() - t, _cpu() - c
    return dt, s["rows"], s["bytes"], dc


def _stages(frames: int, phase: int) -> dict[str, float]:
    """Per-sample milliseconds of each stage on one core, on the same frames."""
    from corruptkit.shards.generate import shard_schema
    from corruptkit.shards.plan import GenerateConfig, RowMaker, open_frames
    from corruptkit.shards.writer import write_shard

    cfg = GenerateConfig(source="synthetic", split="train", n=frames, seed=123, phase=phase, rows_per_shard=2 * frames)
    src = open_frames(cfg)
    t = time.perf_counter()
    cache = [src[i] for i in range(frames)]
    for f in cache:
        f.bev()
    render = time.perf_counter() - t
    maker = RowMaker(cfg, source=cache)
    t = time.perf_counter()
    rows = [maker.row(r) for r in range(cfg.rows)]
    corrupt = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        write_shard(Path(d) / "s.parquet", shard_schema(cfg, 0), rows, cfg.row_group_rows)
        write = time.perf_counter() - t
    n = cfg.rows
    return {"render_ms": 1e3 * render / n, "corrupt_ms": 1e3 * corrupt / n, "encode_write_ms": 1e3 * write / n,
            "samples_per_s_without_render": n / (corrupt + write)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400, help="frames per run (2 samples each)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--phase", type=int, default=3, help="curriculum phase (3: uniform mode mix)")
    ap.add_argument("--per-frame", type=int, default=8,
                    help="also time --corruptions-per-frame K on one worker (0: skip)")
    ap.add_argument("--json", dest="json_path", default=None, help="also write the results to this JSON file")
    args = ap.parse_args()

    import cv2

    cv2.setNumThreads(1)  # one worker = one core, as in the spawned workers
    rows_per_shard = max(2, args.frames // 2)  # >= 4 shards, so 2 workers have work to share
    _run(2, 1, args.phase, rows_per_shard)  # warm-up: imports, scene caches
    result: dict[str, object] = {"frames": args.frames, "samples": 2 * args.frames, "repeat": args.repeat,
                                 "cpus": os.cpu_count(), "loadavg_1min": os.getloadavg()[0]}
    for w in (1, 2):
        runs = [_run(args.frames, w, args.phase, rows_per_shard) for _ in range(args.repeat)]
        rates = [rows / dt for dt, rows, _, _ in runs]
        result[f"samples_per_s_{w}w"] = statistics.median(rates)
        # CPU seconds per sample over all processes: equal for 1 and 2 workers means no parallel overhead
        result[f"cpu_ms_per_sample_{w}w"] = statistics.median(1e3 * dc / rows for _, rows, _, dc in runs)
        result["bytes_per_sample"] = runs[0][2] / runs[0][1]
    result["speedup_2w"] = result["samples_per_s_2w"] / result["samples_per_s_1w"]  # type: ignore[operator]
    result["stages_1core"] = _stages(min(args.frames, 16), args.phase)
    if args.per_frame:
        dt, rows, size, dc = _run(args.frames, 1, args.phase, rows_per_shard, args.per_frame)
        result["corruptions_per_frame"] = args.per_frame
        result[f"samples_per_s_1w_{args.per_frame}_per_frame"] = rows / dt
    if args.json_path:
        with open(args.json_path, "w") as fh:
            json.dump(result, fh, indent=2)
    st = result["stages_1core"]
    print(f"samples/s, 1 worker : {result['samples_per_s_1w']:.1f}")
    print(f"samples/s, 2 workers: {result['samples_per_s_2w']:.1f}  (x{result['speedup_2w']:.2f})")
    print(f"CPU ms per sample   : {result['cpu_ms_per_sample_1w']:.1f} (1 worker), {result['cpu_ms_per_sample_2w']:.1f} (2 workers)"
          f"  [{result['cpus']} CPUs, load average {result['loadavg_1min']:.1f} at start]")
    print(f"bytes per sample    : {result['bytes_per_sample'] / 1e3:.1f} kB")
    if args.per_frame:
        print(f"samples/s, 1 worker, --corruptions-per-frame {args.per_frame}: {result[f'samples_per_s_1w_{args.per_frame}_per_frame']:.1f}")
    print(f"one core, per sample: render {st['render_ms']:.1f} ms, corrupt {st['corrupt_ms']:.1f} ms, "  # type: ignore[index]
          f"encode+write {st['encode_write_ms']:.1f} ms; without rendering {st['samples_per_s_without_render']:.1f} samples/s")  # type: ignore[index]


if __name__ == "__main__":
    main()
