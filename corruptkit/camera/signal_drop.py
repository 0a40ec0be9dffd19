"""Camera ``signal_drop``: frame-wide blackout, whiteout saturation, or snow-like interference.

Physical fault: the camera link fails. Power loss drives the readout to black (blackout), glare or a
stuck gain saturates it (whiteout), or analogue interference swamps it with snow whose brightness and
tint follow the frame's automatic gain, i.e. the frame's *mean* colour, never the scene pixel by pixel
(a sensor that sees nothing cannot leak the scene into its noise). Domain: encoded 8-bit values (the
fault is in the signal chain after the tone curve).

A partial failure (strength s < 1) keeps (1 - s) of the scene's signal, moves the rest toward the
failure field, and adds the readout noise of the failing link at a fixed absolute level in 8-bit
levels, so the damage cannot be undone by a gain: the number of distinguishable levels per pixel,
``N(s) = 1 + (1 - s) 255 / sigma(s)`` with ``sigma(s)^2 = q^2 + sigma_n(s)^2`` (q = 1/sqrt(12), the
8-bit quantisation step), is set so that the information kept is exactly a share 1 - s of the clean
frame's: ``log2 N(s) = (1 - s) log2 N(0)``. That gives sigma_n = 0 at s = 0, 4.4 levels at s = 0.5,
26 at s = 0.9 and 37.6 as s -> 1; at s = 1 only the failure field is left.

Mask: the share s of the scene's information lost, uniform over the frame; K = 100 * s exactly.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import new_noise_seed, noise_field8, uniform_field
from corruptkit.params import Choice, Int, Num
from corruptkit.mode import Mode
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, uniform_mask, unit_strength

VARIANTS = ("blackout", "whiteout", "snow")
#: Standard deviation of 8-bit quantisation (a uniform error of one level).
Q_NOISE = 1.0 / math.sqrt(12.0)
#: Distinguishable levels of a clean 8-bit pixel, 1 + 255 / q (9.8 bits).
N_CLEAN = 1.0 + 255.0 / Q_NOISE


def readout_noise(s: float) -> float:
    """Standard deviation (8-bit levels) of the noise a failure of strength s in [0, 1) adds.

    Solves ``log2(1 + (1 - s) 255 / sigma) = (1 - s) log2 N_CLEAN`` for the total noise sigma and
    removes the quantisation share: 0 at s = 0, rising to 255 / ln(N_CLEAN) = 37.6 as s -> 1."""
    if s <= 0.0:
        return 0.0
    keep = 1.0 - s
    if keep < 1e-9:
        total = 255.0 / math.log(N_CLEAN)
    else:
        total = keep * 255.0 / math.expm1(keep * math.log(N_CLEAN))
    return math.sqrt(max(total * total - Q_NOISE * Q_NOISE, 0.0))


def _child_seed(noise_seed: int, k: int) -> int:
    """A sub-stream seed for the k-th noise field of one noise_seed."""
    words = np.random.SeedSequence([noise_seed, k]).generate_state(2, np.uint32)
    return (int(words[0]) << 31 ^ int(words[1])) & (2**63 - 1)


def snow_table(channel_means: np.ndarray) -> np.ndarray:
    """(1, 256, 3) float32: snow level per channel for each uniform byte u (0-255).

    ``255 a_c (0.55 + 0.45 u) + 60 (u - 0.5)`` with ``a_c = 0.35 + 0.65 m_c``, m_c the frame's mean of
    channel c in [0, 1] (the gain the interference rides on), clipped to [0, 255]."""
    u = (np.arange(256, dtype=np.float64) + 0.5) / 256.0
    a = 0.35 + 0.65 * np.asarray(channel_means, np.float64)
    table = 255.0 * a[None, :] * (0.55 + 0.45 * u[:, None]) + 60.0 * (u[:, None] - 0.5)
    return np.clip(table, 0.0, 255.0).astype(np.float32).reshape(1, 256, 3)


@functools.cache
def _identity_f32() -> np.ndarray:
    return np.arange(256, dtype=np.float32).reshape(1, 256, 1)


def failure_field(image: np.ndarray, variant: str, noise_seed: int) -> np.ndarray:
    """The fully failed frame, uint8 (H, W, 3): black, white, or snow from the frame's mean colour."""
    h, w, _ = image.shape
    if variant == "blackout":
        return np.zeros((h, w, 3), np.uint8)
    if variant == "whiteout":
        return np.full((h, w, 3), 255, np.uint8)
    means = np.asarray(cv2.mean(image)[:3]) / 255.0
    snow = cv2.LUT(uniform_field((h, w, 3), noise_seed), snow_table(means))
    return cv2.convertScaleAbs(snow)


@register_mode("camera/signal_drop")
class SignalDrop(Mode):
    params_schema = {
        "variant": Choice(*VARIANTS),
        "strength": Num(0.0, 1.0),
        "noise_seed": Int(0, 2**63 - 1),
    }

    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        K = draw_target(SignalDrop.spec.train_K, rng, K_target)
        variant = VARIANTS[int(rng.integers(len(VARIANTS)))]
        return {"variant": variant, "strength": K / 100.0, "noise_seed": new_noise_seed(rng)}

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Blend (H, W, 3) uint8 toward the failure field and add the failing link's noise.

        Returns:
            (H, W, 3) uint8 output and the (H, W) float32 mask: strength everywhere, as a read-only zero-stride view (``severity.uniform_mask``).
        """
        h, w, _ = image.shape
        s = unit_strength(params)
        variant = params["variant"]
        if variant not in VARIANTS:
            raise ValueError(f"params['variant'] must be one of {VARIANTS}; got {variant!r}")
        mask = uniform_mask((h, w), s)
        if s == 0.0:
            return image.copy(), mask
        seed = int(params["noise_seed"])
        if s == 1.0:
            return failure_field(image, variant, seed), mask
        # (1 - s) x + s f in float, through per-code tables (cheaper than a float conversion)
        if variant == "snow":
            means = np.asarray(cv2.mean(image)[:3]) / 255.0
            out = cv2.LUT(uniform_field((h, w, 3), seed), snow_table(means) * np.float32(s))
            cv2.scaleAdd(cv2.LUT(image, _identity_f32()), 1.0 - s, out, dst=out)
        else:
            level = 0.0 if variant == "blackout" else 255.0
            table = _identity_f32() * np.float32(1.0 - s) + np.float32(s * level)
            out = cv2.LUT(image, table)
        # the same noise realisation for every strength of one seed: a higher K scales it up
        z = noise_field8((h, w, 3), _child_seed(seed, 1), slot="signal_drop.z")
        cv2.scaleAdd(z, readout_noise(s), out, dst=out)
        np.maximum(out, 0.0, out=out)
        return cv2.convertScaleAbs(out), mask
