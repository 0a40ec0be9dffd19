"""Schedules of a training run: the paper's epochs mapped onto any run length, the optimizer and its
cosine decay. (The BatchNorm freeze itself is ``corruptkit.torch.freeze_batchnorm_stats``.)

Epoch mapping. The paper trains perception for N = 140 epochs (phases at 45 / 65 / 90) and fusion
for N = 100 (20 / 40 / 60). A run of E epochs maps its epoch e (1-based) to the paper epoch at the
*end* of that epoch, ``e * N / E``: the whole schedule (phases and the staggered lambda ramps) is then
evaluated at that paper epoch. With E = N the mapping is the identity; with E = 14 the perception
phases cover epochs 1-4, 5-6, 7-9 and 10-14 (paper 10-40, 50-60, 70-90, 100-140).
"""

from __future__ import annotations

import math
from typing import Any

import torch

from corruptkit.catalog import curriculum_constants
from corruptkit.curriculum import FusionSchedule, PerceptionSchedule

__all__ = [
    "paper_total",
    "paper_epoch",
    "schedule",
    "phase_epochs",
    "make_optimizer",
    "make_scheduler",
    "batchnorm_layers",
    "CLIP_NORM",
    "LEARNING_RATE",
]

#: Gradient clipping (max global L2 norm), Supplementary S8.
CLIP_NORM = 1.0
#: AdamW learning rates per stage, Supplementary S8.
LEARNING_RATE = {"perception": 1e-3, "fusion": 5e-4}
_STAGES = ("perception", "fusion")


def _check_stage(stage: str) -> None:
    if stage not in _STAGES:
        raise ValueError(f"stage must be one of {list(_STAGES)}; got {stage!r}")


def paper_total(stage: str) -> int:
    """The paper's epoch count of a stage: 140 (perception) or 100 (fusion), from the catalog."""
    _check_stage(stage)
    return int(curriculum_constants()[stage]["N"])


def paper_epoch(epoch: int, epochs: int, stage: str) -> float:
    """The paper epoch a run epoch stands for: ``epoch * N / epochs`` (see the module docstring).

    Args:
        epoch: the run's epoch, 1-based, in [1, epochs].
        epochs: the run's epoch count (>= 1).
        stage: ``"perception"`` or ``"fusion"``.

    Raises:
        ValueError: ``epochs`` < 1 or ``epoch`` outside [1, epochs].
    """
    if not isinstance(epochs, int) or epochs < 1:
        raise ValueError(f"epochs must be an int >= 1; got {epochs!r}")
    if not isinstance(epoch, int) or not 1 <= epoch <= epochs:
        raise ValueError(f"epoch must be an int in [1, {epochs}]; got {epoch!r}")
    # never below paper epoch 1, where the schedules start (a run longer than the paper's)
    return max(1.0, epoch * paper_total(stage) / epochs)


def schedule(stage: str) -> PerceptionSchedule | FusionSchedule:
    """The stage's reference curriculum (``corruptkit.curriculum``), read from the catalog."""
    _check_stage(stage)
    return PerceptionSchedule.from_catalog() if stage == "perception" else FusionSchedule.from_catalog()


def phase_epochs(epochs: int, stage: str) -> dict[int, list[int]]:
    """Which run epochs fall in each curriculum phase, e.g. ``{1: [1, 2, 3, 4], 2: [5, 6], ...}``
    (a phase that a short run skips maps to an empty list)."""
    sched = schedule(stage)
    out: dict[int, list[int]] = {1: [], 2: [], 3: [], 4: []}
    for e in range(1, epochs + 1):
        out[sched.phase(paper_epoch(e, epochs, stage))].append(e)
    return out


def make_optimizer(params: Any, stage: str, lr: float | None = None, weight_decay: float = 1e-2) -> torch.optim.AdamW:
    """AdamW at the stage's learning rate (1e-3 perception, 5e-4 fusion) unless ``lr`` is given."""
    _check_stage(stage)
    return torch.optim.AdamW(params, lr=LEARNING_RATE[stage] if lr is None else lr, weight_decay=weight_decay)


def make_scheduler(optimizer: torch.optim.Optimizer, total_steps: int) -> torch.optim.lr_scheduler.LambdaLR:
    """Cosine decay from the base learning rate to 0 over ``total_steps`` optimizer steps, stepped
    once per optimizer step."""
    total = max(int(total_steps), 1)

    def factor(step: int) -> float:
        return 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def batchnorm_layers(module: torch.nn.Module) -> list[torch.nn.modules.batchnorm._BatchNorm]:
    """Every BatchNorm layer (1d/2d/3d, sync) inside ``module``."""
    return [m for m in module.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
