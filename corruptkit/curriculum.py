"""Training curricula (paper Supplementary S6): phase schedules, loss-weight ramps and mode samplers.

Two schedules, each a frozen dataclass whose defaults are read from ``catalog/curriculum.toml`` and
overridden with :func:`dataclasses.replace` (or keyword overrides to :meth:`from_catalog`):

- :class:`PerceptionSchedule` (per modality): epoch -> phase, ``p_aug``, single or dual
  [clean | noisy] branch, the mode distribution of each phase, and the staggered ramps
  ``lambda_con(e)`` / ``lambda_cal(e)``.
- :class:`FusionSchedule`: epoch -> phase and the fault flags ``(b_rgb, b_lid)`` of each phase.

The samplers :class:`Augmentor` (one modality) and :class:`FusionAugmentor` (both) turn a schedule
into corruptions. A sample's stream is a pure function of ``(seed, index, modality)`` through
:func:`corruptkit.rng.sample_rng`, so a sample never depends on which worker draws it or in what
order; both classes hold only plain data and pickle cleanly (fork and spawn).

>>> aug = Augmentor("camera", epoch=50, seed=7)                 # doctest: +SKIP
>>> r = aug(frame, index=123)                                   # always a Corruption
>>> r.mode, r.K                                                 # ("clean", 0.0) when p_aug says no
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from corruptkit.catalog import MODALITIES, catalog, curriculum_constants
from corruptkit.core import Corruption, corrupt
from corruptkit.inputs import is_points
from corruptkit.registry import validator
from corruptkit.rng import sample_rng

__all__ = [
    "CLEAN",
    "PerceptionSchedule",
    "FusionSchedule",
    "Augmentor",
    "FusionAugmentor",
    "clean_corruption",
    "perception_phase",
    "fusion_phase",
    "lambda_con",
    "lambda_cal",
    "mode_distribution",
    "fusion_flag_distribution",
]

#: The ``mode`` of a sample the curriculum left clean (mask all zeros, K = 0).
CLEAN = "clean"

_PHASES = (1, 2, 3, 4)


def _check_epoch(epoch: object, N: int) -> float:
    if isinstance(epoch, bool) or not isinstance(epoch, (int, float, np.integer, np.floating)):
        raise TypeError(f"epoch must be a number (1-based); got {type(epoch).__name__} {epoch!r}")
    e = float(epoch)
    if not math.isfinite(e) or e < 1 or e > N:
        raise ValueError(f"epoch must be in [1, {N}] (the schedule's N); got {epoch!r}")
    return e


def _check_phase(phase: object) -> int:
    if isinstance(phase, bool) or not isinstance(phase, (int, np.integer)) or int(phase) not in _PHASES:
        raise ValueError(f"phase must be one of {list(_PHASES)}; got {phase!r}")
    return int(phase)


def _phase_of(e: float, P1: float, P2: float, P3: float) -> int:
    # Phase 1 is e <= P1, Phase 2 is P1 < e <= P2, Phase 3 is P2 < e <= P3, Phase 4 is e > P3 (S6).
    if e <= P1:
        return 1
    if e <= P2:
        return 2
    if e <= P3:
        return 3
    return 4


@dataclass(frozen=True)
class PerceptionSchedule:
    """The perception-stage curriculum of one modality (S6 A); defaults from ``catalog/curriculum.toml``.

    Attributes:
        P1, P2, P3, N: phase boundaries and the number of epochs (Phase 1 is ``e <= P1``).
        p_aug_phase1: probability that a Phase 1 frame is corrupted (single branch).
        p_aug: probability that the noisy branch is corrupted from Phase 2 on.
        lidar_signal_drop_cap_phase1: Phase 1 share of ``lidar/signal_drop`` in the mode mix of
            corrupted frames (the cap; the other modes share the rest uniformly).
        lambda_con_max, lambda_cal_max: the full consistency and calibration weights.
        ramp_epochs: the ramp unit (the paper's Delta P2 = 20).
        con_ramp_fraction: lambda_con reaches its maximum after this fraction of ``ramp_epochs``.
        cal_delay_fraction, cal_ramp_fraction: lambda_cal starts after ``cal_delay_fraction *
            ramp_epochs`` and ramps over ``cal_ramp_fraction * ramp_epochs``.
        hard_weight: Phase 4 probability mass of the catalog's ``hard`` modes (the rest goes
            uniformly to the other modes).
    """

    P1: int
    P2: int
    P3: int
    N: int
    p_aug_phase1: float
    p_aug: float
    lidar_signal_drop_cap_phase1: float
    lambda_con_max: float
    lambda_cal_max: float
    ramp_epochs: float
    con_ramp_fraction: float
    cal_delay_fraction: float
    cal_ramp_fraction: float
    hard_weight: float

    def __post_init__(self) -> None:
        if not 0 < self.P1 < self.P2 < self.P3 < self.N:
            raise ValueError(f"phase boundaries must satisfy 0 < P1 < P2 < P3 < N; got {self.P1}, {self.P2}, {self.P3}, {self.N}")
        for name in ("p_aug_phase1", "p_aug", "lidar_signal_drop_cap_phase1", "hard_weight"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1]; got {v!r}")
        if self.ramp_epochs <= 0 or self.con_ramp_fraction <= 0 or self.cal_ramp_fraction <= 0:
            raise ValueError("ramp_epochs, con_ramp_fraction and cal_ramp_fraction must be > 0")

    @classmethod
    def from_catalog(cls, **overrides: Any) -> PerceptionSchedule:
        """The reference schedule of ``catalog/curriculum.toml`` with ``overrides`` applied.

        Raises:
            TypeError: an override names no field of the schedule.
        """
        base = cls(**curriculum_constants()["perception"])
        return _replace(base, overrides)

    def phase(self, epoch: float) -> int:
        """The phase (1-4) of a 1-based epoch."""
        return _phase_of(_check_epoch(epoch, self.N), self.P1, self.P2, self.P3)

    def p_aug_of(self, phase: int) -> float:
        """Probability that a frame of ``phase`` is corrupted (the noisy branch, in dual phases)."""
        return self.p_aug_phase1 if _check_phase(phase) == 1 else self.p_aug

    @staticmethod
    def dual(phase: int) -> bool:
        """True where batches are [clean | noisy] halves (Phase 2 on), False for a single branch."""
        return _check_phase(phase) >= 2

    def lambda_con(self, epoch: float) -> float:
        """Consistency weight: ``lambda_con_max * min((e - P1) / (con_ramp_fraction * ramp_epochs), 1)``; 0 in Phase 1."""
        e = _check_epoch(epoch, self.N)
        if e <= self.P1:
            return 0.0
        return self.lambda_con_max * min((e - self.P1) / (self.con_ramp_fraction * self.ramp_epochs), 1.0)

    def lambda_cal(self, epoch: float) -> float:
        """Calibration weight: ``lambda_cal_max * clip((e - P1 - cal_delay*ramp) / (cal_ramp*ramp), 0, 1)``; 0 in Phase 1."""
        e = _check_epoch(epoch, self.N)
        if e <= self.P1:
            return 0.0
        x = (e - self.P1 - self.cal_delay_fraction * self.ramp_epochs) / (self.cal_ramp_fraction * self.ramp_epochs)
        return self.lambda_cal_max * min(max(x, 0.0), 1.0)

    def mode_distribution(self, modality: str, phase: int, names: tuple[str, ...] | None = None) -> dict[str, float]:
        """Probability of each mode among the *corrupted* frames of ``phase``.

        Args:
            modality: ``"camera"`` or ``"lidar"``.
            phase: 1-4.
            names: the qualified modes to mix (default: the catalog's modes of ``modality``).

        Returns:
            dict qualified mode -> probability (sums to 1; modes with weight 0 are left out).

        Raises:
            ValueError: unknown modality or phase, or no mode left to draw in this phase.
        """
        if modality not in MODALITIES:
            raise ValueError(f"modality must be one of {list(MODALITIES)}; got {modality!r}")
        phase = _check_phase(phase)
        specs = {s.qualified: s for s in catalog(modality)}
        names = tuple(specs) if names is None else tuple(names)
        unknown = [n for n in names if n not in specs]
        if unknown:
            raise ValueError(f"modes {unknown} are not {modality} modes of the catalog")
        weights: dict[str, float] = {}
        if phase == 1:
            # S6: "the strongest mode is excluded for the camera and capped at a 5% frame share for the LiDAR"
            pool = [n for n in names if n != "camera/signal_drop"]
            capped = "lidar/signal_drop"
            if capped in pool:
                rest = [n for n in pool if n != capped]
                share = min(self.lidar_signal_drop_cap_phase1, 1.0 / len(pool)) if rest else 1.0
                weights = {n: (1.0 - share) / len(rest) for n in rest} | {capped: share}
            else:
                weights = {n: 1.0 / len(pool) for n in pool}
        elif phase in (2, 3):
            weights = {n: 1.0 / len(names) for n in names} if names else {}
        else:
            hard = [n for n in names if specs[n].hard]
            easy = [n for n in names if not specs[n].hard]
            w_hard = self.hard_weight if easy else 1.0
            w_hard = w_hard if hard else 0.0
            weights = {n: w_hard / len(hard) for n in hard} | {n: (1.0 - w_hard) / len(easy) for n in easy}
        weights = {n: w for n, w in weights.items() if w > 0}
        if not weights:
            raise ValueError(f"phase {phase} leaves no {modality} mode to draw from {list(names)}")
        total = sum(weights.values())
        return {n: weights[n] / total for n in names if n in weights}


@dataclass(frozen=True)
class FusionSchedule:
    """The fusion-stage curriculum (S6 C); defaults from ``catalog/curriculum.toml``.

    Attributes:
        P1, P2, P3, N: phase boundaries and number of epochs.
        phase3_fault_probability: Pr(b_m = 1) of each flag in Phases 3 and 4.
        hard_weight: Phase 4 mass of the hard modes in each modality's mix (from the perception table).
    """

    P1: int
    P2: int
    P3: int
    N: int
    phase3_fault_probability: float
    hard_weight: float

    def __post_init__(self) -> None:
        if not 0 < self.P1 < self.P2 < self.P3 < self.N:
            raise ValueError(f"phase boundaries must satisfy 0 < P1 < P2 < P3 < N; got {self.P1}, {self.P2}, {self.P3}, {self.N}")
        for name in ("phase3_fault_probability", "hard_weight"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1]; got {v!r}")

    @classmethod
    def from_catalog(cls, **overrides: Any) -> FusionSchedule:
        c = curriculum_constants()
        base = cls(**c["fusion"], hard_weight=c["perception"]["hard_weight"])
        return _replace(base, overrides)

    def phase(self, epoch: float) -> int:
        return _phase_of(_check_epoch(epoch, self.N), self.P1, self.P2, self.P3)

    def flag_distribution(self, phase: int) -> dict[tuple[int, int], float]:
        """Probability of each fault-flag pair ``(b_rgb, b_lid)`` in ``phase`` (zero entries left out)."""
        phase = _check_phase(phase)
        if phase == 1:
            return {(0, 0): 1.0}
        if phase == 2:
            return {(0, 0): 1 / 3, (1, 0): 1 / 3, (0, 1): 1 / 3}
        p = self.phase3_fault_probability
        d = {(a, b): (p if a else 1 - p) * (p if b else 1 - p) for a in (0, 1) for b in (0, 1)}
        return {k: v for k, v in d.items() if v > 0}

    def perception(self) -> PerceptionSchedule:
        """The perception schedule whose mode mixes the fusion phases reuse (uniform; hard in Phase 4)."""
        return PerceptionSchedule.from_catalog(hard_weight=self.hard_weight)


def _replace(base: Any, overrides: dict[str, Any]) -> Any:
    fields = {f.name for f in dataclasses.fields(base)}
    bad = sorted(set(overrides) - fields)
    if bad:
        raise TypeError(f"unknown {type(base).__name__} override(s) {bad}; known: {sorted(fields)}")
    return dataclasses.replace(base, **overrides)


# --- plain schedule functions on the reference configuration ------------------------------------


def perception_phase(epoch: float, **overrides: Any) -> int:
    """Perception phase (1-4) of a 1-based epoch."""
    return PerceptionSchedule.from_catalog(**overrides).phase(epoch)


def fusion_phase(epoch: float, **overrides: Any) -> int:
    """Fusion phase (1-4) of a 1-based epoch."""
    return FusionSchedule.from_catalog(**overrides).phase(epoch)


def lambda_con(epoch: float, **overrides: Any) -> float:
    """Consistency weight at ``epoch`` (0.5 * min((e - 45) / 10, 1) by default; 0 in Phase 1)."""
    return PerceptionSchedule.from_catalog(**overrides).lambda_con(epoch)


def lambda_cal(epoch: float, **overrides: Any) -> float:
    """Calibration weight at ``epoch`` (clip((e - 51) / 14, 0, 1) by default; 0 in Phase 1)."""
    return PerceptionSchedule.from_catalog(**overrides).lambda_cal(epoch)


def mode_distribution(modality: str, phase: int, **overrides: Any) -> dict[str, float]:
    """The mode mix of corrupted frames in ``phase`` over the catalog's modes of ``modality``."""
    return PerceptionSchedule.from_catalog(**overrides).mode_distribution(modality, phase)


def fusion_flag_distribution(phase: int, **overrides: Any) -> dict[tuple[int, int], float]:
    """``(b_rgb, b_lid)`` -> probability in fusion ``phase``."""
    return FusionSchedule.from_catalog(**overrides).flag_distribution(phase)


# --- samplers --------------------------------------------------------------------------------------


def clean_corruption(x: np.ndarray, modality: str, *, seed: int | None = None) -> Corruption:
    """The record of a frame left clean: ``mode == "clean"``, data = a copy of ``x``, mask zeros, K 0.

    Its params ``{"mode": "clean", "modality": modality}`` replay through :func:`corruptkit.protocol.replay`.
    """
    x = validator(modality)(x)
    if modality == "lidar":  # a BEV or a point cloud: the mask is on the BEV grid either way
        from corruptkit.inputs import BEV_SHAPE

        shape = BEV_SHAPE[1:]
    else:
        shape = x.shape[:2]
    return Corruption(
        data=x.copy(),
        mask=np.zeros(shape, np.float32),
        K=0.0,
        K_target=None,
        mode=CLEAN,
        modality=modality,
        scope="global",
        params={"mode": CLEAN, "modality": modality},
        seed=seed,
    )


def _draw(dist: dict[Any, float], u: float) -> Any:
    # inverse-CDF draw on a fixed key order: one uniform per choice keeps streams aligned
    acc = 0.0
    keys = list(dist)
    for k in keys:
        acc += dist[k]
        if u < acc:
            return k
    return keys[-1]


class Augmentor:
    """Curriculum-aware sampler of one modality: ``aug(x, index=i)`` -> :class:`~corruptkit.Corruption`.

    Each call decides, from the stream of ``(seed, index, modality)``, whether the frame is corrupted
    (probability ``p_aug`` of the phase), which mode (the phase's mode distribution) and the mode's
    own seed; ``ck.corrupt(x, r.mode, r.K_target, seed=r.seed)`` then reproduces ``r`` exactly.

    The return type is always a :class:`~corruptkit.Corruption`: a frame left clean comes back with
    ``mode == "clean"``, ``data`` a copy of the input, a zero mask and ``K == 0``.

    Args:
        modality: ``"camera"`` or ``"lidar"``.
        phase: curriculum phase 1-4; or give ``epoch`` instead (exactly one of the two).
        epoch: 1-based training epoch, mapped to its phase.
        seed: dataset seed (a non-negative int).
        K: optional fixed target severity in percent for every corrupted frame (default: drawn
            from each mode's training range).
        modes: qualified modes to mix (default: the catalog's modes of ``modality``); each must be
            registered by the time a frame is corrupted.
        schedule: a :class:`PerceptionSchedule` (default: the catalog's).
        **overrides: fields of the schedule to replace, e.g. ``hard_weight=0.9``.

    Raises:
        ValueError / TypeError: bad modality, phase, epoch, seed or override.
    """

    def __init__(
        self,
        modality: str,
        *,
        phase: int | None = None,
        epoch: float | None = None,
        seed: int = 0,
        K: float | None = None,
        modes: tuple[str, ...] | list[str] | None = None,
        schedule: PerceptionSchedule | None = None,
        **overrides: Any,
    ) -> None:
        if modality not in MODALITIES:
            raise ValueError(f"modality must be one of {list(MODALITIES)}; got {modality!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise TypeError(f"seed must be a non-negative int; got {seed!r}")
        sched = schedule if schedule is not None else PerceptionSchedule.from_catalog()
        sched = _replace(sched, overrides) if overrides else sched
        if (phase is None) == (epoch is None):
            raise ValueError(f"give exactly one of phase= or epoch=; got phase={phase!r}, epoch={epoch!r}")
        self.modality = modality
        self.schedule = sched
        self.epoch = None if epoch is None else float(epoch)
        self.phase = sched.phase(epoch) if epoch is not None else _check_phase(phase)
        self.seed = int(seed)
        self.K = K
        self.p_aug = sched.p_aug_of(self.phase)
        self.dual = sched.dual(self.phase)
        names = tuple(modes) if modes is not None else tuple(s.qualified for s in catalog(modality))
        # the mix is catalog data; a mode is looked up in the registry only when a frame is corrupted
        self.distribution = sched.mode_distribution(modality, self.phase, names)

    def __repr__(self) -> str:
        return f"Augmentor({self.modality!r}, phase={self.phase}, seed={self.seed}, p_aug={self.p_aug}, dual={self.dual})"

    def _epoch_or(self, epoch: float | None) -> float:
        if epoch is not None:
            return epoch
        if self.epoch is None:
            raise ValueError(f"this Augmentor was built with phase={self.phase}, not an epoch; pass the epoch: lambda_con(epoch)")
        return self.epoch

    def lambda_con(self, epoch: float | None = None) -> float:
        """The consistency weight lambda_con(e) of this augmentor's schedule (S6), at ``epoch`` or,
        by default, at the epoch the augmentor was built for; see :meth:`PerceptionSchedule.lambda_con`."""
        return self.schedule.lambda_con(self._epoch_or(epoch))

    def lambda_cal(self, epoch: float | None = None) -> float:
        """The calibration weight lambda_cal(e) of this augmentor's schedule (S6), at ``epoch`` or,
        by default, at the epoch the augmentor was built for; see :meth:`PerceptionSchedule.lambda_cal`."""
        return self.schedule.lambda_cal(self._epoch_or(epoch))

    def choose(self, index: int) -> tuple[str, int]:
        """The mode (or ``"clean"``) and the mode seed of sample ``index``, without touching a frame."""
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
            raise TypeError(f"index must be a non-negative int; got {index!r}")
        rng = sample_rng(self.seed, int(index), self.modality)
        u_aug, u_mode = rng.uniform(size=2)
        mode_seed = int(rng.integers(0, 2**63 - 1))
        if not u_aug < self.p_aug:
            return CLEAN, mode_seed
        return _draw(self.distribution, float(u_mode)), mode_seed

    def __call__(self, x: np.ndarray, *, index: int, ground_z: float | None = None) -> Corruption:
        """Corrupt (or not) sample ``index`` of the dataset; see the class docstring.

        Args:
            x: the frame (camera image, LiDAR BEV or point cloud).
            index: the sample's position in the dataset.
            ground_z: for a point cloud whose source knows it (a Frame's ``ground_z``): z of the
                ground plane in the sensor frame, passed to the point mode (which then fits no
                plane and records it in params); ignored for images and BEVs, None fits it.
        """
        mode, mode_seed = self.choose(index)
        if mode == CLEAN:
            return clean_corruption(x, self.modality, seed=mode_seed)
        known = ground_z if ground_z is not None and isinstance(x, np.ndarray) and is_points(x) else None
        return corrupt(x, mode, self.K, seed=mode_seed, ground_z=known)

    def branches(self, x: np.ndarray, *, index: int) -> tuple[Corruption, ...]:
        """``(noisy,)`` in the single-branch phase, ``(clean, noisy)`` from Phase 2 on."""
        noisy = self(x, index=index)
        if not self.dual:
            return (noisy,)
        return (clean_corruption(x, self.modality), noisy)


class FusionAugmentor:
    """Fusion-stage sampler: ``aug(image, bev, index=i)`` -> (camera Corruption, LiDAR Corruption, (b_rgb, b_lid)).

    The flags come from the stream of ``(seed, index, "fusion")``; a flagged modality is corrupted
    with a mode from the phase's mix (uniform in Phases 2-3, the hard mix in Phase 4), an unflagged
    one comes back clean (``mode == "clean"``).
    """

    def __init__(
        self,
        *,
        phase: int | None = None,
        epoch: float | None = None,
        seed: int = 0,
        schedule: FusionSchedule | None = None,
        **overrides: Any,
    ) -> None:
        sched = schedule if schedule is not None else FusionSchedule.from_catalog()
        sched = _replace(sched, overrides) if overrides else sched
        if (phase is None) == (epoch is None):
            raise ValueError(f"give exactly one of phase= or epoch=; got phase={phase!r}, epoch={epoch!r}")
        self.schedule = sched
        self.phase = sched.phase(epoch) if epoch is not None else _check_phase(phase)
        self.seed = int(seed)
        self.flags = sched.flag_distribution(self.phase)
        # the per-modality mixes: uniform for fusion Phases 1-3 (perception Phase 2), hard in Phase 4
        per_phase = 4 if self.phase == 4 else 2
        self._augs = {
            m: Augmentor(m, phase=per_phase, seed=self.seed, schedule=sched.perception(), p_aug=1.0) for m in MODALITIES
        }

    def flags_of(self, index: int) -> tuple[int, int]:
        rng = sample_rng(self.seed, int(index), "fusion")
        return _draw(self.flags, float(rng.uniform()))

    def __call__(self, image: np.ndarray, bev: np.ndarray, *, index: int) -> tuple[Corruption, Corruption, tuple[int, int]]:
        b_rgb, b_lid = self.flags_of(index)
        cam = self._augs["camera"](image, index=index) if b_rgb else clean_corruption(image, "camera")
        lid = self._augs["lidar"](bev, index=index) if b_lid else clean_corruption(bev, "lidar")
        return cam, lid, (b_rgb, b_lid)
