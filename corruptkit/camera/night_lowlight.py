"""Camera ``night_lowlight``: exposure loss, the sensor noise of the gain that recovers it, then tone.

Physical fault: dusk or night driving. In linear light (inverse sRGB of the 8-bit input) the frame
ends up a fraction ``floor ** s`` as bright as by day (the paper's gain reduction), under warm sodium / tungsten
illumination (per-channel gains ``1 + s warm_r``, ``1 + s warm_g``, ``1 - s warm_b``), and the loss is
not even: the sky's fill light goes, the lit parts stay, so the shadows lose more (the paper's gamma
``1 + s G``, applied here to the scene radiance, ``lin ** (1 + s G)``, before the sensor). That is
after auto-exposure has already won back what it could: the light on the sensor fell by a further
factor g, the ISO gain it applies, ``g = max_gain ** s`` (8-32x at s = 1), and that gain lifts the
sensor's noise with it: Poisson-Gaussian with variance ``shot * y + read`` on the output-referred signal y
(Foi et al. 2008), ``shot = g / electrons`` (electrons: photo-electrons at daylight white) and the
read term on Brooks et al. 2019's log-linear ISO relation, ``log read = 2.18 log shot + 1.20 + e``
("Unprocessing images for learned raw denoising", CVPR). So the darker the scene, the higher the gain
and the noisier the frame; one standard-normal field per ``noise_seed``, drawn independently of s, so
a higher K scales the same noise. The noisy signal is clipped to the sensor's range, re-encoded to
sRGB, and the contrast rolls off toward the dimmed mid-grey over a lifted black level (veiling glare
and the camera's night tone curve), as in the paper. Because the gamma acts on the light rather than
on the encoded noisy values, the encoded noise is larger in the shadows than in the highlights, as
encoded shot noise is (a gamma after the noise would crush it there instead).

Everything after the noise is one monotone curve of the noisy linear value, evaluated through a
4096-entry table indexed by ``sqrt(y)`` (finer than the 8-bit step at every level). The noise is one
of 64 standard-normal levels per sample (the top 6 bits of a random byte), so the whole fault is a
pure function of (channel, clean code, noise level): one 49,152-entry table built per call and one
gather per sample, whose 16-bit index is the clean code (low byte) beside ``64 c + level`` (high
byte), interleaved by ``cv2.merge`` (0.7-0.9 ms CPU at 160 x 704 on a loaded 2-core box).

Mask: the darkness level s in [0, 1], uniform over the frame (the fault is sensor-wide); K = 100 * s
exactly. s = 0 is daylight (the identity); at s = 1 a few percent of the light is left and the frame
carries the noise of an 8-32x gain.
"""

from __future__ import annotations

import functools
import math
import statistics
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import new_noise_seed, scratch, uniform_field
from corruptkit.camera._ops import decode_lut, gather, srgb_eotf, srgb_oetf
from corruptkit.params import Int, Num
from corruptkit.mode import Mode
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, uniform_mask, unit_strength

#: Remaining light fraction at s = 1 (the exposure loss is floor ** s), gamma slope G,
#: warm shift of red / green / blue at s = 1, contrast loss at s = 1 and black-level lift at s = 1.
FLOOR, GAMMA = (0.04, 0.10), (0.6, 1.4)
WARM_R, WARM_G, WARM_B = (0.10, 0.30), (0.0, 0.10), (0.30, 0.60)
CONTRAST, LIFT = (0.30, 0.60), (0.01, 0.04)
#: ISO gain auto-exposure applies at s = 1 (log-uniform; the gain is max_gain ** s).
MAX_GAIN = (8.0, 32.0)
#: Photo-electrons at daylight white (log-uniform): small automotive pixels, 1.5k-8k e-.
ELECTRONS = (1500.0, 8000.0)
#: Brooks et al. 2019: log read variance = 2.18 log shot variance + 1.20 + N(0, 0.26).
READ_SLOPE, READ_OFFSET, READ_SPREAD = 2.18, 1.20, 0.26
#: Entries of the tone table, indexed by round((TABLE - 1) * sqrt(y)).
TABLE = 4096
#: Noise levels: the top Z_BITS of one random byte per sample pick one of 2 ** Z_BITS standard-normal
#: levels (inverse-CDF mid-points, tails cut at +-2.4 sigma).
Z_BITS = 6
Z_LEVELS = 2**Z_BITS

_NAMES = ("floor", "gamma", "warm_r", "warm_g", "warm_b", "contrast", "lift")
_RANGES = (FLOOR, GAMMA, WARM_R, WARM_G, WARM_B, CONTRAST, LIFT)
#: The log-uniform draws: name, log of the low end and the log span (the same doubles each call).
_LOG_RANGES = tuple(
    (name, math.log(lo), math.log(hi) - math.log(lo)) for name, (lo, hi) in (("max_gain", MAX_GAIN), ("electrons", ELECTRONS))
)


def sensor_model(s: float, p: dict[str, Any]) -> tuple[float, np.ndarray, float, float]:
    """(brightness, (3,) channel gains, shot, read) of the night exposure at darkness level s.

    ``brightness`` is the output's share of the daylight level, ``floor ** s``; the noise variance of
    an output-referred linear value y is ``shot * y + read`` at the ISO gain ``max_gain ** s``."""
    g = float(p["max_gain"]) ** s
    warm = np.array([1.0 + s * p["warm_r"], 1.0 + s * p["warm_g"], 1.0 - s * p["warm_b"]])
    shot = g / float(p["electrons"])
    read = math.exp(READ_SLOPE * math.log(shot) + READ_OFFSET + float(p["read_offset"]))
    return float(p["floor"]) ** s, warm, shot, read


def tone_table(s: float, brightness: float, p: dict[str, Any]) -> np.ndarray:
    """(TABLE,) uint8: the 8-bit output for a noisy linear value y = (i / (TABLE - 1)) ** 2.

    sRGB encoding, then the paper's contrast roll-off about the dimmed mid-grey and black-level lift."""
    pivot = float(srgb_oetf(brightness * srgb_eotf(0.5) ** (1.0 + s * p["gamma"])))
    e = pivot + (_encoded_grid() - pivot) * (1.0 - s * p["contrast"]) + s * p["lift"]
    return np.clip(np.rint(255.0 * e), 0, 255).astype(np.uint8)


@functools.cache
def _encoded_grid() -> np.ndarray:
    """(TABLE,) float64, read-only: sRGB encoding of the table's linear values (i / (TABLE - 1)) ** 2."""
    e = srgb_oetf((np.arange(TABLE, dtype=np.float64) / (TABLE - 1)) ** 2)
    e.setflags(write=False)
    return e


def noise_table(s: float, brightness: float, warm: np.ndarray, shot: float, read: float, p: dict[str, Any]) -> np.ndarray:
    """(3 * Z_LEVELS * 256,) uint8: the output for channel c, noise level k and clean code x.

    Entry ``(c * Z_LEVELS + k) * 256 + x`` is the tone-mapped value of the noisy linear signal
    ``y = mean + std * z_k``, with ``mean = brightness * warm_c * lin(x) ** (1 + s G)`` and
    ``std = sqrt(shot * mean + read)``, clipped to the sensor's range [0, 1]."""
    lin = decode_lut().reshape(256).astype(np.float64)
    mean = brightness * warm[:, None] * lin[None, :] ** (1.0 + s * float(p["gamma"]))  # (3, 256)
    std = np.sqrt(shot * mean + read)
    # float32 from here: 49k values, and the 4096-step code is far coarser than float32's rounding
    y = np.multiply(std.astype(np.float32)[:, None, :], _z_levels()[None, :, None])  # (3, Z_LEVELS, 256)
    y += mean.astype(np.float32)[:, None, :]
    np.clip(y, 0.0, 1.0, out=y)
    np.sqrt(y, out=y)
    y *= np.float32(TABLE - 1)
    y += np.float32(0.5)
    return np.take(tone_table(s, brightness, p), y.astype(np.uint16).ravel())  # y >= 0.5: truncation is floor


@functools.cache
def _z_levels() -> np.ndarray:
    """(Z_LEVELS,) float32 standard-normal levels: inverse-CDF mid-points, exactly zero mean, unit variance."""
    inv = statistics.NormalDist().inv_cdf
    z = np.array([inv((k + 0.5) / Z_LEVELS) for k in range(Z_LEVELS)])
    return ((z - z.mean()) / z.std()).astype(np.float32)


@functools.lru_cache(maxsize=8)
def _channel_rows(width: int) -> np.ndarray:
    """(3 * width,) uint8, read-only: ``64 c`` for the channel c of each sample of an interleaved RGB row."""
    rows = np.tile(np.array([0, Z_LEVELS, 2 * Z_LEVELS], np.uint8), width)
    rows.setflags(write=False)
    return rows


@register_mode("camera/night_lowlight")
class NightLowlight(Mode):
    params_schema = {
        "floor": Num(1e-4, 1.0),
        "gamma": Num(0.0, 4.0),
        "warm_r": Num(0.0, 1.0),
        "warm_g": Num(0.0, 1.0),
        "warm_b": Num(0.0, 0.95),
        "contrast": Num(0.0, 1.0),
        "lift": Num(0.0, 0.2),
        "max_gain": Num(1.0, 1e4),
        "electrons": Num(10.0, 1e6),
        "read_offset": Num(-2.0, 2.0),
        "noise_seed": Int(0, 2**63 - 1),
        "strength": Num(0.0, 1.0),
    }

    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        # rng.random() is the double rng.uniform() draws, lo + (hi - lo) * it is rng.uniform(lo, hi):
        # the seven ranges, then log max_gain and log electrons, as nine consecutive doubles in one call
        u = rng.random(len(_NAMES) + 2).tolist()
        params: dict[str, Any] = {n: lo + v * (hi - lo) for n, (lo, hi), v in zip(_NAMES, _RANGES, u)}
        for (name, log_lo, log_span), v in zip(_LOG_RANGES, u[len(_NAMES):]):
            params[name] = math.exp(log_lo + log_span * v)
        # rng.normal(0, sd) is 0 + sd * the standard normal it draws: the same double, one call cheaper
        params["read_offset"] = min(max(0.0 + READ_SPREAD * rng.standard_normal(), -3 * READ_SPREAD), 3 * READ_SPREAD)
        params["noise_seed"] = new_noise_seed(rng)
        params["strength"] = draw_target(NightLowlight.spec.train_K, rng, K_target) / 100.0
        return params

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Night exposure of a uint8 (H, W, 3) frame.

        Returns:
            (H, W, 3) uint8 output and the (H, W) float32 mask: strength everywhere, as a read-only zero-stride view (``severity.uniform_mask``).
        """
        H, W, _ = image.shape
        s = unit_strength(params)
        mask = uniform_mask((H, W), s)
        if s == 0.0:
            return image.copy(), mask
        brightness, warm, shot, read = sensor_model(s, params)
        # the whole fault as one table over (channel, noise level, clean code): 3 x 64 x 256 entries,
        # each the tone-mapped noisy linear value; a sample reads entry (64 c + k) * 256 + x
        table = noise_table(s, brightness, warm, shot, read, params)
        bits = uniform_field((H, 3 * W), int(params["noise_seed"]))
        high = np.right_shift(bits, 8 - Z_BITS, out=scratch("night.k", (H, 3 * W), np.uint8))
        np.add(high, _channel_rows(W), out=high)
        pair = cv2.merge([image.reshape(H, 3 * W), high], dst=scratch("night.pair", (H, 3 * W, 2), np.uint8))
        out = np.empty((H, W, 3), np.uint8)
        gather(table, pair.view("<u2").reshape(H, 3 * W), out.reshape(H, 3 * W))
        return out, mask
