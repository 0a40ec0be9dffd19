"""Severity solving: find the extent parameter that makes a mode hit a requested K.

Every mode exposes one scalar *strength* s on which its mask, and so K, is monotone non-decreasing.
:func:`solve_strength` brackets the target between the lowest and highest strength, raises
:class:`~corruptkit.errors.SeverityError` with the feasible range when the target lies outside, and
otherwise runs a safeguarded regula falsi (Illinois) to within the tolerance. K functions passed here
should be cheap (mask only), since they are evaluated a handful of times.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from corruptkit.errors import SeverityError

__all__ = ["K_TOLERANCE", "SOLVE_TOLERANCE", "solve_strength", "severity_of", "uniform_mask", "settle_mask", "check_K",
           "draw_target", "unit_strength"]

#: The contract: an achieved K is within this many percentage points of the target.
K_TOLERANCE = 0.25
#: What the solver aims for, leaving headroom under :data:`K_TOLERANCE`.
SOLVE_TOLERANCE = 0.05


def severity_of(mask: np.ndarray) -> float:
    """K = 100 * mean(M), computed in float64 from the mask exactly as given.

    numpy's float64 sum of the mask divided by its size, which is what ``np.mean(mask,
    dtype=np.float64)`` computes (the same bits), without ``np.mean``'s Python-level wrapper
    (~3-5 us a call, on every non-uniform mask)."""
    mask = np.asarray(mask)
    if not mask.size:  # NaN, with numpy's warning
        return float(100.0 * np.mean(mask, dtype=np.float64))
    return 100.0 * (float(_SUM(mask, axis=None, dtype=np.float64)) / mask.size)


_SUM = np.add.reduce


def uniform_mask(shape: tuple[int, int], value: float) -> np.ndarray:
    """A mask holding one value everywhere (a global mode's uniform strength), as a read-only
    zero-stride view of one float32: no memory, and its K is known without reading it
    (:func:`settle_mask`). Built straight on the one-element buffer (what ``np.broadcast_to`` makes,
    without its Python-level argument handling: 1.2 against 3.0 us)."""
    dims = tuple(shape)
    one = np.array((value,), np.float32)
    one.flags.writeable = False
    return np.ndarray(dims, np.float32, one, 0, (0,) * len(dims))


def settle_mask(mask: np.ndarray) -> tuple[np.ndarray, float]:
    """The mask to hand back and its K = 100 * mean(M).

    A zero-stride mask (from :func:`uniform_mask`) is one float32 value m by construction: its K
    is ``100 * float64(m)``, bit-identical to :func:`severity_of` of its fill (every partial sum
    k * m of the float64 mean is exact below 2**29 cells), and it is handed back as a fresh
    writable fill. Any other mask is returned as it is with :func:`severity_of`.
    """
    if not any(mask.strides) and mask.ndim and mask.size and mask.dtype == np.float32 and mask.size < 2**29:
        value = float(mask[(0,) * mask.ndim])  # the float32 exactly, as a double
        return _fill(mask.shape, value), 100.0 * value
    return mask, severity_of(mask)


def _fill(shape: tuple[int, ...], value: float) -> np.ndarray:
    """A fresh writable C-contiguous float32 array of ``shape`` holding ``value`` (a float32 value).

    ``np.empty`` + ``fill``: what ``np.full`` does without its Python wrapper. Measured right after a
    kernel, as ``ck.corrupt`` runs it (160 x 704, 600 interleaved calls, CPU time): the fixed cost
    with this fill 48-76 / 74-95 us for color_shift / night_lowlight against 52-90 / 76-105 with
    ``np.full`` and 52-92 / 84-109 with one float32's bytes repeated by ``bytearray`` (the fastest
    warm: 10.3 against 12.4 us, but it touches more code)."""
    out = np.empty(shape, np.float32)
    out.fill(value)
    return out


def check_K(K: object, name: str = "K") -> float:
    """Validate a requested severity in percent and return it as float.

    ``K`` is a number in percent (``60.0``) or a string with a percent sign (``"60%"``), as on the
    command line; a bare number is always read as percent, never as a fraction.

    Raises:
        TypeError: ``K`` is not a real number (or a string without a ``%`` sign).
        ValueError: ``K`` is NaN, infinite, or outside [0, 100], or a ``"..%"`` string that is no number.
    """
    if isinstance(K, str):
        text = K.strip()
        if not text.endswith("%"):
            raise TypeError(f"{name} must be a number in percent (60.0) or a string such as '60%'; got {K!r}")
        try:
            K = float(text[:-1])
        except ValueError:
            raise ValueError(f"{name} must be a percentage such as '60%'; got {K!r}") from None
    if isinstance(K, bool) or not isinstance(K, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number in percent (0-100); got {type(K).__name__} {K!r}")
    Kf = float(K)
    if not math.isfinite(Kf) or not 0.0 <= Kf <= 100.0:
        raise ValueError(f"{name} must be a finite percentage in [0, 100]; got {K!r}")
    return Kf


def solve_strength(
    K_of: Callable[[float], float],
    K_target: float,
    lo: float,
    hi: float,
    *,
    mode: str,
    tol: float = SOLVE_TOLERANCE,
    max_iter: int = 60,
    K_lo: float | None = None,
    K_hi: float | None = None,
) -> float:
    """Return a strength s in [lo, hi] with ``|K_of(s) - K_target| <= tol``.

    Args:
        K_of: strength -> K (percent), monotone non-decreasing on [lo, hi].
        K_target: the requested K, percent.
        lo, hi: the strength range the mode allows.
        mode: qualified mode name, for the error message.
        tol: target tolerance in percentage points.
        K_lo, K_hi: ``K_of(lo)`` and ``K_of(hi)`` when the caller already knows them.

    Raises:
        SeverityError: ``K_target`` lies outside [K_of(lo), K_of(hi)] by more than ``tol``.
    """
    f_lo = K_of(lo) if K_lo is None else K_lo
    if abs(f_lo - K_target) <= tol:
        return lo
    f_hi = K_of(hi) if K_hi is None else K_hi
    if abs(f_hi - K_target) <= tol:
        return hi
    if not f_lo < K_target < f_hi:
        raise SeverityError(mode, K_target, (f_lo, f_hi))
    a, b, fa, fb = lo, hi, f_lo - K_target, f_hi - K_target
    side = 0
    best_s, best_err = lo, abs(fa)
    for _ in range(max_iter):
        s = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
        # keep the step well inside the bracket, so plateaus cannot stall the search
        width = b - a
        s = min(max(s, a + 0.02 * width), b - 0.02 * width)
        fs = K_of(s) - K_target
        if abs(fs) < best_err:
            best_s, best_err = s, abs(fs)
        if abs(fs) <= tol:
            return s
        if fs > 0:
            b, fb = s, fs
            if side == -1:
                fa *= 0.5
            side = -1
        else:
            a, fa = s, fs
            if side == 1:
                fb *= 0.5
            side = 1
        if b - a <= 1e-12 * max(1.0, abs(hi - lo)):
            break
    if best_err <= tol:
        return best_s
    # K jumps across the target (a discontinuity at this strength): report what is reachable nearby.
    closest = K_of(best_s)
    raise SeverityError(
        mode, K_target, (f_lo, f_hi), why=f"K jumps across the target here; closest reachable {closest:.2f}%"
    )


def draw_target(
    train_K: tuple[float, float],
    rng: np.random.Generator,
    K_target: float | None,
    feasible: tuple[float, float] | None = None,
) -> float:
    """The K a sampler should solve for.

    The caller's target when given; otherwise a draw uniform over the training range, clipped into
    ``feasible`` (the range reachable on this frame) so that an untargeted draw never fails.
    Always consumes one uniform draw from ``rng`` so streams stay aligned whether or not a target is given.
    """
    lo, hi = train_K
    u = rng.random()  # the same double as rng.uniform() (0 + 1 * next_double), at a third of the call cost
    if K_target is not None:
        return K_target
    K = lo + u * (hi - lo)
    if feasible is not None:
        K = min(max(K, feasible[0]), feasible[1])
    return K


def unit_strength(params: dict, key: str = "strength") -> float:
    """Read a mode's scalar strength from replayed params, checking it lies in [0, 1]."""
    s = float(params[key])
    if not 0.0 <= s <= 1.0:
        raise ValueError(f"params[{key!r}] must be in [0, 1]; got {s}")
    return s
