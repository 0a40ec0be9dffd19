"""Time of every LiDAR mode, BEV and point level, including mask and K targeting.

Run: ``.venv/bin/python benchmarks/bench_lidar.py [--repeat N] [--json PATH]``.
Single thread (BLAS/OpenMP/OpenCV pinned to one). Each figure is the median (and minimum) time of a
full ``ck.corrupt(x, mode, K=..., seed=i)`` call: input validation, parameter draw, the severity
solve, the kernel, the mask and K. Inputs: the BEV of the real KITTI scan (2 x 256 x 256) and the scan
itself grown to 120,000 points, from ../shared/data/real when present, else a generated scan; point
clouds are timed with the source's ground z passed (``ground_z=-1.73``, as sources do) and, for
comparison, with the plane fitted. BEV and point calls are interleaved, so their ratio compares like
with like. ``--clock cpu`` (the default) reads the process's CPU time, which other processes on a
shared machine do not inflate; ``--clock wall`` the wall clock.
Targets cycle through the Table II value and the training range (low end, middle, high end); each
row also gives the median of its slowest target, which the median over all targets can hide.
Budgets: 1 ms (BEV), 5 ms (points), point form <= 3x its BEV form (medians over all targets).
``--modes`` limits the run to some modes.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import corruptkit as ck  # noqa: E402
from corruptkit.datasets.bev import encode_bev  # noqa: E402

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "kitti" / "000000" / "velodyne.bin"
N_POINTS = 120_000
BUDGET_MS = {"bev": 1.0, "points": 5.0}


def scan() -> tuple[np.ndarray, str]:
    """A 120k-point cloud: the KITTI scan plus a shifted copy of its first points, or a generated one."""
    if REAL.exists():
        pts = np.fromfile(REAL, np.float32).reshape(-1, 4)
        extra = pts[: N_POINTS - pts.shape[0]].copy()
        extra[:, :2] += np.float32(0.05)
        return np.concatenate([pts, extra]), "KITTI 000000 (+4.6k shifted copies)"
    g = np.random.Generator(np.random.PCG64(0))
    r, az = g.uniform(2, 60, N_POINTS), g.uniform(-np.pi, np.pi, N_POINTS)
    z = np.where(g.uniform(size=N_POINTS) < 0.7, -1.73, g.uniform(-1.7, 1.5, N_POINTS))
    pts = np.stack([r * np.cos(az), r * np.sin(az), z, g.uniform(0, 1, N_POINTS)], 1).astype(np.float32)
    return pts, "generated ring scan"


def targets(mode: str) -> list[float]:
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K
    return [spec.eval_K, lo, 0.5 * (lo + hi), hi]


def bench(inputs: list[tuple[np.ndarray, dict[str, Any]]], mode: str, repeat: int, clock: Any) -> list[dict[str, float]]:
    """Interleaved timings of ``ck.corrupt`` on each (input, extra kwargs), one summary each."""
    Ks = targets(mode)
    for i in range(3):
        for x, kw in inputs:
            ck.corrupt(x, mode, K=Ks[i % len(Ks)], seed=i, **kw)
    times: list[list[float]] = [[] for _ in inputs]
    by_K: list[dict[float, list[float]]] = [{} for _ in inputs]
    for i in range(repeat):
        for j, (x, kw) in enumerate(inputs):
            t = clock()
            ck.corrupt(x, mode, K=Ks[i % len(Ks)], seed=100 + i, **kw)
            times[j].append(clock() - t)
            by_K[j].setdefault(Ks[i % len(Ks)], []).append(times[j][-1])
    out = []
    for ts, per in zip(times, by_K):
        medians = {K: 1e3 * statistics.median(v) for K, v in per.items()}
        worst = max(medians, key=medians.__getitem__)
        # the median over the cycled targets hides a target whose cost differs (signal_drop at K = 100
        # keeps no return: nothing to bin); the slowest target's median is reported beside it
        out.append({"median_ms": 1e3 * statistics.median(ts), "min_ms": 1e3 * min(ts), "runs": repeat,
                    "median_ms_by_K": {f"{K:g}": m for K, m in medians.items()}, "slowest_K": worst, "slowest_K_median_ms": medians[worst]})
    return out


def over_runs(runs: list[list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One summary per input from several runs: the median of the runs' medians, their spread
    (``run_min_ms`` / ``run_max_ms``), the fastest call and the slowest target of the median run."""
    out = []
    for per_input in zip(*runs):
        medians = sorted(r["median_ms"] for r in per_input)
        mid = sorted(per_input, key=lambda r: r["median_ms"])[len(per_input) // 2]
        out.append({**mid, "median_ms": statistics.median(medians), "min_ms": min(r["min_ms"] for r in per_input),
                    "run_medians_ms": medians, "run_min_ms": medians[0], "run_max_ms": medians[-1], "n_runs": len(per_input)})
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=100, help="timed calls per mode and input")
    parser.add_argument("--clock", choices=["cpu", "wall"], default="cpu", help="process CPU time (default) or wall time")
    parser.add_argument("--json", default=None, help="write the results here")
    parser.add_argument("--modes", nargs="*", default=None, help="only these modes (e.g. lidar/range_dropout); default all")
    parser.add_argument("--runs", type=int, default=3, help="runs of --repeat calls each; rows give the median over runs and their spread (default 3)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    load_start = os.getloadavg()[0]
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    pts, source = scan()
    bev = encode_bev(pts[:115_384] if REAL.exists() else pts, ground_z=-1.73)[0]
    rows: list[dict[str, Any]] = []
    for mode, cls in ck.modes().items():
        if cls.spec.modality != "lidar" or (args.modes and mode not in args.modes and mode.split("/")[1] not in args.modes):
            continue
        if "points" not in cls.inputs:
            rows.append({"mode": mode, "input": "bev", **over_runs([bench([(bev, {})], mode, args.repeat, clock) for _ in range(args.runs)])[0]})
            continue
        b, p, f = over_runs([bench([(bev, {}), (pts, {"ground_z": -1.73}), (pts, {})], mode, args.repeat, clock) for _ in range(args.runs)])
        rows.append({"mode": mode, "input": "bev", **b})
        rows.append({"mode": mode, "input": "points", "ground_z": "given", **p, "ratio_to_bev": p["median_ms"] / b["median_ms"]})
        rows.append({"mode": mode, "input": "points", "ground_z": "fitted", **f, "ratio_to_bev": f["median_ms"] / b["median_ms"]})
    # a yardstick whose code no mode changes: how loaded this machine is
    enc = []
    for _ in range(args.repeat):
        t = clock()
        encode_bev(pts, ground_z=-1.73)
        enc.append(clock() - t)
    yardstick = {"encode_bev_120k_median_ms": 1e3 * statistics.median(enc)}
    print(f"LiDAR modes, one thread, {args.clock} time, {source}; ck.corrupt with a K target (mask and solve included)")
    print(f"yardstick: encode_bev of the 120k-point scan {yardstick['encode_bev_120k_median_ms']:.3f} ms\n")
    print("| mode | input | median ms | min ms | slowest target: K, median ms | budget ms | within | points / BEV |")
    print("|---|---|---:|---:|---:|---:|---|---:|")
    for r in rows:
        budget = BUDGET_MS[r["input"]]
        r["budget_ms"] = budget
        r["within_budget"] = r["median_ms"] <= budget and r.get("ratio_to_bev", 0.0) <= 3.0
        shape = "2x256x256 BEV" if r["input"] == "bev" else f"{N_POINTS // 1000}k points, ground {r['ground_z']}"
        ratio = f"{r['ratio_to_bev']:.2f}" if "ratio_to_bev" in r else ""
        slowest = f"{r['slowest_K']:g}: {r['slowest_K_median_ms']:.3f}"
        print(f"| {r['mode']} | {shape} | {r['median_ms']:.3f} | {r['min_ms']:.3f} | {slowest} | {budget:g} | {'yes' if r['within_budget'] else 'NO'} | {ratio} |")
    if args.json:
        meta = {"runs": args.runs, "repeat": args.repeat, "loadavg_1min_at_start": load_start, "loadavg_1min_at_end": os.getloadavg()[0]}
        Path(args.json).write_text(json.dumps({"source": source, "clock": args.clock, "numpy": np.__version__, **meta, **yardstick, "results": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
