"""Time of every camera mode at 160 x 704, mask and K targeting included, against albumentations.

Run: ``.venv/bin/python benchmarks/bench_camera.py [--repeat N] [--json PATH]``.
Single thread (OpenCV, BLAS and OpenMP pinned to one). Each figure is the median wall time of a full
``ck.corrupt`` call: input validation, parameter draw, the severity solve, the kernel, the mask and K.
"targeted" cycles the target through the Table II value and the low / middle / high end of the
training range; "sampled" draws K from the training range (no target). Seeds cycle with the calls, so
the figures average over parameter draws. Input: the real KITTI frame resized to 160 x 704
(cv2.INTER_AREA) from ../shared/data/real when present, else a generated street-like frame.

When albumentations is installed, each mode's counterpart runs in the same process on the same frame
(``p=1``, default arguments; ``MotionBlur`` with its kernel matched to ours at each target), and the
table gives ours (targeted) / theirs. Budgets: every mode <= 2 ms; no slower than a counterpart that
takes more than 0.3 ms.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("NO_ALBUMENTATIONS_UPDATE", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import corruptkit as ck  # noqa: E402
from corruptkit.camera.motion_blur import max_length  # noqa: E402

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "kitti" / "000000" / "image_2.png"
H, W = 160, 704
BUDGET_MS, COUNTERPART_FLOOR_MS = 2.0, 0.3


def frame() -> tuple[np.ndarray, str]:
    """The 160 x 704 RGB frame: KITTI 000000 resized, or a generated one."""
    if REAL.exists():
        rgb = cv2.cvtColor(cv2.imread(str(REAL), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        return cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA), "KITTI 000000 resized to 160 x 704"
    g = np.random.Generator(np.random.PCG64(0))
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    img = np.stack([90 + 60 * yy / H, 110 + 50 * yy / H, 140 + 40 * xx / W], axis=2)
    for _ in range(8):
        x0, y0 = int(g.integers(0, W - 40)), int(g.integers(0, H - 20))
        img[y0 : y0 + int(g.integers(8, 60)), x0 : x0 + int(g.integers(8, 120))] = g.uniform(10, 250, 3)
    img += g.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), "generated frame 160 x 704"


def targets(mode: str) -> list[float]:
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K
    return [spec.eval_K, lo, 0.5 * (lo + hi), hi]


def median_ms(calls: list[Callable[[int], Any]], repeat: int) -> float:
    """Median wall time (ms) of ``repeat`` calls, cycling through ``calls`` (each gets the call index)."""
    for i in range(2 * len(calls)):
        calls[i % len(calls)](i)
    times = []
    for i in range(repeat):
        t0 = time.perf_counter()
        calls[i % len(calls)](i)
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def counterparts(x: np.ndarray) -> dict[str, list[tuple[str, list[Callable[[int], Any]]]]]:
    """albumentations transforms per mode (empty when albumentations is not installed)."""
    try:
        import albumentations as A
    except ImportError:
        return {}

    def run(t: Any) -> Callable[[int], Any]:
        return lambda i: t(image=x)["image"]

    def odd(L: float) -> int:
        return max(3, 2 * int(round((L - 1) / 2)) + 1)

    blur = [
        run(A.MotionBlur(blur_limit=(odd(k), odd(k)), p=1.0))
        for k in (K / 100 * max_length(W) for K in targets("camera/motion_blur"))
    ]
    return {
        "camera/local_noise": [("GaussNoise", [run(A.GaussNoise(p=1.0))]), ("ISONoise", [run(A.ISONoise(p=1.0))])],
        "camera/local_exposure_pulse": [("RandomSunFlare", [run(A.RandomSunFlare(p=1.0))])],
        "camera/local_occlusion": [("Spatter mud", [run(A.Spatter(mode="mud", p=1.0))])],
        "camera/night_lowlight": [
            ("RandomGamma + RandomBrightnessContrast", [run(A.Compose([A.RandomGamma(p=1.0), A.RandomBrightnessContrast(p=1.0)]))])
        ],
        "camera/motion_blur": [("MotionBlur (kernel matched)", blur)],
        "camera/color_shift": [("ColorJitter", [run(A.ColorJitter(p=1.0))])],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=200, help="timed calls per figure (default 200)")
    parser.add_argument("--json", dest="json_path", default=None, help="write the numbers to this JSON file")
    parser.add_argument("--modes", nargs="*", default=None, help="only these camera modes (bare or qualified names)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    x, source = frame()
    others = counterparts(x)
    rows = []
    chosen = [m for m in ck.modes() if m.startswith("camera/")]
    if args.modes:
        wanted = {ck.resolve_name(n if "/" in n else f"camera/{n}") for n in args.modes}
        chosen = [m for m in chosen if m in wanted]
    for mode in chosen:
        Ks = targets(mode)
        row: dict[str, Any] = {
            "mode": mode,
            "targeted_ms": median_ms([lambda i, K=K: ck.corrupt(x, mode, K=K, seed=i) for K in Ks], args.repeat),
            "sampled_ms": median_ms([lambda i: ck.corrupt(x, mode, seed=i)], args.repeat),
            "counterparts": [],
        }
        for name, calls in others.get(mode, []):
            theirs = median_ms(calls, args.repeat)
            row["counterparts"].append({"name": name, "ms": theirs, "ratio": row["targeted_ms"] / theirs})
        rows.append(row)

    print(f"Camera modes at {H} x {W}, one thread, median of {args.repeat} calls ({source}).\n")
    print("| mode | ours, K targeted (ms) | ours, K sampled (ms) | albumentations counterpart | theirs (ms) | ours / theirs |")
    print("|---|---:|---:|---|---:|---:|")
    failures = []
    for r in rows:
        cps = r["counterparts"] or [{"name": "-", "ms": None, "ratio": None}]
        for j, c in enumerate(cps):
            head = f"| {r['mode']} | {r['targeted_ms']:.3f} | {r['sampled_ms']:.3f} |" if j == 0 else "| | | |"
            theirs = "-" if c["ms"] is None else f"{c['ms']:.3f}"
            ratio = "-" if c["ratio"] is None else f"{c['ratio']:.2f}"
            print(f"{head} {c['name']} | {theirs} | {ratio} |")
            if c["ms"] is not None and c["ms"] > COUNTERPART_FLOOR_MS and c["ratio"] > 1.0:
                failures.append(f"{r['mode']} slower than {c['name']}")
        if max(r["targeted_ms"], r["sampled_ms"]) > BUDGET_MS:
            failures.append(f"{r['mode']} over {BUDGET_MS} ms")
    if not others:
        print("\n(albumentations is not installed: no side-by-side figures)")
    print("\nbudget: " + ("met" if not failures else "missed: " + "; ".join(failures)))
    if args.json_path:
        meta = {"size": [H, W], "threads": 1, "repeat": args.repeat, "source": source, "cv2": cv2.__version__, "numpy": np.__version__}
        try:
            import albumentations

            meta["albumentations"] = albumentations.__version__
        except ImportError:
            pass
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps({"meta": meta, "rows": rows, "budget_missed": failures}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
