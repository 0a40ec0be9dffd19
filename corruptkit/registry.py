"""The mode registry: a mode joins by being defined.

A mode is a subclass of :class:`corruptkit.mode.Mode` decorated with :func:`register_mode` in one
file under ``corruptkit/camera/`` or ``corruptkit/lidar/``. It provides two functions (STYLE.md rule 1):

- ``sample(x, *, rng, K_target) -> params``: draws the mode's random parameters from ``rng`` and
  solves its strength so that K hits ``K_target`` (percent), or draws K from the catalog's training
  range when ``K_target`` is None. ``params`` is plain JSON data.
- ``apply(x, params) -> (data, mask)``: the pure kernel. No RNG; the same params give the same bytes.

All modules of both packages are imported the first time the registry is queried, so dropping a file
in is all it takes. The modality validators come from :mod:`corruptkit.inputs`, which imports nothing
of the registry (no import cycle).
"""

from __future__ import annotations

import difflib
import importlib
import pkgutil
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from corruptkit.catalog import catalog, spec
from corruptkit.inputs import VALIDATORS
from corruptkit.mode import Mode

__all__ = ["Mode", "register_mode", "get_mode", "resolve_name", "modes", "register_modality", "validator"]

_M = TypeVar("_M", bound=type)

_REGISTRY: dict[str, type[Mode]] = {}
_VALIDATORS: dict[str, Callable[[Any], np.ndarray]] = dict(VALIDATORS)
_LOADED = False
_MODE_PACKAGES = ("corruptkit.camera", "corruptkit.lidar")


def register_mode(qualified: str) -> Callable[[_M], _M]:
    """Class decorator: register a mode (a :class:`~corruptkit.mode.Mode`) under ``"<modality>/<name>"``.

    The name must have a catalog entry; registering a name twice raises. The class receives its
    catalog row as ``spec`` and, from it, ``qualified``, ``mode_id`` and ``inputs``.
    """

    def deco(cls: _M) -> _M:
        if not (isinstance(cls, type) and issubclass(cls, Mode)):
            raise TypeError(f"mode {qualified!r} must be a subclass of corruptkit.mode.Mode; got {cls!r}")
        try:
            row = spec(qualified)
        except KeyError:
            raise ValueError(f"mode {qualified!r} has no entry in catalog/{qualified.split('/')[0]}.toml") from None
        declared = cls.__dict__.get("accepts_points")
        if declared is not None and bool(declared) != ("points" in row.inputs):
            raise ValueError(f"mode {qualified!r}: accepts_points = {declared} contradicts catalog inputs {list(row.inputs)}")
        if qualified in _REGISTRY:
            raise ValueError(f"mode {qualified!r} is registered twice ({_REGISTRY[qualified].__module__}, {cls.__module__})")
        cls.spec = row  # type: ignore[attr-defined]
        cls.qualified = qualified  # type: ignore[attr-defined]
        cls.mode_id = row.mode_id  # type: ignore[attr-defined]
        cls.inputs = row.inputs  # type: ignore[attr-defined]
        _REGISTRY[qualified] = cls
        return cls

    return deco


def register_modality(modality: str) -> Callable[[Callable[[Any], np.ndarray]], Callable[[Any], np.ndarray]]:
    """Function decorator: the input validator of a modality (raises TypeError/ValueError)."""

    def deco(fn: Callable[[Any], np.ndarray]) -> Callable[[Any], np.ndarray]:
        _VALIDATORS[modality] = fn
        return fn

    return deco


def _load() -> None:
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    for pkg_name in _MODE_PACKAGES:
        pkg = importlib.import_module(pkg_name)
        for info in pkgutil.iter_modules(pkg.__path__):
            if not info.name.startswith("_"):
                importlib.import_module(f"{pkg_name}.{info.name}")


_ORDERED: dict[str, type[Mode]] = {}


def modes() -> dict[str, type[Mode]]:
    """All registered modes, qualified name -> mode class, in catalog order (a fresh dict)."""
    _load()
    if len(_ORDERED) != len(_REGISTRY):  # rebuilt only when a mode has registered since
        order = {s.qualified: i for i, s in enumerate(catalog())}
        _ORDERED.clear()
        _ORDERED.update((q, _REGISTRY[q]) for q in sorted(_REGISTRY, key=lambda q: order.get(q, len(order))))
    return dict(_ORDERED)


def validator(modality: str) -> Callable[[Any], np.ndarray]:
    """The input validator of ``modality`` (raises TypeError/ValueError naming the argument)."""
    return _VALIDATORS[modality]


def resolve_name(name: object) -> str:
    """Resolve a mode name to its qualified form.

    Accepts ``"camera/motion_blur"``, a bare name where it is unique (``"frustum_occlusion"``) and the
    paper's short names (``"local_exp"``).

    Raises:
        TypeError: ``name`` is not a string.
        ValueError: unknown (with close matches) or ambiguous (listing the candidates).
    """
    if not isinstance(name, str):
        raise TypeError(f"mode must be a string such as 'camera/motion_blur'; got {type(name).__name__} {name!r}")
    _load()
    if name in _REGISTRY:
        return name
    registered = modes()
    bare = name.split("/", 1)[-1]
    prefix = name.split("/", 1)[0] if "/" in name else None
    hits = [
        q
        for q, cls in registered.items()
        if bare in (cls.spec.name, cls.spec.short_name) and (prefix is None or cls.spec.modality == prefix)
    ]
    if len(hits) == 1:
        return hits[0]
    if len(hits) > 1:
        raise ValueError(f"mode {name!r} is ambiguous: write one of {', '.join(hits)}")
    vocabulary = list(registered) + sorted({c.spec.name for c in registered.values()})
    close = difflib.get_close_matches(name, vocabulary, n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(close)}?" if close else f"; known modes: {', '.join(registered)}"
    raise ValueError(f"unknown mode {name!r}{hint}")


def get_mode(name: object) -> type[Mode]:
    """The registered mode class for a (possibly bare) name; see :func:`resolve_name`."""
    cls = _REGISTRY.get(name) if type(name) is str else None  # a qualified name: one dict lookup
    return cls if cls is not None else _REGISTRY[resolve_name(name)]
