"""Range-modulated Bernoulli noise: where a LiDAR fault puts its false or spurious returns.

Real LiDAR ray density falls off with range, so a fault that makes the sensor report returns that
are not there (jamming, backscatter from droplets, mud on the dome, dust) produces more of them near
the sensor. Every injector of false returns in :mod:`corruptkit.lidar` therefore draws its cells (or
points) independently with probability

    p = peak * (1 - r) * weight,        r = normalised range in [0, 1] (SPEC section 3),

where ``peak``, the density at r = 0, is capped between 1 % and 3 % (paper, Supplementary S3: this
keeps near-field speckle from dominating the severity mask) and ``weight`` in [0, 1] lets a mode gate
or modulate the draw (the fault's strength, a wedge, a dust envelope).

Draws are exact and cheap for such sparse densities: candidates are first drawn at the constant
rate ``peak`` by geometric gaps (about ``peak * n`` draws instead of ``n``), then thinned with
probability ``(1 - r) * weight``. The stream depends only on ``(noise_seed, n, peak)``, not on
``weight``, so a larger weight always selects a superset of the same cells: severity solvers see
false returns grow monotonically with strength.

>>> from corruptkit.lidar.bernoulli import draw
>>> from corruptkit.datasets.bev import normalised_range
>>> cells = draw(normalised_range(), peak=0.02, noise_seed=7)   # bool (256, 256), ~1 % of cells
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from corruptkit.rng import make_rng

__all__ = ["PEAK_RANGE", "check_peak", "inclusion_probability", "draw", "draw_sparse", "draw_peak"]

#: Allowed peak inclusion probability (at r = 0), inclusive.
PEAK_RANGE = (0.01, 0.03)


def check_peak(peak: Any, name: str = "peak") -> float:
    """Validate a peak density and return it as float.

    Raises:
        TypeError: ``peak`` is not a real number.
        ValueError: ``peak`` lies outside :data:`PEAK_RANGE` (1 %-3 %).
    """
    if isinstance(peak, bool) or not isinstance(peak, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number in [{PEAK_RANGE[0]}, {PEAK_RANGE[1]}]; got {type(peak).__name__} {peak!r}")
    p = float(peak)
    if not PEAK_RANGE[0] <= p <= PEAK_RANGE[1]:
        raise ValueError(f"{name} (peak inclusion probability at r = 0) must lie in [{PEAK_RANGE[0]}, {PEAK_RANGE[1]}]; got {p!r}")
    return p


def draw_peak(rng: np.random.Generator) -> float:
    """A peak density drawn uniformly from :data:`PEAK_RANGE` (what samplers store in params)."""
    return float(rng.uniform(*PEAK_RANGE))


def _check_weight(weight: Any, shape: tuple[int, ...]) -> np.ndarray | float:
    if weight is None:
        return 1.0
    if np.ndim(weight) == 0:
        w = float(weight)
        if not 0.0 <= w <= 1.0:
            raise ValueError(f"weight must lie in [0, 1]; got {w!r}")
        return w
    w_arr = np.asarray(weight)
    if w_arr.shape != shape:
        raise ValueError(f"weight must be a scalar or have the shape of r {shape}; got {w_arr.shape}")
    return w_arr


def inclusion_probability(r: np.ndarray, peak: float, weight: Any = None) -> np.ndarray:
    """The inclusion probability ``peak * (1 - r) * weight`` of every cell or point, float64.

    Args:
        r: normalised range, any shape (values above 1 give probability 0).
        peak: density at r = 0, in [0.01, 0.03].
        weight: None, a scalar in [0, 1], or an array of ``r``'s shape in [0, 1].
    """
    p = check_peak(peak)
    r64 = np.asarray(r, dtype=np.float64)
    w = _check_weight(weight, r64.shape)
    return p * np.clip(1.0 - r64, 0.0, 1.0) * w


def draw(r: np.ndarray, peak: float, noise_seed: int | Sequence[int], weight: Any = None) -> np.ndarray:
    """Draw range-modulated Bernoulli noise: True with probability ``peak * (1 - r) * weight``.

    Args:
        r: normalised range of the cells ((256, 256)) or points ((N,)), any shape; values outside
            [0, 1] are clipped (r >= 1 is never drawn).
        peak: density at r = 0, in [0.01, 0.03] (checked).
        noise_seed: seed of the draw (an int, or a list of ints naming a sub-stream); the same
            seed, shape and peak give the same candidates.
        weight: None, a scalar in [0, 1], or an array of ``r``'s shape with values in [0, 1]
            multiplying the probability (gates and envelopes).

    Returns:
        bool array of ``r``'s shape, independent per element.

    Raises:
        TypeError / ValueError: ``peak`` outside [0.01, 0.03], a weight of the wrong shape or range.
    """
    check_peak(peak)
    r = np.asarray(r)
    w = _check_weight(weight, r.shape)
    flat_w = w.ravel() if isinstance(w, np.ndarray) else w
    out = np.zeros(r.size, bool)
    out[draw_sparse(r.size, r.ravel().__getitem__, peak, noise_seed, flat_w)] = True
    return out.reshape(r.shape)


def draw_sparse(
    n: int, r_at: Callable[[np.ndarray], np.ndarray], peak: float, noise_seed: int | Sequence[int], weight: Any = None
) -> np.ndarray:
    """:func:`draw` over ``n`` elements given by their range at the candidates only: the indices
    (intp, ascending) of the drawn elements, the same as ``np.flatnonzero(draw(r, ...))``.

    For a draw over many elements whose ranges are cheap to compute where needed (e.g. the 65,536
    rays of a sensor, a few hundred of which are candidates), this skips building ``r`` and the
    dense result.

    Args:
        n: number of elements.
        r_at: maps candidate indices (intp, ascending) to their normalised ranges.
        peak, noise_seed: as in :func:`draw`.
        weight: None, a scalar in [0, 1], or an (n,) array in [0, 1].
    """
    p = check_peak(peak)
    w = _check_weight(weight, (n,))
    rng = make_rng(noise_seed)
    # Bernoulli(peak) candidates from geometric gaps, in chunks sized so one chunk nearly always does.
    chunk = int(n * p + 8.0 * math.sqrt(n * p) + 32)
    gaps = [rng.geometric(p, size=chunk)]
    total = int(gaps[0].sum())
    while total < n:
        gaps.append(rng.geometric(p, size=chunk))
        total += int(gaps[-1].sum())
    pos = np.cumsum(np.concatenate(gaps)) - 1
    cand = pos[: np.searchsorted(pos, n)]
    u = rng.random(cand.size)
    keep_p = 1.0 - np.asarray(r_at(cand)).astype(np.float64)
    if isinstance(w, np.ndarray):
        keep_p *= w[cand]
    else:
        keep_p *= w
    return cand[u < keep_p]
