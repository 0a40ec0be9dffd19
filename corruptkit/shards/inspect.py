"""Summaries of a generated dataset: rows per split / modality / mode, K statistics, K histograms.

Only the scalar columns are read, so summarising is fast whatever the payload size. Histograms are
drawn with OpenCV (no matplotlib): one PNG per (split, mode), 2.5 pp bins over 0-100 %.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from corruptkit.shards.manifest import find_manifests, read_manifest

__all__ = ["summarise", "write_histograms", "BIN_PP"]

#: Histogram bin width, percentage points.
BIN_PP = 2.5


def _K_by_group(path: str | Path) -> dict[tuple[str, str, str], np.ndarray]:
    import pyarrow.parquet as pq

    groups: dict[tuple[str, str, str], list[float]] = {}
    for folder in find_manifests(path):
        m = read_manifest(folder)
        for s in m["shards"]:
            t = pq.read_table(folder / s["name"], columns=["split", "modality", "mode", "K"]).to_pydict()
            for sp, mo, md, k in zip(t["split"], t["modality"], t["mode"], t["K"]):
                groups.setdefault((sp, mo, md), []).append(k)
    return {k: np.asarray(v, np.float64) for k, v in sorted(groups.items())}


def summarise(path: str | Path) -> dict[str, Any]:
    """Rows and K statistics (percent) per split, modality and mode of the dataset(s) at ``path``."""
    groups = _K_by_group(path)
    out: dict[str, Any] = {"rows": int(sum(len(v) for v in groups.values())), "splits": {}}
    for (split, modality, mode), K in groups.items():
        sp = out["splits"].setdefault(split, {"rows": 0, "modalities": {}})
        sp["rows"] += len(K)
        mo = sp["modalities"].setdefault(modality, {"rows": 0, "modes": {}})
        mo["rows"] += len(K)
        q = np.percentile(K, [5, 50, 95])
        mo["modes"][mode] = {
            "rows": int(len(K)),
            "K_mean": float(K.mean()),
            "K_std": float(K.std()),
            "K_min": float(K.min()),
            "K_p5": float(q[0]),
            "K_p50": float(q[1]),
            "K_p95": float(q[2]),
            "K_max": float(K.max()),
        }
    return out


def _draw_histogram(K: np.ndarray, title: str) -> np.ndarray:
    W, H, left, right, top, bottom = 720, 360, 60, 20, 40, 50
    img = np.full((H, W, 3), 255, np.uint8)
    bins = int(round(100 / BIN_PP))
    counts, _ = np.histogram(np.clip(K, 0, 100), bins=bins, range=(0.0, 100.0))
    peak = max(1, int(counts.max()))
    pw, ph = W - left - right, H - top - bottom
    for b, c in enumerate(counts):
        if c == 0:
            continue
        x0 = left + int(b * pw / bins)
        x1 = left + int((b + 1) * pw / bins) - 1
        y0 = top + ph - int(round(c / peak * ph))
        cv2.rectangle(img, (x0, y0), (x1, top + ph), (180, 110, 40), thickness=-1)
    cv2.line(img, (left, top + ph), (left + pw, top + ph), (0, 0, 0), 1)
    cv2.line(img, (left, top), (left, top + ph), (0, 0, 0), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for k in range(0, 101, 20):
        x = left + int(k * pw / 100)
        cv2.line(img, (x, top + ph), (x, top + ph + 5), (0, 0, 0), 1)
        cv2.putText(img, f"{k}", (x - 10, top + ph + 20), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "K (%)", (left + pw // 2 - 20, H - 8), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, str(peak), (5, top + 5), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "0", (40, top + ph), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, title, (left, 25), font, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def write_histograms(path: str | Path, out: str | Path) -> list[Path]:
    """Write ``K_hist_{split}_{modality}_{name}.png`` per mode into ``out``; return the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for (split, modality, mode), K in _K_by_group(path).items():
        name = mode.split("/", 1)[-1]
        title = f"{split} {mode}: n={len(K)}, mean K={K.mean():.1f}%"
        p = out / f"K_hist_{split}_{modality}_{name}.png"
        if not cv2.imwrite(str(p), _draw_histogram(K, title)):
            raise OSError(f"cannot write {p}")
        written.append(p)
    return written
