"""Robustness scores of a model from its per-(mode, level) accuracy table (Robo3D, Kong et al. 2023).

The definitions of Robo3D ("Robo3D: Towards Robust and Reliable 3D Perception against Corruptions",
ICCV 2023, Sec. 3 and its benchmark's ``docs``), with A a score where higher is better (mIoU, mAP,
accuracy, driving score) and ``full`` its best value (1 for fractions, 100 for percent):

- Corruption error of mode i, against a baseline model (the ImageNet-C CE of Hendrycks & Dietterich
  2019 with the error written ``full - A``)::

      CE_i = sum_l (full - A_i,l) / sum_l (full - A^base_i,l)

- mean corruption error ``mCE = (1/N) sum_i CE_i`` (lower is better; the baseline scores 1, i.e. 100 %).
- Resilience rate of mode i, against the model's own clean score::

      RR_i = sum_l A_i,l / (L * A_clean)

- mean resilience rate ``mRR = (1/N) sum_i RR_i`` (higher is better; 1 = no loss under corruption).

L is the number of levels scored for the mode (Robo3D: 3 levels, here up to 5); the sums run over
the levels the model and the baseline both have. CE and RR are returned as ratios (Robo3D prints them
times 100, in percent).

A score table is a mapping ``{mode: {level: score}}``; :func:`read_scores` reads it from CSV
(columns ``mode,level,score``; a row ``clean,,SCORE`` gives the clean score) or JSON (that mapping,
or a list of ``{"mode", "level", "score"}`` records, optionally with ``"clean"``).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["ScoreTable", "Robustness", "corruption_error", "resilience_rate", "robustness", "read_scores", "to_markdown"]

#: mode -> level -> score
Scores = dict[str, dict[int, float]]


@dataclass
class ScoreTable:
    """A model's scores: per (mode, level) and, optionally, on clean data."""

    scores: Scores
    clean: float | None = None


@dataclass
class Robustness:
    """The scores of one model. ``CE`` is empty without a baseline, ``RR`` without a clean score."""

    CE: dict[str, float] = field(default_factory=dict)
    RR: dict[str, float] = field(default_factory=dict)
    mCE: float | None = None
    mRR: float | None = None
    scores: Scores = field(default_factory=dict)
    clean: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "mCE": self.mCE,
            "mRR": self.mRR,
            "clean": self.clean,
            "modes": {
                m: {"CE": self.CE.get(m), "RR": self.RR.get(m), "scores": {str(lv): v for lv, v in sorted(s.items())}}
                for m, s in self.scores.items()
            },
        }


def _check_score(value: Any, where: str, full: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: score must be a number; got {value!r}") from None
    if not math.isfinite(v) or not 0.0 <= v <= full:
        hint = " (scores in percent? pass full=100 / --percent)" if full == 1.0 and 1.0 < v <= 100.0 else ""
        raise ValueError(f"{where}: score must lie in [0, {full:g}]; got {value!r}{hint}")
    return v


def _levels(model: dict[int, float], mode: str, base: dict[int, float] | None = None) -> list[int]:
    lv = sorted(model if base is None else set(model) & set(base))
    if not lv:
        raise ValueError(f"{mode}: no level scored" + ("" if base is None else " by both the model and the baseline"))
    return lv


def corruption_error(model: dict[int, float], baseline: dict[int, float], *, full: float = 1.0, mode: str = "mode") -> float:
    """CE of one mode: ``sum_l (full - A_l) / sum_l (full - A^base_l)`` over the levels both scored.

    Raises:
        ValueError: no common level, or a baseline that is perfect on every level (CE undefined).
    """
    lv = _levels(model, mode, baseline)
    den = sum(full - baseline[l] for l in lv)
    if den <= 0.0:
        raise ValueError(f"{mode}: the baseline scores {full:g} on every level, so CE is undefined")
    return sum(full - model[l] for l in lv) / den


def resilience_rate(model: dict[int, float], clean: float, *, mode: str = "mode") -> float:
    """RR of one mode: ``sum_l A_l / (L * A_clean)``.

    Raises:
        ValueError: ``clean`` is 0 (RR undefined).
    """
    lv = _levels(model, mode)
    if clean <= 0.0:
        raise ValueError(f"clean score must be > 0 for a resilience rate; got {clean!r}")
    return sum(model[l] for l in lv) / (len(lv) * clean)


def robustness(model: ScoreTable, baseline: ScoreTable | None = None, *, clean: float | None = None, full: float = 1.0) -> Robustness:
    """CE / mCE (when a baseline is given) and RR / mRR (when a clean score is known) of a model.

    Args:
        model: the model's per-(mode, level) scores (and maybe its clean score).
        baseline: the reference model's scores; its modes must cover the model's.
        clean: the model's clean score, overriding ``model.clean``.
        full: a perfect score: 1.0 for fractions, 100.0 for percent.

    Raises:
        ValueError: a score outside [0, full], a mode the baseline lacks, or neither a baseline nor a
            clean score (nothing to compute).
    """
    clean = model.clean if clean is None else clean
    for m, s in model.scores.items():
        for lv, v in s.items():
            _check_score(v, f"{m} level {lv}", full)
    if clean is not None:
        clean = _check_score(clean, "clean", full)
    if baseline is None and clean is None:
        raise ValueError("give a baseline (for CE / mCE) or the clean score (for RR / mRR)")
    out = Robustness(scores=model.scores, clean=clean)
    for m, s in model.scores.items():
        if baseline is not None:
            if m not in baseline.scores:
                raise ValueError(f"the baseline has no scores for {m}; it has {', '.join(baseline.scores) or 'none'}")
            for lv, v in baseline.scores[m].items():
                _check_score(v, f"baseline {m} level {lv}", full)
            out.CE[m] = corruption_error(s, baseline.scores[m], full=full, mode=m)
        if clean is not None:
            out.RR[m] = resilience_rate(s, clean, mode=m)
    if out.CE:
        out.mCE = sum(out.CE.values()) / len(out.CE)
    if out.RR:
        out.mRR = sum(out.RR.values()) / len(out.RR)
    return out


def _add(scores: Scores, mode: Any, level: Any, score: Any, where: str) -> None:
    mode = str(mode).strip()
    if not mode:
        raise ValueError(f"{where}: empty mode")
    try:
        lv = int(str(level).strip())
    except ValueError:
        raise ValueError(f"{where}: level must be an integer; got {level!r}") from None
    row = scores.setdefault(mode, {})
    if lv in row:
        raise ValueError(f"{where}: {mode} level {lv} is scored twice")
    try:
        row[lv] = float(score)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: score must be a number; got {score!r}") from None


def parse_scores(text: str, fmt: str, name: str = "scores") -> ScoreTable:
    """Parse a score table from CSV or JSON text (see the module docstring for the layouts)."""
    scores: Scores = {}
    clean = None
    if fmt == "json":
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{name}: not JSON ({exc})") from None
        if isinstance(obj, dict) and "scores" in obj:
            clean, obj = obj.get("clean"), obj["scores"]
        if isinstance(obj, dict):
            obj = dict(obj)
            clean = obj.pop("clean", clean)
            for m, levels in obj.items():
                if not isinstance(levels, dict):
                    raise ValueError(f"{name}: {m} must map level -> score; got {type(levels).__name__}")
                for lv, v in levels.items():
                    _add(scores, m, lv, v, name)
        elif isinstance(obj, list):
            for i, rec in enumerate(obj):
                if not isinstance(rec, dict) or "mode" not in rec or "score" not in rec:
                    raise ValueError(f"{name}[{i}]: a record needs 'mode', 'level' and 'score'; got {rec!r}")
                if rec["mode"] == "clean":
                    clean = rec["score"]
                else:
                    _add(scores, rec["mode"], rec.get("level"), rec["score"], f"{name}[{i}]")
        else:
            raise ValueError(f"{name}: expected an object or a list of records; got {type(obj).__name__}")
    elif fmt == "csv":
        reader = csv.DictReader(io.StringIO(text))
        missing = {"mode", "level", "score"} - set(reader.fieldnames or [])
        if missing:
            raise ValueError(f"{name}: CSV needs the columns mode, level, score; missing {', '.join(sorted(missing))}")
        for i, row in enumerate(reader, start=2):
            if row["mode"].strip() == "clean":
                clean = row["score"]
            else:
                _add(scores, row["mode"], row["level"], row["score"], f"{name} line {i}")
    else:
        raise ValueError(f"format must be 'csv' or 'json'; got {fmt!r}")
    if clean is not None:
        try:
            clean = float(clean)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: clean score must be a number; got {clean!r}") from None
    return ScoreTable(scores=scores, clean=clean)


def read_scores(path: str | Path) -> ScoreTable:
    """Read a score table from a ``.csv`` or ``.json`` file.

    Raises:
        OSError: the file cannot be read.
        ValueError: an unknown suffix or a malformed table (the message names the file and line).
    """
    p = Path(path)
    fmt = p.suffix.lower().lstrip(".")
    if fmt not in ("csv", "json"):
        raise ValueError(f"{p}: a score table must be .csv or .json; got {p.suffix or 'no suffix'}")
    return parse_scores(p.read_text("utf-8"), fmt, name=str(p))


def to_markdown(r: Robustness) -> str:
    """A Markdown table: one row per mode (scores per level, CE and RR in percent), then the means."""
    levels = sorted({lv for s in r.scores.values() for lv in s})
    pct = lambda v: "" if v is None else f"{100.0 * v:.2f}"  # noqa: E731
    head = ["mode", *[f"L{lv}" for lv in levels], "CE (%)", "RR (%)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for m, s in r.scores.items():
        cells = [m, *[("" if lv not in s else f"{s[lv]:.4g}") for lv in levels], pct(r.CE.get(m)), pct(r.RR.get(m))]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("| **mean** | " + " | ".join([""] * len(levels)) + f" | **{pct(r.mCE)}** | **{pct(r.mRR)}** |")
    if r.clean is not None:
        lines.append("")
        lines.append(f"clean score {r.clean:.4g}; mCE {pct(r.mCE) or 'n/a'} %, mRR {pct(r.mRR) or 'n/a'} %")
    return "\n".join(lines)
