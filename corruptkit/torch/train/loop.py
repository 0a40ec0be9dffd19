"""The epoch loop shared by both stages: resume, optimizer steps with clipping, checkpoint, log.

A stage describes itself as a :class:`StageJob` (what to train, how an epoch begins, which batches
it has and how one batch turns into a loss); :func:`run_epochs` does the rest the same way for
both stages:

- builds AdamW on the job's trainable parameters and a per-step cosine decay over all steps;
- with ``resume=True`` restores model, optimizer, scheduler and generator states from the run
  folder's checkpoint and continues at the next epoch (the log is cut back to completed epochs);
- clips the global gradient norm at 1.0 before every optimizer step;
- writes one JSONL record per step and one per epoch, and a checkpoint after every epoch;
- shows a progress bar on stderr.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from corruptkit.torch.train.schedule import CLIP_NORM, make_optimizer, make_scheduler, paper_epoch
from corruptkit.torch.train.state import (
    METRICS,
    MetricsLog,
    Progress,
    epoch_seed,
    load_checkpoint,
    restore_rng_states,
    save_checkpoint,
    torch_generator,
)

__all__ = ["StageJob", "EpochInfo", "epoch_order", "run_epochs"]


def epoch_order(seed: int, epoch: int, n: int, batch_size: int) -> list[list[int]]:
    """Shuffled batches of epoch ``epoch``: a permutation from (seed, epoch) cut into full batches
    (a last partial batch is dropped, so every step sees ``batch_size`` frames; with fewer than
    ``batch_size`` samples the epoch is one batch of all of them)."""
    g = torch_generator(epoch_seed(seed, epoch, "order"))
    perm = torch.randperm(n, generator=g).tolist()
    if n < batch_size:
        return [perm]
    return [perm[i : i + batch_size] for i in range(0, n - batch_size + 1, batch_size)]


@dataclass
class EpochInfo:
    """What a stage decided at the start of an epoch (phase, loss weights, samplers...)."""

    epoch: int
    paper_epoch: float
    phase: int
    values: dict[str, Any] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        plain = {k: v for k, v in self.values.items() if isinstance(v, (int, float, str, bool)) or v is None}
        return {"epoch": self.epoch, "paper_epoch": self.paper_epoch, "phase": self.phase, **plain}


@dataclass
class StageJob:
    """One stage's training recipe.

    Attributes:
        stage: ``"perception"`` or ``"fusion"``.
        model: the module whose ``state_dict`` is checkpointed.
        parameters: the parameters the optimizer trains.
        epochs: the run's epoch count.
        seed: the run seed (every stream derives from it and the epoch).
        settings: plain-data settings stored in the checkpoint.
        begin_epoch: ``(epoch, paper_epoch) -> EpochInfo``; sets train/eval modes and samplers.
        batches: ``(EpochInfo) -> list of batches`` (a batch is whatever ``step`` accepts).
        step: ``(batch, EpochInfo) -> (loss tensor, metrics dict of floats)``.
        steps_per_epoch: number of batches of every epoch (for the cosine schedule).
        lr: learning rate override (None: the stage's paper value).
        generators: named torch.Generators saved and restored with the checkpoint.
        np_rngs: named numpy Generators saved and restored with the checkpoint.
        extra: ``() -> dict`` of plain data to store in the checkpoint (e.g. normalisers).
    """

    stage: str
    model: torch.nn.Module
    parameters: Sequence[torch.nn.Parameter]
    epochs: int
    seed: int
    settings: dict[str, Any]
    begin_epoch: Callable[[int, float], EpochInfo]
    batches: Callable[[EpochInfo], list[Any]]
    step: Callable[[Any, EpochInfo], tuple[torch.Tensor, dict[str, float]]]
    steps_per_epoch: int
    lr: float | None = None
    generators: dict[str, torch.Generator] = field(default_factory=dict)
    np_rngs: dict[str, np.random.Generator] = field(default_factory=dict)
    extra: Callable[[], dict[str, Any]] = dict


def run_epochs(
    job: StageJob,
    run_dir: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    stop_after_steps: int | None = None,
) -> dict[str, Any]:
    """Train ``job`` for its epochs in ``run_dir`` (created if missing).

    Args:
        job: the stage recipe.
        run_dir: folder for ``checkpoint.pt`` and ``metrics.jsonl``.
        resume: continue from the checkpoint in ``run_dir`` (an error if there is none; a finished
            run resumes to a no-op).
        progress: show the progress bar on stderr.
        stop_after_steps: stop (without a checkpoint) after this many steps of this call, as a kill
            would; for tests of resuming.

    Returns:
        dict with ``epoch`` (last completed), ``step``, ``losses`` (the loss of every step taken by
        this call, in order) and ``seconds``.

    Raises:
        FileNotFoundError: ``resume`` without a checkpoint.
        ValueError: the checkpoint belongs to a different stage or run settings.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    optimizer = make_optimizer(job.parameters, job.stage, lr=job.lr)
    scheduler = make_scheduler(optimizer, job.epochs * job.steps_per_epoch)
    log = MetricsLog(run_dir / METRICS)
    first_epoch, step = 1, 0
    if resume:
        state = load_checkpoint(run_dir)
        _check_same_run(state["settings"], job.settings)
        job.model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        restore_rng_states(state, job.generators, job.np_rngs)
        first_epoch, step = int(state["epoch"]) + 1, int(state["step"])
        log.truncate_after(int(state["epoch"]))
    elif (run_dir / METRICS).exists():
        (run_dir / METRICS).unlink()  # a fresh run starts a fresh log

    t0 = time.perf_counter()
    losses: list[float] = []
    last_epoch = first_epoch - 1
    for epoch in range(first_epoch, job.epochs + 1):
        info = job.begin_epoch(epoch, paper_epoch(epoch, job.epochs, job.stage))
        batches = job.batches(info)
        bar = Progress(len(batches), f"{job.stage} {job.settings.get('modality') or ''} epoch {epoch}/{job.epochs}".replace("  ", " "), enabled=progress)
        sums: dict[str, float] = {}
        t_epoch = time.perf_counter()
        for batch in batches:
            loss, metrics = job.step(batch, info)
            if not torch.isfinite(loss):
                raise RuntimeError(f"{job.stage} loss became {float(loss)} at epoch {epoch}, step {step + 1}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = float(torch.nn.utils.clip_grad_norm_(job.parameters, CLIP_NORM))
            optimizer.step()
            lr = scheduler.get_last_lr()[0]
            scheduler.step()
            step += 1
            value = float(loss.detach())
            losses.append(value)
            log.write({"kind": "step", "epoch": epoch, "step": step, "phase": info.phase, "loss": value, "lr": lr, "grad_norm": grad_norm, **metrics})
            for k, v in {"loss": value, **metrics}.items():
                sums[k] = sums.get(k, 0.0) + float(v)
            bar.update(loss=value)
            if stop_after_steps is not None and len(losses) >= stop_after_steps:
                bar.close()
                return {"epoch": epoch - 1, "step": step, "losses": losses, "seconds": time.perf_counter() - t0}
        bar.close()
        n = max(len(batches), 1)
        log.write({"kind": "epoch", **info.record(), "step": step, "seconds": time.perf_counter() - t_epoch, **{f"mean_{k}": v / n for k, v in sums.items()}})
        save_checkpoint(
            run_dir,
            model=job.model,
            optimizer=optimizer,
            scheduler=scheduler,
            generators=job.generators,
            np_rngs=job.np_rngs,
            epoch=epoch,
            step=step,
            settings=job.settings,
            extra=job.extra(),
        )
        last_epoch = epoch
    return {"epoch": last_epoch, "step": step, "losses": losses, "seconds": time.perf_counter() - t0}


# Settings that must agree between a checkpoint and the run resuming it.
_RUN_KEYS = (
    "stage", "modality", "epochs", "config", "samples", "seed", "batch_size", "shards", "heatmap_het_reduction",
    "supervision_variance", "cal_target", "lambda_cal_scale", "attention",
)
# What a checkpoint written before a setting existed was trained with.
_RUN_DEFAULTS = {"supervision_variance": "literal", "cal_target": "relative", "lambda_cal_scale": 1.0, "attention": "full"}


def _check_same_run(saved: dict[str, Any], current: dict[str, Any]) -> None:
    for key in _RUN_KEYS:
        was, now = saved.get(key, _RUN_DEFAULTS.get(key)), current.get(key, _RUN_DEFAULTS.get(key))
        if was != now:
            raise ValueError(f"cannot resume: the checkpoint has {key}={was!r} but this run has {key}={now!r}")
