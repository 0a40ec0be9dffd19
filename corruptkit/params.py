"""Declared params schemas: one table per mode, checked once in :func:`corruptkit.replay`.

A mode declares what its params hold as a class attribute ``params_schema``, a dict from key to a
field spec (STYLE.md rule 13, after albumentations' ``InitSchema``)::

    params_schema = {
        "strength": Num(0.0, 1.0),
        "variant": Choice("blackout", "whiteout", "snow"),
        "blobs": Records({"cx": Num(-1.0, 2.0), "cy": Num(-1.0, 2.0)}, max_len=16),
        "noise_seed": Int(0, 2**63 - 1),
    }

:func:`check_params` then refuses, before the kernel runs, every value of the wrong type, outside
its range, NaN/inf, or a list longer than its cap, with a ``TypeError``/``ValueError`` that names
``params['key']`` (``params['blobs'][2]['cx']`` inside records), what was expected and what came.
Caps on lengths bound what any params can make a kernel allocate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Field", "Num", "Int", "Choice", "Flag", "Seq", "Records", "Opt", "check_params"]


class Field:
    """A field spec: ``check(value, where)`` raises TypeError/ValueError naming ``where``."""

    def check(self, value: Any, where: str) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError


def _short(value: Any) -> str:
    """A bounded repr: containers by length, huge ints by size, long strings cut (never O(size))."""
    if isinstance(value, (list, tuple, dict, set)):
        return f"a {type(value).__name__} of {len(value)} items"
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an int of {value.bit_length()} bits"
    if isinstance(value, (str, bytes)) and len(value) > 60:
        return repr(value[:57]) + "..."
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - a value whose repr fails is still named by its type
        text = "?"
    return text if len(text) <= 60 else text[:57] + "..."


def _got(value: Any) -> str:
    return f"{type(value).__name__} {_short(value)}"


@dataclass(frozen=True)
class Num(Field):
    """A finite real number in [lo, hi] (ints accepted; bools refused)."""

    lo: float = -math.inf
    hi: float = math.inf

    def describe(self) -> str:
        return f"a finite number in [{self.lo:g}, {self.hi:g}]"

    def check(self, value: Any, where: str) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"{where} must be {self.describe()}; got {_got(value)}")
        try:
            v = float(value)
        except OverflowError:  # an int beyond any double
            v = math.inf
        if not math.isfinite(v) or not self.lo <= v <= self.hi:
            raise ValueError(f"{where} must be {self.describe()}; got {_short(value)}")


@dataclass(frozen=True)
class Int(Field):
    """An integer in [lo, hi] (a float with an integral value is refused: params are exact)."""

    lo: int = 0
    hi: int = 2**64 - 1

    def describe(self) -> str:
        return f"an int in [{self.lo}, {self.hi}]"

    def check(self, value: Any, where: str) -> None:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"{where} must be {self.describe()}; got {_got(value)}")
        if not self.lo <= value <= self.hi:
            raise ValueError(f"{where} must be {self.describe()}; got {_short(value)}")


@dataclass(frozen=True)
class Choice(Field):
    """One of a fixed set of strings."""

    options: tuple[str, ...]

    def __init__(self, *options: str) -> None:
        object.__setattr__(self, "options", tuple(options))

    def describe(self) -> str:
        return "one of " + ", ".join(repr(o) for o in self.options)

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, str):
            raise TypeError(f"{where} must be {self.describe()}; got {_got(value)}")
        if value not in self.options:
            raise ValueError(f"{where} must be {self.describe()}; got {_short(value)}")


@dataclass(frozen=True)
class Flag(Field):
    """A bool."""

    def describe(self) -> str:
        return "true or false"

    def check(self, value: Any, where: str) -> None:
        if not isinstance(value, bool):
            raise TypeError(f"{where} must be {self.describe()}; got {_got(value)}")


@dataclass(frozen=True)
class Opt(Field):
    """``None`` or a value of the inner field."""

    inner: Field

    def describe(self) -> str:
        return f"null or {self.inner.describe()}"

    def check(self, value: Any, where: str) -> None:
        if value is not None:
            self.inner.check(value, where)


@dataclass(frozen=True)
class Seq(Field):
    """A list of ``item`` values with min_len <= len <= max_len."""

    item: Field
    min_len: int = 0
    max_len: int = 64

    def describe(self) -> str:
        return f"a list of {self.min_len}-{self.max_len} items, each {self.item.describe()}"

    def check(self, value: Any, where: str) -> None:
        for i, v in enumerate(_checked_list(self, value, where)):
            self.item.check(v, f"{where}[{i}]")


@dataclass(frozen=True)
class Records(Field):
    """A list of dicts, each with exactly the declared keys (a blob list, a spot list)."""

    fields: Mapping[str, Field] = field(default_factory=dict)
    min_len: int = 0
    max_len: int = 64

    def describe(self) -> str:
        return f"a list of {self.min_len}-{self.max_len} records with keys {sorted(self.fields)}"

    def check(self, value: Any, where: str) -> None:
        for i, rec in enumerate(_checked_list(self, value, where)):
            _check_mapping(rec, self.fields, f"{where}[{i}]")


def _checked_list(spec: Seq | Records, value: Any, where: str) -> list[Any] | tuple[Any, ...]:
    """``value`` if it is a list of ``spec.min_len``-``spec.max_len`` items, else the named error."""
    if not isinstance(value, (list, tuple)):
        raise TypeError(f"{where} must be {spec.describe()}; got {_got(value)}")
    if not spec.min_len <= len(value) <= spec.max_len:
        raise ValueError(f"{where} must be {spec.describe()}; got a list of {len(value)}")
    return value


def _check_mapping(value: Any, schema: Mapping[str, Field], where: str) -> None:
    if not isinstance(value, Mapping):
        raise TypeError(f"{where} must be a dict with keys {sorted(schema)}; got {_got(value)}")
    for key, spec in schema.items():
        if key not in value:
            raise ValueError(f"{where}[{key!r}] is missing: expected {spec.describe()} (pass Corruption.params as returned)")
        spec.check(value[key], f"{where}[{key!r}]")
    extra = [k for k in value if k not in schema]
    if extra:
        names = sorted(_short(k) for k in extra[:8]) + (["..."] if len(extra) > 8 else [])
        raise ValueError(f"{where} has unknown keys [{', '.join(names)}]; expected only {sorted(schema)}")


def check_params(params: Mapping[str, Any], schema: Mapping[str, Field]) -> None:
    """Check a mode's params against its declared schema (the ``"mode"`` key is the caller's).

    Raises:
        TypeError: a value has the wrong type (the message names ``params['key']``).
        ValueError: a value is out of range, NaN/inf, a list is too long, a key is missing or unknown.
    """
    if not isinstance(params, Mapping):
        raise TypeError(f"params must be a dict (Corruption.params); got {_got(params)}")
    _check_mapping({k: v for k, v in params.items() if k != "mode"}, schema, "params")
