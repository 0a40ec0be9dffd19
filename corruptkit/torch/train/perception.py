"""Stage 1: one perception expert under the perception curriculum (Supplementary S6-A, S6-B).

Per epoch e of E (paper epoch ``e * 140 / E``, see :mod:`corruptkit.torch.train.schedule`):

- Phase 1: single-branch batches; a frame is corrupted with probability p_aug = 0.2 from the Phase 1
  mix (camera signal_drop excluded, LiDAR signal_drop capped at 5 %); loss = the supervised
  heteroscedastic terms only.
- Phase 2 on: [clean | noisy] dual batches through one forward pass, the noisy half always corrupted
  (uniform mix; the hard mix in Phase 4); loss = L_sup + lambda_con(e) L_con + lambda_cal(e) L_cal
  with the staggered ramps; BatchNorm running statistics frozen from the first Phase 2 epoch on
  (``freeze_batchnorm_stats``: eval-mode normalisation, affine weights still trained).

After the last epoch the clean-validation means of the expert's two variance maps (n_seg_rgb, n_dep
for the camera; n_seg_lid, n_det for the LiDAR) are measured and stored in the checkpoint and in
``normalisers.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

import corruptkit as ck
from corruptkit.fileio import atomic_write
from corruptkit.torch.config import get_config
from corruptkit.torch.data import OnlineCorruption
from corruptkit.torch.losses import CameraTargets, LidarTargets, camera_perception_loss, lidar_perception_loss
from corruptkit.torch.model import VGSAF, freeze_batchnorm_stats, split_batch
from corruptkit.torch.train.data import SceneSet, perception_batch, to_device
from corruptkit.torch.train.loop import EpochInfo, StageJob, epoch_order, run_epochs
from corruptkit.torch.train.scenes import split_scenes
from corruptkit.torch.train.schedule import paper_epoch, schedule
from corruptkit.torch.train.settings import TrainSettings
from corruptkit.torch.train.shards import ShardViews, shard_scenes
from corruptkit.torch.train.state import CHECKPOINT, atomic_torch_save, epoch_seed, load_checkpoint, torch_generator

__all__ = ["train_perception", "measure_normalisers", "registered_modes", "EXPERT_NORMALISERS"]

#: The normaliser names each expert provides (keys of VGSAFFusion.set_normalisers).
EXPERT_NORMALISERS = {"camera": ("seg_rgb", "dep"), "lidar": ("seg_lid", "det")}


def registered_modes(modality: str) -> tuple[str, ...]:
    """The catalog modes of ``modality`` that are registered (normally all of them)."""
    have = ck.modes()
    return tuple(s.qualified for s in ck.catalog(modality) if s.qualified in have)


@torch.no_grad()
def measure_normalisers(expert: torch.nn.Module, modality: str, scenes: SceneSet, batch_size: int = 8) -> dict[str, float]:
    """Clean-data means of the expert's two variance maps over ``scenes`` (eval mode)."""
    was_training = expert.training
    expert.eval()
    sums = torch.zeros(2, dtype=torch.float64)
    count = 0
    view = scenes.view(modality)
    for start in range(0, len(view), batch_size):
        items = [view[i] for i in range(start, min(start + batch_size, len(view)))]
        dev = next(expert.parameters()).device
        if modality == "camera":
            x = torch.from_numpy(np.stack([it["image"] for it in items])).permute(0, 3, 1, 2).float() / 255.0
            out = expert(x.contiguous().to(dev))
            maps = (out.V_seg, out.V_dep)
        else:
            x = torch.from_numpy(np.stack([it["bev"] for it in items])).float()
            out = expert(x.to(dev))
            maps = (out.V_bev, out.V_det)
        sums += torch.stack([m.double().mean((1, 2)).sum() for m in maps]).cpu()
        count += len(items)
    expert.train(was_training)
    means = (sums / count).tolist()
    return dict(zip(EXPERT_NORMALISERS[modality], means, strict=True))


def _loss(
    settings: TrainSettings, batch: dict[str, Any], clean: Any, noisy: Any, M: torch.Tensor | None, info: EpochInfo, anchor: dict[str, float] | None
) -> dict[str, torch.Tensor]:
    kw: dict[str, Any] = {"lambda_con": info.values["lambda_con"], "lambda_cal": info.values["lambda_cal"], "cal_anchor": anchor}
    if settings.modality == "camera":
        targets = CameraTargets(seg=batch["seg"], depth=batch["depth"])
        return camera_perception_loss(clean, targets, noisy, M, **kw)
    targets = LidarTargets(bev=batch["bev_seg"], heatmap=batch["heatmap"], boxes=batch["boxes"])
    return lidar_perception_loss(
        clean, targets, noisy, M, heatmap_het_reduction=settings.heatmap_het_reduction, supervision_variance=settings.supervision_variance, **kw
    )


def train_perception(
    settings: TrainSettings,
    *,
    resume: bool = False,
    progress: bool = True,
    scenes: SceneSet | None = None,
    val_scenes: SceneSet | None = None,
    stop_after_steps: int | None = None,
) -> dict[str, Any]:
    """Train the expert of ``settings.modality``; see the module docstring and :func:`corruptkit.torch.train.train`."""
    cfg = get_config(settings.config)
    modality = settings.modality
    epochs = settings.run_epochs
    if settings.shards:
        online: Any = ShardViews(settings.shards, modality, cfg, limit=settings.samples)
        if val_scenes is None:  # the rows after the training rows, clean
            val_scenes = shard_scenes(settings.shards, cfg, limit=settings.val_samples, skip=settings.samples, modality=modality)
    else:
        if scenes is None:
            scenes = split_scenes(settings, "train", settings.samples, cfg)
        if val_scenes is None:
            val_scenes = split_scenes(settings, "val", settings.val_samples, cfg)
    model = VGSAF(cfg, generator=torch_generator(epoch_seed(settings.seed, 0, "init")))
    expert = (model.camera if modality == "camera" else model.lidar).to(settings.device)
    sched = schedule("perception")
    modes = registered_modes(modality)
    corrupt_seed = epoch_seed(settings.seed, 0, "corrupt") % (2**62)

    def augmentor(epoch: int) -> Any:
        return ck.Augmentor(modality, epoch=paper_epoch(max(epoch, 1), epochs, "perception"), seed=corrupt_seed, modes=modes)

    if not settings.shards:
        online = OnlineCorruption(scenes.view(modality), augmentor)
    key = "image" if modality == "camera" else "bev"
    # the anchored L_cal target's clean reference: measured once, when Phase 2 begins (kept on resume)
    anchor: dict[str, float] = {}
    if resume and settings.cal_target == "anchored":
        anchor.update(load_checkpoint(settings.out)["extra"].get("cal_anchor") or {})

    def begin_epoch(epoch: int, pe: float) -> EpochInfo:
        phase = sched.phase(pe)
        online.set_epoch(epoch)
        if settings.cal_target == "anchored" and phase >= 2 and not anchor:
            anchor.update(measure_normalisers(expert, modality, val_scenes, settings.batch_size))
        expert.train()
        frozen = 0
        if phase >= 2:
            freeze_batchnorm_stats(expert)  # idempotent; also re-applied after a resume
            frozen = 1
        return EpochInfo(
            epoch,
            pe,
            phase,
            {
                "dual": sched.dual(phase),
                "p_aug": sched.p_aug_of(phase),
                "lambda_con": sched.lambda_con(pe),
                "lambda_cal": sched.lambda_cal(pe) * settings.lambda_cal_scale,
                "bn_frozen": frozen,
                "modes": len(modes),
            },
        )

    def batches(info: EpochInfo) -> list[list[int]]:
        return epoch_order(settings.seed, info.epoch, len(online), settings.batch_size)

    def step(indices: list[int], info: EpochInfo) -> tuple[torch.Tensor, dict[str, float]]:
        b = to_device(perception_batch(online, indices), settings.device)
        noisy_x = b[key]
        if info.values["dual"]:
            n = noisy_x.shape[0]
            out = expert(torch.cat([b[f"clean_{key}"], noisy_x]))
            clean, noisy = split_batch(out, n)
            terms = _loss(settings, b, clean, noisy, b["mask"], info, anchor or None)
        else:
            terms = _loss(settings, b, expert(noisy_x), None, None, info, None)
        metrics = {k: float(v.detach()) for k, v in terms.items() if k != "total"}
        metrics["K_mean"] = float(b["K"].mean())
        metrics["corrupted"] = float(b["fault"].float().mean())
        return terms["total"], metrics

    job = StageJob(
        stage="perception",
        model=expert,
        parameters=[p for p in expert.parameters() if p.requires_grad],
        epochs=epochs,
        seed=settings.seed,
        settings=settings.record(),
        begin_epoch=begin_epoch,
        batches=batches,
        step=step,
        steps_per_epoch=len(epoch_order(settings.seed, 1, len(online), settings.batch_size)),
        lr=settings.lr,
        extra=lambda: {"cal_anchor": dict(anchor)} if anchor else {},
    )
    result = run_epochs(job, settings.out, resume=resume, progress=progress, stop_after_steps=stop_after_steps)
    if result["epoch"] < epochs:  # stopped early (tests): no normalisers yet
        return result
    state = load_checkpoint(settings.out)
    norms = state["extra"].get("normalisers")
    if not norms:
        expert.load_state_dict(state["model"])
        norms = measure_normalisers(expert, modality, val_scenes, settings.batch_size)
        state["extra"]["normalisers"] = norms
        state["extra"]["val_samples"] = len(val_scenes)
        _rewrite(settings.out, state)
    atomic_write(Path(settings.out, "normalisers.json"), (json.dumps(norms, indent=2) + "\n").encode())
    return {**result, "normalisers": norms}


def _rewrite(run_dir: str, state: dict[str, Any]) -> None:
    # add the normalisers to the final checkpoint without touching anything else in it
    atomic_torch_save(state, Path(run_dir) / CHECKPOINT)

