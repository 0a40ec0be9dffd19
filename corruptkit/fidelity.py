"""How honest a camera mask is: measurements of the damage a corruption does against its mask M.

Every function takes the clean frame, the corrupted frame (both uint8 (H, W, 3)) and, where it
needs one, the mask (float32 (H, W)); none knows anything about a particular mode, so every camera
mode is measured the same way (``benchmarks/fidelity.py`` runs them over the catalog, and
``tests/test_fidelity_camera.py`` turns the goals into tests):

- :func:`leakage`: where M claims the scene lost, is anything of it left? The Pearson correlation of
  the 7 x 7 box-blurred Rec. 601 luma of clean and corrupted over the pixels with M >= 0.995
  (0 = nothing left, 1 = the scene's layout survives). A constant corrupted frame scores 0.
- :func:`damage_by_mask`: mean |corrupted - clean| (8-bit levels, over channels) per M bin: 0 at
  M = 0 (the contract), rising with M where the mask is honest.
- :func:`tone_inversion_rmse`: how far the best per-channel cubic tone map from corrupted back to clean
  falls short (8-bit levels, RMSE): a mode that only re-maps tones scores a few levels (quantisation).
- :func:`added_noise`: the corrupted frame minus its conditional mean given the clean code and the
  channel, i.e. what a per-channel tone curve cannot explain: the noise a mode added.
- :func:`sign_agreement`: share of pixels where two noise fields (same seed, two K) have the same
  sign: 1 = the same noise scaled, 0.5 = independent draws.
- :func:`mask_superset`: share of the pixels damaged at the lower K that the higher K's mask still
  covers at least as strongly.
- :func:`noise_by_intensity`: standard deviation of the added noise (per unit of M, where M >= 0.5) per
  clean-intensity bin: encoded shot noise is larger in the shadows than in the highlights.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = [
    "LOST",
    "blurred_luma",
    "leakage",
    "damage_by_mask",
    "tone_inversion_rmse",
    "added_noise",
    "sign_agreement",
    "mask_superset",
    "noise_by_intensity",
    "M_EDGES",
]

#: M at or above which a mask claims the scene lost.
LOST = 0.995
#: Bin edges of :func:`damage_by_mask`: M == 0 alone, then rising bins, then the lost bin.
M_EDGES = (0.0, 1e-6, 0.1, 0.25, 0.5, 0.75, LOST, 1.0 + 1e-6)


def _check(clean: np.ndarray, corrupted: np.ndarray) -> None:
    for name, a in (("clean", clean), ("corrupted", corrupted)):
        if not isinstance(a, np.ndarray) or a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
            got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
            raise ValueError(f"{name} must be uint8 (H, W, 3); got {got}")
    if clean.shape != corrupted.shape:
        raise ValueError(f"clean and corrupted must have the same shape; got {clean.shape} and {corrupted.shape}")


def blurred_luma(image: np.ndarray, size: int = 7) -> np.ndarray:
    """float32 (H, W): Rec. 601 luma (0-255) box-blurred over size x size pixels."""
    luma = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    return cv2.blur(luma, (size, size), borderType=cv2.BORDER_REFLECT_101)


def leakage(clean: np.ndarray, corrupted: np.ndarray, mask: np.ndarray, threshold: float = LOST) -> float | None:
    """Correlation of blurred luma of clean and corrupted where M >= threshold (None: < 64 such pixels).

    0 when either side is constant there (a constant frame carries no trace of the scene)."""
    _check(clean, corrupted)
    sel = mask >= threshold
    if int(sel.sum()) < 64:
        return None
    a = blurred_luma(clean)[sel].astype(np.float64)
    b = blurred_luma(corrupted)[sel].astype(np.float64)
    a -= a.mean()
    b -= b.mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return 0.0 if den < 1e-9 else float((a * b).sum() / den)


def damage_by_mask(
    clean: np.ndarray, corrupted: np.ndarray, mask: np.ndarray, edges: tuple[float, ...] = M_EDGES
) -> list[dict[str, float]]:
    """Mean |corrupted - clean| (levels, mean over channels) per M bin [lo, hi), empty bins left out.

    Returns:
        list of {"lo", "hi", "pixels" (share of the frame), "mean_M", "damage"}, in rising M.
    """
    _check(clean, corrupted)
    diff = np.abs(corrupted.astype(np.int16) - clean.astype(np.int16)).mean(axis=2)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (mask >= lo) & (mask < hi)
        n = int(sel.sum())
        if n:
            rows.append({"lo": lo, "hi": hi, "pixels": n / mask.size, "mean_M": float(mask[sel].mean()), "damage": float(diff[sel].mean())})
    return rows


def tone_inversion_rmse(clean: np.ndarray, corrupted: np.ndarray, degree: int = 3, max_pixels: int = 200_000) -> float:
    """RMSE (8-bit levels) of clean against the best per-channel polynomial of corrupted (least squares).

    Fitted and scored on the same pixels (an evenly strided subset of at most ``max_pixels``), so it is
    the tone map's best case."""
    _check(clean, corrupted)
    step = max(1, clean.shape[0] * clean.shape[1] // max_pixels)
    err = 0.0
    for c in range(3):
        x = corrupted[..., c].ravel()[::step].astype(np.float64) / 255.0
        y = clean[..., c].ravel()[::step].astype(np.float64)
        V = np.vander(x, degree + 1)
        coef, *_ = np.linalg.lstsq(V, y, rcond=None)
        err += float(np.mean((V @ coef - y) ** 2))
    return float(np.sqrt(err / 3.0))


def added_noise(clean: np.ndarray, corrupted: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """float32 (H, W, 3): corrupted minus E[corrupted | clean code, channel], over pixels with M > 0.

    The conditional mean is the best per-channel tone curve (a 256-entry table per channel) fitted to
    the damaged pixels, so what is left is the part of the damage no tone curve explains. 0 where
    M == 0."""
    _check(clean, corrupted)
    sel = np.ones(clean.shape[:2], bool) if mask is None else mask > 0
    out = np.zeros(clean.shape, np.float32)
    for c in range(3):
        x = clean[..., c][sel].astype(np.intp)
        y = corrupted[..., c][sel].astype(np.float64)
        count = np.bincount(x, minlength=256)
        mean = np.bincount(x, weights=y, minlength=256) / np.maximum(count, 1)
        out[..., c][sel] = (y - mean[x]).astype(np.float32)
    return out


def sign_agreement(noise_a: np.ndarray, noise_b: np.ndarray, min_level: float = 1.0) -> float | None:
    """Share of elements where both noises exceed ``min_level`` levels in size and have the same sign.

    None when fewer than 64 elements qualify."""
    sel = (np.abs(noise_a) >= min_level) & (np.abs(noise_b) >= min_level)
    n = int(sel.sum())
    if n < 64:
        return None
    return float((np.sign(noise_a[sel]) == np.sign(noise_b[sel])).mean())


def mask_superset(mask_low: np.ndarray, mask_high: np.ndarray) -> float | None:
    """Share of the pixels with M_low > 0 where M_high >= M_low (1.0: the higher K grows the same damage).

    None when the lower mask is empty."""
    sel = mask_low > 0
    if not sel.any():
        return None
    return float((mask_high[sel] >= mask_low[sel] - 1e-6).mean())


def noise_by_intensity(
    clean: np.ndarray, noise: np.ndarray, mask: np.ndarray, bins: int = 8, min_pixels: int = 200, min_M: float = 0.5
) -> list[dict[str, float]]:
    """Std of ``noise / M`` (levels per unit M) per clean-code bin of each channel, over M >= min_M.

    Faint mask edges are left out: there the 8-bit rounding of a small noise, divided by a small M,
    would dominate.

    Returns:
        list of {"lo", "hi" (clean codes), "samples", "std"}; bins with fewer than ``min_pixels``
        samples are left out.
    """
    sel = mask >= min_M
    m = np.repeat(mask[sel][:, None], 3, axis=1).ravel()
    x = clean[sel].ravel()
    z = noise[sel].ravel() / m
    width = 256 // bins
    rows = []
    for b in range(bins):
        lo, hi = b * width, (b + 1) * width - 1
        pick = (x >= lo) & (x <= hi)
        n = int(pick.sum())
        if n >= min_pixels:
            rows.append({"lo": lo, "hi": hi, "samples": n, "std": float(z[pick].std())})
    return rows
