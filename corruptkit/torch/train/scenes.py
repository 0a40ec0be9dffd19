"""The clean scenes of a split: rendered synthetic scenes, or the frames of a shard folder."""

from __future__ import annotations

from corruptkit.torch.config import VGSAFConfig
from corruptkit.torch.train.data import SceneSet
from corruptkit.torch.train.shards import shard_scenes
from corruptkit.torch.train.settings import TrainSettings, scene_seeds

__all__ = ["split_scenes"]


def split_scenes(settings: TrainSettings, split: str, n: int, cfg: VGSAFConfig) -> SceneSet:
    """Clean scenes of a split: from the shards' frames with ``settings.shards``, else synthetic."""
    if settings.shards:
        return shard_scenes(settings.shards, cfg, limit=n)
    return SceneSet(scene_seeds(split, n, settings.scene_seed), cfg)
