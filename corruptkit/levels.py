"""Benchmark levels: five named severities per mode, read from the catalog's ``levels`` tables.

``ck.corrupt(x, mode, level=3)`` is ``ck.corrupt(x, mode, K=spec.levels[2])``: a level is only a
name for a target K. Because every mode draws its random geometry (blob centres, wedge bearings,
noise seeds) before it solves its strength for the target, the same frame and seed give, as the
level rises, the same damage growing: a local mode's mask support is nested level to level and a
global mode's strength rises (``tests/test_levels.py`` checks ``M_l <= M_(l+1)`` for every mode).
"""

from __future__ import annotations

import re

from corruptkit.catalog import spec

__all__ = ["LEVELS", "check_level", "level_K", "parse_levels"]

#: The benchmark levels, lowest to highest.
LEVELS: tuple[int, ...] = (1, 2, 3, 4, 5)


def check_level(level: object, name: str = "level") -> int:
    """Validate a benchmark level and return it as int.

    Raises:
        TypeError: ``level`` is not an integer.
        ValueError: ``level`` is outside 1..5.
    """
    import numpy as np

    if isinstance(level, bool) or not isinstance(level, (int, np.integer)):
        raise TypeError(f"{name} must be an integer 1-{LEVELS[-1]}; got {type(level).__name__} {level!r}")
    if int(level) not in LEVELS:
        raise ValueError(f"{name} must be one of {LEVELS[0]}-{LEVELS[-1]}; got {level!r}")
    return int(level)


def level_K(mode: str, level: object) -> float:
    """The target K (percent) of ``level`` for a qualified mode name, from ``catalog/<modality>.toml``.

    Raises:
        TypeError / ValueError: see :func:`check_level`.
        KeyError: ``mode`` is not a qualified catalog name.
    """
    lv = check_level(level)
    levels = spec(mode).levels
    if len(levels) != len(LEVELS):  # a catalog defect, not a user error
        raise RuntimeError(f"catalog entry of {mode} has {len(levels)} levels; expected {len(LEVELS)}")
    return levels[lv - 1]


def parse_levels(text: str, name: str = "--levels") -> tuple[int, ...]:
    """Parse ``"1-5"``, ``"3"`` or ``"1,3,5"`` into sorted unique levels.

    Raises:
        ValueError: not a level list, or a level outside 1..5.
    """
    out: set[int] = set()
    for part in str(text).replace(" ", "").split(","):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ValueError(f"{name} must look like 1-5, 3 or 1,3,5; got {text!r}")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if lo > hi:
            raise ValueError(f"{name}: range {part!r} runs backwards; write {hi}-{lo}")
        for lv in range(lo, hi + 1):
            out.add(check_level(lv, name))
    return tuple(sorted(out))
