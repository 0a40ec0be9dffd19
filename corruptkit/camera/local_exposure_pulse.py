"""Camera ``local_exposure_pulse``: 1-3 over-exposure spots with directional bloom.

Physical fault: a strong light source (low sun on a specular surface, oncoming headlights) floods a
few regions of the sensor. Each spot has a round core and an elongated bloom streak along a drawn
direction (charge spilling along the readout direction, lens streaks). Inside a spot the pixel
response is pushed through a gamma-gain curve ``A(I) = min(255, 255 * g * (I / 255) ** gamma)``
(extra exposure that lifts the mid-tones and clips the highlights), whose added light carries the
flare's warm tint t_c, ``A_c(I) = I + t_c (A(I) - I)``, and, at the centre, all the way to white
saturation.

Mask: M is the flare intensity, ``min(1, sum of the spots' bump profiles times their peaks)``; the
peaks exceed 1, so spot cores saturate. The output follows a quadratic Bezier in M from the clean
pixel (M = 0, untouched) through the tinted gamma-gain response to pure white (M = 1, fully washed out):
``out = (1 - M)^2 I + 2 M (1 - M) A_c(I) + M^2 255``, evaluated in 8-bit fixed point (cv2 saturating
arithmetic, blend weights in 1/255 steps).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from corruptkit.camera._blobs import blob_geometry, bump, check_blobs, draw_blobs, solve_scale
from corruptkit._kernels import scratch
from corruptkit.camera._ops import gray3
from corruptkit.registry import register_mode

#: Number of spots (inclusive); core sizes (fraction of the diagonal at scale 1), aspect and peak.
N_SPOTS = (1, 3)
SIZE, ASPECT, PEAK = (0.5, 1.0), (0.8, 1.0), (1.5, 3.0)
#: Bloom streak: length and width relative to the core radius, peak relative to the core's peak.
STREAK_LENGTH, STREAK_WIDTH, STREAK_PEAK = (2.5, 5.0), (0.25, 0.5), (0.35, 0.6)
#: Gamma-gain response: exponent, gain, and the green / blue tint of the flare's light (red is 1).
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


def response_lut(gamma: float, gain: float) -> np.ndarray:
    """(1, 256, 1) uint8 table of the lift A(I) - I of the gamma-gain curve (>= 0: it lies above I)."""
    level = np.arange(256, dtype=np.float64)
    A = np.minimum(255.0, 255.0 * gain * (level / 255.0) ** gamma)
    return np.clip(np.rint(A - level), 0, 255).astype(np.uint8).reshape(1, 256, 1)


def _weight8(w: np.ndarray, slot: str, tint: list[float] | None = None) -> np.ndarray:
    """(h, w) float weights in [0, 1] -> (h, w, 3) uint8 in 1/255 steps (0 stays exactly 0),
    optionally times a per-channel tint."""
    if tint is None:
        w8 = cv2.convertScaleAbs(w, alpha=255.0, dst=scratch(slot + "1", w.shape, np.uint8))
        return gray3(w8, slot=slot + "3")
    planes = [cv2.convertScaleAbs(w, alpha=255.0 * t, dst=scratch(f"{slot}{c}", w.shape, np.uint8)) for c, t in enumerate(tint)]
    return cv2.merge(planes, dst=scratch(slot + "3", (*w.shape, 3), np.uint8))


@register_mode("camera/local_exposure_pulse")
class LocalExposurePulse:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        blobs = draw_spots(rng)
        gamma, gain, tg, tb = rng.uniform(size=4)
        scale = solve_scale(LocalExposurePulse, blobs, image.shape, flare_field, rng=rng, K_target=K_target, scale_max=SCALE_MAX)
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
        lattice, rho2, peaks = blob_geometry(blobs, H, W)
        field = flare_field(rho2, scale, peaks)
        mask = lattice.upsample(field)
        out = image.copy()
        box = lattice.support(field)
        if box is None:
            return out, mask
        r0, r1, c0, c1 = box
        sub, m = image[r0:r1, c0:c1], mask[r0:r1, c0:c1]
        # out = I + 2 M (1 - M) t_c (A(I) - I) + M^2 (255 - I), in 8-bit fixed point (weights in 1/255
        # steps, each product rounded): every term is >= 0, so saturating adds are the clip to 255
        shape = sub.shape
        lut = cv2.LUT(sub, response_lut(gamma, gain), dst=scratch("flare.lift", shape, np.uint8))
        w = scratch("flare.w", m.shape, np.float32)
        np.subtract(1.0, m, out=w)
        w *= m
        w *= 2.0
        lift = cv2.multiply(lut, _weight8(w, "flare.a", tint), scale=1.0 / 255.0, dst=lut)
        np.multiply(m, m, out=w)
        inv = cv2.bitwise_not(sub, dst=scratch("flare.wash", shape, np.uint8))
        wash = cv2.multiply(inv, _weight8(w, "flare.b"), scale=1.0 / 255.0, dst=inv)
        # M == 0 gives zero weights there, so those pixels stay exactly as they were
        view = out[r0:r1, c0:c1]
        cv2.add(sub, lift, dst=view)
        cv2.add(view, wash, dst=view)
        return out, mask
