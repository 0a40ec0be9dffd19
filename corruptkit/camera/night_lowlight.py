"""Camera ``night_lowlight``: frame-wide gain loss, gamma, warm shift and contrast roll-off.

Physical fault: dusk or night driving. Less light reaches the sensor (an exposure loss of several
stops: ``gain = floor ** s``), the camera's tone curve crushes the shadows (gamma ``1 + s * G``),
sodium and tungsten street lighting shifts the white balance warm (red up, blue down), and veiling
glare plus the black-level floor roll the contrast off toward a dim grey. Every step is a per-channel
function of the pixel value, so the whole fault is one 256-entry table per channel (``cv2.LUT``).

Mask: the darkness level s in [0, 1], uniform over the frame (the fault is sensor-wide); K = 100 * s
exactly. s = 0 is daylight (the identity), s = 1 leaves only a few percent of the light.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, unit_strength

#: Remaining light fraction at s = 1 (the exposure loss is floor ** s), gamma slope G,
#: warm shift of red / green / blue at s = 1, contrast loss at s = 1 and black-level lift at s = 1.
FLOOR, GAMMA = (0.04, 0.10), (0.6, 1.4)
WARM_R, WARM_G, WARM_B = (0.10, 0.30), (0.0, 0.10), (0.30, 0.60)
CONTRAST, LIFT = (0.30, 0.60), (0.01, 0.04)

_NAMES = ("floor", "gamma", "warm_r", "warm_g", "warm_b", "contrast", "lift")
_RANGES = (FLOOR, GAMMA, WARM_R, WARM_G, WARM_B, CONTRAST, LIFT)


def night_lut(s: float, p: dict[str, Any]) -> np.ndarray:
    """(1, 256, 3) uint8 table: the night response of each channel at darkness level s."""
    y = np.arange(256, dtype=np.float64) / 255.0
    gain = p["floor"] ** s
    y = gain * y ** (1.0 + s * p["gamma"])
    warm = np.array([1.0 + s * p["warm_r"], 1.0 + s * p["warm_g"], 1.0 - s * p["warm_b"]])
    y = y[:, None] * warm[None, :]
    # contrast rolls off toward the dimmed mid-grey, and the black level lifts
    pivot = gain * 0.5 ** (1.0 + s * p["gamma"])
    y = pivot + (y - pivot) * (1.0 - s * p["contrast"]) + s * p["lift"]
    return np.clip(np.rint(255.0 * y), 0, 255).astype(np.uint8).reshape(1, 256, 3)


@register_mode("camera/night_lowlight")
class NightLowlight:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        u = rng.uniform(size=len(_NAMES))
        params: dict[str, Any] = {n: float(lo + v * (hi - lo)) for n, (lo, hi), v in zip(_NAMES, _RANGES, u)}
        params["strength"] = draw_target(NightLowlight.spec.train_K, rng, K_target) / 100.0
        return params

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        s = unit_strength(params)
        if not 0.0 < float(params["floor"]) <= 1.0:
            raise ValueError(f"params['floor'] must be in (0, 1]; got {params['floor']}")
        mask = np.full((H, W), s, np.float32)
        if s == 0.0:
            return image.copy(), mask
        return cv2.LUT(image, night_lut(s, params)), mask
