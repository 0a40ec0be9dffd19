"""The four measurements of the evaluation suite (paper section IV-C, Table II, Figs. loss_vs_K and
attn_vs_K), on held-out scenes.

- :func:`mode_table` (a): every catalog mode in the upper tertile of its severity range, one
  modality corrupted and the other clean: mean K, Vbar (the corrupted modality's pooled normalised
  variance, spatial mean, averaged over frames), Vbar / Vbar_clean and the shift of the corrupted
  modality's trust (softmax, before the floor) relative to the same frames clean.
- :func:`sweep` (b, c, d): the generic uniform and elliptical masks at a grid of K on the camera only,
  the LiDAR only and both, every forward pass under the four attention settings none / local / trust
  / full (the experts run once per pass, the fusion four times). Per frame it keeps the mean
  attention A_rgb, A_lid (full setting), the waypoint L1 error per setting (the mean over the T
  waypoints of ||y^_t - y_t||_1) and V_wp (full setting).

Corruption is route-persistent: all frames of a route share the mode, K target and parameter seed
(:mod:`corruptkit.torch.evaluate.data`). Nothing here writes files; :mod:`corruptkit.torch.evaluate` does.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

import corruptkit as ck
from corruptkit.torch.config import ATTENTION_CONFIGS
from corruptkit.torch.evaluate.data import EvalScenes, RouteViews, tertile
from corruptkit.torch.train.state import Progress

__all__ = ["SCENARIOS", "forward_all", "mode_table", "sweep", "clean_stats"]

#: Which modalities each sweep scenario corrupts.
SCENARIOS = {"camera": ("camera",), "lidar": ("lidar",), "both": ("camera", "lidar")}


def _images(frames: Sequence[np.ndarray]) -> torch.Tensor:
    # contiguous NCHW (see train_data.perception_batch for why never channels-last strides)
    return torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).float().div_(255.0).contiguous()


@torch.no_grad()
def forward_all(model: Any, images: Sequence[np.ndarray], bevs: Sequence[np.ndarray], goals: Sequence[np.ndarray], waypoints: Sequence[np.ndarray], configs: Sequence[str] = ATTENTION_CONFIGS) -> dict[str, np.ndarray]:
    """Run the experts once and the fusion under each attention setting; per-frame statistics.

    Returns:
        dict of (B,) float64 arrays: ``Vbar_rgb``, ``Vbar_lid`` (spatial means), ``t_rgb``, ``t_lid``
        (softmax trust), ``A_rgb``, ``A_lid``, ``V_wp`` (full setting, or the first given), and
        ``l1_<setting>`` for each setting.
    """
    rgb = _images(images)
    bev = torch.from_numpy(np.stack(bevs)).float().contiguous()
    goal = torch.from_numpy(np.stack(goals)).float()
    target = torch.from_numpy(np.stack(waypoints)).float()
    cam, lid = model.camera(rgb), model.lidar(bev)
    out: dict[str, np.ndarray] = {}
    main = "full" if "full" in configs else configs[0]
    for c in configs:
        f = model.fusion(cam, lid, goal, attention=c)
        out[f"l1_{c}"] = (f.waypoints - target).abs().sum(-1).mean(1).double().numpy()
        if c == main:
            out.update(
                Vbar_rgb=f.Vbar_rgb.double().mean((1, 2)).numpy(),
                Vbar_lid=f.Vbar_lid.double().mean((1, 2)).numpy(),
                t_rgb=f.trust[:, 0].double().numpy(),
                t_lid=f.trust[:, 1].double().numpy(),
                A_rgb=f.A_rgb.double().mean((1, 2)).numpy(),
                A_lid=f.A_lid.double().mean((1, 2)).numpy(),
                V_wp=f.V_wp.double().numpy(),
            )
    return out


def _batched(model: Any, n: int, frame: Callable[[int], tuple[np.ndarray, np.ndarray]], scenes: EvalScenes, batch_size: int, configs: Sequence[str]) -> dict[str, np.ndarray]:
    parts: list[dict[str, np.ndarray]] = []
    for start in range(0, n, batch_size):
        idx = list(range(start, min(n, start + batch_size)))
        views = [frame(i) for i in idx]
        items = [scenes[i] for i in idx]
        parts.append(
            forward_all(model, [v[0] for v in views], [v[1] for v in views], [it["goal"] for it in items], [it["waypoints"] for it in items], configs)
        )
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def clean_stats(model: Any, scenes: EvalScenes, batch_size: int = 8) -> dict[str, np.ndarray]:
    """Per-frame statistics of every scene clean (the reference of Table II)."""
    return _batched(model, len(scenes), lambda i: (scenes[i]["image"], scenes[i]["bev"]), scenes, batch_size, ("full",))


def mode_table(model: Any, scenes: EvalScenes, *, seed: int = 0, batch_size: int = 8, progress: bool = False, clean: dict[str, np.ndarray] | None = None) -> list[dict[str, Any]]:
    """Table II: one row per catalog mode (see the module docstring).

    Returns:
        rows with ``mode``, ``modality``, ``K`` (mean achieved), ``K_range`` (the tertile sampled),
        ``Vbar``, ``Vbar_clean``, ``v_ratio``, ``delta_t``, ``frames``, ``K_clipped`` (frames whose
        target lay outside the mode's reach on that frame and was moved to the nearest reachable K).
    """
    clean = clean if clean is not None else clean_stats(model, scenes, batch_size)
    specs = ck.catalog()
    bar = Progress(len(specs), "evaluate: per-mode table", enabled=progress)
    rows = []
    for spec in specs:
        m = spec.modality
        lo, hi = tertile(spec)
        records: list[Any] = []
        views = RouteViews(scenes, m, spec.qualified, seed=seed)

        def frame(i: int, views: RouteViews = views, records: list[Any] = records, m: str = m) -> tuple[np.ndarray, np.ndarray]:
            r = views[i]
            records.append(r)
            img, bev = scenes[i]["image"], scenes[i]["bev"]
            return (r.data, bev) if m == "camera" else (img, r.data)

        stats = _batched(model, len(scenes), frame, scenes, batch_size, ("full",))
        key = "rgb" if m == "camera" else "lid"
        v, v0 = float(stats[f"Vbar_{key}"].mean()), float(clean[f"Vbar_{key}"].mean())
        rows.append(
            {
                "mode": spec.qualified,
                "modality": m,
                "K": float(np.mean([r.K for r in records])),
                "K_range": [lo, hi],
                "Vbar": v,
                "Vbar_clean": v0,
                "v_ratio": v / v0 if v0 > 0 else float("nan"),
                "delta_t": float(stats[f"t_{key}"].mean() - clean[f"t_{key}"].mean()),
                "frames": len(records),
                "K_clipped": int(sum(r.clipped for r in records)),
            }
        )
        bar.update(ratio=rows[-1]["v_ratio"])
    bar.close()
    return rows


def sweep(
    model: Any,
    scenes: EvalScenes,
    K_grid: Sequence[float],
    *,
    schemes: Sequence[str] = ("uniform", "elliptical"),
    seed: int = 0,
    batch_size: int = 8,
    progress: bool = False,
    clean: dict[str, np.ndarray] | None = None,
) -> dict[str, dict[str, dict[str, list[float]]]]:
    """The generic-mask sweep (see the module docstring), pooled over the schemes.

    Returns:
        ``{scenario: {statistic: {"K": [...], "mean": [...], "median": [...]}}}`` with statistics
        ``A_rgb``, ``A_lid``, ``V_wp``, ``Vbar_rgb``, ``Vbar_lid``, ``t_rgb`` and ``l1_<setting>``;
        K = 0 is the clean frames.
    """
    clean = clean if clean is not None else _batched(model, len(scenes), lambda i: (scenes[i]["image"], scenes[i]["bev"]), scenes, batch_size, ATTENTION_CONFIGS)
    bar = Progress(len(SCENARIOS) * len(K_grid), "evaluate: generic-mask sweep", enabled=progress)
    out: dict[str, dict[str, dict[str, list[float]]]] = {}
    for scenario, corrupted in SCENARIOS.items():
        per_k: list[dict[str, np.ndarray]] = []
        for K in K_grid:
            if K == 0:
                per_k.append(clean)
            else:
                pooled = []
                for scheme in schemes:
                    views = {m: RouteViews(scenes, m, scheme, K, seed=seed) for m in corrupted}

                    def frame(i: int, views: dict[str, RouteViews] = views) -> tuple[np.ndarray, np.ndarray]:
                        img, bev = scenes[i]["image"], scenes[i]["bev"]
                        if "camera" in views:
                            img = views["camera"][i].data
                        if "lidar" in views:
                            bev = views["lidar"][i].data
                        return img, bev

                    pooled.append(_batched(model, len(scenes), frame, scenes, batch_size, ATTENTION_CONFIGS))
                per_k.append({k: np.concatenate([p[k] for p in pooled]) for k in pooled[0]})
            bar.update()
        out[scenario] = {
            stat: {
                "K": [float(k) for k in K_grid],
                "mean": [float(np.mean(s[stat])) for s in per_k],
                "median": [float(np.median(s[stat])) for s in per_k],
            }
            for stat in per_k[0]
        }
    bar.close()
    return out
