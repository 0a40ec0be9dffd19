"""Run state of a training job: checkpoints, explicit random streams, the JSONL log, a progress bar.

A checkpoint is written at the end of every epoch and holds everything the next epoch depends on:
model, optimizer and scheduler state, the torch.Generator and numpy Generator states, the epoch and
global step, and the run's settings. Each epoch's data order and corruption draws are derived from
(seed, epoch) rather than from a stream consumed across epochs, so resuming from the checkpoint of
epoch e replays epoch e + 1 exactly as an uninterrupted run would, and the next step's loss is the
same to the last bit (``tests/test_train.py`` checks this).

File I/O of the trainer lives here and in the CLI, never in the model or the losses.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TextIO, TypeVar

import numpy as np
import torch

from corruptkit.fileio import atomic_write, png_bytes
from corruptkit.rng import TRAIN_PURPOSE_CODES, make_rng

__all__ = [
    "CHECKPOINT",
    "METRICS",
    "epoch_seed",
    "torch_generator",
    "atomic_torch_save",
    "atomic_write",
    "png_bytes",
    "save_checkpoint",
    "load_checkpoint",
    "MetricsLog",
    "Progress",
]

#: File names inside a run folder.
CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"

T = TypeVar("T")

# Stable codes that enter the SeedSequence entropy of each purpose (corruptkit.rng's stream keys).
_PURPOSE = TRAIN_PURPOSE_CODES


def epoch_seed(seed: int, epoch: int, purpose: str, *extra: int) -> int:
    """A 63-bit seed that is a pure function of (run seed, epoch, purpose, extra...)."""
    if purpose not in _PURPOSE:
        raise ValueError(f"purpose must be one of {sorted(_PURPOSE)}; got {purpose!r}")
    rng = make_rng([int(seed), int(epoch), _PURPOSE[purpose], *map(int, extra)])
    return int(rng.integers(0, 2**63 - 1))


def torch_generator(seed: int) -> torch.Generator:
    """A CPU torch.Generator seeded with ``seed`` (never the global generator)."""
    g = torch.Generator(device="cpu")
    g.manual_seed(int(seed))
    return g


def atomic_torch_save(obj: Any, path: Path) -> None:
    """``torch.save`` through :func:`corruptkit.fileio.atomic_write` (temporary sibling, fsync, rename)."""
    atomic_write(path, lambda f: torch.save(obj, f))


def save_checkpoint(
    run_dir: str | os.PathLike[str],
    *,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    generators: dict[str, torch.Generator],
    np_rngs: dict[str, np.random.Generator],
    epoch: int,
    step: int,
    settings: dict[str, Any],
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``run_dir/checkpoint.pt`` atomically (a reader never sees half a file).

    Args:
        model, optimizer, scheduler: their ``state_dict()`` is stored.
        generators: named torch.Generator objects; their ``get_state()`` is stored.
        np_rngs: named numpy Generators; their BitGenerator state is stored.
        epoch: the last completed epoch (1-based); ``step``: global optimizer steps taken so far.
        settings: the run's plain-data settings (stage, modality, epochs, seed, config name, ...).
        extra: anything else plain (e.g. the measured normalisers).
    """
    path = Path(run_dir) / CHECKPOINT
    state = {
        "format": 1,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "generators": {k: g.get_state() for k, g in generators.items()},
        "np_rngs": {k: r.bit_generator.state for k, r in np_rngs.items()},
        "epoch": int(epoch),
        "step": int(step),
        "settings": settings,
        "extra": extra or {},
        "torch_version": str(torch.__version__),  # TorchVersion is a str subclass weights_only refuses
        "numpy_version": np.__version__,
    }
    atomic_torch_save(state, path)
    return path


def load_checkpoint(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Read ``run_dir/checkpoint.pt`` with ``torch.load(..., weights_only=True)``.

    A checkpoint holds tensors and plain containers only (dicts, lists, str, int, float, bool,
    None), so the restricted unpickler reads all of it, and a crafted file cannot run code: a pickle
    that names any other callable (``os.system``, a class's ``__reduce__``) is refused before
    anything is called.

    Raises:
        FileNotFoundError: there is no checkpoint in ``run_dir``.
        ValueError: the file is not a corruptkit checkpoint (truncated, not a torch file, or a
            pickle that asks for anything beyond tensors and plain containers), in one line.
    """
    path = Path(run_dir) / CHECKPOINT
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint here (train first, or drop --resume)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # UnpicklingError, RuntimeError (zip), EOFError...: all one verdict
        raise ValueError(f"{path}: not a loadable corruptkit checkpoint (read with weights_only=True: {_load_reason(e)})") from None
    if not isinstance(state, dict) or not _CHECKPOINT_KEYS <= state.keys():
        raise ValueError(f"{path}: not a corruptkit checkpoint (expected a dict with keys {sorted(_CHECKPOINT_KEYS)})")
    return state


def _load_reason(e: Exception) -> str:
    # torch's weights_only refusal is a multi-paragraph text; its useful line names the global
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
    named = [ln for ln in lines if ("nsupported" in ln and "GLOBAL" in ln) or "Unsupported operand" in ln]
    reason = (named or lines or [type(e).__name__])[0]
    return reason.replace("WeightsUnpickler error: ", "")[:200]


#: The keys every checkpoint written by :func:`save_checkpoint` has.
_CHECKPOINT_KEYS = frozenset({"format", "model", "optimizer", "scheduler", "generators", "np_rngs", "epoch", "step", "settings", "extra"})


def restore_rng_states(state: dict[str, Any], generators: dict[str, torch.Generator], np_rngs: dict[str, np.random.Generator]) -> None:
    """Put the stored generator states back into the given generators (same names)."""
    for name, g in generators.items():
        if name in state["generators"]:
            g.set_state(state["generators"][name])
    for name, r in np_rngs.items():
        if name in state["np_rngs"]:
            r.bit_generator.state = state["np_rngs"][name]


class MetricsLog:
    """An append-only JSONL log, one JSON object per line, flushed after each write.

    On resume the log is cut back to the records of completed epochs (``truncate_after``), so an
    epoch interrupted by a kill and then redone appears once.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)

    def truncate_after(self, epoch: int) -> None:
        if not self.path.exists():
            return
        kept = []
        for line in self.path.read_text("utf-8").splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # a line cut by the kill
                continue
            if int(rec.get("epoch", 0)) <= epoch:
                kept.append(line)
        self.path.write_text("".join(k + "\n" for k in kept), "utf-8")

    def write(self, record: dict[str, Any]) -> None:
        clean = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
        with self.path.open("a", encoding="utf-8") as fh:
            fh.write(json.dumps(clean) + "\n")

    def read(self) -> list[dict[str, Any]]:
        if not self.path.exists():
            return []
        return [json.loads(x) for x in self.path.read_text("utf-8").splitlines() if x.strip()]


class Progress:
    """A one-line progress bar on stderr: ``label [#####.....] 12/40 loss=0.532 3.1 it/s eta 9s``.

    Redraws in place on a terminal and prints one line per ~10 % otherwise (logs stay readable).
    ``enabled=False`` makes it silent.
    """

    def __init__(self, total: int, label: str, *, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.n = 0
        self.t0 = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1

    def update(self, n: int = 1, **info: float) -> None:
        self.n += n
        if not self.enabled:
            return
        decile = (10 * self.n) // self.total
        if not self.tty and decile == self._last_decile and self.n < self.total:
            return
        self._last_decile = decile
        elapsed = time.perf_counter() - self.t0
        rate = self.n / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.n) / rate if rate > 0 else float("nan")
        width = 24
        filled = min(width, (width * self.n) // self.total)
        extras = " ".join(f"{k}={v:.4g}" for k, v in info.items())
        line = f"{self.label} [{'#' * filled}{'.' * (width - filled)}] {self.n}/{self.total} {extras} {rate:.2f} it/s eta {eta:.0f}s"
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def batched(items: Iterable[T], size: int) -> Iterator[list[T]]:
    """Consecutive lists of ``size`` items (the last may be shorter)."""
    chunk: list[T] = []
    for x in items:
        chunk.append(x)
        if len(chunk) == size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk
