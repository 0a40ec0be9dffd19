"""Explicit random streams. corruptkit never touches a global RNG.

A sample's stream is derived from (dataset seed, sample index, modality) with
:class:`numpy.random.SeedSequence` and a named BitGenerator, so any sample can be regenerated on its
own and results never depend on how many workers produced them.

Stream keys
-----------
Every constant that enters a SeedSequence's entropy lives in this module; the modules that draw
only name them. The values are frozen: changing one changes the bytes of every output drawn from
that stream (shards, figures, checkpoints), so a new stream gets a new key, never a reused one.

Each key, its value, the entropy words it enters and where:

- ``MODALITY_CODES`` camera 1, lidar 2, scene 3, fusion 4: ``[dataset seed, sample index, code,
  *extra]`` in :func:`sample_rng` (curriculum draws, synthetic scenes, fusion flags, export).
- ``POOL_ROOT`` 0x636B706F6F6C ("ckpool") and ``SPLIT_CODES`` train 0, eval 1:
  ``[POOL_ROOT, split code, seed, *index]`` in :func:`corruptkit.protocol.pool_seed`.
- ``HELDOUT_K_CODE`` 7: ``[seed, index, 7]``, the held-out protocol's "beyond" K draw.
- ``VERIFY_ROOT`` 0x636B76726679 ("ckvrfy"): ``[VERIFY_ROOT, seed]``, the rows ``corruptkit verify
  --sample N --seed S`` re-renders (:func:`corruptkit.shards.verify.verify_dataset`).
- ``SCENE_LAYOUT_INDEX`` 0 and ``SCENE_FRAME_OFFSET`` 1: ``sample_rng(scene seed, 0, "scene")`` (the
  street) and ``sample_rng(scene seed, 1 + frame, "scene")`` in ``corruptkit.datasets.synthetic``.
- ``SHARD_ORDER_CODE`` 0 and ``ROW_ORDER_CODE`` 1: ``[seed, epoch, 0]`` (row-group order) and
  ``[seed, epoch, 1, group]`` (rows in a group) in :class:`corruptkit.torch.ShardDataset`.
- ``TRAIN_PURPOSE_CODES`` init 11, order 12, corrupt 13, split 14, flags 15, eval 16:
  ``[run seed, epoch, code, *extra]`` in ``corruptkit.torch.train.state.epoch_seed``.
- ``EVAL_CODE`` 77, ``EVAL_MODALITY_CODES`` camera 1, lidar 2, ``EVAL_SCHEME_CODES`` uniform 1,
  elliptical 2, ``EVAL_GENERIC_OFFSET`` 100: ``[seed, 77, route, modality code, catalog id]`` (a mode)
  or ``[seed, 77, route, 100 + modality code, scheme code, round(100 K)]`` (a generic scheme) in
  ``corruptkit.torch.evaluate.data``.

A mode's own streams are seeded from the ``noise_seed`` in its params (drawn from the sample's
stream), so replay needs no key beyond the params; the sub-streams a kernel derives from its
``noise_seed`` (``[noise_seed, code]``) are named constants of its own file. No stream key is ever a
bare number at the call (``tests/test_rng_streams.py`` checks).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np

__all__ = [
    "BIT_GENERATOR", "make_rng", "sample_rng", "fresh_seed", "STREAM_KEYS", "MODALITY_CODES", "POOL_ROOT",
    "SPLIT_CODES", "HELDOUT_K_CODE", "VERIFY_ROOT", "SCENE_LAYOUT_INDEX", "SCENE_FRAME_OFFSET", "SHARD_ORDER_CODE", "ROW_ORDER_CODE",
    "TRAIN_PURPOSE_CODES", "EVAL_CODE", "EVAL_MODALITY_CODES", "EVAL_SCHEME_CODES", "EVAL_GENERIC_OFFSET",
]

#: The BitGenerator every corruptkit stream uses; recorded in shards.
BIT_GENERATOR = "PCG64"

#: Stable integer codes that enter the SeedSequence entropy for each modality.
MODALITY_CODES: Final = {"camera": 1, "lidar": 2, "scene": 3, "fusion": 4}
#: First entropy word of every seed pool ("ckpool" in ASCII), so pools never alias other streams.
POOL_ROOT: Final = 0x636B706F6F6C
#: The split's word of a pool seed (also bit 62 of every pool seed).
SPLIT_CODES: Final = {"train": 0, "eval": 1}
#: Third word of the held-out protocol's "beyond the training range" K draw.
HELDOUT_K_CODE: Final = 7
#: First entropy word of verify's row sample ("ckvrfy" in ASCII).
VERIFY_ROOT: Final = 0x636B76726679
#: Sample index of a synthetic street's layout stream, and the offset of its frames' streams.
SCENE_LAYOUT_INDEX: Final = 0
SCENE_FRAME_OFFSET: Final = 1
#: Third word of the torch ShardDataset's row-group order and of the row order inside a group.
SHARD_ORDER_CODE: Final = 0
ROW_ORDER_CODE: Final = 1
#: Third word of each training purpose's per-epoch seed.
TRAIN_PURPOSE_CODES: Final = {"init": 11, "order": 12, "corrupt": 13, "split": 14, "flags": 15, "eval": 16}
#: Second word of every evaluation draw, and the codes of what is evaluated.
EVAL_CODE: Final = 77
EVAL_MODALITY_CODES: Final = {"camera": 1, "lidar": 2}
EVAL_SCHEME_CODES: Final = {"uniform": 1, "elliptical": 2}
EVAL_GENERIC_OFFSET: Final = 100

#: The table above as data (name -> value), for tests and tools.
STREAM_KEYS: Final = {
    "MODALITY_CODES": MODALITY_CODES, "POOL_ROOT": POOL_ROOT, "SPLIT_CODES": SPLIT_CODES,
    "HELDOUT_K_CODE": HELDOUT_K_CODE, "VERIFY_ROOT": VERIFY_ROOT, "SCENE_LAYOUT_INDEX": SCENE_LAYOUT_INDEX, "SCENE_FRAME_OFFSET": SCENE_FRAME_OFFSET,
    "SHARD_ORDER_CODE": SHARD_ORDER_CODE, "ROW_ORDER_CODE": ROW_ORDER_CODE,
    "TRAIN_PURPOSE_CODES": TRAIN_PURPOSE_CODES, "EVAL_CODE": EVAL_CODE, "EVAL_MODALITY_CODES": EVAL_MODALITY_CODES,
    "EVAL_SCHEME_CODES": EVAL_SCHEME_CODES, "EVAL_GENERIC_OFFSET": EVAL_GENERIC_OFFSET,
}


class _SeedSequence(np.random.SeedSequence):
    """numpy's SeedSequence, whose ``generate_state`` skips the ``np.errstate`` context numpy wraps
    around it (its words are C uint32 arithmetic that never reaches a ufunc, so the context changes
    nothing): the same state for every seed, ~1 us less per :func:`make_rng` (6.6 against 7.6 us)."""

    generate_state = getattr(np.random.SeedSequence.generate_state, "__wrapped__", np.random.SeedSequence.generate_state)


_BIT_GENERATOR = getattr(np.random, BIT_GENERATOR)


def make_rng(seed: int | Sequence[int] | np.random.SeedSequence) -> np.random.Generator:
    """Return a Generator on :data:`BIT_GENERATOR` seeded from ``seed`` through a SeedSequence."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else _SeedSequence(seed)
    return np.random.Generator(_BIT_GENERATOR(ss))


def sample_rng(dataset_seed: int, index: int, modality: str, *extra: int) -> np.random.Generator:
    """The stream of one sample: a pure function of (dataset seed, sample index, modality, extra...)."""
    if modality not in MODALITY_CODES:
        raise ValueError(f"modality must be one of {sorted(MODALITY_CODES)}; got {modality!r}")
    return make_rng([int(dataset_seed), int(index), MODALITY_CODES[modality], *map(int, extra)])


def fresh_seed() -> int:
    """A new 63-bit seed from OS entropy (used when the caller gives none, then recorded)."""
    entropy = np.random.SeedSequence().entropy  # an int for a SeedSequence made without entropy
    return int(entropy) % (2**63)  # type: ignore[arg-type]
