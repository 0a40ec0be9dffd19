"""PyTorch side of corruptkit: the VG-SAF reference model, its losses, and shard/augmentation datasets.

Needs the optional extra ``corruptkit[torch]``; ``import corruptkit`` alone never imports torch.

Layout (data flows down the list; each module imports only those above it): ``config`` (model
configs), ``data`` (DataLoader datasets and ``collate``), ``model/`` (backbones, experts, fusion),
``losses``, ``train/`` (the two-stage trainer: ``from corruptkit.torch.train import TrainSettings,
train``) and ``evaluate/`` (the held-out suite: ``from corruptkit.torch.evaluate import
EvalSettings, evaluate``).
"""

from __future__ import annotations

from corruptkit.torch import losses
from corruptkit.torch.config import BackboneConfig, VGSAFConfig, configs, get_config
from corruptkit.torch.data import MODE_NAMES, OnlineCorruption, ShardDataset, collate, mode_id
from corruptkit.torch.model import (
    CameraOutput,
    FusionOutput,
    LidarOutput,
    VGSAF,
    VGSAFOutput,
    freeze_batchnorm_stats,
    pool_variance,
    split_batch,
    variance_guided_attention,
)
from corruptkit.torch.train import TrainSettings, load_expert, load_model, scene_seeds
from corruptkit.torch.evaluate import EvalSettings
from corruptkit.torch.transforms import BatchCorruption, Corrupt, corrupt_batch

__all__ = [
    "BackboneConfig",
    "BatchCorruption",
    "Corrupt",
    "corrupt_batch",
    "MODE_NAMES",
    "OnlineCorruption",
    "ShardDataset",
    "CameraOutput",
    "EvalSettings",
    "FusionOutput",
    "LidarOutput",
    "VGSAF",
    "VGSAFConfig",
    "VGSAFOutput",
    "TrainSettings",
    "collate",
    "configs",
    "freeze_batchnorm_stats",
    "get_config",
    "load_expert",
    "load_model",
    "losses",
    "mode_id",
    "pool_variance",
    "scene_seeds",
    "split_batch",
    "variance_guided_attention",
]
