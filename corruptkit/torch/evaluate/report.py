"""Tables (Markdown) and plots (PNG arrays) of the evaluation suite; no file I/O here."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from corruptkit.torch.config import ATTENTION_CONFIGS
from corruptkit.torch.evaluate.plot import PALETTE, Series, bar_plot, line_plot, side_by_side

__all__ = ["modes_markdown", "curves_markdown", "modes_plot", "attention_plot", "l1_plot", "vwp_plot", "SCENARIO_TITLES"]

SCENARIO_TITLES = {"camera": "camera corrupted", "lidar": "LiDAR corrupted", "both": "both corrupted"}


def _f(v: float, digits: int = 3) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.{digits}g}"


def modes_markdown(rows: list[dict[str, Any]]) -> str:
    """Table II as Markdown: mode, K, Vbar, Vbar/Vbar_clean, delta t (plus the K range sampled)."""
    lines = [
        "| modality / mode | K (%) | K range sampled (%) | Vbar | Vbar / Vbar_clean | delta t |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lo, hi = r["K_range"]
        clipped = f" ({r['K_clipped']} clipped)" if r.get("K_clipped") else ""
        lines.append(
            f"| {r['mode']} | {r['K']:.1f} | {lo:.0f}-{hi:.0f}{clipped} | {_f(r['Vbar'])} | {_f(r['v_ratio'])}x | {r['delta_t']:+.3f} |"
        )
    return "\n".join(lines) + "\n"


def curves_markdown(sweep: dict[str, Any], stats: list[str], *, agg: str, K_max: float | None = None, labels: dict[str, str] | None = None) -> str:
    """One Markdown table per scenario: K in rows, the given statistics in columns."""
    out = []
    for scenario, curves in sweep.items():
        Ks = curves[stats[0]]["K"]
        names = [labels.get(s, s) if labels else s for s in stats]
        out.append(f"**{SCENARIO_TITLES.get(scenario, scenario)}** ({agg} over frames)\n")
        out.append("| K (%) | " + " | ".join(names) + " |")
        out.append("|---:|" + "---:|" * len(stats))
        for i, K in enumerate(Ks):
            if K_max is not None and K > K_max:
                continue
            out.append(f"| {K:.0f} | " + " | ".join(_f(curves[s][agg][i], 4) for s in stats) + " |")
        out.append("")
    return "\n".join(out)


def modes_plot(rows: list[dict[str, Any]]) -> np.ndarray:
    """Bars of Vbar / Vbar_clean per mode (log axis) with the paper's 3x line."""
    colors = [PALETTE[0] if r["modality"] == "camera" else PALETTE[1] for r in rows]
    return bar_plot(
        [r["mode"] for r in rows],
        [r["v_ratio"] for r in rows],
        title="Vbar / Vbar_clean per mode (upper severity tertile)",
        xlabel="variance ratio (log scale); blue camera, orange LiDAR",
        colors=colors,
        reference=3.0,
        reference_label="3x",
        log_x=True,
        size=(640, 440),
    )


def attention_plot(sweep: dict[str, Any], K_max: float = 90.0) -> np.ndarray:
    """Mean attention A_rgb and A_lid vs K, one panel per scenario (Fig. attn_vs_K)."""
    panels = []
    for scenario, curves in sweep.items():
        keep = [i for i, K in enumerate(curves["A_rgb"]["K"]) if K <= K_max]
        Ks = [curves["A_rgb"]["K"][i] for i in keep]
        series = [
            Series("A_rgb", Ks, [curves["A_rgb"]["mean"][i] for i in keep], PALETTE[0]),
            Series("A_lid", Ks, [curves["A_lid"]["mean"][i] for i in keep], PALETTE[1]),
        ]
        panels.append(line_plot(series, title=SCENARIO_TITLES[scenario], xlabel="K (%)", ylabel="mean attention A_m", size=(420, 340)))
    return side_by_side(panels)


def l1_plot(sweep: dict[str, Any]) -> np.ndarray:
    """Median waypoint L1 vs K under none / local / trust / full, one panel per scenario (Fig. loss_vs_K)."""
    panels = []
    for scenario, curves in sweep.items():
        series = [Series(c, curves[f"l1_{c}"]["K"], curves[f"l1_{c}"]["median"], PALETTE[i]) for i, c in enumerate(ATTENTION_CONFIGS)]
        panels.append(line_plot(series, title=SCENARIO_TITLES[scenario], xlabel="K (%)", ylabel="median waypoint L1 (m), log scale", size=(420, 340), log_y=True))
    return side_by_side(panels)


def vwp_plot(sweep: dict[str, Any], train_max: float) -> np.ndarray:
    """Median V_wp vs K for the three scenarios; K above ``train_max`` lies beyond every graded
    training range."""
    series = [
        Series(SCENARIO_TITLES[s], c["V_wp"]["K"], c["V_wp"]["median"], PALETTE[i]) for i, (s, c) in enumerate(sweep.items())
    ]
    return line_plot(
        series,
        title=f"systemic uncertainty V_wp vs K (K > {train_max:.0f}%: beyond training ranges)",
        xlabel="K (%)",
        ylabel="median V_wp",
        size=(640, 380),
    )
