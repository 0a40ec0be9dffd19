"""The mode catalog, read from the TOML tables in ``catalog/`` (installed as ``corruptkit.catalog_data``).

Every number that describes a mode (scope, training K range, Table II evaluation K, hard-phase flag)
lives in those tables; code reads it from here and never types it twice.
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import asdict, dataclass
from importlib import resources
from typing import Any

__all__ = ["ModeSpec", "catalog", "spec", "curriculum_constants", "MODALITIES", "INPUT_FORMS"]

MODALITIES: tuple[str, ...] = ("camera", "lidar")
#: The input forms a mode of each modality may accept (catalog field ``inputs``): a camera frame
#: uint8 (H, W, 3); a LiDAR BEV float32 (2, 256, 256) or point cloud float32 (N, 4+).
INPUT_FORMS: dict[str, tuple[str, ...]] = {"camera": ("image",), "lidar": ("bev", "points")}


@dataclass(frozen=True)
class ModeSpec:
    """One catalog row.

    Attributes:
        qualified: ``"<modality>/<name>"``, the name the registry knows the mode by.
        modality: ``"camera"`` or ``"lidar"``.
        id: the mode's number in the paper's tables (1-based, per modality); it enters random-stream
            keys (:mod:`corruptkit.rng`), so it never changes.
        mode_id: the stable identifier of the row, ``"<modality>.<name at first release>"``
            (``"camera.signal_drop"``), unique across modalities. A renamed mode keeps its mode_id;
            a removed mode's mode_id is never reused. Records and tools that must survive renames
            key on it.
        name: the mode's full name, e.g. ``"local_exposure_pulse"``.
        short_name: the paper's shortened name, e.g. ``"local_exp"``.
        analogue: the real-world failure it models.
        description: what the corruption does.
        scope: ``"global"`` (sensor-wide support) or ``"local"`` (geometrically bounded support).
        train_K: (low, high) training severity range, percent.
        eval_K: severity used for the paper's Table II, percent (may lie beyond ``train_K``).
        hard: whether the mode belongs to the Phase 4 hard mix.
        mask_meaning: what a value of the damage mask M means physically for this mode.
        reachable_note: where the reachable K range differs from the paper's, why (else empty).
        levels: five benchmark severities K1..K5 (percent), rising, for ``level=1..5``.
        departure: where the physically grounded fault departs from the paper's literal text,
            one line why (else empty).
        inputs: the input forms the mode accepts, from :data:`INPUT_FORMS` of its modality
            (``("image",)``, ``("bev", "points")``, ``("bev",)``).
    """

    qualified: str
    modality: str
    id: int
    name: str
    short_name: str
    analogue: str
    description: str
    scope: str
    train_K: tuple[float, float]
    eval_K: float
    hard: bool
    mask_meaning: str
    reachable_note: str = ""
    levels: tuple[float, ...] = ()
    departure: str = ""
    mode_id: str = ""
    inputs: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["train_K"] = list(self.train_K)
        d["levels"] = list(self.levels)
        d["inputs"] = list(self.inputs)
        return d


def _read_table(modality: str) -> list[ModeSpec]:
    text = resources.files("corruptkit.catalog_data").joinpath(f"{modality}.toml").read_text("utf-8")
    rows = tomllib.loads(text)["mode"]
    specs = []
    for row in rows:
        lo, hi = row["train_K"]
        specs.append(
            ModeSpec(
                qualified=f"{modality}/{row['name']}",
                modality=modality,
                id=int(row["id"]),
                name=row["name"],
                short_name=row["short_name"],
                analogue=row["analogue"],
                description=row["description"],
                scope=row["scope"],
                train_K=(float(lo), float(hi)),
                eval_K=float(row["eval_K"]),
                hard=bool(row["hard"]),
                mask_meaning=row["mask_meaning"],
                reachable_note=row.get("reachable_note", ""),
                levels=tuple(float(v) for v in row.get("levels", ())),
                departure=row.get("departure", ""),
                mode_id=_mode_id(modality, row),
                inputs=_inputs(modality, row),
            )
        )
    return specs


def _mode_id(modality: str, row: dict[str, Any]) -> str:
    mode_id = row.get("mode_id")
    if not isinstance(mode_id, str) or not mode_id.startswith(f"{modality}.") or "/" in mode_id:
        raise ValueError(f"catalog/{modality}.toml: mode {row.get('name')!r} needs mode_id = \"{modality}.<name>\"; got {mode_id!r}")
    return mode_id


def _inputs(modality: str, row: dict[str, Any]) -> tuple[str, ...]:
    inputs = row.get("inputs")
    allowed = INPUT_FORMS[modality]
    if not isinstance(inputs, list) or not inputs or not set(inputs) <= set(allowed) or len(set(inputs)) != len(inputs):
        raise ValueError(f"catalog/{modality}.toml: mode {row.get('name')!r} needs inputs = distinct values of {list(allowed)}; got {inputs!r}")
    return tuple(inputs)


@functools.cache
def _all_specs() -> tuple[ModeSpec, ...]:
    specs = tuple(s for m in MODALITIES for s in _read_table(m))
    ids = [s.mode_id for s in specs]
    if len(set(ids)) != len(ids):
        raise ValueError(f"catalog: mode_id must be unique; got {sorted(i for i in ids if ids.count(i) > 1)}")
    return specs


def catalog(modality: str | None = None) -> tuple[ModeSpec, ...]:
    """Return the catalog's mode specs, camera first, in the paper's order.

    Args:
        modality: ``"camera"`` or ``"lidar"`` to keep one modality; ``None`` for all 13 modes.

    Raises:
        ValueError: ``modality`` is not one of the known modalities.
    """
    if modality is None:
        return _all_specs()
    if modality not in MODALITIES:
        raise ValueError(f"modality must be one of {list(MODALITIES)}; got {modality!r}")
    return tuple(s for s in _all_specs() if s.modality == modality)


def spec(qualified: str) -> ModeSpec:
    """Return the catalog row of a qualified mode name (``"camera/ghosting"``)."""
    for s in _all_specs():
        if s.qualified == qualified:
            return s
    raise KeyError(qualified)


@functools.cache
def curriculum_constants() -> dict[str, dict[str, Any]]:
    """The curriculum constants of Supplementary S6, from ``catalog/curriculum.toml``."""
    text = resources.files("corruptkit.catalog_data").joinpath("curriculum.toml").read_text("utf-8")
    return tomllib.loads(text)
