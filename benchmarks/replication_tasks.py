"""The tasks of benchmarks/replicate.py, each a pure function of plain params run in a worker.

Every task takes ``(params, train_scenes, eval_scenes, progress)``, where ``train_scenes(n, val)``
and ``eval_scenes(routes, frames)`` return the worker's cached scene sets, and returns plain data
(JSON-ready) for the main process.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from collections.abc import Callable
from typing import Any

import numpy as np

SETTINGS = ("none", "local", "trust", "full")
TrainScenes = Callable[[int, int], tuple[Any, Any]]
EvalScenesFn = Callable[[int, int], Any]


def _epochs(run: str | Path) -> list[dict[str, Any]]:
    return [r for r in (json.loads(x) for x in Path(run, "metrics.jsonl").read_text().splitlines() if x.strip()) if r["kind"] == "epoch"]


def task_expert(p: dict[str, Any], train_scenes: TrainScenes, eval_scenes: EvalScenesFn, progress: bool) -> dict[str, Any]:
    """Stage 1 for one modality and seed (see TrainSettings for the loss options)."""
    from corruptkit.torch.train import TrainSettings, train
    from corruptkit.torch.train.state import load_checkpoint

    scenes, val = train_scenes(p["samples"], p["val_samples"])
    s = TrainSettings(
        stage="perception", modality=p["modality"], out=p["run"], epochs=p["epochs"], samples=p["samples"], val_samples=p["val_samples"],
        batch_size=p["batch_size"], seed=p["seed"], device=p.get("device", "cpu"),
        supervision_variance=p.get("supervision_variance", "literal"), heatmap_het_reduction=p.get("heatmap_het_reduction", "mean"),
        cal_target=p.get("cal_target", "relative"), lambda_cal_scale=p.get("lambda_cal_scale", 1.0),
    )
    r = train(s, scenes=scenes, val_scenes=val, progress=progress)
    ep = _epochs(p["run"])
    extra = load_checkpoint(p["run"])["extra"]
    return {"steps": r["step"], "normalisers": r["normalisers"], "phases": [e["phase"] for e in ep], "last_epoch": ep[-1], "cal_anchor": extra.get("cal_anchor")}


def task_fusion(p: dict[str, Any], train_scenes: TrainScenes, eval_scenes: EvalScenesFn, progress: bool) -> dict[str, Any]:
    """Stage 2 under one attention setting on the seed's frozen experts."""
    from corruptkit.torch.train import TrainSettings, train

    scenes, _ = train_scenes(p["samples"], p["val_samples"])
    s = TrainSettings(stage="fusion", experts=tuple(p["experts"]), out=p["run"], epochs=p["epochs"], samples=p["samples"], val_samples=p["val_samples"],
                      batch_size=p["batch_size"], seed=p["seed"], attention=p["attention"], device=p.get("device", "cpu"))
    r = train(s, scenes=scenes, progress=progress)
    ep = _epochs(p["run"])
    return {"steps": r["step"], "phases": [e["phase"] for e in ep], "last_epoch": ep[-1]}


def task_eval(p: dict[str, Any], train_scenes: TrainScenes, eval_scenes: EvalScenesFn, progress: bool) -> dict[str, Any]:
    """The held-out evaluation of one seed: the suite on the full model (with per-frame values),
    the head-level ratios, and the L1 of the four per-setting fusion stages."""
    import torch

    from corruptkit.torch.evaluate import EvalSettings, evaluate
    from corruptkit.torch.evaluate.suite import head_ratios, l1_per_model
    from corruptkit.torch.train import load_model

    scenes = eval_scenes(p["routes"], p["frames"])
    settings = EvalSettings(routes=p["routes"], frames=p["frames"], K_grid=tuple(float(k) for k in p["K_grid"]), batch_size=p["batch_size"])
    res = evaluate(p["fusions"]["full"], p["eval_dir"], settings, progress=progress, scenes=scenes, keep_frames=True)
    models = {c: load_model(p["fusions"][c])[0] for c in SETTINGS}
    with torch.no_grad():
        head = head_ratios(models["full"], scenes, seed=settings.seed, batch_size=p["batch_size"])
        l1 = l1_per_model(models, scenes, settings.K_grid, schemes=settings.schemes, seed=settings.seed, batch_size=p["batch_size"])
    sweep_keep = {"camera": ("A_rgb", "A_lid", "Vbar_rgb"), "lidar": ("A_rgb", "A_lid", "Vbar_lid"), "both": ("V_wp", *(f"l1_{c}" for c in SETTINGS))}
    per_frame = {"modes": res["per_frame"]["modes"], "sweep": {sc: {st: res["per_frame"]["sweep"][sc][st] for st in keep} for sc, keep in sweep_keep.items()}}
    curves = {sc: {st: {k: v for k, v in c.items() if k != "frames"} for st, c in stats.items()} for sc, stats in res["curves"].items()}
    return {
        "K_grid": [float(k) for k in settings.K_grid],
        "modes": [{k: v for k, v in r.items()} for r in res["modes"]],
        "modes_by_name": {r["mode"]: r for r in res["modes"]},
        "claims": {k: v for k, v in res["claims"].items() if k != "detail"},
        "claims_detail": res["claims"]["detail"],
        "curves": curves,
        "per_frame": per_frame,
        "head": head,
        "l1_per_model": l1,
        "scenes": res["scenes"],
    }


def _swap_lidar(fusion_run: str, lidar_run: str) -> Any:
    """The seed's full model with its LiDAR expert and LiDAR normalisers replaced by another run's."""
    from corruptkit.torch.train import load_expert, load_model

    model, _ = load_model(fusion_run)
    e = load_expert(lidar_run)
    model.lidar.load_state_dict(e["state"])
    model.set_normalisers(**{**model.fusion.get_normalisers(), **e["normalisers"]})
    model.eval()
    return model


def lidar_quality(expert: Any, scenes: Any, batch_size: int = 8) -> dict[str, float]:
    """Clean detection and BEV quality of a LiDAR expert: focal loss per object centre, mean
    heatmap probability at centres, recall of centres (a local maximum above 0.3 within one cell),
    BEV cross-entropy."""
    import torch
    import torch.nn.functional as F

    from corruptkit.torch.losses import centernet_focal_map

    focal = pos = prob = hits = ce = cells = 0.0
    with torch.no_grad():
        for start in range(0, len(scenes), batch_size):
            items = [scenes[i] for i in range(start, min(len(scenes), start + batch_size))]
            bev = torch.from_numpy(np.stack([it["bev"] for it in items])).float()
            heat = torch.from_numpy(np.stack([it["heatmap"] for it in items])).float()
            seg = torch.from_numpy(np.stack([it["bev_seg"] for it in items])).long()
            out = expert(bev)
            centres = heat.eq(1)
            p = torch.sigmoid(out.heatmap)
            peak = (p == F.max_pool2d(p, 3, 1, 1)) & (p > 0.3)
            near = F.max_pool2d(peak.float(), 3, 1, 1) > 0
            focal += float(centernet_focal_map(out.heatmap, heat).sum())
            pos += float(centres.sum())
            prob += float(p[centres].sum())
            hits += float(near[centres].sum())
            ce += float(F.cross_entropy(out.bev_logits, seg, reduction="sum"))
            cells += float(seg.numel())
    n = max(pos, 1.0)
    return {"focal_per_centre": focal / n, "centre_probability": prob / n, "centre_recall": hits / n, "bev_ce": ce / max(cells, 1.0)}


def gradient_split(expert: Any, scenes: Any, *, supervision_variance: str, seed: int = 0, n: int = 8) -> dict[str, float]:
    """Gradient norm of each LiDAR loss term in the expert's shared layers (backbone + pyramid) on one
    Phase-4 dual batch of ``n`` training scenes (lambda_con = 0.5, lambda_cal = 1 as in Phase 4):
    the heatmap logits' focal supervision (with or without 1 / sg(V_det)), the V_det attenuation
    (mean over cells), the box Laplace NLL, the BEV L_het, and cal_det / cal_bev."""
    import torch

    import corruptkit as ck
    from corruptkit.torch import losses as L
    from corruptkit.torch.data import OnlineCorruption
    from corruptkit.torch.model import freeze_batchnorm_stats, split_batch
    from corruptkit.torch.train.data import perception_batch

    online = OnlineCorruption(scenes.view("lidar"), ck.Augmentor("lidar", phase=4, seed=seed))
    b = perception_batch(online, list(range(min(n, len(online)))))
    expert = copy.deepcopy(expert).requires_grad_(True)  # a fusion model's experts are frozen
    expert.train()
    freeze_batchnorm_stats(expert)  # as in Phase 4
    shared = [p for m in (expert.backbone, expert.fpn) for p in m.parameters()]
    out = expert(torch.cat([b["clean_bev"], b["bev"]]))
    clean, noisy = split_batch(out, b["bev"].shape[0])
    size = tuple(clean.bev_logits.shape[-2:])
    Mh = L.resize_mask(b["mask"], size)
    W = 1.0 - Mh
    heat, seg, boxes = b["heatmap"], b["bev_seg"], b["boxes"]
    centres = heat.eq(1).any(1).to(clean.boxes.dtype)
    num_pos = heat.eq(1).sum().clamp(min=1).to(clean.boxes.dtype)
    weighted = supervision_variance == "literal"
    terms: dict[str, torch.Tensor] = {}
    for name, o, w in (("clean", clean, None), ("noisy", noisy, W)):
        ww = torch.ones_like(Mh) if w is None else w
        focal = L.centernet_focal_map(o.heatmap, heat)
        terms[f"heatmap_supervision_{name}"] = (ww * 0.5 * (focal / o.V_det.detach() if weighted else focal)).sum() / num_pos
        terms[f"V_det_attenuation_{name}"] = (ww * L.het_map(focal.detach(), o.V_det)).mean()
        terms[f"box_{name}"] = (ww * L.laplace_nll(o.boxes, boxes, o.V_box).sum(1) * centres).sum() / num_pos
        terms[f"bev_het_{name}"] = (ww * L.het_map(torch.nn.functional.cross_entropy(o.bev_logits, seg, reduction="none"), o.V_bev)).mean()
    terms["cal_det"] = L.calibration_loss(noisy.V_det, clean.V_det, Mh, L.ALPHA_FOCAL)
    terms["cal_bev"] = L.calibration_loss(noisy.V_bev, clean.V_bev, Mh, L.ALPHA_CE)
    norms = {}
    for k, t in terms.items():
        g = torch.autograd.grad(t, shared, retain_graph=True, allow_unused=True)
        norms[k] = float(torch.sqrt(sum((x.double() ** 2).sum() for x in g if x is not None)))
    norms["mean_V_det_clean"] = float(clean.V_det.detach().mean())
    return norms


def task_lidar_table(p: dict[str, Any], train_scenes: TrainScenes, eval_scenes: EvalScenesFn, progress: bool) -> dict[str, Any]:
    """Table II's LiDAR rows, head-level ratios and clean detection quality for a side LiDAR expert,
    beside the same for the seed's own LiDAR expert (same scenes, same draws)."""
    import torch

    from corruptkit.torch.evaluate.suite import head_ratios, mode_table
    from corruptkit.torch.train import load_model

    from corruptkit.torch.train import load_expert

    scenes = eval_scenes(p["routes"], p["frames"])
    train_set, _ = train_scenes(p["samples"], p["val_samples"])
    out: dict[str, Any] = {"lidar_run": p["lidar_run"]}
    main_run = str(Path(p["fusion_run"]).parent / "lidar")
    for name, model, run in (("side", _swap_lidar(p["fusion_run"], p["lidar_run"]), p["lidar_run"]), ("main", load_model(p["fusion_run"])[0], main_run)):
        sv = load_expert(run)["settings"].get("supervision_variance", "literal")
        with torch.no_grad():
            rows = [r for r in mode_table(model, scenes, batch_size=p["batch_size"]) if r["modality"] == "lidar"]
            head = head_ratios(model, scenes, batch_size=p["batch_size"], modalities=("lidar",))
        out[name] = {
            "supervision_variance": sv,
            "gradient_split": {f"as_trained_{sv}": gradient_split(model.lidar, train_set, supervision_variance=sv),
                               **({} if sv == "literal" else {"literal_supervision_on_these_weights": gradient_split(model.lidar, train_set, supervision_variance="literal")})},
            "v_ratio": {r["mode"]: r["v_ratio"] for r in rows},
            "head_in_vs_clean": {r["mode"]: r["V"]["in_vs_clean"] for r in head},
            "head_det_in_vs_clean": {r["mode"]: r["V_det"]["in_vs_clean"] for r in head},
            "head_in_vs_out": {r["mode"]: r["V"]["in_vs_out"] for r in head},
            "quality": lidar_quality(model.lidar, scenes, p["batch_size"]),
            "normalisers": {k: v for k, v in model.fusion.get_normalisers().items() if k in ("seg_lid", "det")},
        }
    return out


def task_calibration(p: dict[str, Any], train_scenes: TrainScenes, eval_scenes: EvalScenesFn, progress: bool) -> dict[str, Any]:
    """A short LiDAR run with one L_cal target and lambda_cal scale, and how its variance responds."""
    import torch

    from corruptkit.torch.evaluate.suite import head_ratios
    from corruptkit.torch.model import VGSAF
    from corruptkit.torch.train import load_expert

    r = task_expert({**p, "modality": "lidar", "seed": 0}, train_scenes, eval_scenes, progress)
    e = load_expert(p["run"])
    model = VGSAF("tiny")
    model.lidar.load_state_dict(e["state"])
    model.set_normalisers(**{**model.fusion.get_normalisers(), **e["normalisers"]})
    model.eval()
    scenes = eval_scenes(p["routes"], p["frames"])
    with torch.no_grad():
        head = head_ratios(model, scenes, batch_size=p["batch_size"], modalities=("lidar",))
    ratios = [row["V"]["in_vs_clean"] for row in head if row["V"]["in_vs_clean"] is not None]
    det = [row["V_det"]["in_vs_clean"] for row in head if row["V_det"]["in_vs_clean"] is not None]
    last = r["last_epoch"]
    return {
        **{k: r[k] for k in ("steps", "normalisers", "cal_anchor")},
        "cal_target": p["cal_target"], "lambda_cal_scale": p["lambda_cal_scale"],
        "last_epoch": {k: last.get(f"mean_{k}") for k in ("sup_bev", "sup_det", "cal_bev", "cal_det", "con_bev", "con_det")},
        "head_in_vs_clean": {row["mode"]: row["V"]["in_vs_clean"] for row in head},
        "head_det_in_vs_clean": {row["mode"]: row["V_det"]["in_vs_clean"] for row in head},
        "geomean_in_vs_clean": float(np.exp(np.mean(np.log(ratios)))) if ratios else None,
        "geomean_det_in_vs_clean": float(np.exp(np.mean(np.log(det)))) if det else None,
        "quality": lidar_quality(model.lidar, scenes, p["batch_size"]),
    }


def task_camera_diag(p: dict[str, Any], train_scenes: TrainScenes, eval_scenes: EvalScenesFn, progress: bool) -> dict[str, Any]:
    """Why the camera variance falls again at K = 100 % under the black-fill generic masks.

    For the seed's trained camera expert, on held-out frames: the pooled Vbar_rgb (the fusion
    stage's statistic) and the head-level normalised variance V = V_seg / n + V_dep / n, as a ratio
    to the same cells of the clean frame, split into cells inside the mask (M > 0.95 at head
    resolution), on its boundary (0.05 < M <= 0.95) and outside (M <= 0.05); for both generic
    schemes, black and mid-grey fill, K = 30 ... 100 %, and for camera signal_drop's three variants at
    K = 100 %.
    """
    import torch

    import corruptkit as ck
    from corruptkit import protocol
    from corruptkit.torch.evaluate.suite import _images
    from corruptkit.torch.losses import resize_mask
    from corruptkit.torch.model import pool_variance
    from corruptkit.torch.train import load_model

    model, _ = load_model(p["fusion_run"])
    norms = model.fusion.get_normalisers()
    grid = model.config.rgb_grid
    scenes = eval_scenes(p["routes"], p["frames"])
    frames = [scenes[i]["image"] for i in range(len(scenes))]

    def vmap(imgs: list[np.ndarray]) -> torch.Tensor:
        parts = []
        with torch.no_grad():
            for s in range(0, len(imgs), p["batch_size"]):
                o = model.camera(_images(imgs[s : s + p["batch_size"]]))
                parts.append(o.V_seg / norms["seg_rgb"] + o.V_dep / norms["dep"])
        return torch.cat(parts).double()

    clean = vmap(frames)
    clean_pool = float(pool_variance(clean.float(), grid).double().mean())

    def measure(imgs: list[np.ndarray], masks: list[np.ndarray]) -> dict[str, Any]:
        v = vmap(imgs)
        M = resize_mask(torch.from_numpy(np.stack(masks)), tuple(v.shape[-2:])).double()
        row: dict[str, Any] = {"pooled_ratio": float(pool_variance(v.float(), grid).double().mean()) / clean_pool, "mean_ratio": float(v.mean() / clean.mean())}
        for name, sel in (("inside", M > 0.95), ("boundary", (M > 0.05) & (M <= 0.95)), ("outside", M <= 0.05)):
            row[name] = float(v[sel].mean() / clean[sel].mean()) if bool(sel.any()) else None
            row[f"{name}_share"] = float(sel.double().mean())
        return row

    rows = []
    for fill in ("black", "grey"):
        for scheme, fn in (("uniform", protocol.uniform_mask), ("elliptical", protocol.elliptical_occlusion)):
            for K in (30.0, 50.0, 70.0, 90.0, 100.0):
                rs = [fn(x, "camera", K, seed=1000 + i, fill=fill) for i, x in enumerate(frames)]
                rows.append({"source": f"generic {scheme}", "fill": fill, "K": K, **measure([r.data for r in rs], [r.mask for r in rs])})
    # the uniform scheme's pixel-level pattern leaves mask edges everywhere: coarser patches, fewer edges
    for patch in (4, 16):
        for K in (50.0, 90.0, 100.0):
            rs = [protocol.uniform_mask(x, "camera", K, seed=1000 + i, patch=patch, fill="black") for i, x in enumerate(frames)]
            rows.append({"source": f"generic uniform, {patch} px patches", "fill": "black", "K": K, **measure([r.data for r in rs], [r.mask for r in rs])})
    by_variant: dict[str, list[Any]] = {}
    for i, x in enumerate(frames):
        for s in range(12):
            r = ck.corrupt(x, "camera/signal_drop", K=100.0, seed=100 * i + s)
            by_variant.setdefault(str(r.params.get("variant", "signal_drop")), []).append(r)
    for variant, rs in sorted(by_variant.items()):
        rs = rs[: len(frames)]
        rows.append({"source": "camera/signal_drop", "fill": variant, "K": 100.0, **measure([r.data for r in rs], [r.mask for r in rs])})
    # the expert's output on a constant frame: is a black frame "confidently empty"?
    const = {}
    for level in (0, 64, 128, 255):
        img = np.full_like(frames[0], level)
        v = vmap([img])
        const[str(level)] = {"mean_ratio": float(v.mean() / clean.mean()), "pooled_ratio": float(pool_variance(v.float(), grid).double().mean()) / clean_pool}
    return {"rows": rows, "constant_frames": const, "clean_pooled_Vbar": clean_pool, "frames": len(frames)}
