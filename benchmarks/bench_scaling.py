"""How cost grows with input size: camera modes against pixels, LiDAR point modes against points.

Run: ``.venv/bin/python benchmarks/bench_scaling.py [--budget-s 0.25] [--json PATH]``.

Camera: the real KITTI frame resized (cv2.INTER_AREA / INTER_LINEAR) to 80 x 352, 160 x 704,
375 x 1242 and 900 x 1600; each mode at the middle of its training range (``ck.corrupt`` with that
K target, seeds cycling) interleaved call by call with its albumentations counterpart (MotionBlur
with the kernel matched at each width, since our line length scales with the frame width). The
exponent is the least-squares slope of log(time) on log(pixels): 1 is linear in the frame.

LiDAR: the real KITTI scan subsampled or repeated to 30k, 60k, 120k and 240k points; each point
mode at the middle of its training range with the source's ground_z, beside ``encode_bev`` of the
same cloud (the floor any point mode that hands back a BEV pays) and a plain copy of the cloud.

One thread, process CPU time by default (``--clock wall`` for elapsed time); medians of the calls in one run per size (a scaling fit, not a headline figure; the
headline comparisons are in bench_camera.py and bench_lidar.py).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")

import argparse  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import corruptkit as ck  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from bench_camera import CLOCK, counterparts, set_clock, side_by_side  # noqa: E402

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"
CAMERA_SIZES = ((80, 352), (160, 704), (375, 1242), (900, 1600))
POINT_COUNTS = (30_000, 60_000, 120_000, 240_000)
GROUND_Z = -1.73


def exponent(sizes: list[float], times: list[float]) -> float:
    """Least-squares slope of log(time) on log(size)."""
    x, y = np.log(np.asarray(sizes, float)), np.log(np.asarray(times, float))
    return float(np.polyfit(x, y, 1)[0])


def kitti_image() -> np.ndarray:
    path = REAL / "kitti" / "000000" / "image_2.png"
    if path.exists():
        return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    from bench_camera import _generated

    return _generated(370, 1224)


def kitti_scan() -> np.ndarray:
    path = REAL / "kitti" / "000000" / "velodyne.bin"
    if path.exists():
        return np.fromfile(path, np.float32).reshape(-1, 4)
    rng = np.random.Generator(np.random.PCG64(0))
    r, az = rng.uniform(2, 80, 120_000), rng.uniform(-np.pi, np.pi, 120_000)
    z = np.where(rng.uniform(size=r.size) < 0.6, GROUND_Z, rng.uniform(-1.7, 2.0, r.size))
    return np.stack([r * np.cos(az), r * np.sin(az), z, rng.uniform(0, 1, r.size)], 1).astype(np.float32)


def cloud(base: np.ndarray, n: int) -> np.ndarray:
    """``n`` points from ``base``: an evenly spaced subset, or repeats jittered by 1 cm to top it up."""
    if n <= len(base):
        return np.ascontiguousarray(base[np.linspace(0, len(base) - 1, n).astype(np.int64)])
    reps = -(-n // len(base))
    out = np.concatenate([base] * reps)[:n].copy()
    jitter = np.random.Generator(np.random.PCG64(1)).normal(0, 0.01, (n - len(base), 3)).astype(np.float32)
    out[len(base):, :3] += jitter
    return out


def camera(budget_s: float, A: Any) -> list[dict[str, Any]]:
    img = kitti_image()
    frames = {}
    for h, w in CAMERA_SIZES:
        shrink = h <= img.shape[0] and w <= img.shape[1]
        frames[(h, w)] = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    rows = []
    for mode in (m for m in ck.modes() if m.startswith("camera/")):
        lo, hi = ck.get_mode(mode).spec.train_K
        K = 0.5 * (lo + hi)
        row: dict[str, Any] = {"mode": mode, "K": K, "pixels": [], "ours_ms": [], "peer": None, "peer_ms": []}
        for (h, w), x in frames.items():
            peers = counterparts(A, mode, [K], w) if A is not None else []
            peer = peers[0] if peers else None
            a, b = side_by_side(lambda i, x=x: ck.corrupt(x, mode, K=K, seed=i),
                                None if peer is None else (lambda i, x=x, t=peer[1]: t(x)), budget_s)
            row["pixels"].append(h * w)
            row["ours_ms"].append(1e3 * a)
            if b is not None:
                row["peer"] = peer[0].split(" ")[0] if mode == "camera/motion_blur" else peer[0]
                row["peer_ms"].append(1e3 * b)
        row["ours_exponent"] = exponent(row["pixels"], row["ours_ms"])
        if len(row["peer_ms"]) == len(row["pixels"]):
            row["peer_exponent"] = exponent(row["pixels"], row["peer_ms"])
        rows.append(row)
        print(_camera_line(row), flush=True)
    return rows


def lidar(budget_s: float) -> list[dict[str, Any]]:
    from corruptkit.datasets import bev

    base = kitti_scan()
    clouds = {n: cloud(base, n) for n in POINT_COUNTS}
    rows = []
    ref: dict[str, Any] = {"mode": "encode_bev (reference)", "points": list(POINT_COUNTS), "ms": [], "copy_ms": []}
    for pts in clouds.values():
        a, b = side_by_side(lambda i, p=pts: bev.encode_bev(p, ground_z=GROUND_Z), lambda i, p=pts: p.copy(), budget_s)
        ref["ms"].append(1e3 * a)
        ref["copy_ms"].append(1e3 * (b or 0.0))
    ref["exponent"] = exponent(ref["points"], ref["ms"])
    print(_lidar_line(ref), flush=True)
    for mode in (m for m in ck.modes() if m.startswith("lidar/")):
        cls = ck.get_mode(mode)
        if "points" not in getattr(cls.spec, "inputs", ("bev", "points")):
            continue
        lo, hi = cls.spec.train_K
        K = 0.5 * (lo + hi)
        kw = {"ground_z": GROUND_Z} if "ground_z" in inspect.signature(ck.corrupt).parameters else {}
        row: dict[str, Any] = {"mode": mode, "K": K, "points": list(POINT_COUNTS), "ms": []}
        for pts in clouds.values():
            a, _ = side_by_side(lambda i, p=pts: ck.corrupt(p, mode, K=K, seed=i, **kw), None, budget_s)
            row["ms"].append(1e3 * a)
        row["exponent"] = exponent(row["points"], row["ms"])
        row["over_encode_bev"] = [m / r for m, r in zip(row["ms"], ref["ms"])]
        rows.append(row)
        print(_lidar_line(row), flush=True)
    return [ref, *rows]


def _camera_line(r: dict[str, Any]) -> str:
    ours = " / ".join(f"{v:.2f}" for v in r["ours_ms"])
    peer = " / ".join(f"{v:.2f}" for v in r["peer_ms"]) if r["peer_ms"] else "-"
    pe = f"{r['peer_exponent']:.2f}" if "peer_exponent" in r else "-"
    return f"| {r['mode'].split('/')[1]} | {ours} | {r['ours_exponent']:.2f} | {r['peer'] or '-'} | {peer} | {pe} |"


def _lidar_line(r: dict[str, Any]) -> str:
    ms = " / ".join(f"{v:.2f}" for v in r["ms"])
    extra = " / ".join(f"{v:.1f}" for v in r.get("over_encode_bev", [])) or "1"
    return f"| {r['mode'].split('/')[-1]} | {ms} | {r['exponent']:.2f} | {extra} |"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget-s", type=float, default=0.25, help="seconds of calls per side and size (default 0.25)")
    ap.add_argument("--clock", choices=sorted(CLOCK), default="cpu", help="cpu (default) or wall time")
    ap.add_argument("--json", dest="json_path", default=None, help="write the numbers to this JSON file")
    ap.add_argument("--skip-camera", action="store_true")
    ap.add_argument("--skip-lidar", action="store_true")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    set_clock(args.clock)
    try:
        import albumentations as A
    except ImportError:
        A = None
    res: dict[str, Any] = {"meta": {"threads": 1, "clock": args.clock, "budget_s": args.budget_s, "numpy": np.__version__, "cv2": cv2.__version__,
                                    "loadavg_1min_at_start": os.getloadavg()[0], "albumentations": getattr(A, "__version__", None)}}
    if not args.skip_camera:
        sizes = " / ".join(f"{h}x{w}" for h, w in CAMERA_SIZES)
        print(f"Camera, ms at {sizes} ({', '.join(f'{h * w / 1e3:.0f}k' for h, w in CAMERA_SIZES)} px); exponent of time vs pixels\n")
        print("| mode | ours, ms | exponent | albumentations peer | peer, ms | peer exponent |\n|---|---:|---:|---|---:|---:|")
        res["camera"] = camera(args.budget_s, A)
    if not args.skip_lidar:
        print(f"\nLiDAR point modes, ms at {' / '.join(f'{n // 1000}k' for n in POINT_COUNTS)} points; exponent of time vs points\n")
        print("| mode | ms | exponent | x encode_bev of the same cloud |\n|---|---:|---:|---:|")
        res["lidar"] = lidar(args.budget_s)
    if args.json_path:
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps(res, indent=2))
    return 0 if all(math.isfinite(r.get("ours_exponent", 0.0)) for r in res.get("camera", [])) else 1


if __name__ == "__main__":
    raise SystemExit(main())
