"""How honest the camera masks are: every camera mode's damage measured against its mask M.

Run: ``.venv/bin/python benchmarks/fidelity_camera.py [--seeds N] [--json PATH] [--no-native]``
(or ``benchmarks/fidelity.py``, which also runs the LiDAR part).

Frames: the built-in synthetic scene (``corruptkit.datasets.synthetic``, seed 0, 160 x 704) and the
real KITTI and nuScenes frames in ``../shared/data/real``, resized to 160 x 704 (INTER_AREA) and at
native size. Severities: each mode's training range (low, middle, high), its Table II K and its five
benchmark levels. Seeds 0..N-1; for a mode with variants (``params['variant']``) more seeds are drawn
until each variant has N. The measurements are those of :mod:`corruptkit.fidelity`:

- leakage: correlation of 7 x 7-blurred luma of clean and corrupted where M >= 0.995 (goal <= 0.2 for
  the modes whose M = 1 says the scene is hidden or lost: signal_drop in every variant,
  local_occlusion, local_exposure_pulse); the worst case over frames, K and seeds;
- damage vs M: mean |corrupted - clean| per M bin (0 at M = 0; the table gives the lowest and the
  highest non-empty bin, pooled over frames, seeds and K);
- invertibility of the global modes: RMSE after the best per-channel cubic tone map corrupted ->
  clean, at the Table II K and at the lowest K measured (night_lowlight's goal: >= 8 levels at K = 60
  on 160 x 704);
- same seed, higher K: sign agreement of the added noise between the training range's low and high
  K (goal >= 0.9 for local_noise and night_lowlight) and the share of the low-K mask the high-K mask
  still covers (goal 1.0 for the local modes);
- noise by intensity: the added noise's std (per unit M) in the shadows (the largest over clean-code
  bins below 128) over the highlights (mean over bins from 192 up); goal > 1 for the noise modes.

Prints a Markdown table and writes every number to ``benchmarks/results/fidelity_camera.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

import corruptkit as ck
from corruptkit import fidelity as F

ROOT = Path(__file__).resolve().parents[1]
REAL = (ROOT / ".." / "shared" / "data" / "real").resolve()
RESULTS = ROOT / "benchmarks" / "results" / "fidelity_camera.json"

#: Modes whose M = 1 claims the scene hidden or lost (the leakage goal applies).
LOST_MODES = ("camera/signal_drop", "camera/local_occlusion", "camera/local_exposure_pulse")
#: Modes that add sensor noise (sign agreement and noise-by-intensity goals).
NOISE_MODES = ("camera/local_noise", "camera/night_lowlight")
LEAKAGE_GOAL, SIGN_GOAL, NIGHT_RMSE_GOAL = 0.2, 0.9, 8.0


def frames(native: bool = True) -> dict[str, np.ndarray]:
    """name -> uint8 RGB frame: the synthetic scene and the real frames (160 x 704 and native)."""
    from corruptkit.datasets.synthetic import default_frame

    out = {"synthetic-160x704": default_frame().image}
    for name, rel in (("kitti", "kitti/000000/image_2.png"), ("nuscenes", "nuscenes/CAM_FRONT.jpg")):
        path = REAL / rel
        if not path.exists():
            continue
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise SystemExit(f"cannot read {path}")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        out[f"{name}-160x704"] = cv2.resize(rgb, (704, 160), interpolation=cv2.INTER_AREA)
        if native:
            out[f"{name}-native"] = rgb
    return out


def targets(mode: str) -> list[float]:
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K
    return sorted({lo, 0.5 * (lo + hi), hi, spec.eval_K, *spec.levels})


def seeds_for(x: np.ndarray, mode: str, n: int) -> list[int]:
    """Seeds 0.. until each variant the mode draws has ``n`` of them (at most 12 n seeds)."""
    picked: dict[Any, list[int]] = {}
    for seed in range(12 * n):
        variant = ck.corrupt(x, mode, seed=seed).params.get("variant")
        if len(picked.setdefault(variant, [])) < n:
            picked[variant].append(seed)
        if seed + 1 >= n and all(len(v) >= n for v in picked.values()):
            break
    return sorted(s for v in picked.values() for s in v)


def _shadow_highlight(rows: list[dict[str, float]]) -> float | None:
    shadows = [r["std"] for r in rows if r["hi"] < 128]
    highs = [r["std"] for r in rows if r["lo"] >= 192]
    if not shadows or not highs or np.mean(highs) == 0:
        return None
    return float(max(shadows) / np.mean(highs))


def measure_mode(mode: str, named: dict[str, np.ndarray], n_seeds: int) -> dict[str, Any]:
    """Every measurement of one mode over the frames, severities and seeds."""
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K
    runs: list[dict[str, Any]] = []
    damage_pool: dict[tuple[float, float], list[float]] = {}
    for fname, x in named.items():
        for seed in seeds_for(x, mode, n_seeds):
            results: dict[float, ck.Corruption] = {}
            for K in targets(mode):
                try:
                    results[K] = ck.corrupt(x, mode, K=K, seed=seed)
                except ck.SeverityError:
                    continue
            for K, r in results.items():
                row: dict[str, Any] = {"frame": fname, "seed": seed, "K": K, "variant": r.params.get("variant")}
                row["leakage"] = F.leakage(x, r.data, r.mask)
                bins = F.damage_by_mask(x, r.data, r.mask)
                row["damage_by_M"] = bins
                for q in bins:
                    damage_pool.setdefault((q["lo"], q["hi"]), []).append(q["damage"])
                if spec.scope == "global":
                    row["tone_rmse"] = F.tone_inversion_rmse(x, r.data)
                if mode in NOISE_MODES and K == spec.eval_K:
                    noise = F.added_noise(x, r.data, r.mask)
                    row["shadow_over_highlight"] = _shadow_highlight(F.noise_by_intensity(x, noise, r.mask))
                runs.append(row)
            if lo in results and hi in results and lo < hi:
                r_lo, r_hi = results[lo], results[hi]
                pair: dict[str, Any] = {"frame": fname, "seed": seed, "K": [lo, hi], "mask_superset": F.mask_superset(r_lo.mask, r_hi.mask)}
                if mode in NOISE_MODES:
                    n_lo, n_hi = F.added_noise(x, r_lo.data, r_lo.mask), F.added_noise(x, r_hi.data, r_hi.mask)
                    pair["sign_agreement"] = F.sign_agreement(n_lo, n_hi)
                runs.append(pair)
    if mode == "camera/night_lowlight":  # the issue's case: K = 60 on the 160 x 704 frames
        for fname, x in named.items():
            if fname.endswith("160x704"):
                for seed in range(n_seeds):
                    r = ck.corrupt(x, mode, K=60.0, seed=seed)
                    runs.append({"frame": fname, "seed": seed, "K": 60.0, "tone_rmse_K60": F.tone_inversion_rmse(x, r.data)})
    return {"mode": mode, "scope": spec.scope, "runs": runs, "summary": summarise(mode, runs, damage_pool)}


def _vals(runs: list[dict[str, Any]], key: str) -> list[float]:
    return [r[key] for r in runs if r.get(key) is not None]


def summarise(mode: str, runs: list[dict[str, Any]], pool: dict[tuple[float, float], list[float]]) -> dict[str, Any]:
    """Worst cases over frames, K and seeds, and whether each goal that applies holds."""
    leak = _vals(runs, "leakage")
    eval_K = ck.get_mode(mode).spec.eval_K
    evals = [r for r in runs if r.get("K") == eval_K]
    rmse_by_K: dict[float, list[float]] = {}
    for r in runs:
        if r.get("tone_rmse") is not None:
            rmse_by_K.setdefault(r["K"], []).append(r["tone_rmse"])
    by_variant: dict[str, float] = {}
    for r in runs:
        if r.get("leakage") is not None:
            v = str(r.get("variant"))
            by_variant[v] = max(by_variant.get(v, -1.0), r["leakage"])
    damage = {f"{lo:g}-{hi:g}": float(np.mean(v)) for (lo, hi), v in sorted(pool.items())}
    nonzero = [(k, v) for k, v in damage.items() if not k.startswith("0-")]
    s: dict[str, Any] = {
        "leakage_max": max(leak) if leak else None,
        "leakage_max_by_variant": by_variant,
        "damage_at_M0": damage.get("0-1e-06"),
        "damage_by_M": damage,
        "damage_lowest_bin": nonzero[0] if nonzero else None,
        "damage_highest_bin": nonzero[-1] if nonzero else None,
        "tone_rmse_min": min(_vals(evals, "tone_rmse")) if _vals(evals, "tone_rmse") else None,
        "tone_rmse_min_by_K": {f"{K:g}": min(v) for K, v in sorted(rmse_by_K.items())},
        "tone_rmse_K60_min": min(_vals(runs, "tone_rmse_K60")) if _vals(runs, "tone_rmse_K60") else None,
        "sign_agreement_min": min(_vals(runs, "sign_agreement")) if _vals(runs, "sign_agreement") else None,
        "mask_superset_min": min(_vals(runs, "mask_superset")) if _vals(runs, "mask_superset") else None,
        "shadow_over_highlight_min": min(_vals(runs, "shadow_over_highlight")) if _vals(runs, "shadow_over_highlight") else None,
    }
    goals: dict[str, bool] = {"untouched_at_M0": s["damage_at_M0"] in (None, 0.0)}
    if nonzero and len(nonzero) > 1:
        goals["damage_rises_with_M"] = nonzero[-1][1] > nonzero[0][1]
    if mode in LOST_MODES and s["leakage_max"] is not None:
        goals["leakage<=0.2"] = s["leakage_max"] <= LEAKAGE_GOAL
    if mode in NOISE_MODES:
        goals["sign_agreement>=0.9"] = (s["sign_agreement_min"] or 0.0) >= SIGN_GOAL
        goals["shadows>highlights"] = (s["shadow_over_highlight_min"] or 0.0) > 1.0
    if ck.get_mode(mode).spec.scope == "local":
        goals["mask_superset"] = (s["mask_superset_min"] or 0.0) >= 0.999
    if mode == "camera/night_lowlight":
        goals["tone_rmse_K60>=8"] = (s["tone_rmse_K60_min"] or 0.0) >= NIGHT_RMSE_GOAL
    s["goals"] = goals
    return s


def _fmt(v: Any, spec: str = ".2f") -> str:
    if v is None:
        return "-"
    if isinstance(v, tuple):
        return f"{v[1]:{spec}} (M {v[0]})"
    return f"{v:{spec}}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds per mode, frame and variant (default 3)")
    parser.add_argument("--json", dest="json_path", default=str(RESULTS), help="write the numbers here")
    parser.add_argument("--no-native", action="store_true", help="skip the real frames at native size")
    parser.add_argument("--modes", nargs="*", default=None, help="only these camera modes (bare or qualified)")
    args = parser.parse_args(argv)
    cv2.setNumThreads(1)
    named = frames(native=not args.no_native)
    chosen = [m for m in ck.modes() if m.startswith("camera/")]
    if args.modes:
        wanted = {ck.resolve_name(n if "/" in n else f"camera/{n}") for n in args.modes}
        chosen = [m for m in chosen if m in wanted]
    results = [measure_mode(m, named, args.seeds) for m in chosen]

    print(f"Camera mask fidelity over {', '.join(named)}; {args.seeds} seeds per frame and variant.\n")
    print(
        "| mode | leakage where M >= 0.995 (max) | damage at M = 0 | damage, lowest M bin | damage, highest M bin | cubic tone-map RMSE (min) | sign agreement, K lo -> hi (min) | mask superset (min) | noise shadows / highlights (min) | goals |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    failed = []
    for res in results:
        s = res["summary"]
        leak = _fmt(s["leakage_max"])
        if len(s["leakage_max_by_variant"]) > 1:
            leak += " (" + ", ".join(f"{k} {v:.2f}" for k, v in sorted(s["leakage_max_by_variant"].items())) + ")"
        rmse = _fmt(s["tone_rmse_min"], ".1f")
        by_K = s["tone_rmse_min_by_K"]
        if by_K and min(by_K, key=float) != f"{ck.get_mode(res['mode']).spec.eval_K:g}":
            low = min(by_K, key=float)
            rmse += f"; K={low}: {by_K[low]:.1f}"
        if s["tone_rmse_K60_min"] is not None:
            rmse += f"; K=60: {s['tone_rmse_K60_min']:.1f}"
        bad = [g for g, ok in s["goals"].items() if not ok]
        failed += [f"{res['mode']}: {g}" for g in bad]
        verdict = "all met" if not bad else "missed: " + ", ".join(bad)
        print(
            f"| {res['mode']} | {leak} | {_fmt(s['damage_at_M0'])} | {_fmt(s['damage_lowest_bin'], '.1f')} | "
            f"{_fmt(s['damage_highest_bin'], '.1f')} | {rmse} | {_fmt(s['sign_agreement_min'], '.3f')} | "
            f"{_fmt(s['mask_superset_min'], '.3f')} | {_fmt(s['shadow_over_highlight_min'])} | {verdict} |"
        )
    print("\ngoals: " + ("all met" if not failed else "missed: " + "; ".join(failed)))
    if args.json_path:
        path = Path(args.json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "frames": {k: list(v.shape) for k, v in named.items()},
            "seeds": args.seeds,
            "numpy": np.__version__,
            "cv2": cv2.__version__,
        }
        # per-run damage bins are pooled into each summary's damage_by_M; the runs keep the scalars
        slim = [{**res, "runs": [{k: v for k, v in r.items() if k != "damage_by_M"} for r in res["runs"]]} for res in results]
        path.write_text(json.dumps({"meta": meta, "modes": slim}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
