"""Run one training stage: write the settings, then dispatch to Stage 1 or Stage 2."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from corruptkit.fileio import atomic_write
from corruptkit.torch.train.data import SceneSet
from corruptkit.torch.train.fusion import train_fusion
from corruptkit.torch.train.perception import train_perception
from corruptkit.torch.train.settings import TrainSettings

__all__ = ["train"]


def train(
    settings: TrainSettings,
    *,
    resume: bool = False,
    progress: bool = True,
    scenes: SceneSet | None = None,
    val_scenes: SceneSet | None = None,
    stop_after_steps: int | None = None,
) -> dict[str, Any]:
    """Run one stage.

    Args:
        settings: what to train.
        resume: continue from ``settings.out``'s checkpoint.
        progress: progress bar on stderr.
        scenes, val_scenes: pre-built :class:`~corruptkit.torch.train.data.SceneSet` objects to
            share rendered scenes between stages of one process (default: built from the settings).
        stop_after_steps: stop after this many steps, as a kill would (tests).

    Returns:
        dict with ``out``, ``epoch``, ``step``, ``losses`` (this call's step losses), ``seconds``,
        and for perception ``normalisers``.
    """
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "settings.json", (json.dumps(settings.record(), indent=2) + "\n").encode())
    if settings.stage == "perception":
        result = train_perception(settings, resume=resume, progress=progress, scenes=scenes, val_scenes=val_scenes, stop_after_steps=stop_after_steps)
    else:
        result = train_fusion(settings, resume=resume, progress=progress, scenes=scenes, stop_after_steps=stop_after_steps)
    return {"out": str(out), **result}
