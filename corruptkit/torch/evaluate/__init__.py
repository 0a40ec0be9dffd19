"""Held-out evaluation of a trained VG-SAF (the paper's section IV-C and Table II).

    from corruptkit.torch.evaluate import EvalSettings, evaluate
    results = evaluate("runs/fusion", "runs/eval", EvalSettings(routes=8, frames=4))

Modules, each importing only those above it: ``plot`` (dependency-free PNG plots), ``report``
(Markdown tables and the plots of each measurement), ``data`` (held-out routes and their persistent
corruption), ``suite`` (the forward passes: Table II and the generic-mask sweeps), ``run``
(:func:`evaluate`, the claims, the files).
"""

from __future__ import annotations

from corruptkit.torch.evaluate.run import TRAIN_K_MAX, EvalSettings, claims, evaluate

__all__ = ["EvalSettings", "TRAIN_K_MAX", "claims", "evaluate"]
