"""Numeric helpers every kernel shares: per-thread scratch buffers and deterministic noise fields.

Noise is regenerated inside kernels from a ``noise_seed`` stored in params, so params stay small
JSON while a replay still reproduces every byte (the noise is a pure function of the params).
"""

from __future__ import annotations

import functools
import math
import statistics
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import cv2
import numpy as np
from corruptkit.rng import make_rng

__all__ = ["scratch", "last_result", "new_noise_seed", "gaussian_field", "normal_field8", "random_bytes", "noise_field8", "uniform_field"]


_SCRATCH = threading.local()
_LAST = threading.local()
_T = TypeVar("_T")


def scratch(slot: str, shape: tuple[int, ...], dtype: type | np.dtype) -> np.ndarray:
    """A reusable per-thread work array (contents undefined) for a kernel's temporaries.

    Frame-sized temporaries allocated afresh on every call cost more in page faults than the
    arithmetic on them (a 160 x 704 x 3 float32 chain runs 2x slower), so kernels write their
    intermediates into these and allocate only what they return. Never return a scratch array.
    """
    dtype = np.dtype(dtype)
    n = int(math.prod(shape)) * dtype.itemsize  # (math.prod: np.prod costs ~7 us a call here)
    pool = _SCRATCH.__dict__
    buf = pool.get(slot)
    if buf is None or buf.size < n:
        buf = pool[slot] = np.empty(max(n, 1), np.uint8)
    return buf[:n].view(dtype).reshape(shape)


def last_result(slot: str, same: tuple[Any, ...], key: Any, compute: Callable[[], _T]) -> _T:
    """``compute()``, remembered for the last call on this thread under ``slot`` (a one-entry memo).

    For a kernel that asks for what its sampler's last solver step computed on the same params: the
    call hits when every object of ``same`` is the very object of the last call (read-only arrays the
    caller caches per geometry or frame, so identity is exact and costs nothing) and ``key`` equals
    the last key (exact values, e.g. the strength and ``peaks.tobytes()``). An array result is handed
    back read-only; the entry, ``same`` included, is held until the slot's next miss.
    """
    last = getattr(_LAST, slot, None)
    if last is not None and len(last[0]) == len(same) and all(a is b for a, b in zip(last[0], same)) and last[1] == key:
        return last[2]
    value = compute()
    if isinstance(value, np.ndarray):
        value.setflags(write=False)
    setattr(_LAST, slot, (same, key, value))
    return value


def new_noise_seed(rng: np.random.Generator) -> int:
    """Draw the seed a kernel will regenerate its noise field from."""
    return int(rng.integers(0, 2**63 - 1))


def _ndtri(u: np.ndarray) -> np.ndarray:
    """Inverse standard-normal CDF of ``u`` (float64), from the standard library.

    ``statistics.NormalDist().inv_cdf`` (Wichura's AS241) agrees with ``scipy.special.ndtri``
    (Cephes) to 2e-15 at the table points and gives byte-identical float32 tables, without importing
    scipy.special (0.2 s idle, ~1.7 s under load) in every process that corrupts.
    """
    inv = statistics.NormalDist().inv_cdf
    return np.array([inv(v) for v in u.tolist()], np.float64)


@functools.cache
def _normal_lut() -> np.ndarray:
    # inverse normal CDF at the 65536 uint16 mid-points: a table lookup turns uniform bits into
    # standard normal samples ~10x faster than numpy's ziggurat at camera sizes
    u = (np.arange(65536, dtype=np.float64) + 0.5) / 65536.0
    return _ndtri(u).astype(np.float32)


def gaussian_field(shape: tuple[int, ...], noise_seed: int) -> np.ndarray:
    """float32 standard-normal field of ``shape`` (quantised to 16-bit inverse-CDF levels)."""
    n = int(np.prod(shape))
    bits = np.frombuffer(make_rng(noise_seed).bytes(2 * n), dtype=np.uint16)
    return _normal_lut()[bits].reshape(shape)


@functools.cache
def _normal_lut8() -> np.ndarray:
    # 256 inverse-CDF levels, re-centred and re-scaled to exactly zero mean and unit variance
    u = (np.arange(256, dtype=np.float64) + 0.5) / 256.0
    z = _ndtri(u)
    z = (z - z.mean()) / z.std()
    return z.astype(np.float32).reshape(1, 256, 1)


def normal_field8(shape: tuple[int, int, int], noise_seed: int, slot: str | None = None) -> np.ndarray:
    """float32 standard-normal field of shape (h, w, c), quantised to 256 inverse-CDF levels.

    One random byte per sample through ``cv2.LUT``: about 4x cheaper than :func:`gaussian_field` at
    camera sizes (0.25 ms against 1.1 ms at 160 x 704 x 3), with tails cut at +-2.9 sigma, which is
    plenty for image noise that ends up in 8-bit pixels anyway.
    """
    n = int(np.prod(shape))
    bits = np.frombuffer(make_rng(noise_seed).bytes(n), dtype=np.uint8).reshape(shape)
    if slot is None:
        return cv2.LUT(bits, _normal_lut8())
    return cv2.LUT(bits, _normal_lut8(), dst=scratch(slot, shape, np.float32))


def random_bytes(n: int, noise_seed: int) -> np.ndarray:
    """n uniform random bytes (uint8, read-only) from the seed's PCG64 stream.

    Drawn as raw 64-bit words: 4.5x faster than ``Generator.bytes`` (0.08 ms against 0.38 ms for
    160 x 704 x 3), which is most of the cost of a frame-sized noise field.
    """
    words = make_rng(noise_seed).bit_generator.random_raw((n + 7) // 8)
    out = words.view(np.uint8)[:n]
    out.flags.writeable = False  # as documented: callers that need to write take a copy
    return out


def noise_field8(shape: tuple[int, int, int], noise_seed: int, slot: str | None = None) -> np.ndarray:
    """Like :func:`normal_field8` (256 inverse-CDF levels, unit variance), from :func:`random_bytes`."""
    bits = random_bytes(int(np.prod(shape)), noise_seed).reshape(shape)
    if slot is None:
        return cv2.LUT(bits, _normal_lut8())
    return cv2.LUT(bits, _normal_lut8(), dst=scratch(slot, shape, np.float32))


def uniform_field(shape: tuple[int, ...], noise_seed: int) -> np.ndarray:
    """uint8 uniform field of ``shape`` (read-only), from :func:`random_bytes`."""
    return random_bytes(int(np.prod(shape)), noise_seed).reshape(shape)
