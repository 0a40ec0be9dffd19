"""Camera ``local_exposure_pulse``: 1-3 over-exposure spots with directional bloom.

Physical fault: a strong light source (low sun on a specular surface, oncoming headlights) floods a
few regions of the sensor. Each spot has a round core and an elongated bloom streak along a drawn
direction (charge spilling along the readout direction, lens streaks). Inside a spot the pixel
response is pushed through a gamma-gain curve ``A(I) = min(255, 255 * g_c * (I / 255) ** gamma)``
(extra exposure that lifts the mid-tones and clips the highlights, with a warm flare tint per channel)
and, at the centre, all the way to white saturation.

Mask: M is the flare intensity, ``min(1, sum of the spots' bump profiles times their peaks)``; the
peaks exceed 1, so spot cores saturate. The output follows a quadratic Bezier in M from the clean
pixel (M = 0, untouched) through the gamma-gain response to pure white (M = 1, fully washed out):
``out = (1 - M)^2 I + 2 M (1 - M) A(I) + M^2 255``.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from corruptkit.camera._blobs import Lattice, bump, check_blobs, draw_blobs, solve_scale, unit_rho2
from corruptkit.camera._ops import gray3
from corruptkit.registry import register_mode

#: Number of spots (inclusive); core sizes (fraction of the diagonal at scale 1), aspect and peak.
N_SPOTS = (1, 3)
SIZE, ASPECT, PEAK = (0.5, 1.0), (0.8, 1.0), (1.5, 3.0)
#: Bloom streak: length and width relative to the core radius, peak relative to the core's peak.
STREAK_LENGTH, STREAK_WIDTH, STREAK_PEAK = (2.5, 5.0), (0.25, 0.5), (0.35, 0.6)
#: Gamma-gain response: exponent, gain, and the blue/green tint of the flare (red is 1).
GAMMA, GAIN, TINT_G, TINT_B = (0.35, 0.6), (1.4, 2.2), (0.92, 1.0), (0.75, 0.92)
#: Largest scale: the smallest core then spans more than the frame.
SCALE_MAX = 4.0


def flare_field(rho2: np.ndarray, scale: float, peaks: np.ndarray) -> np.ndarray:
    """(n, gh, gw) squared radii at scale 1 -> (gh, gw) flare intensity on the lattice."""
    f = bump(rho2, scale)
    f *= peaks
    m = f.sum(axis=0)
    return np.minimum(m, 1.0, out=m)


def draw_spots(rng: np.random.Generator) -> list[dict[str, float]]:
    """Cores and their bloom streaks, as one list of blobs (core, streak, core, streak, ...)."""
    n = int(rng.integers(N_SPOTS[0], N_SPOTS[1] + 1))
    blobs = []
    for core in draw_blobs(rng, n, size=SIZE, aspect=ASPECT, peak=PEAK):
        length, width, peak, angle = rng.uniform(size=4)
        streak = dict(core)
        streak["a"] = core["a"] * (STREAK_LENGTH[0] + length * (STREAK_LENGTH[1] - STREAK_LENGTH[0]))
        streak["b"] = core["a"] * (STREAK_WIDTH[0] + width * (STREAK_WIDTH[1] - STREAK_WIDTH[0]))
        streak["peak"] = core["peak"] * (STREAK_PEAK[0] + peak * (STREAK_PEAK[1] - STREAK_PEAK[0]))
        streak["angle"] = float(math.pi * angle)
        blobs += [core, streak]
    return blobs


def response_luts(gamma: float, gain: float, tint: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(1, 256, 3) float32 LUTs of A(I) - I (per channel) and 255 - I."""
    level = np.arange(256, dtype=np.float64)
    A = np.minimum(255.0, 255.0 * gain * np.asarray(tint)[None, :] * (level[:, None] / 255.0) ** gamma)
    d1 = (A - level[:, None]).astype(np.float32).reshape(1, 256, 3)
    d2 = np.repeat((255.0 - level)[:, None], 3, axis=1).astype(np.float32).reshape(1, 256, 3)
    return d1, d2


@register_mode("camera/local_exposure_pulse")
class LocalExposurePulse:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        H, W, _ = image.shape
        blobs = draw_spots(rng)
        gamma, gain, tg, tb = rng.uniform(size=4)
        lattice = Lattice.for_frame(H, W)
        rho2 = unit_rho2(blobs, lattice, H, W)
        peaks = np.array([b["peak"] for b in blobs], np.float32)[:, None, None]
        scale = solve_scale(
            lambda s: lattice.K(flare_field(rho2, s, peaks)),
            rng=rng,
            K_target=K_target,
            train_K=LocalExposurePulse.spec.train_K,
            scale_max=SCALE_MAX,
            mode=LocalExposurePulse.qualified,
        )
        return {
            "blobs": blobs,
            "scale": scale,
            "gamma": float(GAMMA[0] + gamma * (GAMMA[1] - GAMMA[0])),
            "gain": float(GAIN[0] + gain * (GAIN[1] - GAIN[0])),
            "tint": [1.0, float(TINT_G[0] + tg * (TINT_G[1] - TINT_G[0])), float(TINT_B[0] + tb * (TINT_B[1] - TINT_B[0]))],
        }

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        blobs, scale = check_blobs(params, PEAK[1])
        gamma, gain, tint = float(params["gamma"]), float(params["gain"]), [float(t) for t in params["tint"]]
        if not (gamma > 0 and gain > 0 and len(tint) == 3 and min(tint) > 0):
            raise ValueError(f"params need gamma > 0, gain > 0 and a positive 3-entry tint; got {gamma}, {gain}, {tint}")
        lattice = Lattice.for_frame(H, W)
        peaks = np.array([b["peak"] for b in blobs], np.float32)[:, None, None]
        mask = lattice.upsample(flare_field(unit_rho2(blobs, lattice, H, W), scale, peaks))
        out = image.copy()
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        if rows.size == 0:
            return out, mask
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        sub, m = image[r0:r1, c0:c1], mask[r0:r1, c0:c1]
        d1, d2 = response_luts(gamma, gain, tint)
        # out = I + 2 M (1 - M) (A(I) - I) + M^2 (255 - I); M == 0 adds exact zeros
        lift = cv2.LUT(sub, d1)
        cv2.multiply(lift, gray3(2.0 * m * (1.0 - m)), dst=lift)
        wash = cv2.LUT(sub, d2)
        cv2.multiply(wash, gray3(m * m), dst=wash)
        cv2.add(lift, wash, dst=lift)
        cv2.add(sub, lift, dst=out[r0:r1, c0:c1], dtype=cv2.CV_8U)
        return out, mask
