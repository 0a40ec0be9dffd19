"""Two-stage training of the VG-SAF reference (Algorithm S1 of the paper).

Stage 1 trains one perception expert per modality under the perception curriculum; Stage 2 trains
the fusion stage on the two frozen experts under the fusion curriculum::

    from corruptkit.torch.train import TrainSettings, train
    train(TrainSettings(stage="perception", modality="camera", out="runs/camera", epochs=14))
    train(TrainSettings(stage="perception", modality="lidar", out="runs/lidar", epochs=14))
    train(TrainSettings(stage="fusion", experts=("runs/camera", "runs/lidar"), out="runs/fusion", epochs=10))

Modules, each importing only those above it:

- ``state``: checkpoints, explicit random streams, the JSONL log, the progress bar;
- ``schedule``: the paper's epoch mapping, the optimizer and the learning-rate schedule;
- ``settings``: :class:`TrainSettings` and the scene seed pools of the splits;
- ``targets``, ``data``, ``shards``, ``scenes``: supervision targets, rendered scenes and their
  corrupted views, shard-backed scenes;
- ``loop``: the epoch loop both stages share; ``experts``: reading finished runs back;
- ``perception`` (Stage 1), ``fusion`` (Stage 2), ``run`` (:func:`train`, which dispatches).
"""

from __future__ import annotations

from corruptkit.torch.train.experts import expert_dirs, load_expert, load_model
from corruptkit.torch.train.run import train
from corruptkit.torch.train.settings import VAL_OFFSET, TrainSettings, scene_seeds

__all__ = ["TrainSettings", "VAL_OFFSET", "expert_dirs", "load_expert", "load_model", "scene_seeds", "train"]
