"""Camera-only kernel helpers (channel replication, luma, the sRGB <-> linear-light pair). The shared scratch buffers and noise
fields live in :mod:`corruptkit._kernels`."""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from corruptkit._kernels import scratch

__all__ = [
    "gray3",
    "luminance",
    "srgb_eotf",
    "srgb_oetf",
    "decode_lut",
    "decode_srgb",
    "encode_srgb",
    "gather",
    "LINEAR_LEVELS",
    "decode_lut16",
    "encode_code16",
]


def gray3(mask: np.ndarray, slot: str | None = None) -> np.ndarray:
    """(H, W) -> (H, W, 3) copy, same dtype (cv2 arithmetic is far faster than numpy broadcasting).

    With ``slot`` the result lands in that :func:`scratch` array."""
    mask = np.ascontiguousarray(mask)
    if slot is None:
        return cv2.cvtColor(mask, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(mask, cv2.COLOR_GRAY2RGB, dst=scratch(slot, (*mask.shape, 3), mask.dtype))


def luminance(image: np.ndarray) -> np.ndarray:
    """float32 (H, W) Rec. 601 luma in [0, 1] of a uint8 RGB frame."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) * np.float32(1.0 / 255.0)


# --- sRGB transfer functions (IEC 61966-2-1) -------------------------------------------------------
#: Resolution of the linear-light code that :func:`encode_srgb` rounds through (16 bits: finer than
#: the 8-bit sRGB step everywhere, 1.5e-5 against 3.0e-4 at the darkest code).
LINEAR_LEVELS = 65535


def srgb_eotf(v: np.ndarray | float) -> np.ndarray:
    """Encoded sRGB in [0, 1] -> linear light in [0, 1] (float64), the exact piecewise curve."""
    v = np.asarray(v, np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


def srgb_oetf(y: np.ndarray | float) -> np.ndarray:
    """Linear light in [0, 1] -> encoded sRGB in [0, 1] (float64); clips outside [0, 1]."""
    y = np.clip(np.asarray(y, np.float64), 0.0, 1.0)
    return np.where(y <= 0.0031308, 12.92 * y, 1.055 * y ** (1.0 / 2.4) - 0.055)


@functools.cache
def decode_lut() -> np.ndarray:
    """(1, 256, 1) float32: linear light of each 8-bit sRGB code (``cv2.LUT`` table)."""
    return srgb_eotf(np.arange(256) / 255.0).astype(np.float32).reshape(1, 256, 1)


@functools.cache
def _encode_table() -> np.ndarray:
    q = np.arange(LINEAR_LEVELS + 1, dtype=np.float64) / LINEAR_LEVELS
    return np.rint(255.0 * srgb_oetf(q)).astype(np.uint8)


def decode_srgb(image: np.ndarray, slot: str | None = None) -> np.ndarray:
    """uint8 sRGB (H, W, 3) -> float32 linear light (H, W, 3) in [0, 1], exact per code.

    With ``slot`` the result lands in that :func:`scratch` array."""
    if slot is None:
        return cv2.LUT(image, decode_lut())
    return cv2.LUT(image, decode_lut(), dst=scratch(slot, image.shape, np.float32))


def encode_srgb(linear: np.ndarray) -> np.ndarray:
    """float32 linear light (H, W, 3) -> uint8 sRGB (H, W, 3), values outside [0, 1] clipped.

    Rounds through a 16-bit linear code and one 65536-entry table, so ``encode_srgb(decode_srgb(x))
    == x`` for every 8-bit code and each output is the nearest sRGB code to within 1.5e-5 in linear
    light (one saturating multiply and a table gather: about 0.4 ms at 160 x 704)."""
    flat = linear.reshape(linear.shape[0], -1)  # one channel, so the scalar below scales every value
    idx = scratch("srgb.idx", flat.shape, np.uint16)
    cv2.multiply(flat, float(LINEAR_LEVELS), dst=idx, dtype=cv2.CV_16U)  # rounds and saturates
    out = np.empty(linear.shape, np.uint8)
    gather(_encode_table(), idx, out.reshape(flat.shape))
    return out


#: Elements per block of :func:`gather`: numpy widens an integer index to intp before taking, so a
#: block's temporary (512 kB) stays in cache instead of a frame-sized one going through memory.
GATHER_BLOCK = 65536


def gather(table: np.ndarray, index: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``out[...] = table[index]`` in blocks of rows (first axis), written into ``out`` and returned.

    ``index`` is an integer array of any shape whose values are all valid rows of ``table`` (the
    gather skips numpy's bounds check: ``mode="wrap"``, which leaves valid indices as they are and
    runs 7-11 % faster than ``"clip"``: 0.48 -> 0.43 ms at 160 x 2112, 4.4 -> 4.1 ms at 900 x 4800);
    ``out`` has its shape (a view into a frame is fine). The same values as ``np.take(table, index,
    out=out)``, 1.7-2.8x faster on camera frames (0.70 -> 0.42 ms at 160 x 704 x 3, 14.5 -> 5.2 ms
    at 900 x 1600 x 3; CPU time, loaded machine), because each block's widened index stays in cache."""
    per_row = max(1, math.prod(index.shape[1:]))  # (math.prod: np.prod costs ~7 us a call)
    rows = max(1, GATHER_BLOCK // per_row)
    if rows >= index.shape[0]:
        return np.take(table, index, out=out, mode="wrap")
    for r in range(0, index.shape[0], rows):
        np.take(table, index[r : r + rows], out=out[r : r + rows], mode="wrap")
    return out


@functools.cache
def decode_lut16() -> np.ndarray:
    """(1, 256, 1) uint16: the 16-bit linear code of each 8-bit sRGB code, rounded exactly as
    :func:`encode_srgb` rounds ``decode_lut()``, so ``encode_code16(LUT(x, decode_lut16())) == x``.

    For kernels that add light or noise straight onto the 16-bit code (``cv2.add(code, float
    term, dtype=cv2.CV_16U)`` rounds and clips in one pass) and skip the float frame."""
    lut = cv2.multiply(decode_lut(), float(LINEAR_LEVELS), dtype=cv2.CV_16U).reshape(1, 256, 1)
    lut.setflags(write=False)
    return lut


def encode_code16(code: np.ndarray) -> np.ndarray:
    """uint16 linear codes (0-65535 = linear light 0-1), any shape -> uint8 sRGB, same shape (the
    table gather of :func:`encode_srgb`)."""
    return gather(_encode_table(), code, np.empty(code.shape, np.uint8))


def encode_code16_into(code: np.ndarray, out: np.ndarray) -> np.ndarray:
    """:func:`encode_code16` written into ``out`` (uint8, the shape of ``code``; a view into a frame
    is fine) and returned: the same bytes without the temporary and the copy into place.

    Every uint16 is a valid row of the 65536-entry table, so the gather skips numpy's bounds
    check (``mode="wrap"`` never wraps here)."""
    return gather(_encode_table(), code, out)


def encode_srgb_into(linear: np.ndarray, out: np.ndarray) -> np.ndarray:
    """:func:`encode_srgb` written into ``out`` (uint8, the shape of ``linear``; a view into a frame
    is fine) and returned: the same rounding and table, without the temporary."""
    flat = linear.reshape(linear.shape[0], -1)
    idx = scratch("srgb.idx", flat.shape, np.uint16)
    cv2.multiply(flat, float(LINEAR_LEVELS), dst=idx, dtype=cv2.CV_16U)
    return encode_code16_into(idx.reshape(linear.shape), out)
