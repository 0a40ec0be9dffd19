"""Reading finished runs back: a perception expert, the fusion model, the experts of a fusion run."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from corruptkit.torch.config import get_config
from corruptkit.torch.train.state import CHECKPOINT, load_checkpoint

__all__ = ["load_expert", "load_model", "expert_dirs"]


def load_expert(run_dir: str | Path) -> dict[str, Any]:
    """Read a finished perception run: ``{"modality", "state" (expert state_dict), "normalisers",
    "settings"}``.

    Raises:
        FileNotFoundError / ValueError: no checkpoint, not a perception run, or not finished
            (normalisers missing).
    """
    state = load_checkpoint(run_dir)
    s = state["settings"]
    if s.get("stage") != "perception":
        raise ValueError(f"{run_dir}: not a perception run (stage={s.get('stage')!r})")
    norms = state["extra"].get("normalisers")
    if not norms:
        raise ValueError(f"{run_dir}: the perception run has not finished (no normalisers yet); resume it first")
    return {"modality": s["modality"], "state": state["model"], "normalisers": norms, "settings": s}


def load_model(run_dir: str | Path) -> tuple[Any, dict[str, Any]]:
    """The trained VG-SAF of a fusion run folder (eval mode) and its checkpoint settings."""
    from corruptkit.torch.model import VGSAF

    state = load_checkpoint(run_dir)
    s = state["settings"]
    if s.get("stage") != "fusion":
        raise ValueError(f"{run_dir}: not a fusion run (stage={s.get('stage')!r}); evaluate the fusion stage's folder")
    # an ablation trained per attention setting is evaluated under that setting
    model = VGSAF(dataclasses.replace(get_config(s["config"]), attention=s.get("attention", "full")))
    model.load_state_dict(state["model"])
    model.freeze_experts()
    model.eval()
    return model, {**s, "epoch": state["epoch"], "normalisers": state["extra"].get("normalisers")}


def expert_dirs(experts: tuple[str, ...]) -> dict[str, Path]:
    """Map modality -> perception run folder from ``TrainSettings.experts``.

    Raises:
        ValueError: the folders do not give exactly one camera and one LiDAR run.
    """
    paths = [Path(p) for p in experts]
    if len(paths) == 1 and not (paths[0] / CHECKPOINT).exists():
        paths = [paths[0] / "camera", paths[0] / "lidar"]
    found: dict[str, Path] = {}
    for p in paths:
        modality = load_checkpoint(p)["settings"].get("modality")
        if modality in found:
            raise ValueError(f"experts: two {modality} runs given ({found[modality]} and {p})")
        found[modality] = p
    if set(found) != {"camera", "lidar"}:
        raise ValueError(f"experts must give one camera and one lidar perception run; got {sorted(found)}")
    return found
