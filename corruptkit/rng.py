"""Explicit random streams. corruptkit never touches a global RNG.

A sample's stream is derived from (dataset seed, sample index, modality) with
:class:`numpy.random.SeedSequence` and a named BitGenerator, so any sample can be regenerated on its
own and results never depend on how many workers produced them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BIT_GENERATOR", "make_rng", "sample_rng", "fresh_seed", "MODALITY_CODES"]

#: The BitGenerator every corruptkit stream uses; recorded in shards.
BIT_GENERATOR = "PCG64"

#: Stable integer codes that enter the SeedSequence entropy for each modality.
MODALITY_CODES = {"camera": 1, "lidar": 2, "scene": 3, "fusion": 4}


def make_rng(seed: int | list[int] | tuple[int, ...] | np.random.SeedSequence) -> np.random.Generator:
    """Return a Generator on :data:`BIT_GENERATOR` seeded from ``seed`` through a SeedSequence."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return np.random.Generator(getattr(np.random, BIT_GENERATOR)(ss))


def sample_rng(dataset_seed: int, index: int, modality: str, *extra: int) -> np.random.Generator:
    """The stream of one sample: a pure function of (dataset seed, sample index, modality, extra...)."""
    if modality not in MODALITY_CODES:
        raise ValueError(f"modality must be one of {sorted(MODALITY_CODES)}; got {modality!r}")
    return make_rng([int(dataset_seed), int(index), MODALITY_CODES[modality], *map(int, extra)])


def fresh_seed() -> int:
    """A new 63-bit seed from OS entropy (used when the caller gives none, then recorded)."""
    entropy = np.random.SeedSequence().entropy  # an int for a SeedSequence made without entropy
    return int(entropy) % (2**63)  # type: ignore[arg-type]
