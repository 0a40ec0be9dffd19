"""PyTorch side of corruptkit: the VG-SAF reference model, its losses, and shard/augmentation datasets.

Needs the optional extra ``corruptkit[torch]``; ``import corruptkit`` alone never imports torch.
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

__all__ = [
    "BackboneConfig",
    "MODE_NAMES",
    "OnlineCorruption",
    "ShardDataset",
    "CameraOutput",
    "FusionOutput",
    "LidarOutput",
    "VGSAF",
    "VGSAFConfig",
    "VGSAFOutput",
    "collate",
    "configs",
    "freeze_batchnorm_stats",
    "get_config",
    "losses",
    "mode_id",
    "pool_variance",
    "split_batch",
    "variance_guided_attention",
]
