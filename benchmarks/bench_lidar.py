"""Time of every LiDAR mode, BEV and point level, including mask and K targeting.

Run: ``.venv/bin/python benchmarks/bench_lidar.py [--repeat N] [--json PATH]``.
Single thread (BLAS/OpenMP/OpenCV pinned to one). Each figure is the median (and minimum) wall time
of a full ``ck.corrupt(x, mode, K=..., seed=i)`` call: input validation, parameter draw, the severity
solve, the kernel, the mask and K. Inputs: the BEV of the real KITTI scan (2 x 256 x 256) and the scan
itself grown to 120,000 points, from ../shared/data/real when present, else a generated scan.
Targets cycle through the Table II value and the training range. Budgets: 1 ms (BEV), 5 ms (points).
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


def bench(x: np.ndarray, mode: str, repeat: int) -> dict[str, float]:
    Ks = targets(mode)
    for i in range(3):
        ck.corrupt(x, mode, K=Ks[i % len(Ks)], seed=i)
    times = []
    for i in range(repeat):
        t = time.perf_counter()
        ck.corrupt(x, mode, K=Ks[i % len(Ks)], seed=100 + i)
        times.append(time.perf_counter() - t)
    return {"median_ms": 1e3 * statistics.median(times), "min_ms": 1e3 * min(times), "runs": repeat}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200, help="timed calls per mode and input")
    parser.add_argument("--json", default=None, help="write the results here")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    pts, source = scan()
    bev = encode_bev(pts[:115_384] if REAL.exists() else pts, ground_z=-1.73)[0]
    rows: list[dict[str, Any]] = []
    for mode, cls in ck.modes().items():
        if cls.spec.modality != "lidar":
            continue
        rows.append({"mode": mode, "input": "bev", **bench(bev, mode, args.repeat)})
        if getattr(cls, "accepts_points", False):
            rows.append({"mode": mode, "input": "points", **bench(pts, mode, max(20, args.repeat // 5))})
    print(f"LiDAR modes, one thread, {source}; ck.corrupt with a K target (mask and solve included)\n")
    print("| mode | input | median ms | min ms | budget ms | within |")
    print("|---|---|---:|---:|---:|---|")
    for r in rows:
        budget = BUDGET_MS[r["input"]]
        r["budget_ms"], r["within_budget"] = budget, r["median_ms"] <= budget
        shape = "2x256x256 BEV" if r["input"] == "bev" else f"{N_POINTS // 1000}k points"
        print(f"| {r['mode']} | {shape} | {r['median_ms']:.3f} | {r['min_ms']:.3f} | {budget:g} | {'yes' if r['within_budget'] else 'NO'} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"source": source, "numpy": np.__version__, "results": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
