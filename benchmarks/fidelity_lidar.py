"""How honest the LiDAR masks are: BEV vs point agreement, damage per unit of mask, false returns'
ranges and M == 0 violations, per mode, on real scans and the synthetic scene.

Run: ``.venv/bin/python benchmarks/fidelity_lidar.py [--seeds N] [--json PATH] [--pictures DIR]``
(also run by ``benchmarks/fidelity.py``). Frames: KITTI 000000 and the nuScenes LIDAR_TOP sample
from ../shared/data/real when present (each source's own ground z), and the built-in synthetic scene.
For every LiDAR mode, every catalog level (K) and ``--seeds`` seeds:

- BEV form on the frame's clean BEV: changed cells per unit of sum(M), M == 0 violations, and (for
  the modes that add near-sensor false returns) the share of false returns within 3 m;
- point form on the cloud (``ground_z`` from the source): the same on its encoded BEV against the
  clean encoding, and its agreement with the BEV form replayed on the same params (occupancy IoU,
  share of the clean occupied cells each form empties).

Prints a Markdown table (medians over levels and seeds, per mode, form and frame) and writes
``benchmarks/results/fidelity_lidar.json``; ``--pictures DIR`` also draws, per mode, the KITTI scan's
clean BEV, the BEV form, the point form and the mask side by side (docs/img/lidar_<mode>_forms.png).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

import corruptkit as ck
from corruptkit import fidelity_lidar as fl
from corruptkit.datasets.bev import encode_bev

ROOT = Path(__file__).resolve().parents[1]
REAL = (ROOT / ".." / "shared" / "data" / "real").resolve()
OUT = ROOT / "benchmarks" / "results" / "fidelity_lidar.json"
NEAR_M = 3.0
#: Modes whose false returns physics puts near the sensor (backscatter, mud on the dome).
NEAR_MODES = ("lidar/range_dropout", "lidar/frustum_occlusion")


def frames() -> list[tuple[str, np.ndarray, float]]:
    """(name, points, ground_z) of the scans measured here."""
    from corruptkit.datasets import open_source

    out = []
    for kind in ("kitti", "nuscenes"):
        if (REAL / kind).exists():
            f = open_source(f"{kind}:{REAL / kind}")[0]
            out.append((kind, f.points, float(f.ground_z)))
    from corruptkit.datasets.synthetic import default_frame

    f = default_frame()
    out.append(("synthetic", f.points, float(f.ground_z)))
    return out


def measure(name: str, pts: np.ndarray, ground_z: float, mode: str, K: float, seed: int) -> list[dict[str, Any]]:
    """The rows (one per form) of one corruption of one frame."""
    clean_bev = encode_bev(pts, ground_z=ground_z)[0]
    rows = []
    r = ck.corrupt(clean_bev, mode, K=K, seed=seed)
    fr = fl.false_return_ranges(clean_bev, r)
    rows.append({
        "frame": name, "mode": mode, "form": "bev", "K_target": K, "seed": seed, "K": r.K,
        "changed_per_mass": fl.changed_per_mass(clean_bev, r.data, r.mask),
        "m0_violations": fl.m0_violations(clean_bev, r.data, r.mask),
        "false_returns": int(fr.size), "false_within_3m": fl.share_within(fr, NEAR_M),
    })
    if "points" in ck.get_mode(mode).inputs:
        rp = ck.corrupt(pts, mode, K=K, seed=seed, ground_z=ground_z)
        bev_p = rp.extras["bev"]
        fr = fl.false_return_ranges(pts, rp)
        rows.append({
            "frame": name, "mode": mode, "form": "points", "K_target": K, "seed": seed, "K": rp.K,
            "changed_per_mass": fl.changed_per_mass(clean_bev, bev_p, rp.mask),
            "m0_violations": fl.m0_violations(clean_bev, bev_p, rp.mask),
            "false_returns": int(fr.size), "false_within_3m": fl.share_within(fr, NEAR_M),
            **fl.bev_point_agreement(pts, rp, ground_z),
        })
    return rows


def _median(values: list[float]) -> float:
    vals = [v for v in values if v == v]  # drop nan
    return statistics.median(vals) if vals else float("nan")


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Medians over levels and seeds per (mode, form, frame); violations summed."""
    keys = sorted({(r["mode"], r["form"], r["frame"]) for r in rows})
    out = []
    for mode, form, frame in keys:
        sel = [r for r in rows if (r["mode"], r["form"], r["frame"]) == (mode, form, frame)]
        fr_total = sum(r["false_returns"] for r in sel)
        near = sum(r["false_within_3m"] * r["false_returns"] for r in sel if r["false_returns"])
        s: dict[str, Any] = {
            "mode": mode, "form": form, "frame": frame, "runs": len(sel),
            "changed_per_mass": _median([r["changed_per_mass"] for r in sel]),
            "m0_violations": int(sum(r["m0_violations"] for r in sel)),
            "false_returns": fr_total,
            "false_within_3m": near / fr_total if fr_total else float("nan"),
        }
        if form == "points":
            s["iou"] = _median([r["iou"] for r in sel])
            s["iou_min"] = min(r["iou"] for r in sel)
            s["lost_points"] = _median([r["lost_points"] for r in sel])
            s["lost_bev"] = _median([r["lost_bev"] for r in sel])
            s["lost_rel_diff_max"] = max((r["lost_rel_diff"] for r in sel if r["lost_rel_diff"] == r["lost_rel_diff"]), default=float("nan"))
        out.append(s)
    return out


def _fmt(v: Any, spec: str = ".3f") -> str:
    if isinstance(v, float):
        return "-" if v != v else format(v, spec)
    return str(v)


def table(summary: list[dict[str, Any]]) -> str:
    lines = [
        "| mode | frame | changed cells / sum(M), BEV / points | M == 0 violations, BEV / points | false returns within 3 m, BEV / points | occupancy IoU BEV vs points (min) | lost occupied cells, points / BEV (max rel. diff) |",
        "|---|---|---|---|---|---|---|",
    ]
    by = {(s["mode"], s["frame"], s["form"]): s for s in summary}
    for mode, frame in sorted({(s["mode"], s["frame"]) for s in summary}):
        b, p = by.get((mode, frame, "bev")), by.get((mode, frame, "points"))
        near = mode in NEAR_MODES

        def both(key: str, spec: str = ".3f") -> str:
            return f"{_fmt(b[key], spec) if b else '-'} / {_fmt(p[key], spec) if p else '-'}"

        falses = (f"{_fmt(b['false_within_3m'], '.2f')} ({b['false_returns']}) / {_fmt(p['false_within_3m'], '.2f') if p else '-'} ({p['false_returns'] if p else '-'})" if near and b else "-")
        agree = f"{_fmt(p['iou'])} ({_fmt(p['iou_min'])})" if p else "-"
        lost = f"{_fmt(p['lost_points'])} / {_fmt(p['lost_bev'])} ({_fmt(p['lost_rel_diff_max'], '.2f')})" if p else "-"
        lines.append(f"| {mode} | {frame} | {both('changed_per_mass')} | {both('m0_violations', 'd')} | {falses} | {agree} | {lost} |")
    return "\n".join(lines)


def pictures(out_dir: Path, pts: np.ndarray, ground_z: float, seed: int = 0) -> list[str]:
    """Per mode: clean BEV | BEV form | point form (encoded) | mask, at the mode's Table II K."""
    import cv2

    from corruptkit import viz

    out_dir.mkdir(parents=True, exist_ok=True)
    clean = encode_bev(pts, ground_z=ground_z)[0]
    written = []
    for spec in ck.catalog("lidar"):
        mode, K = spec.qualified, spec.eval_K
        rb = ck.corrupt(clean, mode, K=K, seed=seed)
        images = [viz.bev_image(clean), viz.bev_image(rb.data)]
        labels = ["clean (KITTI 000000)", f"BEV form, K={rb.K:.1f}"]
        if "points" in ck.get_mode(mode).inputs:
            rp = ck.corrupt(pts, mode, K=K, seed=seed, ground_z=ground_z)
            images.append(viz.bev_image(rp.extras["bev"]))
            labels.append(f"point form, K={rp.K:.1f}")
        images.append(viz.mask_heatmap(rb.mask))
        labels.append("mask M")
        img = viz.panel(images, labels)
        path = out_dir / f"lidar_{spec.name}_forms.png"
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        written.append(str(path))
    return written


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds per mode and level")
    parser.add_argument("--json", default=str(OUT), help="write the results here")
    parser.add_argument("--pictures", default=None, help="also draw the per-mode BEV / point pictures into this folder")
    args = parser.parse_args(sys.argv[1:])
    rows: list[dict[str, Any]] = []
    scans = frames()
    for name, pts, g in scans:
        for spec in ck.catalog("lidar"):
            for K in spec.levels:
                for seed in range(args.seeds):
                    rows.extend(measure(name, pts, g, spec.qualified, float(K), seed))
    summary = summarise(rows)
    print(f"LiDAR mask fidelity: {', '.join(n for n, _, _ in scans)}; each catalog level, {args.seeds} seeds; medians\n")
    print(table(summary))
    bad = sum(s["m0_violations"] for s in summary)
    print(f"\nM == 0 violations in all runs: {bad}")
    result = {"frames": [n for n, _, _ in scans], "seeds": args.seeds, "summary": summary, "runs": rows}
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1, allow_nan=True))
    if args.pictures:
        kitti = [s for s in scans if s[0] == "kitti"]
        if kitti:
            for path in pictures(Path(args.pictures), kitti[0][1], kitti[0][2]):
                print(f"wrote {path}")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
