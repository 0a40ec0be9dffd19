"""Benchmarks of the scene sources: BEV encoding of a 120k-point scan and one synthetic frame.

Run: ``.venv/bin/python benchmarks/bench_scene.py [--repeat N] [--clock cpu|wall] [--json PATH]``.
Single-threaded work; every figure is the median (and minimum) over ``--repeat`` runs after one
warm-up, in process CPU time (``--clock cpu``, the default: robust to other processes' load; the
renderer's BVH build runs on Embree's own threads, which CPU time counts) or wall time.
Targets: encode_bev <= 3 ms for a 120k-point scan (issue 3); a 160 x 704 camera + 64-beam LiDAR
frame <= 25 ms on one core (issue 14). The synthetic figures include the share spent inside open3d
(scene set-up, Embree's BVH build, the camera + LiDAR ``cast_rays`` and the shadow rays'
``test_occlusions``): the floor of any renderer that keeps those hits, and so the frame's bytes.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from corruptkit.datasets import bev

KITTI_BIN = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "kitti" / "000000" / "velodyne.bin"


#: The clock of every timing: process CPU time (what a single-threaded call costs, robust to the
#: machine's load) or wall time (``--clock wall``, what it takes on an idle machine).
CLOCK: dict[str, Callable[[], float]] = {"cpu": time.process_time, "wall": time.perf_counter}
_clock = CLOCK["cpu"]


def _summary(ts: list[float]) -> dict[str, float]:
    return {"median_ms": 1e3 * float(np.median(ts)), "min_ms": 1e3 * float(np.min(ts)), "runs": len(ts)}


def _time(fn: Callable[[], Any], repeat: int) -> dict[str, float]:
    fn()
    ts = []
    for _ in range(repeat):
        t0 = _clock()
        fn()
        ts.append(_clock() - t0)
    return _summary(ts)


def scan_120k() -> tuple[np.ndarray, str]:
    """The KITTI scan (115k points) topped up to 120k by repeating points, or a synthetic ring cloud."""
    if KITTI_BIN.exists():
        pts = np.fromfile(KITTI_BIN, np.float32).reshape(-1, 4)
        pts = np.concatenate([pts, pts[: 120_000 - len(pts)]]) if len(pts) < 120_000 else pts[:120_000]
        return np.ascontiguousarray(pts), "KITTI 000000 (+ repeated points to 120k)"
    rng = np.random.Generator(np.random.PCG64(0))
    r, az = rng.uniform(2, 80, 120_000), rng.uniform(-np.pi, np.pi, 120_000)
    z = np.where(rng.uniform(size=r.size) < 0.6, -1.73, rng.uniform(-1.7, 2.0, r.size))
    pts = np.stack([r * np.cos(az), r * np.sin(az), z, rng.uniform(0, 1, r.size)], 1).astype(np.float32)
    return pts, "synthetic ring cloud"


def bench_bev(repeat: int = 200) -> dict[str, Any]:
    pts, what = scan_120k()
    rows, cols, valid = bev.cell_index(pts)
    h = np.maximum(pts[valid, 2] + np.float32(1.73), 0)

    def naive() -> None:  # the textbook encoder: ufunc.at on 2-D (row, col) index tuples (numpy's slow path)
        out = np.zeros((2, 256, 256), np.float32)
        rv, cv = rows[valid], cols[valid]
        np.maximum.at(out[0], (rv, cv), h)
        cnt = np.zeros((256, 256))
        s = np.zeros((256, 256))
        np.add.at(cnt, (rv, cv), 1)
        np.add.at(s, (rv, cv), pts[valid, 3])
        out[1] = np.where(cnt > 0, s / np.maximum(cnt, 1), 0)

    def textbook_flat() -> np.ndarray:  # the same three ufunc.at on flat cell indices (numpy >= 2 fast path)
        flat = rows[valid].astype(np.int64) * 256 + cols[valid]
        out = np.zeros((2, 256 * 256), np.float32)
        np.maximum.at(out[0], flat, h)
        cnt = np.zeros(256 * 256)
        s = np.zeros(256 * 256)
        np.add.at(cnt, flat, 1)
        np.add.at(s, flat, pts[valid, 3])
        out[1] = np.where(cnt > 0, s / np.maximum(cnt, 1), 0)
        return out.reshape(2, 256, 256)

    ours = bev.encode_bev(pts, ground_z=-1.73)[0]
    flat_out = textbook_flat()
    return {
        "scan": what,
        "points": int(len(pts)),
        "numpy": np.__version__,
        "encode_bev": _time(lambda: bev.encode_bev(pts, ground_z=-1.73), repeat),
        "encode_transfuser": _time(lambda: bev.encode_transfuser(pts, ground_z=-1.73), repeat),
        "estimate_ground_z": _time(lambda: bev.estimate_ground_z(pts), max(5, repeat // 10)),
        "naive_ufunc_at_encoder": _time(naive, max(5, repeat // 4)),
        "textbook_flat_ufunc_at_encoder": _time(textbook_flat, max(5, repeat // 4)),
        "textbook_flat_height_identical": bool(np.array_equal(flat_out[0], ours[0])),
        "textbook_flat_intensity_max_abs_diff": float(np.abs(flat_out[1] - ours[1]).max()),
    }


def bench_synthetic(repeat: int = 10) -> dict[str, Any]:
    from corruptkit.datasets import synthetic

    synthetic.render(0)  # imports open3d, builds and caches the street of seed 0

    res: dict[str, Any] = {}
    frames, inside = [], []
    calls = {name: getattr(synthetic, name) for name in ("_build_scene", "_cast", "_occluded")}
    spent = [0.0]

    def timed(fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = _clock()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[0] += _clock() - t0
        return wrapper

    for name, fn in calls.items():
        setattr(synthetic, name, timed(fn))
    try:
        synthetic.render(0, frame=1, with_labels=False)
        for k in range(repeat):  # frames 0-3 of the street: moving agents, so a new scene each frame
            spent[0] = 0.0
            t0 = _clock()
            synthetic.render(0, frame=k % 4, with_labels=False)
            frames.append(_clock() - t0)
            inside.append(spent[0])
    finally:
        for name, fn in calls.items():
            setattr(synthetic, name, fn)
    res["camera_plus_lidar_160x704_64beams"] = _summary(frames)
    res["of_which_open3d"] = _summary(inside)
    res["outside_open3d"] = _summary([f - i for f, i in zip(frames, inside)])
    res["full_frame_with_labels"] = _time(lambda: synthetic.render(0), repeat)
    t0 = _clock()
    synthetic.render(12345)  # a fresh seed: the street's construction included
    res["first_frame_of_new_seed_ms"] = 1e3 * (_clock() - t0)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200, help="timed runs of the BEV encoders")
    ap.add_argument("--json", dest="json_path", default=None, help="also write the results to this JSON file")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--clock", choices=sorted(CLOCK), default="cpu", help="process CPU time (default) or wall time")
    args = ap.parse_args()
    global _clock
    _clock = CLOCK[args.clock]
    res: dict[str, Any] = {"clock": {"name": args.clock}, "bev": bench_bev(args.repeat)}
    if not args.skip_synthetic:
        res["synthetic"] = bench_synthetic(max(5, args.repeat // 20))
    if args.json_path:
        with open(args.json_path, "w") as fh:
            json.dump(res, fh, indent=2)
    print("| group | figure | value |\n|---|---|---:|")
    for group, vals in res.items():
        for k, v in vals.items():
            if isinstance(v, dict) and "median_ms" in v:
                v = f"{v['median_ms']:.2f} ms median (min {v['min_ms']:.2f}, {v['runs']} runs)"
            elif isinstance(v, bool) or isinstance(v, str) or isinstance(v, int):
                pass
            elif isinstance(v, float):
                v = f"{v:.2f} ms" if k.endswith("_ms") else f"{v:.3f}"
            print(f"| {group} | {k} | {v} |")


if __name__ == "__main__":
    main()
