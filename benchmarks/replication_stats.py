"""Claims with uncertainty for benchmarks/replicate.py: a two-level bootstrap over training seeds
and held-out routes, weighted means and medians, and the paper's four claims with a stated tolerance.

Resampling unit: a run (training seed) and, inside it, a held-out route. The frames of a route share
its scene and its route-persistent corruption, so they are resampled together (a cluster bootstrap);
each replicate draws the seeds with replacement and, for each drawn seed, the routes with
replacement. One set of replicate weights is drawn once and shared by every statistic, so a claim
that combines several statistics (an ordering, a monotone curve) is decided per replicate on
consistent numbers, and "holds in p % of the replicates" is meaningful.

Verdicts: **holds** when the claim holds on the point estimate and in at least 95 % of the
replicates; **fails** when it fails on the point estimate and holds in at most 5 %; otherwise
**unresolved** (with that percentage). Intervals are 95 % percentile intervals.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: A step against a claimed direction smaller than this share of the curve's clean value is noise.
MONOTONE_TOL = 0.02
#: Confidence of the percentile intervals and of the verdicts.
LEVEL = 0.95


class Bootstrap:
    """Replicate weights over (seed, route) for ``n_seeds`` runs of ``routes`` held-out routes.

    Args:
        n_seeds: training runs pooled. routes: held-out routes per run (the same routes in each run).
        frames: frames per route (scenes are route-major: scene i belongs to route i // frames).
        n: number of replicates. seed: seed of the resampling.
    """

    def __init__(self, n_seeds: int, routes: int, frames: int, *, n: int = 1000, seed: int = 0) -> None:
        rng = np.random.default_rng([int(seed), 0xB007])
        self.n_seeds, self.routes, self.frames, self.n = n_seeds, routes, frames, n
        w = np.zeros((n, n_seeds, routes), np.float64)
        for b in range(n):
            for s in rng.integers(0, n_seeds, n_seeds):
                w[b, s] += np.bincount(rng.integers(0, routes, routes), minlength=routes)
        self.weights = w  # (B, seeds, routes)

    def entry_weights(self, n_entries: int) -> np.ndarray:
        """(B + 1, seeds, n_entries) weights for per-seed arrays of ``n_entries`` values laid out as
        repeats of the scene order (e.g. one block per mask scheme); row 0 is the point estimate."""
        scenes = self.routes * self.frames
        if n_entries % scenes:
            raise ValueError(f"n_entries must be a multiple of the {scenes} held-out scenes; got {n_entries}")
        route = (np.arange(n_entries) % scenes) // self.frames
        ones = np.ones((1, self.n_seeds, n_entries))
        return np.concatenate([ones, self.weights[:, :, route]], 0)


def weighted_mean(values: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(B + 1,) means of ``values`` (seeds, n) under weights (B + 1, seeds, n)."""
    return (w * values[None]).sum((1, 2)) / w.sum((1, 2))


def weighted_median(values: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(B + 1,) medians of ``values`` (seeds, n) under integer weights (B + 1, seeds, n); the
    lower/upper middle are averaged like ``np.median`` when the total weight is even."""
    flat = values.reshape(-1)
    order = np.argsort(flat, kind="stable")
    v = flat[order]
    ws = w.reshape(w.shape[0], -1)[:, order]
    cum = np.cumsum(ws, 1)
    total = cum[:, -1]
    lo = np.array([np.searchsorted(c, t / 2.0, side="left") for c, t in zip(cum, total)])
    hi = np.array([np.searchsorted(c, t / 2.0, side="right") for c, t in zip(cum, total)])
    hi = np.minimum(hi, len(v) - 1)
    even = (total % 2 == 0) & (np.take_along_axis(cum, lo[:, None], 1)[:, 0] == total / 2.0)
    return np.where(even, (v[lo] + v[hi]) / 2.0, v[lo])


def interval(x: np.ndarray) -> list[float]:
    """The percentile interval of the replicates ``x[1:]``."""
    a = (1.0 - LEVEL) / 2.0
    rep = x[1:][np.isfinite(x[1:])]
    if rep.size == 0:
        return [float("nan"), float("nan")]
    return [float(np.quantile(rep, a)), float(np.quantile(rep, 1.0 - a))]


def summary(x: np.ndarray) -> dict[str, Any]:
    """Point estimate and interval of a (B + 1,) statistic."""
    return {"value": float(x[0]), "ci": interval(x)}


def verdict(holds: np.ndarray) -> dict[str, Any]:
    """Verdict of a (B + 1,) boolean claim (row 0 the point estimate)."""
    share = float(np.mean(holds[1:])) if holds.size > 1 else float(holds[0])
    if holds[0] and share >= LEVEL:
        word = "holds"
    elif not holds[0] and share <= 1.0 - LEVEL:
        word = "fails"
    else:
        word = "unresolved"
    return {"verdict": word, "point": bool(holds[0]), "share_of_replicates": share}


def monotone(curve: np.ndarray, direction: int, tol: float) -> np.ndarray:
    """Per replicate, whether ``curve`` (B + 1, K) never moves against ``direction`` (-1 falls,
    +1 rises) by more than ``tol`` times its clean value (column 0)."""
    steps = np.diff(curve, axis=1) * direction
    return np.all(steps >= -tol * np.abs(curve[:, :1]), axis=1)


# ----------------------------------------------------------------------------- the four claims
def v_ratio_claim(per_seed_modes: Sequence[dict[str, dict[str, list[float]]]], boot: Bootstrap, paper: dict[str, float]) -> dict[str, Any]:
    """Table II: per mode Vbar / Vbar_clean pooled over runs and frames; at least 10 of 13 >= 3x."""
    modes = list(per_seed_modes[0])
    ratios = {}
    for m in modes:
        v = np.array([s[m]["Vbar"] for s in per_seed_modes])
        c = np.array([s[m]["Vbar_clean"] for s in per_seed_modes])
        w = boot.entry_weights(v.shape[1])
        ratios[m] = (w * v[None]).sum((1, 2)) / (w * c[None]).sum((1, 2))
    count = np.sum([r >= 3.0 for r in ratios.values()], axis=0)
    return {
        "paper": f"{sum(1 for v in paper.values() if v >= 3.0)} of 13 modes >= 3x (Table II; the text: 12 of 13 >= 3.2x)",
        "modes": {m: summary(r) for m, r in ratios.items()},
        "count_at_least_3x": summary(count.astype(float)),
        **verdict(count >= 10),
    }


def _curve(frames: Sequence[Sequence[Sequence[float]]], boot: Bootstrap, agg: Callable[[np.ndarray, np.ndarray], np.ndarray], K_idx: Sequence[int]) -> np.ndarray:
    # frames: per seed, per K, the per-frame values -> (B + 1, len(K_idx))
    cols = []
    for k in K_idx:
        v = np.array([s[k] for s in frames])
        cols.append(agg(v, boot.entry_weights(v.shape[1])))
    return np.stack(cols, 1)


def attention_claim(per_seed_sweep: Sequence[dict[str, Any]], K: Sequence[float], boot: Bootstrap, *, K_max: float = 90.0, tol: float = MONOTONE_TOL) -> dict[str, Any]:
    """With one modality corrupted (K <= 90 %), its mean attention falls and the other's rises."""
    idx = [i for i, k in enumerate(K) if k <= K_max]
    out: dict[str, Any] = {"paper": "LiDAR corrupted: A_lid 0.25 -> 0.01, A_rgb 0.50 -> 0.69; camera corrupted: A_rgb 0.50 -> 0.38, A_lid 0.25 -> 0.34", "tolerance": tol, "K": [K[i] for i in idx]}
    strict_all = np.ones(boot.n + 1, bool)
    tol_all = np.ones(boot.n + 1, bool)
    for scenario, falls, rises in (("camera", "A_rgb", "A_lid"), ("lidar", "A_lid", "A_rgb")):
        part = {}
        for stat, direction in ((falls, -1), (rises, +1)):
            curve = _curve([s[scenario][stat] for s in per_seed_sweep], boot, weighted_mean, idx)
            strict, tolerant = monotone(curve, direction, 0.0), monotone(curve, direction, tol)
            strict_all &= strict
            tol_all &= tolerant
            worst = (np.diff(curve, axis=1) * -direction).max(1)  # the largest step against the claim
            part[stat] = {
                "direction": "falls" if direction < 0 else "rises",
                "curve": [float(x) for x in curve[0]],
                "start": summary(curve[:, 0]),
                "end": summary(curve[:, -1]),
                "worst_step_against": summary(worst),
                "strict": verdict(strict),
                "with_tolerance": verdict(tolerant),
            }
        out[scenario] = part
    out["strict"] = verdict(strict_all)
    out["with_tolerance"] = verdict(tol_all)
    out.update(out["with_tolerance"])
    return out


def l1_claim(per_seed_l1: dict[str, Sequence[Sequence[float]]], boot: Bootstrap, label: str) -> dict[str, Any]:
    """At K = 50 %, both corrupted: median L1 full <= trust <= local <= none (``per_seed_l1``:
    setting -> per seed, the per-frame L1 at that K)."""
    med = {c: weighted_median(np.array(v), boot.entry_weights(len(v[0]))) for c, v in per_seed_l1.items()}
    holds = (med["full"] <= med["trust"]) & (med["trust"] <= med["local"]) & (med["local"] <= med["none"])
    return {
        "protocol": label,
        "paper": "none ~1.3 m > local ~0.67 m > trust ~0.4 m > full ~0.3 m (both corrupted, K ~ 50 %)",
        "median_l1": {c: summary(m) for c, m in med.items()},
        "full_minus_trust": summary(med["full"] - med["trust"]),
        **verdict(holds),
    }


def vwp_claim(per_seed_vwp: Sequence[Sequence[Sequence[float]]], K: Sequence[float], boot: Bootstrap, *, tol: float = MONOTONE_TOL) -> dict[str, Any]:
    """With both corrupted, the median V_wp never falls along the K grid (strictly, or by more than
    ``tol`` of its clean value) and ends above its clean value."""
    curve = _curve(per_seed_vwp, boot, weighted_median, range(len(K)))
    ends_higher = curve[:, -1] > curve[:, 0]
    strict = monotone(curve, +1, 0.0) & ends_higher
    tolerant = monotone(curve, +1, tol) & ends_higher
    rho = np.array([_spearman(np.asarray(K, float), c) for c in curve])
    return {
        "paper": "V_wp rises with K (no number given)",
        "K": list(K),
        "curve": [float(x) for x in curve[0]],
        "clean": summary(curve[:, 0]),
        "at_K_max": summary(curve[:, -1]),
        "spearman": summary(rho),
        "tolerance": tol,
        "strict": verdict(strict),
        "with_tolerance": verdict(tolerant),
        **verdict(tolerant),
    }


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    if len(set(y.tolist())) < 2:
        return float("nan")
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


def head_ratio_summary(per_seed_rows: Sequence[Sequence[dict[str, Any]]], boot: Bootstrap, name: str = "V") -> dict[str, dict[str, Any]]:
    """Per mode, the head-level mask-weighted ratios (in vs out, in vs clean) pooled over runs."""
    out = {}
    for i, row in enumerate(per_seed_rows[0]):
        sums = np.array([rows[i][name]["sums"] for rows in per_seed_rows])  # (seeds, frames, 5)
        w = boot.entry_weights(sums.shape[1])
        tot = np.einsum("bsf,sfk->bk", w, sums)
        cells = sums[..., 1] + sums[..., 3]
        intact = float(sums[..., 3].sum() / cells.sum()) if cells.sum() > 0 else 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            in_out = (tot[:, 0] / tot[:, 1]) / (tot[:, 2] / tot[:, 3])
            in_clean = tot[:, 0] / tot[:, 4]
        out[row["mode"]] = {
            "in_vs_out": summary(in_out) if intact >= 0.01 and all(math.isfinite(x) for x in in_out[:1]) else None,
            "in_vs_clean": summary(in_clean),
        }
    return out
