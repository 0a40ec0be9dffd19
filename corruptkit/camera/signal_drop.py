"""Camera ``signal_drop``: frame-wide blackout, whiteout saturation, or luminance-correlated snow.

Physical fault: the sensor loses power (blackout), is saturated by glare (whiteout), or the readout
is swamped by snow-like interference whose brightness follows scene luminance, with chromatic jitter.
Mask: uniform strength s of the failure over the frame; the output is the clean frame blended toward
the failure field by s, so K = 100 * s exactly (training K 100 means s = 1: nothing of the scene left).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import new_noise_seed, uniform_field
from corruptkit.camera._ops import luminance
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, unit_strength

VARIANTS = ("blackout", "whiteout", "snow")


def failure_field(image: np.ndarray, variant: str, noise_seed: int) -> np.ndarray:
    """The fully failed appearance of the frame, uint8 (H, W, 3).

    Snow is ``clip(255 (0.35 + 0.65 L) (0.55 + 0.45 u) + 60 (u - 0.5))`` with L the luminance and u a
    uniform draw per channel, evaluated in 8-bit fixed point as ``(140.25 a - 30) + u (114.75 a + 60)``
    with ``a = 0.35 + 0.65 L`` (the saturating add is the clip at 255; the low end never clips).
    """
    h, w, _ = image.shape
    if variant == "blackout":
        return np.zeros((h, w, 3), np.uint8)
    if variant == "whiteout":
        return np.full((h, w, 3), 255, np.uint8)
    a = luminance(image)
    a *= np.float32(0.65)
    a += np.float32(0.35)
    base = cv2.convertScaleAbs(a, alpha=140.25, beta=-30.0)
    slope = cv2.convertScaleAbs(a, alpha=114.75, beta=60.0)
    u = uniform_field((h, w, 3), noise_seed)
    speckle = cv2.multiply(u, cv2.cvtColor(slope, cv2.COLOR_GRAY2RGB), scale=1.0 / 255.0)
    return cv2.add(speckle, cv2.cvtColor(base, cv2.COLOR_GRAY2RGB), dst=speckle)


@register_mode("camera/signal_drop")
class SignalDrop:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        K = draw_target(SignalDrop.spec.train_K, rng, K_target)
        variant = VARIANTS[int(rng.integers(len(VARIANTS)))]
        return {"variant": variant, "strength": K / 100.0, "noise_seed": new_noise_seed(rng)}

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        h, w, _ = image.shape
        s = unit_strength(params)
        variant = params["variant"]
        if variant not in VARIANTS:
            raise ValueError(f"params['variant'] must be one of {VARIANTS}; got {variant!r}")
        mask = np.full((h, w), s, np.float32)
        if s == 0.0:
            return image.copy(), mask
        if variant == "blackout":
            return cv2.convertScaleAbs(image, alpha=1.0 - s), mask
        if variant == "whiteout":
            return cv2.convertScaleAbs(image, alpha=1.0 - s, beta=255.0 * s), mask
        failed = failure_field(image, variant, int(params["noise_seed"]))
        if s == 1.0:
            return failed, mask
        return cv2.addWeighted(image, 1.0 - s, failed, s, 0.0), mask
