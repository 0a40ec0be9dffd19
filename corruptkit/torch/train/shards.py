"""Training from Parquet shards (``corruptkit generate``) instead of on-the-fly corruption.

A shard row holds one (frame, modality): the corrupted ``data``, its ``mask`` and K, optionally the
``clean`` frame, and the small labels; dense labels (semantics, depth, BEV segmentation) are not
stored, so they are regenerated from the row's source frame (the manifest's source and
``frame_index``), exactly as ``corruptkit verify`` regenerates arrays.

- :class:`ShardViews` gives perception items in the layout of ``OnlineCorruption``: the stored
  corruption is the noisy view (its mode mix and p_aug are those the shards were generated with, e.g.
  ``--phase 2``); the curriculum still sets the branch layout, loss weights and BatchNorm freeze of
  each epoch.
- :func:`shard_scenes` gives clean scenes (a :class:`~corruptkit.torch.train.data.SceneSet`) of the
  shards' frames, for the fusion stage (whose fault flags the fusion curriculum draws online) and for
  the clean-validation normalisers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from corruptkit.torch.config import VGSAFConfig
from corruptkit.torch.data import mode_id
from corruptkit.torch.train.data import TARGET_KEYS, SceneSet, scene_item

__all__ = ["ShardViews", "shard_scenes"]


def _sources(reader: Any) -> list[Any]:
    from corruptkit.shards.plan import GenerateConfig, open_frames

    return [open_frames(GenerateConfig.from_dict(m["config"])) for m in reader.manifests]


def _rows(path: str | Path, modality: str, skip: int, limit: int) -> tuple[list[tuple[int, dict[str, Any]]], list[Any]]:
    from corruptkit.shards import open_dataset

    reader = open_dataset(path)
    folder_of = {str(f): i for i, f in enumerate(reader.folders)}
    rows: list[tuple[int, dict[str, Any]]] = []
    seen = 0
    for g, (file, _, _) in enumerate(reader.row_groups):
        folder = folder_of[str(Path(file).parent)]
        for row in reader.read_row_group(g):
            if row["modality"] != modality:
                continue
            seen += 1
            if seen <= skip:
                continue
            rows.append((folder, row))
            if len(rows) == limit:
                return rows, _sources(reader)
    if not rows:
        raise ValueError(f"{path}: no {modality} rows after the first {skip} (the shards hold {seen})")
    return rows, _sources(reader)


class ShardViews(torch.utils.data.Dataset):
    """The ``modality`` rows of a shard set as perception items (see the module docstring).

    Args:
        path: a shard folder (or a folder of them).
        modality: ``"camera"`` or ``"lidar"``.
        cfg: the model config (input size, head stride).
        limit: the first ``limit`` rows of the modality (after ``skip``).

    Raises:
        ValueError: no rows of the modality, or rows without the ``data`` array (recipe-only shards).
    """

    def __init__(self, path: str | Path, modality: str, cfg: VGSAFConfig, *, limit: int, skip: int = 0) -> None:
        rows, sources = _rows(path, modality, skip, limit)
        if "data" not in rows[0][1]:
            raise ValueError(f"{path}: recipe-only shards store no arrays; generate them without --recipe-only to train from them")
        self.modality = modality
        self.items: list[dict[str, Any]] = []
        key = "image" if modality == "camera" else "bev"
        for folder, row in rows:
            src = sources[folder]
            scene = scene_item(src[row["frame_index"] % len(src)], cfg)
            clean = row.get("clean")
            self.items.append(
                {
                    "sample_id": row["sample_id"],
                    "modality": modality,
                    "data": torch.from_numpy(np.ascontiguousarray(row["data"])),
                    "mask": torch.from_numpy(np.ascontiguousarray(row["mask"], dtype=np.float32)),
                    "clean": torch.from_numpy(np.ascontiguousarray(clean if clean is not None else scene[key])),
                    "K": float(row["K"]),
                    "mode": row["mode"],
                    "mode_id": mode_id(row["mode"]),
                    "fault": row["mode"] != "clean",
                    **{k: torch.from_numpy(np.ascontiguousarray(scene[k])) for k in TARGET_KEYS[modality]},
                }
            )

    def set_epoch(self, epoch: int) -> None:
        """Shards hold one fixed corruption per row: every epoch sees the same draws."""

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.items[index]


def shard_scenes(path: str | Path, cfg: VGSAFConfig, *, limit: int, skip: int = 0, modality: str = "camera") -> SceneSet:
    """Clean scenes of the frames behind the shards' ``modality`` rows (rows ``skip`` to
    ``skip + limit``), re-rendered or re-read from the manifests' sources."""
    rows, sources = _rows(path, modality, skip, limit)
    frames = [sources[f][row["frame_index"] % len(sources[f])] for f, row in rows]
    return SceneSet(list(range(len(frames))), cfg, frame_fn=lambda i: frames[i])
