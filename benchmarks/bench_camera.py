"""Camera modes against albumentations at three resolutions, side by side, one thread.

Run: ``.venv/bin/python benchmarks/bench_camera.py [--runs 3] [--budget-s 0.4] [--sizes 160x704 ...]
[--modes ...] [--json PATH]``.

What is timed (process CPU time by default, which a loaded machine inflates far less than wall time;
``--clock wall`` for elapsed time): a full ``ck.corrupt`` call with a target K (input checks, the parameter draw, the
severity solve, the kernel, the mask and K), against the albumentations counterpart on the same
frame (``p=1``, default arguments). The two run interleaved, call by call (their order alternating),
so both see the same machine load; each run gives the median of each side and their ratio, and the
table shows the median over ``--runs`` runs with the spread (min-max) across them. Seeds cycle
with the calls, so ours averages over parameter draws.

Cases: each mode cycles its target through the Table II K and the low / middle / high end of its
training range; ``motion_blur`` is reported at the low and middle of its training range and at its
Table II K separately, each against ``A.MotionBlur`` with the kernel matched (the odd size nearest
our line length L = s * L_max at that K and frame width).

Frames: the real KITTI frame resized to 160 x 704 (cv2.INTER_AREA) and to 375 x 1242
(cv2.INTER_LINEAR, from 370 x 1224), and the real nuScenes CAM_FRONT at its native 900 x 1600, from
../shared/data/real when present (else generated frames of those sizes).

Also the fixed cost of ``ck.corrupt`` around the kernel for the uniform-mask modes at 160 x 704:
``ck.corrupt`` minus the mode's own ``apply`` on the same params, interleaved.

``night_lowlight`` (exposure loss, the sensor noise of the auto-exposure gain, tone) is judged
against ``RandomGamma + RandomBrightnessContrast + GaussNoise`` with noise of the std ours adds;
the bare gamma + brightness/contrast LUT pair is reported beside it as the tone-curve floor (no
target: it adds no noise).

Targets: every mode <= 0.5x its counterpart wherever the counterpart takes more than 0.3 ms; the
fixed cost <= 0.05 ms.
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
from corruptkit.rng import make_rng  # noqa: E402

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"
SIZES = ((160, 704), (375, 1242), (900, 1600))
RATIO_TARGET, COUNTERPART_FLOOR_MS, FIXED_COST_TARGET_MS = 0.5, 0.3, 0.05
UNIFORM_MODES = ("camera/signal_drop", "camera/night_lowlight", "camera/color_shift")


def _read(path: Path) -> np.ndarray | None:
    if not path.exists():
        return None
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def _generated(h: int, w: int) -> np.ndarray:
    g = np.random.Generator(np.random.PCG64(0))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([90 + 60 * yy / h, 110 + 50 * yy / h, 140 + 40 * xx / w], axis=2)
    for _ in range(8):
        x0, y0 = int(g.integers(0, w - w // 16)), int(g.integers(0, h - h // 8))
        img[y0 : y0 + int(g.integers(h // 20, h // 3)), x0 : x0 + int(g.integers(w // 90, w // 6))] = g.uniform(10, 250, 3)
    img += g.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def frame(size: tuple[int, int]) -> tuple[np.ndarray, str]:
    """The benchmark frame of ``size`` (H, W) and where it came from."""
    h, w = size
    if size == (900, 1600):
        img = _read(REAL / "nuscenes" / "CAM_FRONT.jpg")
        if img is not None and img.shape[:2] == size:
            return img, "nuScenes CAM_FRONT, native 900 x 1600"
    img = _read(REAL / "kitti" / "000000" / "image_2.png")
    if img is not None:
        shrink = h <= img.shape[0] and w <= img.shape[1]
        out = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        return out, f"KITTI 000000 resized to {h} x {w}"
    return _generated(h, w), f"generated frame {h} x {w}"


def cases(mode: str) -> list[tuple[str, list[float]]]:
    """(label, targets) of a mode: motion_blur at three Ks apart, every other mode cycling four."""
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K
    if mode == "camera/motion_blur":
        return [("low K", [lo]), ("mid K", [0.5 * (lo + hi)]), ("Table II K", [spec.eval_K])]
    return [("K cycled", [spec.eval_K, lo, 0.5 * (lo + hi), hi])]


def blur_length(K: float, width: int) -> float:
    """Our motion-blur line length in pixels at K on a frame of ``width`` (L = s * L_max)."""
    from corruptkit.camera import motion_blur

    if hasattr(motion_blur, "max_length"):
        return K / 100.0 * motion_blur.max_length(width)
    return K / 100.0 * motion_blur.LMAX_FRACTION * width  # older releases


def _odd(L: float) -> int:
    return max(3, 2 * int(round((L - 1) / 2)) + 1)


#: night_lowlight's physical counterpart: the tone curve plus GaussNoise (per channel, full resolution)
#: with the std its sensor noise has on the benchmark frames over its training range (2.4-4.3 of 255
#: levels, measured as the std of the difference of two noise seeds on the same params, / sqrt 2).
NIGHT_NOISE_STD = (0.010, 0.017)
NIGHT_MATCHED = "RandomGamma + RandomBrightnessContrast + GaussNoise"
#: The bare tone-curve LUT pair: the issue's literal comparison, reported beside the matched pipeline
#: as the floor a noiseless tone curve sets; no target applies to it (night adds sensor noise since issue 10).
NIGHT_TONE_FLOOR = "RandomGamma + RandomBrightnessContrast (tone-curve floor)"
#: Counterparts reported for reference only, never judged against the 0.5x target.
FLOOR_ROWS = frozenset({NIGHT_TONE_FLOOR})


def counterparts(A: Any, mode: str, Ks: list[float], width: int) -> list[tuple[str, Callable[[np.ndarray], Any]]]:
    """albumentations transforms standing in for ``mode`` (name, call); the first is the one the
    target applies to, any named in :data:`FLOOR_ROWS` is a reference floor."""

    def run(t: Any) -> Callable[[np.ndarray], Any]:
        return lambda x: t(image=x)["image"]

    if mode == "camera/motion_blur":
        k = _odd(blur_length(Ks[0], width))
        return [(f"MotionBlur {k} px", run(A.MotionBlur(blur_limit=(k, k), p=1.0)))]
    table: dict[str, list[tuple[str, Any]]] = {
        "camera/signal_drop": [("RandomSnow", A.RandomSnow(p=1.0))],
        "camera/local_noise": [("GaussNoise", A.GaussNoise(p=1.0)), ("ISONoise", A.ISONoise(p=1.0))],
        "camera/local_exposure_pulse": [("RandomSunFlare", A.RandomSunFlare(p=1.0))],
        "camera/local_occlusion": [("Spatter mud", A.Spatter(mode="mud", p=1.0))],
        "camera/night_lowlight": [
            (NIGHT_MATCHED, A.Compose([A.RandomGamma(p=1.0), A.RandomBrightnessContrast(p=1.0),
                                       A.GaussNoise(std_range=NIGHT_NOISE_STD, p=1.0)])),
            (NIGHT_TONE_FLOOR, A.Compose([A.RandomGamma(p=1.0), A.RandomBrightnessContrast(p=1.0)])),
        ],
        "camera/color_shift": [("ColorJitter", A.ColorJitter(p=1.0))],
    }
    return [(name, run(t)) for name, t in table.get(mode, [])]


#: The clock of every timing: process CPU time (what a single-threaded call costs, robust to the
#: machine's load) or wall time (``--clock wall``, what it takes on an idle machine).
CLOCK: dict[str, Callable[[], float]] = {"cpu": time.process_time, "wall": time.perf_counter}
_clock = CLOCK["cpu"]


def set_clock(name: str) -> None:
    global _clock
    _clock = CLOCK[name]


def side_by_side(fa: Callable[[int], Any], fb: Callable[[int], Any] | None, budget_s: float) -> tuple[float, float | None]:
    """Median seconds of ``fa`` and ``fb``, called alternately (order swapped every call)."""
    fa(0)
    if fb is not None:
        fb(0)
    t0 = time.perf_counter()
    fa(1)
    if fb is not None:
        fb(1)
    n = int(min(200, max(9, budget_s / max(time.perf_counter() - t0, 1e-6))))
    clock = _clock
    ta: list[float] = []
    tb: list[float] = []
    for i in range(n):
        order = ((fa, ta), (fb, tb)) if i % 2 == 0 else ((fb, tb), (fa, ta))
        for f, ts in order:
            if f is None:
                continue
            t = clock()
            f(i)
            ts.append(clock() - t)
    return statistics.median(ta), (statistics.median(tb) if tb else None)


def _summary(values: list[float]) -> dict[str, float]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def measure(sizes: list[tuple[int, int]], modes: list[str], runs: int, budget_s: float, A: Any) -> list[dict[str, Any]]:
    rows = []
    inputs = {size: frame(size) for size in sizes}
    for size in sizes:
        x, source = inputs[size]
        for mode in modes:
            for label, Ks in cases(mode):
                ours = [lambda i, K=K: ck.corrupt(x, mode, K=K, seed=i) for K in Ks]

                def call(i: int, ours: list = ours) -> Any:
                    return ours[i % len(ours)](i)

                theirs = counterparts(A, mode, Ks, size[1]) if A is not None else []
                for name, t in theirs or [("-", None)]:
                    ms_ours, ms_theirs, ratios = [], [], []
                    for _ in range(runs):
                        a, b = side_by_side(call, None if t is None else (lambda i, t=t: t(x)), budget_s)
                        ms_ours.append(1e3 * a)
                        if b is not None:
                            ms_theirs.append(1e3 * b)
                            ratios.append(a / b)
                    row: dict[str, Any] = {"size": list(size), "source": source, "mode": mode, "case": label, "K": Ks,
                                           "ours_ms": _summary(ms_ours), "counterpart": name}
                    if ratios:
                        row["theirs_ms"] = _summary(ms_theirs)
                        row["ratio"] = _summary(ratios)
                        row["role"] = "floor" if name in FLOOR_ROWS else "counterpart"
                        row["target_applies"] = row["role"] == "counterpart" and row["theirs_ms"]["median"] > COUNTERPART_FLOOR_MS
                        row["target_met"] = (not row["target_applies"]) or row["ratio"]["median"] <= RATIO_TARGET
                    rows.append(row)
                    print(_line(row), flush=True)
    return rows


def fixed_cost(runs: int, budget_s: float) -> list[dict[str, Any]]:
    """``ck.corrupt`` minus the mode's own ``apply`` on the same params, 160 x 704, interleaved."""
    x, _ = frame((160, 704))
    out = []
    for mode in UNIFORM_MODES:
        cls = ck.get_mode(mode)
        lo, hi = cls.spec.train_K
        K = 0.5 * (lo + hi)
        params = ck.corrupt(x, mode, K=K, seed=3).params
        diffs, totals, samples = [], [], []
        for _ in range(runs):
            a, b = side_by_side(lambda i: ck.corrupt(x, mode, K=K, seed=3), lambda i: cls.apply(x, params), budget_s)
            c, _ = side_by_side(lambda i: cls.sample(x, rng=make_rng(3), K_target=K), None, budget_s / 2)
            assert b is not None
            diffs.append(1e3 * (a - b))
            totals.append(1e3 * a)
            samples.append(1e3 * c)
        row = {"mode": mode, "K": K, "corrupt_ms": _summary(totals), "fixed_ms": _summary(diffs),
               "mode_sample_ms": _summary(samples), "core_ms": _summary([d - m for d, m in zip(diffs, samples)])}
        row["target_met"] = row["fixed_ms"]["median"] <= FIXED_COST_TARGET_MS
        out.append(row)
    return out


def _fmt(s: dict[str, float], digits: int = 3) -> str:
    return f"{s['median']:.{digits}f} ({s['min']:.{digits}f}-{s['max']:.{digits}f})"


def _line(r: dict[str, Any]) -> str:
    ours = _fmt(r["ours_ms"])
    if "ratio" not in r:
        return f"| {r['size'][0]}x{r['size'][1]} | {r['mode'].split('/')[1]} | {r['case']} | {ours} | - | - | - | - |"
    if r.get("role") == "floor":
        verdict = "floor (no target)"
    else:
        verdict = "yes" if r["target_met"] and r["target_applies"] else ("n/a (theirs <= 0.3 ms)" if not r["target_applies"] else "**no**")
    return (f"| {r['size'][0]}x{r['size'][1]} | {r['mode'].split('/')[1]} | {r['case']} | {ours} | {r['counterpart']} | "
            f"{_fmt(r['theirs_ms'])} | {_fmt(r['ratio'], 2)} | {verdict} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="runs per figure; medians and spreads across them (default 3)")
    parser.add_argument("--budget-s", type=float, default=0.4, help="seconds of calls per side and run (default 0.4)")
    parser.add_argument("--sizes", nargs="*", default=None, help="HxW sizes (default 160x704 375x1242 900x1600)")
    parser.add_argument("--modes", nargs="*", default=None, help="only these camera modes (bare or qualified names)")
    parser.add_argument("--clock", choices=sorted(CLOCK), default="cpu",
                        help="cpu: process CPU time, robust to a loaded machine (default); wall: elapsed time")
    parser.add_argument("--json", dest="json_path", default=None, help="write the numbers to this JSON file")
    args = parser.parse_args()
    set_clock(args.clock)
    load_at_start = os.getloadavg()[0]
    cv2.setNumThreads(1)
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes] if args.sizes else list(SIZES)
    modes = [m for m in ck.modes() if m.startswith("camera/")]
    if args.modes:
        wanted = {ck.resolve_name(n if "/" in n else f"camera/{n}") for n in args.modes}
        modes = [m for m in modes if m in wanted]
    try:
        import albumentations as A
    except ImportError:
        A = None
    print(f"Camera modes, one thread, {args.clock} time, {args.runs} interleaved runs: median (min-max across runs).\n")
    print("| size | mode | case | ours, ms | albumentations counterpart | theirs, ms | ours / theirs | <= 0.5x? |")
    print("|---|---|---|---:|---|---:|---:|---|")
    rows = measure(sizes, modes, args.runs, args.budget_s, A)
    fixed = fixed_cost(args.runs, args.budget_s) if set(UNIFORM_MODES) <= set(modes) else []
    if fixed:
        print("\nFixed cost of ck.corrupt around the kernel (160 x 704; ck.corrupt minus the mode's apply on the same params):\n")
        print("| mode | ck.corrupt, ms | fixed cost, ms | <= 0.05 ms? | of which the mode's own sample, ms | the rest (core), ms |")
        print("|---|---:|---:|---|---:|---:|")
        for f in fixed:
            print(f"| {f['mode'].split('/')[1]} | {_fmt(f['corrupt_ms'])} | {_fmt(f['fixed_ms'])} | {'yes' if f['target_met'] else '**no**'} "
                  f"| {_fmt(f['mode_sample_ms'])} | {_fmt(f['core_ms'])} |")
    missed = [f"{r['mode']} {r['case']} at {r['size'][0]}x{r['size'][1]} vs {r['counterpart']}" for r in rows if r.get("target_met") is False]
    missed += [f"fixed cost of {f['mode']}" for f in fixed if not f["target_met"]]
    if A is None:
        print("\n(albumentations is not installed: no side-by-side figures; pip install 'corruptkit[bench]')")
    print("\ntargets: " + ("met" if not missed else "missed: " + "; ".join(missed)))
    if args.json_path:
        meta: dict[str, Any] = {"threads": 1, "clock": args.clock, "runs": args.runs, "budget_s": args.budget_s, "cv2": cv2.__version__,
                                "numpy": np.__version__, "cpus": os.cpu_count(), "loadavg_1min_at_start": load_at_start,
                                "loadavg_1min_at_end": os.getloadavg()[0],
                                "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE")}
        if A is not None:
            meta["albumentations"] = A.__version__
        Path(args.json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json_path).write_text(json.dumps({"meta": meta, "rows": rows, "fixed_cost": fixed, "missed": missed}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
