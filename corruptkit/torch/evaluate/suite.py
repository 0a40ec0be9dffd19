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

__all__ = ["SCENARIOS", "forward_all", "head_ratios", "l1_per_model", "mode_table", "sweep", "clean_stats"]

#: Which modalities each sweep scenario corrupts.
SCENARIOS = {"camera": ("camera",), "lidar": ("lidar",), "both": ("camera", "lidar")}


def _device(model: Any) -> torch.device:
    # the suite follows the model: inputs go where its weights are, outputs come back to the CPU
    return next(model.parameters()).device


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
    dev = _device(model)
    rgb = _images(images).to(dev)
    bev = torch.from_numpy(np.stack(bevs)).float().contiguous().to(dev)
    goal = torch.from_numpy(np.stack(goals)).float().to(dev)
    target = torch.from_numpy(np.stack(waypoints)).float().to(dev)
    cam, lid = model.camera(rgb), model.lidar(bev)
    out: dict[str, np.ndarray] = {}
    main = "full" if "full" in configs else configs[0]
    for c in configs:
        f = model.fusion(cam, lid, goal, attention=c)
        out[f"l1_{c}"] = (f.waypoints - target).abs().sum(-1).mean(1).double().cpu().numpy()
        if c == main:
            out.update(
                Vbar_rgb=f.Vbar_rgb.double().mean((1, 2)).cpu().numpy(),
                Vbar_lid=f.Vbar_lid.double().mean((1, 2)).cpu().numpy(),
                t_rgb=f.trust[:, 0].double().cpu().numpy(),
                t_lid=f.trust[:, 1].double().cpu().numpy(),
                A_rgb=f.A_rgb.double().mean((1, 2)).cpu().numpy(),
                A_lid=f.A_lid.double().mean((1, 2)).cpu().numpy(),
                V_wp=f.V_wp.double().cpu().numpy(),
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


def mode_table(
    model: Any, scenes: EvalScenes, *, seed: int = 0, batch_size: int = 8, progress: bool = False, clean: dict[str, np.ndarray] | None = None, per_frame: bool = False
) -> list[dict[str, Any]]:
    """Table II: one row per catalog mode (see the module docstring).

    Returns:
        rows with ``mode``, ``modality``, ``K`` (mean achieved), ``K_range`` (the tertile sampled),
        ``Vbar``, ``Vbar_clean``, ``v_ratio``, ``delta_t``, ``frames``, ``K_clipped`` (frames whose
        target lay outside the mode's reach on that frame and was moved to the nearest reachable K);
        with ``per_frame``, also ``per_frame``: the scene-by-scene ``Vbar`` and ``Vbar_clean`` lists
        (scene order, for bootstrap intervals).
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
        if per_frame:
            rows[-1]["per_frame"] = {"Vbar": stats[f"Vbar_{key}"].tolist(), "Vbar_clean": clean[f"Vbar_{key}"].tolist()}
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
    per_frame: bool = False,
    scenarios: Sequence[str] = tuple(SCENARIOS),
    configs: Sequence[str] = ATTENTION_CONFIGS,
) -> dict[str, dict[str, dict[str, Any]]]:
    """The generic-mask sweep (see the module docstring), pooled over the schemes.

    Args:
        per_frame: also keep each K's per-frame values under ``"frames"`` (scheme by scheme, each
            in scene order), for bootstrap intervals.
        scenarios: which of :data:`SCENARIOS` to sweep. configs: the attention settings whose
            ``l1_<setting>`` is measured.

    Returns:
        ``{scenario: {statistic: {"K": [...], "mean": [...], "median": [...]}}}`` with statistics
        ``A_rgb``, ``A_lid``, ``V_wp``, ``Vbar_rgb``, ``Vbar_lid``, ``t_rgb`` and ``l1_<setting>``;
        K = 0 is the clean frames (repeated once per scheme in ``"frames"``).
    """
    clean = clean if clean is not None else _batched(model, len(scenes), lambda i: (scenes[i]["image"], scenes[i]["bev"]), scenes, batch_size, configs)
    bar = Progress(len(scenarios) * len(K_grid), "evaluate: generic-mask sweep", enabled=progress)
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for scenario in scenarios:
        corrupted = SCENARIOS[scenario]
        per_k: list[dict[str, np.ndarray]] = []
        for K in K_grid:
            if K == 0:
                # the clean frames stand for every scheme, so K = 0 weighs like the other Ks
                per_k.append({k: np.concatenate([v] * len(schemes)) for k, v in clean.items()} if per_frame else clean)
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

                    pooled.append(_batched(model, len(scenes), frame, scenes, batch_size, configs))
                per_k.append({k: np.concatenate([p[k] for p in pooled]) for k in pooled[0]})
            bar.update()
        out[scenario] = {
            stat: {
                "K": [float(k) for k in K_grid],
                "mean": [float(np.mean(s[stat])) for s in per_k],
                "median": [float(np.median(s[stat])) for s in per_k],
                **({"frames": [s[stat].tolist() for s in per_k]} if per_frame else {}),
            }
            for stat in per_k[0]
        }
    bar.close()
    return out


#: The variance heads of each expert and the normaliser each is divided by (the fusion stage's sum).
HEADS = {"camera": (("V_seg", "seg_rgb"), ("V_dep", "dep")), "lidar": (("V_bev", "seg_lid"), ("V_det", "det"))}


@torch.no_grad()
def head_ratios(
    model: Any, scenes: EvalScenes, *, seed: int = 0, batch_size: int = 8, progress: bool = False, modalities: Sequence[str] = ("camera", "lidar")
) -> list[dict[str, Any]]:
    """Mask-weighted variance at head resolution, per mode, on the frames of Table II.

    Table II's statistic is a worst-case max-pool of V over coarse windows, averaged and compared with
    the clean frame's: a clean window is already represented by its highest-variance cell (an edge,
    an object peak), so a rise inside a damaged region can vanish in it. This statistic looks at the
    head's own cells instead, weighting each by its damage M (area-averaged to the head,
    :func:`corruptkit.torch.losses.resize_mask`), for V = the sum of the expert's two variance maps,
    each divided by its frozen normaliser (what Vbar pools), and for each head alone:

    - ``in_vs_out``: (sum M V_n / sum M) / (sum (1 - M) V_n / sum (1 - M)) on the corrupted frames,
      the damaged cells against the intact ones of the same frames (None where fewer than 1 % of the
      cells are intact, e.g. signal_drop's uniform M = 1);
    - ``in_vs_clean``: sum M V_n / sum M V_c, the damaged cells against the same cells clean.

    Sums run over all cells of all frames (a ratio of pooled sums). The frames are the ones
    :func:`mode_table` draws (same seed, same route-persistent parameters).

    Returns:
        one row per catalog mode of ``modalities``: ``mode``, ``modality``, and per statistic name (``"V"``, then the
        head names) ``{"in_vs_out", "in_vs_clean", "sums"}``, ``sums`` holding the per-frame
        [sum M V_n, sum M, sum (1-M) V_n, sum (1-M), sum M V_c] lists (for bootstrap intervals).
    """
    from corruptkit.torch.losses import resize_mask

    norms = model.fusion.get_normalisers()
    specs = [s for s in ck.catalog() if s.modality in modalities]
    bar = Progress(len(specs), "evaluate: head-level ratios", enabled=progress)
    rows = []
    for spec in specs:
        m = spec.modality
        expert = model.camera if m == "camera" else model.lidar
        views = RouteViews(scenes, m, spec.qualified, seed=seed)
        key = "image" if m == "camera" else "bev"
        names = ("V", *(h for h, _ in HEADS[m]))
        sums: dict[str, list[list[float]]] = {n: [] for n in names}
        for start in range(0, len(scenes), batch_size):
            idx = list(range(start, min(len(scenes), start + batch_size)))
            vs = [views[i] for i in idx]
            clean_x = [scenes[i][key] for i in idx]
            noisy_x = [v.data for v in vs]
            if m == "camera":
                xc, xn = _images(clean_x), _images(noisy_x)
            else:
                xc = torch.from_numpy(np.stack(clean_x)).float().contiguous()
                xn = torch.from_numpy(np.stack(noisy_x)).float().contiguous()
            oc, on = expert(xc.to(_device(model))), expert(xn.to(_device(model)))
            maps_c = {h: getattr(oc, h) / norms[n] for h, n in HEADS[m]}
            maps_n = {h: getattr(on, h) / norms[n] for h, n in HEADS[m]}
            maps_c["V"] = sum(maps_c.values())
            maps_n["V"] = sum(maps_n.values())
            size = tuple(maps_n["V"].shape[-2:])
            M = resize_mask(torch.from_numpy(np.stack([v.mask for v in vs])), size).double().to(maps_n["V"].device)
            for n in names:
                vn, vc = maps_n[n].double(), maps_c[n].double()
                per = torch.stack([(M * vn).sum((1, 2)), M.sum((1, 2)), ((1 - M) * vn).sum((1, 2)), (1 - M).sum((1, 2)), (M * vc).sum((1, 2))], 1)
                sums[n] += per.tolist()
        row: dict[str, Any] = {"mode": spec.qualified, "modality": m}
        for n in names:
            a = np.asarray(sums[n]).sum(0)
            cells = len(scenes) * size[0] * size[1]
            row[n] = {
                "in_vs_out": float((a[0] / a[1]) / (a[2] / a[3])) if a[1] > 0 and a[3] > 0.01 * cells else None,
                "in_vs_clean": float(a[0] / a[4]) if a[4] > 0 else None,
                "sums": sums[n],
            }
        rows.append(row)
        bar.update()
    bar.close()
    return rows


@torch.no_grad()
def l1_per_model(
    models: dict[str, Any],
    scenes: EvalScenes,
    K_grid: Sequence[float],
    *,
    schemes: Sequence[str] = ("uniform", "elliptical"),
    seed: int = 0,
    batch_size: int = 8,
    progress: bool = False,
) -> dict[str, dict[str, Any]]:
    """Waypoint L1 of fusion stages trained one per attention setting, both modalities corrupted.

    The paper's ablation evaluates one trained model under four attention settings; a model trained
    under ``full`` then sees, under ``none`` or ``trust``, pooled features rescaled far outside
    what its FFN was trained on. Here each setting has its own fusion stage (``models``: setting ->
    VG-SAF whose fusion was trained under it, on the same frozen experts) and is evaluated under that
    setting. The experts are run once per frame (they must be the same weights in every model).

    Returns:
        ``{setting: {"K": [...], "median": [...], "frames": [[...] per K]}}``, the frames of each K
        scheme by scheme in scene order (K = 0: the clean frames once per scheme).

    Raises:
        ValueError: the models do not share their experts.
    """
    first = next(iter(models.values()))
    for name, m in models.items():
        for part in ("camera", "lidar"):
            a, b = getattr(first, part).state_dict(), getattr(m, part).state_dict()
            if any(not torch.equal(a[k], b[k]) for k in a):
                raise ValueError(f"models[{name!r}].{part} differs from the first model's: the ablation needs the same experts")
    out: dict[str, dict[str, Any]] = {c: {"K": [float(k) for k in K_grid], "median": [], "frames": []} for c in models}
    bar = Progress(len(K_grid), "evaluate: L1 of the per-setting fusion stages", enabled=progress)
    for K in K_grid:
        acc: dict[str, list[float]] = {c: [] for c in models}
        for scheme in schemes:
            views = {} if K == 0 else {m: RouteViews(scenes, m, scheme, K, seed=seed) for m in ("camera", "lidar")}
            for start in range(0, len(scenes), batch_size):
                idx = list(range(start, min(len(scenes), start + batch_size)))
                items = [scenes[i] for i in idx]
                imgs = [views["camera"][i].data if views else scenes[i]["image"] for i in idx]
                bevs = [views["lidar"][i].data if views else scenes[i]["bev"] for i in idx]
                dev = _device(first)
                cam = first.camera(_images(imgs).to(dev))
                lid = first.lidar(torch.from_numpy(np.stack(bevs)).float().contiguous().to(dev))
                goal = torch.from_numpy(np.stack([it["goal"] for it in items])).float().to(dev)
                target = torch.from_numpy(np.stack([it["waypoints"] for it in items])).float().to(dev)
                for c, m in models.items():
                    f = m.fusion(cam, lid, goal, attention=c)
                    acc[c] += (f.waypoints - target).abs().sum(-1).mean(1).double().tolist()
        for c in models:
            out[c]["frames"].append(acc[c])
            out[c]["median"].append(float(np.median(acc[c])))
        bar.update()
    bar.close()
    return out
