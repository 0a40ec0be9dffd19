"""Training data: clean scenes with their head-resolution targets, and the corrupted views of them.

- :class:`SceneSet`: a map-style dataset of clean frames from a frame function (by default the
  synthetic scene, ``corruptkit.datasets.synthetic.render``) at a list of seeds. Each frame is rendered
  once and kept in memory with its targets (:mod:`corruptkit.torch.train.targets`), so an epoch costs
  only the corruption draws.
- Shards: :mod:`corruptkit.torch.train.shards` gives the same items from Parquet shards, the stored
  corruption of each row being the noisy view.
- Perception batches come from ``corruptkit.torch.OnlineCorruption`` over a :class:`SceneSet` and
  :func:`corruptkit.torch.data.collate`; fusion batches from :class:`FusionViews`, which applies the
  fusion curriculum's :class:`~corruptkit.curriculum.FusionAugmentor` to both sensors of a scene.

Every draw of epoch ``e`` for sample ``i`` uses the augmentor index ``e * len(dataset) + i`` (the
scheme of ``OnlineCorruption``), so a batch is a pure function of (seed, epoch, indices).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from corruptkit.curriculum import FusionAugmentor
from corruptkit.torch.config import VGSAFConfig
from corruptkit.torch.data import collate, mode_id
from corruptkit.torch.train.targets import camera_targets, lidar_targets

__all__ = ["SceneSet", "FusionViews", "perception_batch", "fusion_batch", "to_device", "default_frame_fn", "TARGET_KEYS"]

#: Target entries of a scene item, per task.
TARGET_KEYS = {
    "camera": ("seg", "depth"),
    "lidar": ("bev_seg", "heatmap", "boxes"),
    "fusion": ("waypoints", "goal"),
}


def default_frame_fn(camera_size: tuple[int, int]) -> Callable[[int], Any]:
    """``seed -> Frame`` of the built-in synthetic scene at the model's camera size."""
    from corruptkit.datasets import synthetic

    def frame(seed: int) -> Any:
        return synthetic.render(int(seed), camera_size=tuple(camera_size))

    return frame


def scene_item(frame: Any, cfg: VGSAFConfig) -> dict[str, Any]:
    """Arrays of one clean frame: ``image`` uint8 (H, W, 3), ``bev`` float32 (2, 256, 256) and all
    targets at head resolution (see :mod:`corruptkit.torch.train.targets`)."""
    labels = frame.labels
    missing = [k for k in ("semantics", "depth", "bev_seg", "waypoints", "goal") if k not in labels]
    if missing:
        raise ValueError(f"frame {frame.frame_id} lacks the labels {missing} the trainer needs")
    if frame.image is None or tuple(frame.image.shape[:2]) != tuple(cfg.rgb_size):
        got = None if frame.image is None else frame.image.shape[:2]
        raise ValueError(f"frame {frame.frame_id}: camera image must be {cfg.rgb_size}; got {got}")
    s = cfg.head_stride
    cam = camera_targets(labels["semantics"], labels["depth"], s)
    lid = lidar_targets(labels["bev_seg"], labels.get("boxes"), s, cfg.box_channels)
    return {
        "sample_id": f"{frame.source}:{frame.frame_id}",
        "image": frame.image,
        "bev": frame.bev()[0],
        "seg": cam["seg"],
        "depth": cam["depth"],
        "bev_seg": lid["bev"],
        "heatmap": lid["heatmap"],
        "boxes": lid["boxes"],
        "waypoints": np.asarray(labels["waypoints"], np.float32)[: cfg.waypoints],
        "goal": np.asarray(labels["goal"], np.float32),
    }


class SceneSet(torch.utils.data.Dataset):
    """Clean scenes at ``seeds``, rendered on first access and cached.

    Args:
        seeds: one scene seed per sample.
        cfg: the model config (camera size, head stride).
        frame_fn: ``seed -> Frame``; default the synthetic scene at ``cfg.rgb_size``.
        keys: which entries items carry (default all); ``"image"``/``"bev"`` plus targets.
    """

    def __init__(self, seeds: Sequence[int], cfg: VGSAFConfig, frame_fn: Callable[[int], Any] | None = None) -> None:
        self.seeds = [int(s) for s in seeds]
        if not self.seeds:
            raise ValueError("seeds must hold at least one scene seed; got none")
        self.cfg = cfg
        self.frame_fn = frame_fn or default_frame_fn(cfg.rgb_size)
        self._cache: dict[int, dict[str, Any]] = {}

    def __len__(self) -> int:
        return len(self.seeds)

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self.seeds):
            raise IndexError(f"index must be in [0, {len(self.seeds)}); got {index}")
        if index not in self._cache:
            self._cache[index] = scene_item(self.frame_fn(self.seeds[index]), self.cfg)
        return self._cache[index]

    def view(self, modality: str) -> _ModalityView:
        """Items with only the frame and targets of one modality (what ``OnlineCorruption`` wraps)."""
        return _ModalityView(self, modality)

    def warm(self, progress: Callable[[int], None] | None = None) -> None:
        """Render every scene now (e.g. before timing an epoch)."""
        for i in range(len(self)):
            self[i]
            if progress:
                progress(i)


class _ModalityView(torch.utils.data.Dataset):
    def __init__(self, scenes: SceneSet, modality: str) -> None:
        if modality not in ("camera", "lidar"):
            raise ValueError(f"modality must be 'camera' or 'lidar'; got {modality!r}")
        self.scenes = scenes
        self.modality = modality
        self.keys = ("sample_id", "image" if modality == "camera" else "bev", *TARGET_KEYS[modality])

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = self.scenes[index]
        return {k: item[k] for k in self.keys}


def to_device(batch: dict[str, Any], device: str | torch.device) -> dict[str, Any]:
    """The batch with every tensor moved to ``device`` (lists and strings stay)."""
    if str(device) == "cpu":
        return batch
    return {k: (v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}


def perception_batch(dataset: Any, indices: Sequence[int]) -> dict[str, Any]:
    """Collate ``OnlineCorruption`` items: the corrupted view under ``image``/``bev``, the clean one
    under ``clean_image``/``clean_bev`` (dual phases), masks, K, mode ids, and stacked targets."""
    batch = collate([dataset[int(i)] for i in indices])
    for key in ("image", "clean_image"):
        if key in batch:
            # collate's (N, 3, H, W) is a permuted view (channels-last strides); torch 2.13's CPU
            # backward of a strided 1x1 convolution corrupts the heap on such input, so copy it
            batch[key] = batch[key].contiguous()
    return batch


class FusionViews(torch.utils.data.Dataset):
    """Both sensors of each scene corrupted by the fusion curriculum.

    Item ``i`` of epoch ``e`` uses the ``FusionAugmentor`` index ``e * len(scenes) + i``.

    Args:
        scenes: a :class:`SceneSet`.
        augmentor: ``epoch -> FusionAugmentor`` (the phase moves with the epoch).
    """

    def __init__(self, scenes: SceneSet, augmentor: Callable[[int], FusionAugmentor]) -> None:
        self.scenes = scenes
        self._factory = augmentor
        self.epoch = 0
        self.augmentor = augmentor(0)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        self.augmentor = self._factory(self.epoch)

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = self.scenes[index]
        cam, lid, flags = self.augmentor(item["image"], item["bev"], index=self.epoch * len(self.scenes) + int(index))
        return {
            "image": cam.data,
            "bev": lid.data,
            "mask_rgb": cam.mask,
            "mask_lid": lid.mask,
            "K_rgb": cam.K,
            "K_lid": lid.K,
            "mode_rgb": mode_id(cam.mode),
            "mode_lid": mode_id(lid.mode),
            "faults": flags,
            "waypoints": item["waypoints"],
            "goal": item["goal"],
        }


def fusion_batch(dataset: FusionViews, indices: Sequence[int]) -> dict[str, torch.Tensor]:
    """Stack :class:`FusionViews` items: ``image`` (N, 3, H, W) float in [0, 1], ``bev`` (N, 2, 256,
    256), ``faults`` (N, 2) int64, ``waypoints`` (N, T, 2), ``goal`` (N, 2), K and mode ids."""
    items = [dataset[int(i)] for i in indices]
    img = torch.from_numpy(np.stack([it["image"] for it in items])).permute(0, 3, 1, 2).float().div_(255.0)
    img = img.contiguous()  # see perception_batch: never hand the model channels-last strides
    return {
        "image": img,
        "bev": torch.from_numpy(np.stack([it["bev"] for it in items])).float(),
        "faults": torch.tensor([it["faults"] for it in items], dtype=torch.int64),
        "waypoints": torch.from_numpy(np.stack([it["waypoints"] for it in items])),
        "goal": torch.from_numpy(np.stack([it["goal"] for it in items])),
        "K_rgb": torch.tensor([it["K_rgb"] for it in items]),
        "K_lid": torch.tensor([it["K_lid"] for it in items]),
        "mode_rgb": torch.tensor([it["mode_rgb"] for it in items]),
        "mode_lid": torch.tensor([it["mode_lid"] for it in items]),
    }
