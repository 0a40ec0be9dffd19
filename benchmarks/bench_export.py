"""Export throughput: ``corruptkit export`` of the real KITTI and nuScenes frames in ../shared/data/real,
every exportable mode at all five levels, on one worker.

One exported frame is one source frame under every mode and level: 8 camera modes x 5 levels of PNG
+ 16-bit mask at the input's size, and the LiDAR modes x 5 levels of velodyne .bin + grid mask.
Reports the median over ``--repeat`` fresh exports of wall-clock and CPU seconds per frame, frames/s
per core (frames / CPU seconds of the process), (mode, level) items per CPU second, bytes per frame,
and the share of the wall time spent in the corruptions themselves (``ck.corrupt`` on the same inputs,
no I/O). On a loaded machine read the CPU-time columns; wall time also waits on fsync.

    .venv/bin/python benchmarks/bench_export.py [--repeat 3] [--json benchmarks/results/bench_export.json]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import tempfile
import time
from pathlib import Path

REAL = (Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real").resolve()


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


def _export_once(source: str, modes: tuple[str, ...]) -> tuple[float, float, int, int, int]:
    from corruptkit.export import ExportConfig, export

    cfg = ExportConfig(source=source, modes=modes, seed=0)
    with tempfile.TemporaryDirectory() as d:
        c, t = _cpu(), time.perf_counter()
        s = export(cfg, Path(d) / "out", progress=False)
        dt, dc = time.perf_counter() - t, _cpu() - c
        size = sum(p.stat().st_size for p in (Path(d) / "out").rglob("*") if p.is_file())
        manifest = json.loads((Path(d) / "out" / "manifest.json").read_text())
    items = sum(f["frames"] for f in manifest["folders"].values())  # exported (frame, mode, level) items
    return dt, dc, s["frames"], items, size


def _corrupt_only(source: str, modes: tuple[str, ...]) -> float:
    import corruptkit as ck
    from corruptkit.export import clean_input, frame_seed

    xs = {m: clean_input(source, 0, m.split("/")[0]) for m in ("camera/", "lidar/")}
    t = time.perf_counter()
    for mode in modes:
        x = xs[mode.split("/")[0] + "/"]
        for lv in range(1, 6):
            try:
                ck.corrupt(x, mode, level=lv, seed=frame_seed(0, 0, mode))
            except ck.SeverityError:
                pass
    return time.perf_counter() - t


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", default="benchmarks/results/bench_export.json")
    args = parser.parse_args()

    import cv2

    from corruptkit.export import resolve_modes

    cv2.setNumThreads(1)  # one core, as a worker process runs
    modes, left_out = resolve_modes(None)
    sources = {"kitti": f"kitti:{REAL / 'kitti'}", "nuscenes": f"nuscenes:{REAL / 'nuscenes'}"}
    results = {}
    for name, spec in sources.items():
        _export_once(spec, modes)  # warm-up: imports, first reads
        runs = [_export_once(spec, modes) for _ in range(args.repeat)]
        corrupt_s = statistics.median(_corrupt_only(spec, modes) for _ in range(args.repeat))
        frames = runs[0][2]
        wall = statistics.median(r[0] for r in runs) / frames
        cpu = statistics.median(r[1] for r in runs) / frames
        results[name] = {
            "frames": frames,
            "items_per_frame": runs[0][3] // frames,
            "s_per_frame_median": round(wall, 3),
            "cpu_s_per_frame": round(cpu, 3),
            "frames_per_s_per_core": round(1.0 / cpu, 3),
            "items_per_s_per_core": round(runs[0][3] / frames / cpu, 1),
            "items_per_s": round(runs[0][3] / frames / wall, 1),
            "MB_per_frame": round(runs[0][4] / frames / 1e6, 2),
            "corrupt_share": round(corrupt_s / frames / wall, 3),
            "runs_s": [round(r[0], 3) for r in runs],
        }
    out = {"modes": list(modes), "left_out": left_out, "levels": 5, "workers": 1, "repeat": args.repeat, "results": results}
    print("| source | frames | items / frame | wall s / frame | CPU s / frame | frames/s per core | items/s per core | MB / frame | corrupt share of wall |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['frames']} | {r['items_per_frame']} | {r['s_per_frame_median']} | {r['cpu_s_per_frame']} | "
              f"{r['frames_per_s_per_core']} | {r['items_per_s_per_core']} | {r['MB_per_frame']} | {r['corrupt_share']:.0%} |")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
