"""The public corruption API: :func:`corrupt`, :func:`replay` and the :class:`Corruption` record."""

from __future__ import annotations

import inspect
import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from corruptkit.errors import SeverityError
from corruptkit.inputs import is_points
from corruptkit.levels import level_K
from corruptkit.mode import Mode
from corruptkit.params import check_params
from corruptkit.registry import get_mode, validator
from corruptkit.rng import fresh_seed, make_rng
from corruptkit.severity import K_TOLERANCE, check_K, settle_mask

__all__ = ["Corruption", "corrupt", "replay", "normalise_params"]


@dataclass(frozen=True, eq=False)
class Corruption:
    """The result of one corruption.

    Attributes:
        data: the corrupted input, same shape and dtype as the input (for a LiDAR point cloud, the
            corrupted cloud (N', 4+) float32; see the LiDAR modes).
        mask: float32 (H, W) in [0, 1], the damage mask M (0 = untouched, 1 = destroyed).
        K: 100 * mean(M), percent, computed in float64 from ``mask``.
        K_target: the requested K in percent, or None when K was sampled from the training range.
        mode: qualified mode name, e.g. ``"camera/motion_blur"``.
        modality: ``"camera"`` or ``"lidar"``.
        scope: ``"global"`` or ``"local"``.
        params: JSON-serialisable parameters; ``replay(x, params)`` reproduces data and mask exactly.
        seed: the seed the parameters were drawn with (None for a replay).
        extras: mode-specific companions (e.g. the BEV of a corrupted point cloud).
    """

    data: np.ndarray
    mask: np.ndarray
    K: float
    K_target: float | None
    mode: str
    modality: str
    scope: str
    params: dict[str, Any]
    seed: int | None
    extras: dict[str, Any] = field(default_factory=dict)

    def record(self) -> dict[str, Any]:
        """The JSON record (no arrays): mode, modality, scope, K, K_target, seed, params."""
        return {
            "mode": self.mode,
            "modality": self.modality,
            "scope": self.scope,
            "K": self.K,
            "K_target": self.K_target,
            "seed": self.seed,
            "params": self.params,
        }


def _corruption(**fields: Any) -> Corruption:
    """``Corruption(**fields)`` with every field given (the callers pass all ten), without the frozen
    dataclass ``__init__``'s ten ``object.__setattr__`` calls (0.5 against 1.6 us): the same frozen
    instance, its fields written straight into its ``__dict__``."""
    out = object.__new__(Corruption)
    out.__dict__.update(fields)
    return out


def normalise_params(params: dict[str, Any], *, source: str | None = None) -> dict[str, Any]:
    """Params as JSON will store them, so what is applied is exactly what a replay will read.

    Params made only of dicts with str keys, lists, str, int, bool, None and finite floats (of
    exactly those types, as modes emit them) come back as a copy of themselves: the JSON round
    trip is the identity on them (floats print as their shortest repr, which reads back to the
    same double). Anything else (tuples, numpy scalars, int keys) takes the round trip itself.

    Args:
        params: the params.
        source: ``"params"`` when the caller gave them (replay): a value JSON cannot hold (NaN, inf,
            an object) is then a ``ValueError`` naming ``params['key']``; None when a mode's sampler
            made them, where it is a bug of the mode (``RuntimeError``).
    """
    try:
        return _plain_copy(params)
    except _NotPlain:
        pass
    try:
        return json.loads(json.dumps(params, allow_nan=False))
    except (TypeError, ValueError, RecursionError) as exc:
        where = _not_json_at(params, "params") or "params"
        if source is not None:
            raise ValueError(f"{where} must be plain JSON data (finite numbers, strings, booleans, null, lists, dicts "
                             f"with string keys); {exc}") from None
        raise RuntimeError(f"mode parameters are not plain JSON data at {where}: {exc}") from exc


def _not_json_at(v: Any, where: str, depth: int = 0) -> str | None:
    """The path of the first value JSON cannot hold, e.g. ``params['blobs'][2]['x']`` (None: none found)."""
    if depth > 64:
        return where
    if isinstance(v, float):
        return None if math.isfinite(v) else where
    if v is None or isinstance(v, (str, int, bool)):
        return None
    if isinstance(v, (list, tuple)):
        for i, x in enumerate(v):
            found = _not_json_at(x, f"{where}[{i}]", depth + 1)
            if found:
                return found
        return None
    if isinstance(v, dict):
        for k, x in v.items():
            if not isinstance(k, str):
                return f"{where}[{k!r}]"
            found = _not_json_at(x, f"{where}[{k!r}]", depth + 1)
            if found:
                return found
        return None
    return where


def _params_from_json(text: str | bytes) -> Any:
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError("params JSON is nested too deeply to be Corruption.params") from None
    except ValueError as exc:  # json.JSONDecodeError, bad UTF-8
        raise ValueError(f"params is not valid JSON ({exc})") from None


class _NotPlain(Exception):
    pass


_SCALARS = (str, int, bool, type(None))
_FINITE = 1.7976931348623157e308


def _plain_copy(v: Any) -> Any:
    t = type(v)
    if t is float:
        if not -_FINITE <= v <= _FINITE:  # NaN or infinite: the round trip names it
            raise _NotPlain
        return v
    if t in _SCALARS:
        return v
    if t is list:
        return [_plain_copy(x) for x in v]
    if t is dict:
        out = {}
        for k, x in v.items():
            if type(k) is not str:
                raise _NotPlain
            tx = type(x)
            if tx is float and -_FINITE <= x <= _FINITE or tx is str or tx is int or tx is bool:
                out[k] = x  # a plain scalar leaf, without a call per key
            else:
                out[k] = _plain_copy(x)
        return out
    raise _NotPlain


def _run(cls: type[Mode], x: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    out = cls.apply(x, params)
    data, mask = out[0], out[1]
    extras = out[2] if len(out) > 2 else {}
    return data, mask, extras


def _ground_kw(cls: Any, x: np.ndarray, ground_z: float | None) -> dict[str, Any]:
    """``{"ground_z": ...}`` for a point mode's sampler, ``{}`` when none was given."""
    if ground_z is None:
        return {}
    if not ("points" in cls.spec.inputs and is_points(x)):
        raise ValueError(f"ground_z applies to point clouds given to a LiDAR point mode; got it for {cls.qualified} on {x.dtype} {x.shape}")
    if isinstance(ground_z, bool) or not isinstance(ground_z, (int, float, np.integer, np.floating)) or not np.isfinite(ground_z):
        raise TypeError(f"ground_z must be a finite number (z of the ground in the sensor frame, e.g. -1.73); got {ground_z!r}")
    return {"ground_z": float(ground_z)} if "ground_z" in inspect.signature(cls.sample).parameters else {}


def corrupt(
    x: np.ndarray,
    mode: str,
    K: float | None = None,
    *,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
    level: int | None = None,
    ground_z: float | None = None,
) -> Corruption:
    """Corrupt one frame with one mode.

    Args:
        x: a camera frame, uint8 (H, W, 3); or a LiDAR BEV, float32 (2, 256, 256); or a LiDAR
            point cloud, float32 (N, 4+).
        mode: ``"camera/<name>"`` / ``"lidar/<name>"``, or a bare name where unique.
        K: target severity in percent (``60.0`` or ``"60%"``; a bare number is always percent); None
            draws K uniformly from the mode's training range.
        seed: seed of the parameter draw; a fresh one is drawn (and recorded) when both ``seed`` and
            ``rng`` are None.
        rng: a ``numpy.random.Generator`` to draw from instead of ``seed`` (never both: the record
            then has ``seed`` None).
        level: a benchmark level 1-5 instead of ``K``: the target is the catalog's ``levels[level - 1]``
            (:mod:`corruptkit.levels`); with one seed, rising levels grow the same damage.
        ground_z: for a point cloud whose source knows it (KITTI -1.73, nuScenes -1.84; a Frame's
            ``ground_z``): z of the ground plane in the sensor frame. The point mode uses it instead
            of fitting the plane and records it in params.

    Returns:
        Corruption: data, mask, K, K_target, mode, modality, scope, params, seed.

    Raises:
        TypeError / ValueError: bad input, unknown or ambiguous mode, K not a number in [0, 100],
            ``level`` not in 1-5, or both ``K`` and ``level`` given.
        SeverityError: K is outside what the mode can reach on this frame (the message gives the range,
            and the level where one was asked for).
    """
    cls = get_mode(mode)
    x = validator(cls.spec.modality)(x)
    if level is not None:
        if K is not None:
            raise ValueError(f"give K or level, not both; got K={K!r} and level={level!r}")
        K = level_K(cls.qualified, level)
    K_target = None if K is None else check_K(K)
    if seed is not None and rng is not None:  # the record would name a seed that drew nothing
        raise TypeError(f"give seed= or rng=, not both (the params are drawn from one of them); got seed={seed!r} and rng")
    if rng is None:
        if seed is None:
            seed = fresh_seed()
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise TypeError(f"seed must be a non-negative int; got {seed!r}")
        seed = int(seed)
        rng = make_rng(seed)
    elif not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator; got {type(rng).__name__}")
    try:
        if ground_z is None:
            params = cls.sample(x, rng=rng, K_target=K_target)
        else:
            params = cls.sample(x, rng=rng, K_target=K_target, **_ground_kw(cls, x, ground_z))
            if "ground_z" in params:  # a sampler that fitted its own
                params["ground_z"] = float(ground_z)
    except SeverityError as exc:
        if level is None:
            raise
        raise exc.with_context(level=level) from None
    params = normalise_params({"mode": cls.qualified, **params})
    data, mask, extras = _run(cls, x, params)
    mask, K_achieved = settle_mask(mask)
    if K_target is not None and not abs(K_achieved - K_target) <= K_TOLERANCE:
        # a solver that misses is a bug in the mode, never something to hand back silently
        raise RuntimeError(f"{cls.qualified} reached K={K_achieved:.3f}% for a target of {K_target}%")
    return _corruption(
        data=data,
        mask=mask,
        K=K_achieved,
        K_target=K_target,
        mode=cls.qualified,
        modality=cls.spec.modality,
        scope=cls.spec.scope,
        params=params,
        seed=seed,
        extras=extras,
    )


def replay(x: np.ndarray, params: dict[str, Any]) -> Corruption:
    """Re-apply stored parameters: bit-identical data and mask, no RNG involved.

    Args:
        x: the same clean input the parameters were drawn for.
        params: ``Corruption.params`` (or its JSON form, as stored in a shard).

    Raises:
        TypeError / ValueError: ``params`` is not a dict with a ``"mode"`` entry or lacks a parameter
            of that mode, or bad input.
    """
    if isinstance(params, (str, bytes)):
        params = _params_from_json(params)
    if not isinstance(params, dict) or "mode" not in params:
        raise TypeError(f"params must be a dict from Corruption.params (with a 'mode' key); got {type(params).__name__}")
    try:
        cls = get_mode(params["mode"])
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"params['mode']: {exc}") from None
    x = validator(cls.spec.modality)(x)
    if cls.params_schema is not None:  # the mode's declared params table (corruptkit.params), checked once
        check_params(params, cls.params_schema)
    params = normalise_params(params, source="params")
    try:
        data, mask, extras = _run(cls, x, params)
    except KeyError as exc:
        raise ValueError(f"params for {cls.qualified} are incomplete: missing {exc.args[0]!r} (pass Corruption.params as returned)") from None
    mask, K_replayed = settle_mask(mask)
    return _corruption(
        data=data,
        mask=mask,
        K=K_replayed,
        K_target=None,
        mode=cls.qualified,
        modality=cls.spec.modality,
        scope=cls.spec.scope,
        params=params,
        seed=None,
        extras=extras,
    )
