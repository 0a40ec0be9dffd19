"""Markdown report of benchmarks/replicate.py: claims with intervals and verdicts, Table II next to
the head-level statistic, the departures from the paper's letter with the literal readings' results,
the per-setting and shared-model L1 ablations, the side runs."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

CLAIM_TEXT = {
    "v_ratio_3x_in_10_of_13": "Vbar / Vbar_clean >= 3x for at least 10 of the 13 modes",
    "attention_monotone": "one modality corrupted (K <= 90 %): its mean attention falls, the other's rises",
    "l1_ordering": "K = 50 %, both corrupted: median L1 full <= trust <= local <= none",
    "vwp_rises": "both corrupted: median V_wp rises with K up to 100 %",
}


def ci(s: dict[str, Any] | None, fmt: str = "{:.2f}", unit: str = "") -> str:
    if s is None:
        return "n/a"
    lo, hi = s["ci"]
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return fmt.format(s["value"]) + unit
    return f"{fmt.format(s['value'])}{unit} [{fmt.format(lo)}, {fmt.format(hi)}]"


def verdict_text(v: dict[str, Any]) -> str:
    word = {"holds": "**holds**", "fails": "**fails**", "unresolved": "unresolved"}[v["verdict"]]
    return f"{word} ({100 * v['share_of_replicates']:.0f} % of resamples)"


def claim_rows(rep: dict[str, Any]) -> list[str]:
    c = rep["claims"]
    vr, att, l1, vwp = c["v_ratio_3x_in_10_of_13"], c["attention_monotone"], c["l1_ordering"], c["vwp_rises"]
    sh = rep["l1_shared_protocol"]
    a_l, a_c = att["lidar"], att["camera"]
    rows = [
        "| claim | paper | ours (95 % interval) | verdict |",
        "|---|---|---|---|",
        f"| {CLAIM_TEXT['v_ratio_3x_in_10_of_13']} | {vr['paper']} | {ci(vr['count_at_least_3x'], '{:.0f}')} of 13 modes at >= 3x | {verdict_text(vr)} |",
        f"| {CLAIM_TEXT['attention_monotone']}, LiDAR corrupted | A_lid 0.25 -> 0.01, A_rgb 0.50 -> 0.69 | A_lid {ci(a_l['A_lid']['start'], '{:.3f}')} -> {ci(a_l['A_lid']['end'], '{:.3f}')}; "
        f"A_rgb {ci(a_l['A_rgb']['start'], '{:.3f}')} -> {ci(a_l['A_rgb']['end'], '{:.3f}')} | A_lid falls: {verdict_text(a_l['A_lid']['with_tolerance'])}; A_rgb rises: {verdict_text(a_l['A_rgb']['with_tolerance'])} |",
        f"| {CLAIM_TEXT['attention_monotone']}, camera corrupted | A_rgb 0.50 -> 0.38, A_lid 0.25 -> 0.34 | A_rgb {ci(a_c['A_rgb']['start'], '{:.3f}')} -> {ci(a_c['A_rgb']['end'], '{:.3f}')}; "
        f"A_lid {ci(a_c['A_lid']['start'], '{:.3f}')} -> {ci(a_c['A_lid']['end'], '{:.3f}')} | A_rgb falls: {verdict_text(a_c['A_rgb']['with_tolerance'])}; A_lid rises: {verdict_text(a_c['A_lid']['with_tolerance'])} |",
        f"| {CLAIM_TEXT['attention_monotone']} (both scenarios together) | monotone | tolerance {100 * att['tolerance']:.0f} % of the clean value per step; strictly: {verdict_text(att['strict'])} | {verdict_text(att['with_tolerance'])} |",
        f"| {CLAIM_TEXT['l1_ordering']}, one fusion stage per setting | {l1['paper']} | " + ", ".join(f"{k} {ci(v, '{:.2f}', ' m')}" for k, v in l1["median_l1"].items()) + f" | {verdict_text(l1)} |",
        f"| the same, the paper's protocol (one model trained under full) | {sh['paper']} | " + ", ".join(f"{k} {ci(v, '{:.2f}', ' m')}" for k, v in sh["median_l1"].items()) + f" | {verdict_text(sh)} |",
        f"| {CLAIM_TEXT['vwp_rises']} | {vwp['paper']} | clean {ci(vwp['clean'])} -> K = 100 %: {ci(vwp['at_K_max'])}; Spearman {ci(vwp['spearman'])}; strictly: {verdict_text(vwp['strict'])} | {verdict_text(vwp['with_tolerance'])} |",
    ]
    return rows


def mode_rows(rep: dict[str, Any]) -> list[str]:
    rows = [
        "| mode | K (%) | Vbar / Vbar_clean (paper's pooled statistic) | paper | head level: V in M / V out of M | head level: V in M / same cells clean | delta t |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rep["modes"]:
        h = r["head"]
        rows.append(f"| {r['mode']} | {r['K']:.1f} | {ci(r['v_ratio'])}x | {r['paper']}x | {ci(h['in_vs_out'])} | {ci(h['in_vs_clean'])} | {r['delta_t']:+.3f} |")
    return rows


def departure_rows(rep: dict[str, Any]) -> list[str]:
    s = rep["settings"]
    side = rep["side_runs"]
    rows = [
        "| departure | the paper's letter | here | the literal reading's result |",
        "|---|---|---|---|",
    ]

    def lidar_ratios(name: str) -> str:
        t = side.get(f"table-{name}")
        if not t:
            return "not run"
        r, m = t["side"], t["main"]
        parts = [f"{k.split('/')[1]} {r['v_ratio'][k]:.2f}x (ours {m['v_ratio'][k]:.2f}x)" for k in r["v_ratio"]]
        q, qm = r["quality"], m["quality"]
        return ("Table II LiDAR ratios, seed 0: " + ", ".join(parts) + f"; clean centre recall {q['centre_recall']:.2f} (ours {qm['centre_recall']:.2f}), "
                f"n_det {r['normalisers']['det']:.3g} (ours {m['normalisers']['det']:.3g})")

    if s["supervision_variance"] == "none":
        rows.append("| heatmap logits supervised by the focal loss without the 1/V_det factor (`supervision_variance='none'`) | focal / V_det (S4, eq. gnll) | none | " + lidar_ratios("literal-supervision") + " |")
    if s["heatmap_het_reduction"] == "mean":
        rows.append("| heatmap variance attenuation a mean over cells (`heatmap_het_reduction='mean'`) | sum / af over the whole term (S4) | mean | " + lidar_ratios("literal-all") + " (both literal: focal / V_det and sum / af) |")
    sh, l1 = rep["l1_shared_protocol"], rep["claims"]["l1_ordering"]
    rows.append("| L1 ablation: one fusion stage trained per attention setting | one model evaluated under four settings (IV-D) | per setting | "
                + ", ".join(f"{k} {v['value']:.2f} m" for k, v in sh["median_l1"].items()) + f" ({sh['verdict']}; ours: {l1['verdict']}) |")
    att = rep["claims"]["attention_monotone"]
    rows.append(f"| monotonicity within a tolerance of {100 * att['tolerance']:.0f} % of the clean value per step | strictly monotone | tolerance | attention strictly: {att['strict']['verdict']}; "
                f"V_wp strictly: {rep['claims']['vwp_rises']['strict']['verdict']} |")
    rows.append("| scale: tiny config (0.07 M parameters), synthetic scenes, "
                f"{s['perception_epochs']}/140 perception and {s['fusion_epochs']}/100 fusion epochs, {s['samples']} training scenes, "
                f"{len(rep['seeds_finished'])} seeds, {s['routes']} x {s['frames']} held-out scenes | RegNetY experts, CARLA, 36 Longest6 routes, 3 runs | as stated | n/a |")
    return rows


def calibration_rows(rep: dict[str, Any]) -> list[str]:
    rows = ["| L_cal target | lambda_cal | n_seg_lid / n_det (clean means) | last-epoch cal_bev / cal_det | V in M / clean, geometric mean over LiDAR modes (sum / V_det) | centre recall |",
            "|---|---:|---|---|---|---:|"]
    for k, r in sorted(rep["side_runs"].items()):
        if not k.startswith("calib-"):
            continue
        n, e = r["normalisers"], r["last_epoch"]
        g, gd = r["geomean_in_vs_clean"], r["geomean_det_in_vs_clean"]
        rows.append(f"| {r['cal_target']} | x{r['lambda_cal_scale']:g} | {n['seg_lid']:.3g} / {n['det']:.3g} | {e['cal_bev']:.3f} / {e['cal_det']:.3f} | "
                    f"{'n/a' if g is None else f'{g:.2f}'} / {'n/a' if gd is None else f'{gd:.2f}'} | {r['quality']['centre_recall']:.2f} |")
    return rows


def camera_diag_rows(rep: dict[str, Any]) -> list[str]:
    d = rep["side_runs"].get("camera-diag")
    if not d:
        return ["(not run)"]

    def f(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.2f}"

    rows = ["| source | fill / variant | K (%) | worst-case pooled Vbar / clean (the paper's) | mean V / clean (no pooling) | head V / clean: inside M | boundary | outside |",
            "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in d["rows"]:
        rows.append(f"| {r['source']} | {r['fill']} | {r['K']:.0f} | {f(r['pooled_ratio'])} | {f(r['mean_ratio'])} | {f(r['inside'])} | {f(r['boundary'])} | {f(r['outside'])} |")
    rows += ["", "Constant frames (the expert's output on a flat image, relative to the clean frames): "
             + ", ".join(f"level {k}: mean V {v['mean_ratio']:.2f}x, pooled {v['pooled_ratio']:.2f}x" for k, v in d["constant_frames"].items())]
    return rows


def gradient_rows(rep: dict[str, Any]) -> list[str]:
    """Gradient norm of each LiDAR loss term in the shared layers, per expert (seed 0)."""
    cols: list[tuple[str, dict[str, float]]] = []
    for key in ("table-literal-supervision", "table-literal-all"):
        t = rep["side_runs"].get(key)
        if not t:
            continue
        if not cols:
            for name, g in t["main"].get("gradient_split", {}).items():
                cols.append((f"ours ({name.replace('_', ' ')})", g))
        for name, g in t["side"].get("gradient_split", {}).items():
            cols.append((f"{key.removeprefix('table-')} ({name.replace('_', ' ')})", g))
    if not cols:
        return ["(not run)"]
    terms = [k for k in cols[0][1] if k != "mean_V_det_clean"]
    rows = ["| term | " + " | ".join(c for c, _ in cols) + " |", "|---|" + "---:|" * len(cols)]
    for k in terms:
        rows.append(f"| {k} | " + " | ".join(f"{g[k]:.3g}" for _, g in cols) + " |")
    rows.append("| clean mean V_det | " + " | ".join(f"{g['mean_V_det_clean']:.3g}" for _, g in cols) + " |")
    return rows


def l1_rows(rep: dict[str, Any]) -> list[str]:
    c = rep["l1_curves"]
    K = c["full"]["K"]
    rows = ["| K (%) | " + " | ".join(f"{s} (per setting)" for s in c) + " | " + " | ".join(f"{s} (shared)" for s in c) + " |",
            "|---:|" + "---:|" * (2 * len(c))]
    for i, k in enumerate(K):
        rows.append(f"| {k:.0f} | " + " | ".join(f"{c[s]['median_per_model'][i]:.2f}" for s in c) + " | " + " | ".join(f"{c[s]['median_shared'][i]:.2f}" for s in c) + " |")
    return rows


def training_rows(rep: dict[str, Any]) -> list[str]:
    rows = ["| run | steps | wall (s) | CPU (s) | normalisers |", "|---|---:|---:|---:|---|"]
    for k, r in rep["training"].items():
        norms = ", ".join(f"{a} {b:.3g}" for a, b in (r.get("normalisers") or {}).items())
        rows.append(f"| {k} | {r.get('steps', '')} | {r['wall_s']:.0f} | {r['cpu_s']:.0f} | {norms} |")
    return rows


def write(out: Path, rep: dict[str, Any]) -> None:
    s = rep["settings"]
    partial = "" if len(rep["seeds_finished"]) == rep["seeds_planned"] else (
        f"\n**Partial run:** {len(rep['seeds_finished'])} of {rep['seeds_planned']} seeds finished their evaluation "
        f"({rep['tasks_finished']} of {rep['tasks_planned']} tasks); everything below is computed from those.\n")
    lines = [
        "# VG-SAF small-scale replication v2 (tiny config, synthetic scenes)",
        "",
        f"Command: `.venv/bin/python benchmarks/replicate.py --out {s['out']} --preset {s['preset']}` ({s['workers']} workers x {s['threads']} thread(s), "
        f"device {s['device']}). Seeds {rep['seeds_finished']}; {s['samples']} training scenes; perception epochs {s['perception_epochs']} of the paper's 140, "
        f"fusion {s['fusion_epochs']} of 100; {s['routes']} x {s['frames']} held-out scenes; heatmap supervision `{s['supervision_variance']}`, "
        f"reduction `{s['heatmap_het_reduction']}`. Wall time **{rep['wall_minutes']:.1f} min** ({rep['cpu_minutes']:.1f} CPU min; "
        f"load average at the end {rep['machine']['loadavg_at_end']}).",
        partial,
        "Intervals: 95 % percentile bootstrap over training seeds and held-out routes (a route's frames together; "
        "`benchmarks/replication_stats.py`). Verdict **holds** / **fails** when the point estimate and at least 95 % of the resamples agree, else unresolved.",
        "",
        "## The paper's claims",
        "",
        *claim_rows(rep),
        "",
        "## (a) Per-mode reliability response (Table II) and the head-level statistic",
        "",
        "The paper's statistic (pooled worst-case Vbar, frame mean, noisy / clean) beside a head-level one: the expert's normalised variance "
        "V = sum of V_head / n_head at head resolution, mask-weighted inside vs outside the damage of the same frames, and inside the damage vs the same cells clean.",
        "",
        *mode_rows(rep),
        "",
        "![modes](modes.png)",
        "",
        "## Departures from the paper's letter",
        "",
        *departure_rows(rep),
        "",
        "## Why the LiDAR variance barely responds: the gradient of each loss term in the shared layers",
        "",
        "One Phase-4 dual batch of 8 training scenes, seed 0, each trained LiDAR expert (`replication_tasks.gradient_split`): the norm of each term's "
        "gradient in the backbone and pyramid. Global gradient clipping rescales all of them by one factor and AdamW is invariant to such a rescale, "
        "so only their ratios matter.",
        "",
        *gradient_rows(rep),
        "",
        "## (c) Median waypoint L1 (m) vs K, both corrupted",
        "",
        *l1_rows(rep),
        "",
        "![l1 (seed 0, shared protocol)](l1.png)",
        "",
        "## (b) and (d)",
        "",
        "![attention (seed 0)](attention.png)",
        "",
        "![vwp (seed 0)](vwp.png)",
        "",
        "## Side run: an anchored L_cal target",
        "",
        *calibration_rows(rep),
        "",
        "## Side run: the camera variance at K = 100 %",
        "",
        *camera_diag_rows(rep),
        "",
        "## Runs",
        "",
        *training_rows(rep),
        "",
    ]
    (out / "report.md").write_text("\n".join(lines) + "\n", "utf-8")
