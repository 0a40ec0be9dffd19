"""Settings of a VG-SAF training run and the scene seed pools of its splits.

Stage 1 trains one perception expert per modality under the perception curriculum; Stage 2 trains
the fusion stage on the two frozen experts under the fusion curriculum::

    from corruptkit.torch.train import TrainSettings, train
    train(TrainSettings(stage="perception", modality="camera", out="runs/camera", epochs=14))
    train(TrainSettings(stage="perception", modality="lidar", out="runs/lidar", epochs=14))
    train(TrainSettings(stage="fusion", experts=("runs/camera", "runs/lidar"), out="runs/fusion", epochs=10))

A run folder holds ``checkpoint.pt`` (rewritten after every epoch; ``resume=True`` continues from
it), ``metrics.jsonl`` (one record per step and per epoch) and ``settings.json``; a perception run
also writes ``normalisers.json``, the clean-validation means of its two variance heads, which the
fusion stage freezes into the model (eq. vsum).

Scenes: by default the synthetic scene (``corruptkit.datasets.synthetic``) at the training seed pool
of :mod:`corruptkit.protocol`, rendered once and corrupted on the fly every epoch; ``shards=DIR``
trains on the corruptions stored in Parquet shards instead (:mod:`corruptkit.torch.train.shards`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from corruptkit.torch.config import ATTENTION_CONFIGS, get_config
from corruptkit.torch.losses import (
    CAL_TARGETS,
    DEFAULT_CAL_TARGET,
    DEFAULT_HEATMAP_HET_REDUCTION,
    DEFAULT_SUPERVISION_VARIANCE,
    HEATMAP_HET_REDUCTIONS,
    normalise_supervision_variance,
)
from corruptkit.torch.train.schedule import paper_total

__all__ = ["TrainSettings", "VAL_OFFSET", "scene_seeds"]

_STAGES = ("perception", "fusion")


@dataclass(frozen=True)
class TrainSettings:
    """Settings of one training run (all plain data; stored in the checkpoint).

    Attributes:
        stage: ``"perception"`` or ``"fusion"``.
        out: the run folder.
        modality: ``"camera"`` or ``"lidar"`` (perception only).
        epochs: epochs of this run (default: the paper's 140 / 100); the curriculum maps onto them.
        config: model config name (``"tiny"``, ``"paper"``).
        samples: training scenes.
        val_samples: clean validation scenes for the normalisers (perception).
        batch_size: frames per batch (a dual [clean | noisy] batch holds twice as many).
        seed: run seed: weight init, data order and corruption draws derive from it.
        scene_seed: base of the scene seed pools (training and validation scenes).
        shards: a shard folder to read scenes from instead of rendering them.
        experts: the two perception run folders (fusion only), or one folder holding ``camera/``
            and ``lidar/``.
        lr: learning rate override (default 1e-3 perception, 5e-4 fusion).
        heatmap_het_reduction: how the LiDAR heatmap's heteroscedastic term is reduced
            (perception, LiDAR): ``"mean"`` (default: focal supervision over num_pos, the dense
            variance attenuation a mean over cells) or ``"num_pos"`` (the paper's literal sum / af);
            see :func:`corruptkit.torch.losses.heatmap_het_loss`.
        supervision_variance: whether the LiDAR heatmap logits' focal supervision is divided by
            sg(V_det): ``"literal"`` (default, the paper) or ``"none"`` (alias ``"unweighted"``).
        cal_target: L_cal's target, ``"relative"`` (default, the paper's sg(log V_c) + alpha M) or
            ``"anchored"`` (the clean scale frozen at the clean-validation means measured when
            Phase 2 begins; see :func:`corruptkit.torch.losses.calibration_loss`).
        lambda_cal_scale: a factor on the curriculum's lambda_cal (default 1).
        attention: the fusion stage's attention setting during training and evaluation
            (``"full"``, the default, or ``"none"`` / ``"local"`` / ``"trust"`` for an ablation
            trained per setting).
        device: torch device of the model and batches (``"cpu"``, ``"cuda"``); not part of the run's
            identity (a run may resume on another device).
    """

    stage: str
    out: str
    modality: str | None = None
    epochs: int | None = None
    config: str = "tiny"
    samples: int = 64
    val_samples: int = 16
    batch_size: int = 8
    seed: int = 0
    scene_seed: int = 0
    shards: str | None = None
    experts: tuple[str, ...] = ()
    lr: float | None = None
    heatmap_het_reduction: str = DEFAULT_HEATMAP_HET_REDUCTION
    supervision_variance: str = DEFAULT_SUPERVISION_VARIANCE
    cal_target: str = DEFAULT_CAL_TARGET
    lambda_cal_scale: float = 1.0
    attention: str = "full"
    device: str = "cpu"

    def __post_init__(self) -> None:
        if not isinstance(self.device, str) or not (self.device == "cpu" or self.device.startswith("cuda") or self.device == "mps"):
            raise ValueError(f"device must be 'cpu', 'cuda', 'cuda:N' or 'mps'; got {self.device!r}")
        object.__setattr__(self, "supervision_variance", normalise_supervision_variance(self.supervision_variance))
        if self.cal_target not in CAL_TARGETS:
            raise ValueError(f"cal_target must be one of {list(CAL_TARGETS)}; got {self.cal_target!r}")
        if isinstance(self.lambda_cal_scale, bool) or not isinstance(self.lambda_cal_scale, (int, float)) or not 0 <= self.lambda_cal_scale < float("inf"):
            raise ValueError(f"lambda_cal_scale must be a finite float >= 0; got {self.lambda_cal_scale!r}")
        object.__setattr__(self, "lambda_cal_scale", float(self.lambda_cal_scale))
        if self.attention not in ATTENTION_CONFIGS:
            raise ValueError(f"attention must be one of {list(ATTENTION_CONFIGS)}; got {self.attention!r}")
        if self.heatmap_het_reduction not in HEATMAP_HET_REDUCTIONS:
            raise ValueError(f"heatmap_het_reduction must be one of {list(HEATMAP_HET_REDUCTIONS)}; got {self.heatmap_het_reduction!r}")
        if self.stage not in _STAGES:
            raise ValueError(f"stage must be one of {list(_STAGES)}; got {self.stage!r}")
        if self.stage == "perception" and self.modality not in ("camera", "lidar"):
            raise ValueError(f"modality must be 'camera' or 'lidar' for the perception stage; got {self.modality!r}")
        if self.stage == "fusion" and not self.experts:
            raise ValueError("the fusion stage needs experts: the camera and LiDAR perception run folders")
        for name in ("samples", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1; got {getattr(self, name)}")
        if self.epochs is not None and self.epochs < 1:
            raise ValueError(f"epochs must be >= 1; got {self.epochs}")
        if self.val_samples < 1:
            raise ValueError(f"val_samples must be >= 1; got {self.val_samples}")
        get_config(self.config)

    @property
    def run_epochs(self) -> int:
        return self.epochs if self.epochs is not None else paper_total(self.stage)

    def record(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["experts"] = list(self.experts)
        d["epochs"] = self.run_epochs
        d.pop("out")  # a run may be moved; the folder is not part of its identity
        return d


#: Index offset of the validation scenes inside the training pool (far above any training index).
VAL_OFFSET = 1 << 40


def scene_seeds(split: str, n: int, base: int = 0) -> list[int]:
    """Scene seeds of a split from :class:`corruptkit.protocol.SeedPool`.

    ``"train"`` is indices 0..n-1 of the training pool of dataset seed ``base``; ``"val"`` is the same
    pool from index 2**40 on (so never a training scene); ``"eval"`` is the evaluation pool, disjoint
    from both by construction (bit 62 of every seed).
    """
    from corruptkit.protocol import SeedPool

    if split not in ("train", "val", "eval"):
        raise ValueError(f"split must be 'train', 'val' or 'eval'; got {split!r}")
    pool = SeedPool("eval" if split == "eval" else "train", base)
    offset = VAL_OFFSET if split == "val" else 0
    return [pool[offset + i] for i in range(n)]
