"""Two-stage training of the VG-SAF reference (Algorithm S1 of the paper).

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
trains on the corruptions stored in Parquet shards instead (:mod:`corruptkit.torch.train_shards`).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from corruptkit.torch.config import get_config
from corruptkit.torch.losses import DEFAULT_HEATMAP_HET_REDUCTION, HEATMAP_HET_REDUCTIONS
from corruptkit.torch.train_schedule import paper_total
from corruptkit.torch.train_state import CHECKPOINT, load_checkpoint

__all__ = ["TrainSettings", "train", "load_expert", "load_model", "scene_seeds"]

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

    def __post_init__(self) -> None:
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
    model = VGSAF(s["config"])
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


def train(
    settings: TrainSettings,
    *,
    resume: bool = False,
    progress: bool = True,
    scenes: Any = None,
    val_scenes: Any = None,
    stop_after_steps: int | None = None,
) -> dict[str, Any]:
    """Run one stage.

    Args:
        settings: what to train.
        resume: continue from ``settings.out``'s checkpoint.
        progress: progress bar on stderr.
        scenes, val_scenes: pre-built :class:`~corruptkit.torch.train_data.SceneSet` objects to
            share rendered scenes between stages of one process (default: built from the settings).
        stop_after_steps: stop after this many steps, as a kill would (tests).

    Returns:
        dict with ``out``, ``epoch``, ``step``, ``losses`` (this call's step losses), ``seconds``,
        and for perception ``normalisers``.
    """
    out = Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "settings.json").write_text(json.dumps(settings.record(), indent=2) + "\n", "utf-8")
    if settings.stage == "perception":
        from corruptkit.torch.train_perception import train_perception

        result = train_perception(settings, resume=resume, progress=progress, scenes=scenes, val_scenes=val_scenes, stop_after_steps=stop_after_steps)
    else:
        from corruptkit.torch.train_fusion import train_fusion

        result = train_fusion(settings, resume=resume, progress=progress, scenes=scenes, stop_after_steps=stop_after_steps)
    return {"out": str(out), **result}
