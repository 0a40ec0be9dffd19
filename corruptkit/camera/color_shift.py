"""Camera ``color_shift``: white-balance error along the Planckian locus, plus tone-curve drift.

Physical fault: the camera's white balance is set for the wrong illuminant (a stuck preset, an
auto-white-balance fooled by a dominant colour), so neutral surfaces render as the white of another
light. Modelled as von Kries adaptation gone wrong: in linear light (inverse sRGB) each channel is
scaled by the ratio of the wrongly assumed white to the true one, a diagonal gain
``W(T_cast, duv) / W(6504 K)``. ``W`` is the linear-sRGB colour of the Planckian white at correlated
colour temperature T (Kim et al. 2002 cubic fit of the Planckian locus in CIE xy, 1667-25000 K),
moved by ``duv`` perpendicular to the locus in CIE 1960 uv (positive = green, negative = magenta);
the gains are normalised to keep luminance (Rec. 709 Y). The cast is an offset in mireds,
``1e6 / T_cast = 1e6 / 6504 + s * mired`` (positive = warm, negative = cool; clamped to the locus
fit's range), and ``duv = s * tint``. A white-balance error is diagonal: it mixes no channels.

After re-encoding, the paper's tone drift follows, per channel: a gamma error ``exp(s * log_gamma_c)``
and a contrast roll-off ``exp(-s * log_contrast)`` about mid-grey. Every step is a function of one
channel's code, so the fault is one exact 256-entry table per channel (``cv2.LUT``).

Mask: the drift magnitude s, uniform over the frame (every pixel goes through the same wrong
pipeline); K = 100 * s exactly. At the training range's top (s = 0.07) the white is off by 28-70
mireds (6504 K read as 5000-5800 K or 7400-10000 K), the gammas by up to 7 %.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import cv2
import numpy as np

from corruptkit.camera._ops import srgb_eotf
from corruptkit.params import Num, Seq
from corruptkit.mode import Mode
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, uniform_mask, unit_strength

#: Mired offset of the cast per unit s (magnitude; the sign picks warm or cool), Duv tint per unit s.
MIRED, TINT = (400.0, 1000.0), (-0.08, 0.08)
#: Log gamma error per channel and log contrast loss, per unit s.
GAMMA, CONTRAST = 1.0, (0.5, 2.0)
#: The true white (sRGB's D65 correlated colour temperature) and the range of the locus fit.
T_REF, T_RANGE = 6504.0, (1667.0, 25000.0)
_PIVOT = 0.5
#: CIE XYZ -> linear sRGB (IEC 61966-2-1).
_XYZ_TO_RGB = np.array([[3.2404542, -1.5371385, -0.4985314], [-0.9692660, 1.8760108, 0.0415560], [0.0556434, -0.2040259, 1.0572252]])
_LUMA = np.array([0.2126, 0.7152, 0.0722])


def planckian_xy(T: float) -> tuple[float, float]:
    """CIE 1931 xy of the Planckian radiator at T kelvin (Kim et al. 2002, 1667-25000 K)."""
    T = min(max(T, T_RANGE[0]), T_RANGE[1])
    t = 1e3 / T
    if T <= 4000.0:
        x = -0.2661239 * t**3 - 0.2343589 * t**2 + 0.8776956 * t + 0.179910
    else:
        x = -3.0258469 * t**3 + 2.1070379 * t**2 + 0.2226347 * t + 0.240390
    if T <= 2222.0:
        y = -1.1063814 * x**3 - 1.34811020 * x**2 + 2.18555832 * x - 0.20219683
    elif T <= 4000.0:
        y = -0.9549476 * x**3 - 1.37418593 * x**2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x**3 - 5.87338670 * x**2 + 3.75112997 * x - 0.37001483
    return x, y


def _uv(x: float, y: float) -> tuple[float, float]:
    d = -2.0 * x + 12.0 * y + 3.0
    return 4.0 * x / d, 6.0 * y / d


def white_rgb(T: float, duv: float = 0.0) -> np.ndarray:
    """(3,) linear sRGB of the white at CCT T (kelvin), ``duv`` off the Planckian locus (Y = 1)."""
    u0, v0 = _uv(*planckian_xy(T))
    # unit normal to the locus in uv, pointing to the green side (+v); plain floats (a handful of
    # scalar operations, the same IEEE results as on numpy arrays at a fraction of the call cost)
    u_hi, v_hi = _uv(*planckian_xy(T * 1.01))
    u_lo, v_lo = _uv(*planckian_xy(T / 1.01))
    tu, tv = u_hi - u_lo, v_hi - v_lo
    norm = float(np.hypot(tu, tv))
    nu, nv = -tv / norm, tu / norm
    if nv < 0:
        nu, nv = -nu, -nv
    u, v = u0 + duv * nu, v0 + duv * nv
    d = 2.0 * u - 8.0 * v + 4.0
    x, y = 3.0 * u / d, 2.0 * v / d
    return _XYZ_TO_RGB @ np.array([x / y, 1.0, (1.0 - x - y) / y])


@functools.cache
def _reference_white() -> np.ndarray:
    return white_rgb(T_REF)


@functools.cache
def _linear_codes() -> np.ndarray:
    return srgb_eotf(np.arange(256, dtype=np.float64) / 255.0)[:, None]


def wb_gains(s: float, mired: float, tint: float) -> np.ndarray:
    """(3,) diagonal linear-light gains of the white-balance error at drift s (luminance kept)."""
    m_ref = 1e6 / T_REF
    m = min(max(m_ref + s * mired, 1e6 / T_RANGE[1]), 1e6 / T_RANGE[0])
    g = white_rgb(1e6 / m, s * tint) / _reference_white()
    return g / float(_LUMA @ g)


def shift_lut(s: float, p: dict[str, Any]) -> np.ndarray:
    """(1, 256, 3) uint8: the wrong pipeline for each code of each channel.

    The same float64 operations as ``srgb_oetf`` and the tone drift written out in place on the
    (256, 3) table: this table is most of the mode's fixed cost at small frames."""
    y = np.multiply(_linear_codes(), wb_gains(s, p["mired"], p["tint"]))
    np.minimum(y, 1.0, out=y)
    np.maximum(y, 0.0, out=y)
    low = y <= 0.0031308
    lin_part = 12.92 * y
    e = np.power(y, 1.0 / 2.4, out=y)  # srgb_oetf, written out
    e *= 1.055
    e -= 0.055
    np.copyto(e, lin_part, where=low)
    np.power(e, np.exp(s * np.asarray(p["log_gamma"], np.float64)), out=e)
    c = math.exp(-s * p["log_contrast"])
    e -= _PIVOT
    e *= c
    e += _PIVOT
    e *= 255.0
    np.rint(e, out=e)
    np.minimum(e, 255.0, out=e)
    np.maximum(e, 0.0, out=e)
    return e.astype(np.uint8).reshape(1, 256, 3)


#: Channel index of each entry of a table repeated over groups of 1, 2, 4 or 8 pixels (0 1 2 0 1 2 ...).
_CHANNELS = {g: np.tile(np.arange(3), g) for g in (1, 2, 4, 8)}


@register_mode("camera/color_shift")
class ColorShift(Mode):
    params_schema = {
        "mired": Num(-5000.0, 5000.0),
        "tint": Num(-1.0, 1.0),
        "log_gamma": Seq(Num(-10.0, 10.0), min_len=3, max_len=3),
        "log_contrast": Num(0.0, 20.0),
        "strength": Num(0.0, 1.0),
    }

    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        # rng.random() is the double rng.uniform() draws (uniform(lo, hi) = lo + (hi - lo) * it): the
        # cast's sign, mired, tint, contrast and the three gammas as seven consecutive doubles in one call
        u = rng.random(7).tolist()
        warm = 1.0 if u[0] < 0.5 else -1.0
        mired, tint, contrast = u[1:4]
        log_gamma = [-GAMMA + 2.0 * GAMMA * v for v in u[4:7]]
        K = draw_target(ColorShift.spec.train_K, rng, K_target)
        return {
            "mired": warm * (MIRED[0] + mired * (MIRED[1] - MIRED[0])),
            "tint": TINT[0] + tint * (TINT[1] - TINT[0]),
            "log_gamma": log_gamma,
            "log_contrast": CONTRAST[0] + contrast * (CONTRAST[1] - CONTRAST[0]),
            "strength": K / 100.0,
        }

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Re-render a uint8 (H, W, 3) frame through the miscalibrated pipeline.

        Returns:
            (H, W, 3) uint8 output and the (H, W) float32 mask: strength everywhere, as a read-only zero-stride view (``severity.uniform_mask``).
        """
        H, W, _ = image.shape
        s = unit_strength(params)
        if len(params["log_gamma"]) != 3:
            raise ValueError(f"params['log_gamma'] needs 3 entries; got {len(params['log_gamma'])}")
        mask = uniform_mask((H, W), s)
        if s == 0.0:
            return image.copy(), mask
        lut = shift_lut(s, params)
        # the same per-channel table over groups of 8 (4, 2) pixels as 24 (12, 6) channels: cv2.LUT's
        # per-channel loop runs faster on the longer groups (0.169 -> 0.143 ms at 160 x 704 for 4;
        # 8 another 6 % in 400 interleaved calls, the table repeated by one fancy index, not np.tile)
        group = math.gcd(H * W, 8)
        flat = np.ascontiguousarray(image).reshape(1, H * W // group, 3 * group)
        return cv2.LUT(flat, lut[:, :, _CHANNELS[group]]).reshape(H, W, 3), mask
