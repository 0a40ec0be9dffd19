"""Camera ``color_shift``: white-balance / colour-calibration drift as an affine colour transform.

Physical fault: the colour pipeline's calibration drifts (a wrong white-balance preset, an ageing
IR-cut filter, a mis-set colour correction matrix). The mode applies, per channel, a gamma error
(``gamma_c = exp(s * G_c)``, one 256-entry table per channel), then one affine 3 x 4 transform
(``cv2.transform``): white-balance gains ``exp(s * L_c)`` with a warm (red up, blue down) or cool
(the reverse) sign plus a green/magenta tint, a small colour cross-talk matrix ``s * X``, and a
contrast roll-off ``exp(-s * C)`` about mid-grey.

Mask: the drift magnitude s, uniform over the frame (every pixel goes through the same wrong
pipeline); K = 100 * s exactly. The magnitudes at s = 1 describe a completely wrong pipeline, so the
catalog's training range (1-7 %) is a visible but plausible miscalibration: at s = 0.05 the red and
blue gains are off by 10-28 % and the gammas by up to 16 %.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, unit_strength

#: Log white-balance gain magnitude of red and blue (opposite signs), green tint, per unit s.
WB, TINT = (2.0, 5.0), (-1.5, 1.5)
#: Log gamma error per channel, colour cross-talk, and log contrast loss, per unit s.
GAMMA, CROSSTALK, CONTRAST = 3.0, 2.0, (1.5, 4.0)
_PIVOT = 127.5


def gamma_lut(s: float, log_gamma: list[float]) -> np.ndarray:
    """(1, 256, 3) uint8 per-channel gamma tables with exponents exp(s * log_gamma_c)."""
    y = np.arange(256, dtype=np.float64)[:, None] / 255.0
    g = np.exp(s * np.asarray(log_gamma))[None, :]
    return np.clip(np.rint(255.0 * y**g), 0, 255).astype(np.uint8).reshape(1, 256, 3)


def affine(s: float, p: dict[str, Any]) -> np.ndarray:
    """(3, 4) float32 matrix: contrast * diag(WB gains) @ (I + s X), offset keeping mid-grey."""
    gains = np.exp(s * np.asarray(p["log_wb"]))
    mix = np.eye(3) + s * np.asarray(p["crosstalk"]).reshape(3, 3)
    c = math.exp(-s * p["log_contrast"])
    A = c * gains[:, None] * mix
    return np.hstack([A, (1.0 - c) * _PIVOT * np.ones((3, 1))]).astype(np.float32)


@register_mode("camera/color_shift")
class ColorShift:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        warm = 1.0 if rng.uniform() < 0.5 else -1.0
        r, b, tint, contrast = rng.uniform(size=4)
        log_wb = [warm * (WB[0] + r * (WB[1] - WB[0])), TINT[0] + tint * (TINT[1] - TINT[0]), -warm * (WB[0] + b * (WB[1] - WB[0]))]
        log_gamma = rng.uniform(-GAMMA, GAMMA, size=3)
        crosstalk = rng.uniform(-CROSSTALK, CROSSTALK, size=(3, 3))
        np.fill_diagonal(crosstalk, 0.0)
        K = draw_target(ColorShift.spec.train_K, rng, K_target)
        return {
            "log_wb": [float(v) for v in log_wb],
            "log_gamma": [float(v) for v in log_gamma],
            "crosstalk": [float(v) for v in crosstalk.ravel()],
            "log_contrast": float(CONTRAST[0] + contrast * (CONTRAST[1] - CONTRAST[0])),
            "strength": K / 100.0,
        }

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        s = unit_strength(params)
        if len(params["log_wb"]) != 3 or len(params["log_gamma"]) != 3 or len(params["crosstalk"]) != 9:
            raise ValueError("params['log_wb'] and ['log_gamma'] need 3 entries and ['crosstalk'] 9")
        mask = np.full((H, W), s, np.float32)
        if s == 0.0:
            return image.copy(), mask
        # cv2.transform on uint8 keeps uint8 and saturates, so both steps stay in 8 bits
        return cv2.transform(cv2.LUT(image, gamma_lut(s, params["log_gamma"])), affine(s, params)), mask
