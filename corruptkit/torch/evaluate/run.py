"""Evaluate a trained VG-SAF on held-out scenes and write the tables, plots and claims.

    from corruptkit.torch.evaluate import EvalSettings, evaluate
    results = evaluate("runs/fusion", "runs/eval", EvalSettings(routes=8, frames=4))

Writes into ``out``:

- ``modes.{md,json,png}``: (a) Table II, every catalog mode in its upper severity tertile;
- ``attention.{md,json,png}``: (b) mean attention A_m vs K (K <= 90 %), camera / LiDAR / both corrupted;
- ``l1.{md,json,png}``: (c) median waypoint L1 vs K under none / local / trust / full;
- ``vwp.{md,json,png}``: (d) median V_wp vs K up to 100 %, beyond every graded training range;
- ``evaluation.json`` (everything above plus the claims) and ``evaluation.md`` (tables and plots).

The claims are booleans computed from the measurements with the paper's wording and no tolerance:

- ``v_ratio_3x_in_10_of_13``: Vbar / Vbar_clean >= 3 for at least 10 of the 13 modes;
- ``attention_monotone``: with one modality corrupted, its mean attention never rises from one K of
  the grid to the next (0-90 %) and the other modality's never falls, for both single-modality
  scenarios;
- ``l1_ordering``: at K = 50 % with both corrupted, median L1 full <= trust <= local <= none;
- ``vwp_rises``: with both corrupted, the median V_wp never falls along the K grid and ends above
  its clean value.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import corruptkit as ck
from corruptkit.fileio import atomic_write, png_bytes
from corruptkit.torch.config import ATTENTION_CONFIGS
from corruptkit.torch.evaluate.data import EvalScenes
from corruptkit.torch.evaluate.report import attention_plot, curves_markdown, l1_plot, modes_markdown, modes_plot, vwp_plot
from corruptkit.torch.evaluate.suite import forward_all, mode_table, sweep
from corruptkit.torch.train.experts import load_model

__all__ = ["EvalSettings", "evaluate", "claims", "TRAIN_K_MAX"]


def _train_k_max() -> float:
    # the highest graded training severity (modes whose training range is a single 100 % point,
    # the signal drops, are not graded)
    return max(s.train_K[1] for s in ck.catalog() if s.train_K[0] < s.train_K[1])


TRAIN_K_MAX = _train_k_max()


@dataclass(frozen=True)
class EvalSettings:
    """Size and seeds of an evaluation.

    Attributes:
        routes, frames: held-out routes and frames per route (routes * frames scenes).
        K_grid: severities of the generic-mask sweep, percent (0 = clean).
        schemes: generic mask schemes, pooled.
        seed: seed of the evaluation draws. scene_base: base of the evaluation seed pool.
        batch_size: frames per forward pass.
        device: torch device of the forward passes (``"cpu"``, ``"cuda"``).
    """

    routes: int = 8
    frames: int = 4
    K_grid: tuple[float, ...] = (0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
    schemes: tuple[str, ...] = ("uniform", "elliptical")
    seed: int = 0
    scene_base: int = 0
    batch_size: int = 8
    device: str = "cpu"


def _non_increasing(xs: list[float]) -> bool:
    return all(b <= a for a, b in zip(xs, xs[1:]))


def _non_decreasing(xs: list[float]) -> bool:
    return all(b >= a for a, b in zip(xs, xs[1:]))


def claims(rows: list[dict[str, Any]], sweep: dict[str, Any], *, attention_K_max: float = 90.0, l1_K: float = 50.0) -> dict[str, Any]:
    """The paper's qualitative claims, evaluated on the measurements (see the module docstring).

    Returns:
        dict with the four booleans and, under ``detail``, the numbers each was decided on.
    """
    ratios = {r["mode"]: r["v_ratio"] for r in rows}
    n3 = sum(1 for v in ratios.values() if math.isfinite(v) and v >= 3.0)

    def curve(scenario: str, stat: str, agg: str, K_max: float = math.inf) -> list[float]:
        c = sweep[scenario][stat]
        return [v for K, v in zip(c["K"], c[agg]) if K <= K_max]

    att = {
        "camera": {"A_rgb_falls": _non_increasing(curve("camera", "A_rgb", "mean", attention_K_max)), "A_lid_rises": _non_decreasing(curve("camera", "A_lid", "mean", attention_K_max))},
        "lidar": {"A_lid_falls": _non_increasing(curve("lidar", "A_lid", "mean", attention_K_max)), "A_rgb_rises": _non_decreasing(curve("lidar", "A_rgb", "mean", attention_K_max))},
    }
    Ks = sweep["both"]["l1_full"]["K"]
    i50 = int(np.argmin([abs(K - l1_K) for K in Ks]))
    l1 = {c: sweep["both"][f"l1_{c}"]["median"][i50] for c in ATTENTION_CONFIGS}
    vwp = curve("both", "V_wp", "median")
    return {
        "v_ratio_3x_in_10_of_13": n3 >= 10,
        "attention_monotone": all(all(v.values()) for v in att.values()),
        "l1_ordering": l1["full"] <= l1["trust"] <= l1["local"] <= l1["none"],
        "vwp_rises": _non_decreasing(vwp) and vwp[-1] > vwp[0],
        "detail": {
            "modes_at_least_3x": n3,
            "modes": len(ratios),
            "attention": att,
            "l1_at_K": Ks[i50],
            "l1_median_both": l1,
            "vwp_median_both": dict(zip([str(k) for k in sweep["both"]["V_wp"]["K"]], vwp)),
            "vwp_spearman_both": _spearman(sweep["both"]["V_wp"]["K"], vwp),
        },
    }


def _spearman(x: list[float], y: list[float]) -> float:
    from scipy.stats import spearmanr

    if len(x) < 3 or len(set(y)) < 2:  # undefined for a constant curve
        return float("nan")
    return float(spearmanr(x, y).statistic)


def evaluate(
    checkpoint_dir: str | Path,
    out: str | Path,
    settings: EvalSettings = EvalSettings(),
    *,
    progress: bool = True,
    scenes: EvalScenes | None = None,
    keep_frames: bool = False,
) -> dict[str, Any]:
    """Run the whole suite on the fusion run in ``checkpoint_dir`` and write it to ``out``.

    Args:
        checkpoint_dir: a fusion run folder (``corruptkit train --stage fusion --out DIR``).
        out: output folder (created).
        settings: sizes and seeds.
        progress: progress bars on stderr.
        scenes: a pre-built :class:`~corruptkit.torch.evaluate.data.EvalScenes` (default: from settings).
        keep_frames: also return (not write) the per-frame values under ``"per_frame"``:
            ``{"modes": {mode: {"Vbar": [...], "Vbar_clean": [...]}}, "sweep": {scenario: {stat:
            [[...] per K]}}}``, for intervals over scenes.

    Returns:
        the contents of ``evaluation.json`` (plus ``per_frame`` with ``keep_frames``).
    """
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model, run = load_model(checkpoint_dir)
    model.to(settings.device)
    if scenes is None:
        scenes = EvalScenes(settings.routes, settings.frames, model.config, base=settings.scene_base)
    with torch.no_grad():
        parts = []
        for start in range(0, len(scenes), settings.batch_size):
            items = [scenes[i] for i in range(start, min(len(scenes), start + settings.batch_size))]
            parts.append(forward_all(model, [it["image"] for it in items], [it["bev"] for it in items], [it["goal"] for it in items], [it["waypoints"] for it in items]))
        clean = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        rows = mode_table(model, scenes, seed=settings.seed, batch_size=settings.batch_size, progress=progress, clean=clean, per_frame=keep_frames)
        curves = sweep(
            model, scenes, settings.K_grid, schemes=settings.schemes, seed=settings.seed, batch_size=settings.batch_size, progress=progress, clean=clean,
            per_frame=keep_frames,
        )
    per_frame = {
        "modes": {r["mode"]: r.pop("per_frame") for r in rows if "per_frame" in r},
        "sweep": {sc: {st: c.pop("frames") for st, c in stats.items() if "frames" in c} for sc, stats in curves.items()},
    }
    verdict = claims(rows, curves)

    att_stats, l1_stats = ["A_rgb", "A_lid", "t_rgb"], [f"l1_{c}" for c in ATTENTION_CONFIGS]
    tables = {
        "modes": (modes_markdown(rows), rows, modes_plot(rows)),
        "attention": (curves_markdown(curves, att_stats, agg="mean", K_max=90.0), {s: {k: c[k] for k in att_stats} for s, c in curves.items()}, attention_plot(curves)),
        "l1": (curves_markdown(curves, l1_stats, agg="median", labels={f"l1_{c}": c for c in ATTENTION_CONFIGS}), {s: {k: c[k] for k in l1_stats} for s, c in curves.items()}, l1_plot(curves)),
        "vwp": (curves_markdown(curves, ["V_wp", "Vbar_rgb", "Vbar_lid"], agg="median"), {s: {k: c[k] for k in ("V_wp", "Vbar_rgb", "Vbar_lid")} for s, c in curves.items()}, vwp_plot(curves, TRAIN_K_MAX)),
    }
    for name, (md, data, img) in tables.items():
        atomic_write(out / f"{name}.md", md.encode())
        atomic_write(out / f"{name}.json", (json.dumps(data, indent=2) + "\n").encode())
        atomic_write(out / f"{name}.png", png_bytes(img))
    result = {
        "checkpoint": str(checkpoint_dir),
        "run": run,
        "settings": asdict(settings),
        "scenes": len(scenes),
        "train_K_max": TRAIN_K_MAX,
        "v_ratio": {r["mode"]: r["v_ratio"] for r in rows},
        "claims": verdict,
        "modes": rows,
        "curves": curves,
        "seconds": time.perf_counter() - t0,
    }
    atomic_write(out / "evaluation.json", (json.dumps(result, indent=2, default=str) + "\n").encode())
    atomic_write(out / "evaluation.md", _summary(result, {k: v[0] for k, v in tables.items()}).encode())
    if keep_frames:
        result["per_frame"] = per_frame
    return result


def _summary(result: dict[str, Any], md: dict[str, str]) -> str:
    c = result["claims"]
    lines = [
        f"# Evaluation of {result['checkpoint']}",
        "",
        f"{result['scenes']} held-out scenes ({result['settings']['routes']} routes x {result['settings']['frames']} frames), "
        f"generic schemes {', '.join(result['settings']['schemes'])}.",
        "",
        "| claim | holds |",
        "|---|---|",
        *[f"| {k} | {'yes' if c[k] else 'no'} |" for k in ("v_ratio_3x_in_10_of_13", "attention_monotone", "l1_ordering", "vwp_rises")],
        "",
        "## (a) Per-mode reliability response (Table II)",
        "",
        md["modes"],
        "![modes](modes.png)",
        "",
        "## (b) Mean attention vs K",
        "",
        "![attention](attention.png)",
        "",
        md["attention"],
        "## (c) Median waypoint L1 vs K",
        "",
        "![l1](l1.png)",
        "",
        md["l1"],
        "## (d) V_wp vs K",
        "",
        "![vwp](vwp.png)",
        "",
        md["vwp"],
    ]
    return "\n".join(lines) + "\n"
