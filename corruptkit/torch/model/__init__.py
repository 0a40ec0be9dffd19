"""The VG-SAF reference network: RegNetY experts, variance-guided fusion, waypoint and systemic heads."""

from __future__ import annotations

from corruptkit.torch.model.backbone import RegNetY, freeze_batchnorm_stats
from corruptkit.torch.model.experts import CameraExpert, CameraOutput, LidarExpert, LidarOutput, split_batch
from corruptkit.torch.model.fusion import FusionOutput, VGSAFFusion, pool_variance, variance_guided_attention
from corruptkit.torch.model.init import init_weights
from corruptkit.torch.model.vgsaf import VGSAF, VGSAFOutput

__all__ = [
    "CameraExpert",
    "CameraOutput",
    "FusionOutput",
    "LidarExpert",
    "LidarOutput",
    "RegNetY",
    "VGSAF",
    "VGSAFFusion",
    "VGSAFOutput",
    "freeze_batchnorm_stats",
    "init_weights",
    "pool_variance",
    "split_batch",
    "variance_guided_attention",
]
