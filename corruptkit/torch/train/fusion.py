"""Stage 2: the fusion stage on two frozen experts (Supplementary S5, S6-C, Algorithm S3).

The camera and LiDAR experts of two finished perception runs are loaded into one VG-SAF model and
frozen (no gradients, eval mode, BatchNorm included); their clean-validation normalisers are set
into the fusion stage's frozen buffer. Only the fusion stage trains (the four attention gains,
FFN_fuse, the waypoint GRU, the systemic head) on L_fusion = L_wp + 0.5 L_tb.

Per epoch e of E (paper epoch ``e * 100 / E``) the fault flags (b_rgb, b_lid) follow the fusion
curriculum: none in Phase 1; one of {(0,0), (1,0), (0,1)} uniformly in Phase 2; independent
Bernoulli(0.5) flags in Phase 3 and in Phase 4, whose mode mix is the hard one.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch

from corruptkit.curriculum import FusionAugmentor
from corruptkit.torch.config import get_config
from corruptkit.torch.losses import fusion_loss
from corruptkit.torch.model import VGSAF
from corruptkit.torch.train.data import FusionViews, SceneSet, fusion_batch, to_device
from corruptkit.torch.train.experts import expert_dirs, load_expert
from corruptkit.torch.train.loop import EpochInfo, StageJob, epoch_order, run_epochs
from corruptkit.torch.train.scenes import split_scenes
from corruptkit.torch.train.schedule import paper_epoch, schedule
from corruptkit.torch.train.settings import TrainSettings
from corruptkit.torch.train.state import epoch_seed, torch_generator

__all__ = ["train_fusion", "assemble"]

#: lambda_tb of L_fusion (Supplementary eq. S-fusionloss).
LAMBDA_TB = 0.5


def assemble(settings: TrainSettings) -> tuple[VGSAF, dict[str, float], dict[str, Any]]:
    """A VG-SAF with both trained experts loaded and frozen and the normalisers set.

    Returns:
        (model, normalisers, {modality: expert settings}).

    Raises:
        ValueError: the experts were trained with a different model config, or are unfinished.
    """
    cfg = dataclasses.replace(get_config(settings.config), attention=settings.attention)
    model = VGSAF(cfg, generator=torch_generator(epoch_seed(settings.seed, 0, "init")))
    norms: dict[str, float] = {}
    info: dict[str, Any] = {}
    for modality, path in expert_dirs(tuple(settings.experts)).items():
        e = load_expert(path)
        if e["settings"]["config"] != settings.config:
            raise ValueError(f"{path}: the {modality} expert was trained with config {e['settings']['config']!r}, not {settings.config!r}")
        getattr(model, modality).load_state_dict(e["state"])
        norms.update(e["normalisers"])
        info[modality] = {"run": str(path), **e["settings"]}
    model.set_normalisers(**norms)
    model.freeze_experts()
    return model, model.fusion.get_normalisers(), info


def train_fusion(
    settings: TrainSettings,
    *,
    resume: bool = False,
    progress: bool = True,
    scenes: SceneSet | None = None,
    stop_after_steps: int | None = None,
) -> dict[str, Any]:
    """Train the fusion stage; see the module docstring and :func:`corruptkit.torch.train.train`."""
    cfg = get_config(settings.config)
    epochs = settings.run_epochs
    if scenes is None:
        scenes = split_scenes(settings, "train", settings.samples, cfg)
    model, norms, experts = assemble(settings)
    model.to(settings.device)
    sched = schedule("fusion")
    corrupt_seed = epoch_seed(settings.seed, 0, "flags") % (2**62)

    def augmentor(epoch: int) -> FusionAugmentor:
        return FusionAugmentor(epoch=paper_epoch(max(epoch, 1), epochs, "fusion"), seed=corrupt_seed)

    views = FusionViews(scenes, augmentor)

    def begin_epoch(epoch: int, pe: float) -> EpochInfo:
        views.set_epoch(epoch)
        model.train()  # the experts stay in eval mode (freeze_experts)
        phase = sched.phase(pe)
        return EpochInfo(epoch, pe, phase, {"flag_pairs": len(sched.flag_distribution(phase))})

    def batches(info: EpochInfo) -> list[list[int]]:
        return epoch_order(settings.seed, info.epoch, len(views), settings.batch_size)

    def step(indices: list[int], info: EpochInfo) -> tuple[torch.Tensor, dict[str, float]]:
        b = to_device(fusion_batch(views, indices), settings.device)
        out = model(b["image"], b["bev"], b["goal"])
        terms = fusion_loss(out.waypoints, b["waypoints"], out.V_wp, out.trust, b["faults"], lambda_tb=LAMBDA_TB)
        l1 = (out.waypoints.detach() - b["waypoints"]).abs().sum(-1).mean(1)
        metrics = {
            "wp": float(terms["wp"].detach()),
            "tb": float(terms["tb"].detach()),
            "l1_mean": float(l1.mean()),
            "V_wp_mean": float(out.V_wp.detach().mean()),
            "t_rgb_mean": float(out.trust.detach()[:, 0].mean()),
            "fault_rgb": float(b["faults"][:, 0].float().mean()),
            "fault_lid": float(b["faults"][:, 1].float().mean()),
        }
        return terms["total"], metrics

    params = [p for p in model.fusion.parameters() if p.requires_grad]
    job = StageJob(
        stage="fusion",
        model=model,
        parameters=params,
        epochs=epochs,
        seed=settings.seed,
        settings=settings.record(),
        begin_epoch=begin_epoch,
        batches=batches,
        step=step,
        steps_per_epoch=len(epoch_order(settings.seed, 1, len(views), settings.batch_size)),
        lr=settings.lr,
        extra=lambda: {"normalisers": norms, "experts": experts},
    )
    result = run_epochs(job, settings.out, resume=resume, progress=progress, stop_after_steps=stop_after_steps)
    return {**result, "normalisers": norms}
