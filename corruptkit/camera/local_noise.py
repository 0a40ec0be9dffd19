"""Camera ``local_noise``: 2-6 soft patches of high-ISO sensor noise (photon shot + read-out), in linear light.

Physical fault: parts of the sensor run at a high analogue gain (a hot, badly lit or failing region),
so their pixels carry the heteroscedastic noise of a low-light exposure. The model is the
Poisson-Gaussian sensor noise of Foi et al. (2008) in the parametrisation of Brooks et al. (2019,
"Unprocessing images for learned raw denoising", CVPR): in linear light x (the frame decoded through
the inverse sRGB curve) the noise variance is ``a x + b``, with the shot coefficient a log-uniform
and the read-out variance on their log-linear ISO relation ``log b = 2.18 log a + 1.20 + N(0, 0.26)``.
The noise is spatially correlated over 2 px (white noise at half resolution, upsampled bilinearly
and renormalised to unit variance), as demosaicing interpolates each colour from its Bayer
neighbours; the result is re-encoded to sRGB (the sum is rounded and clipped to [0, 1] as a 16-bit
linear code). The amplitude M z is formed on the half-resolution field (M sampled at its samples:
the mask varies over tens of pixels, so this is M times the upsampled z to within M's change over
2 px) and applied as one of 127 levels (steps of 0.073 sigma, a quantisation variance of 4.5e-4 of the
noise's), through one (clean code, level) table per call. Encoded, the noise is strongest in the
shadows, as real low-light noise is.

One noise realisation per ``noise_seed``: a full-frame standard-normal field (one random byte per
sample through a 256-level inverse-CDF table, tails cut at +-2.9 sigma) drawn independently of where
the patches lie (only the rows the patches' boxes need are drawn: the stream is advanced past the
others), so the same seed at a higher K adds the same noise, scaled up and spread wider.

Mask: M is the local noise amplitude as a fraction of the full-strength sensor noise: the added
linear-light noise is ``M sqrt(a x + b) z``. Inside a patch M is the patch's peak, it falls off with
a smoothstep over the patch's soft edge, and overlapping patches add in variance (M = sqrt(sum of
squares), clipped at 1). M == 0 outside every patch, where the frame is bit-identical.
"""

from __future__ import annotations

import functools
import math
import threading
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import _normal_lut8, last_result, new_noise_seed, scratch
from corruptkit.camera._blobs import BLOB_FIELDS, area_guess, blob_geometry, check_blobs, draw_blobs, plateau, solve_scale
from corruptkit.camera._ops import LINEAR_LEVELS, decode_lut, decode_lut16, encode_code16_into, gather
from corruptkit.params import Flag, Int, Num, Records
from corruptkit.rng import make_rng
from corruptkit.mode import Mode
from corruptkit.registry import register_mode

#: Number of patches (inclusive), sizes (semi-axes, fraction of the frame diagonal at scale 1),
#: aspect ratios and peak amplitudes of the patches.
N_PATCHES = (2, 6)
SIZE, ASPECT, PEAK = (0.5, 1.0), (0.45, 1.0), (0.7, 1.0)
#: Width of the soft edge, as a fraction of rho^2 (0.6: the outer ~37 % of the radius fades out).
EDGE = 0.6
#: Largest scale: the smallest patch then spans more than the frame.
SCALE_MAX = 6.0
#: Shot-noise coefficient a (linear light, white = 1): log-uniform over the upper part of Brooks et
#: al.'s range [1e-4, 1.2e-2] (below 1e-3 the noise is under ~1 grey level once encoded).
SHOT = (1e-3, 1.2e-2)
#: Brooks et al.'s read-noise line: log b = SLOPE log a + INTERCEPT + N(0, SPREAD).
READ_SLOPE, READ_INTERCEPT, READ_SPREAD = 2.18, 1.20, 0.26
#: The severity solver's first scale, as a multiple of :func:`corruptkit.camera._blobs.area_guess`'s
#: (the median ratio of the solved scale to it over the training range and Table II K, 40 draws on
#: five synthetic frame sizes, is 1.42, 5-95 % 1.23-1.61; the mask is geometry alone, so no frame
#: content enters; it sets only how many steps the solver takes, not where it lands).
GUESS_FACTOR = 1.42


def noise_mask_field(rho2: np.ndarray, scale: float, peaks: np.ndarray) -> np.ndarray:
    """(n, gh, gw) squared radii at scale 1 -> (gh, gw) noise amplitude on the lattice."""
    f = plateau(rho2, scale, EDGE)
    f *= peaks
    f *= f
    m = np.sqrt(f.sum(axis=0))
    return np.minimum(m, 1.0, out=m)


def _mask_field_at(rho2: np.ndarray, scale: float, peaks: np.ndarray) -> np.ndarray:
    """:func:`noise_mask_field`, remembered for the last arguments on this thread (read-only,
    :func:`corruptkit._kernels.last_result`): the solver's last evaluation is the kernel's, at the
    scale it returns. ``rho2`` is :func:`blob_geometry`'s cached read-only array (the same object for
    the same blobs), the scale and peaks are keyed exactly."""
    return last_result("noise.field", (rho2,), (scale, peaks.tobytes()), lambda: noise_mask_field(rho2, scale, peaks))


def sigma_lut(shot: float, read: float) -> np.ndarray:
    """(1, 256, 1) float32: the full-strength linear-light noise std sqrt(a x + b) at each 8-bit code."""
    x = decode_lut().astype(np.float64)
    return np.sqrt(shot * x + read).astype(np.float32)


#: cv2's 2x bilinear upsampling weighs every output by (3/4, 1/4) per axis, leaving (5/8)^2 of the
#: source's variance: this gain restores unit variance.
DEMOSAIC_GAIN = np.float32(1.0 / 0.625)
#: The amplitude M z is applied as one of 2 LEVELS + 1 levels k / Q, |k| <= LEVELS (Q:
#: :func:`amplitude_steps`), held as the code ZERO + k in the low byte of a uint16 table index.
LEVELS, ZERO = 63, 128


@functools.cache
def _gained_levels() -> np.ndarray:
    """(1, 256, 1) float32: noise_field8's 256 normal levels times DEMOSAIC_GAIN."""
    levels = _normal_lut8() * DEMOSAIC_GAIN
    levels.setflags(write=False)
    return levels


def amplitude_steps(demosaic: bool) -> float:
    """Q: levels per unit of noise amplitude, so that the largest |z| (M <= 1) is LEVELS levels
    (demosaiced: a step of 0.073 sigma, the rounding adds 4.5e-4 of the noise's variance)."""
    levels = _gained_levels() if demosaic else _normal_lut8()
    return LEVELS / float(np.abs(levels).max())


@functools.cache
def _level_values(demosaic: bool) -> np.ndarray:
    """(1, 256, 1) float32, read-only: the 256 normal levels of a random byte (times DEMOSAIC_GAIN
    when ``demosaic``) in units of 1 / Q: the largest is LEVELS."""
    levels = _gained_levels() if demosaic else _normal_lut8()
    values = (levels.astype(np.float64) * amplitude_steps(demosaic)).astype(np.float32)
    values.setflags(write=False)
    return values


def noise_table(shot: float, read: float, Q: float) -> np.ndarray:
    """uint8 (65536,): entry I * 256 + ZERO + k, |k| <= LEVELS, is the sRGB code of clean code I with
    the linear-light noise sigma(I) k / Q added, sigma = sqrt(a x + b) (:func:`sigma_lut`), on the
    16-bit linear code (rounded, clipped to [0, 1]); entries of larger |k| are never read (and not
    set). Entry I * 256 + ZERO is exactly I (k = 0 adds an exact zero; the code encodes back)."""
    level = (np.arange(-LEVELS, LEVELS + 1, dtype=np.float32) * np.float32(1.0 / Q)).reshape(1, -1)
    sigma = (sigma_lut(shot, read) * np.float32(LINEAR_LEVELS)).reshape(256, 1)
    # (the outer product as a rank-1 matmul: the same float32 products as the broadcast, half the time)
    step = np.dot(sigma, level, out=scratch("noise.tstep", (256, 2 * LEVELS + 1), np.float32))
    code = cv2.add(_clean_codes(), step, dtype=cv2.CV_16U, dst=scratch("noise.tcode", (256, 2 * LEVELS + 1), np.uint16))
    table = np.empty((256, 256), np.uint8)
    encode_code16_into(code, table[:, ZERO - LEVELS : ZERO + LEVELS + 1])
    return table.reshape(65536)


@functools.cache
def _clean_codes() -> np.ndarray:
    """uint16 (256, 2 LEVELS + 1), read-only: row I the 16-bit linear code of clean code I."""
    rows = np.ascontiguousarray(np.broadcast_to(decode_lut16().reshape(256, 1), (256, 2 * LEVELS + 1)))
    rows.setflags(write=False)
    return rows


def _field_rows(shape: tuple[int, int, int], r0: int, r1: int, noise_seed: int) -> np.ndarray:
    """uint8 (r1 - r0, w, c): rows r0 .. r1 of the (h, w, c) field of :func:`random_bytes` (the same
    bytes: the PCG64 stream is advanced past the rows before r0 instead of drawing them)."""
    _, w, c = shape
    start, stop = r0 * w * c, r1 * w * c
    skip = start // 8
    bits = _stream(noise_seed)
    if skip and isinstance(bits, np.random.PCG64):  # (rng.BIT_GENERATOR; any other: draw and drop)
        bits.advance(skip)
    elif skip:
        bits.random_raw(skip)
    words = bits.random_raw(-(-stop // 8) - skip)
    return words.view(np.uint8)[start - 8 * skip : stop - 8 * skip].reshape(r1 - r0, w, c)


_STREAM = threading.local()


def _stream(noise_seed: int) -> np.random.BitGenerator:
    """The bit generator of ``make_rng(noise_seed)`` at the start of its stream.

    The boxes of one corruption read the same stream: the generator of the last seed on this thread
    is kept with its initial state and reset to it (2 us) instead of seeded afresh (~12 us of
    SeedSequence hashing and PCG64 set-up per box)."""
    last = getattr(_STREAM, "last", None)
    if last is None or last[0] != noise_seed:
        bits = make_rng(noise_seed).bit_generator
        _STREAM.last = last = (noise_seed, bits, bits.state)
    else:
        last[1].state = last[2]
    return last[1]


def _half_grid(H: int, W: int) -> tuple[int, int]:
    """The (rows, columns) of the half-resolution demosaic field of an H x W frame: one padding
    sample on every side keeps the borders at unit variance once upsampled."""
    return (H + 1) // 2 + 2, (W + 1) // 2 + 2


def half_mask(field: np.ndarray, H: int, W: int) -> np.ndarray:
    """float32 (h2, w2) (:func:`_half_grid`): the mask at the centres of the half-resolution field's
    samples (sample j sits at frame coordinate 2 j - 1, between pixels 2 j - 2 and 2 j - 1: the
    lattice field resized to half the frame, the same bilinear map as the full mask, one sample
    replicated on every side)."""
    h2, w2 = _half_grid(H, W)
    half = cv2.resize(np.asarray(field, np.float32), (max(1, W // 2), max(1, H // 2)), interpolation=cv2.INTER_LINEAR)
    return cv2.copyMakeBorder(half, 1, h2 - 1 - half.shape[0], 1, w2 - 1 - half.shape[1], cv2.BORDER_REPLICATE)


def amplitude_codes(shape: tuple[int, int], box: tuple[int, int, int, int], noise_seed: int, demosaic: bool, m: np.ndarray) -> np.ndarray:
    """uint16 (r1 - r0, c1 - c0, 3): ZERO + k, k = round(Q M z) the noise amplitude in levels of
    1 / Q sigma (:func:`amplitude_steps`), for the box of one full-frame unit-variance field z (a view
    of a per-thread scratch array: valid until the next call on this thread).

    The field covers the whole (H, W) frame, so the noise of a pixel never depends on the box asked
    for. Each sample is one random byte through a 256-level inverse-CDF table (tails cut at
    +-2.9 sigma); only the rows of the box are drawn. ``demosaic``: a white field at half resolution
    upsampled bilinearly, the 2-pixel correlation (0.9 and 0.6 between neighbours, alternating, as
    the interpolation of a Bayer mosaic leaves it) of a demosaiced sensor; M is applied at that
    resolution (``m`` float32 (h2, w2), :func:`half_mask`), before the upsampling: the mask is smooth
    over tens of pixels, so up(M z) is M up(z) to within its change over 2 pixels. Else white per
    pixel, ``m`` the box's (r1 - r0, c1 - c0) mask.
    """
    H, W = shape
    r0, r1, c0, c1 = box
    if not demosaic:
        bits = _field_rows((H, W, 3), r0, r1, noise_seed)[:, c0:c1]
        return _scaled_codes(bits, _level_values(False), m, "noise.k")
    h2, w2 = _half_grid(H, W)
    # rows / columns 2 .. 2 + H of the 2x field are interior (never the replicated border)
    R0, C0 = r0 // 2, c0 // 2
    R1, C1 = min(h2, (r1 + 1) // 2 + 3), min(w2, (c1 + 1) // 2 + 3)
    # the block of the half-resolution field, the demosaic gain folded into its table (before the
    # upsampling, which is linear)
    bits = _field_rows((h2, w2, 3), R0, R1, noise_seed)[:, C0:C1]
    block = _scaled_codes(bits, _level_values(True), m[R0:R1, C0:C1], "noise.k2")
    up = cv2.resize(block, (2 * (C1 - C0), 2 * (R1 - R0)), dst=scratch("noise.up", (2 * (R1 - R0), 2 * (C1 - C0), 3), np.uint16), interpolation=cv2.INTER_LINEAR)
    oy, ox = 2 + r0 - 2 * R0, 2 + c0 - 2 * C0
    return up[oy : oy + r1 - r0, ox : ox + c1 - c0]


def _scaled_codes(bits: np.ndarray, values: np.ndarray, m: np.ndarray, slot: str) -> np.ndarray:
    """uint16 (h, w, 3): ZERO + round(m z), z the level of each random byte (``values``, in 1 / Q)."""
    h, w, _ = bits.shape
    z = cv2.LUT(bits, values, dst=scratch(slot + "z", bits.shape, np.float32))
    if h * w <= 4:  # (cv2 reads arrays of at most 4 elements as scalars): the same arithmetic in numpy
        return np.rint(z * m[..., None] + np.float32(ZERO)).astype(np.uint16)
    m3 = cv2.merge([m, m, m], dst=scratch(slot + "m", bits.shape, np.float32))
    cv2.multiply(z, m3, dst=z)
    # (m z + ZERO, rounded: addWeighted's float-to-uint16 path is 4x faster than cv2.add's with a scalar)
    return cv2.addWeighted(z, 1.0, z, 0.0, float(ZERO), dtype=cv2.CV_16U, dst=scratch(slot, bits.shape, np.uint16))


#: Elements (pixels x channels) per strip of :func:`_add_noise`'s work.
STRIP = 131072
#: Below this M, |M z| is under half a level for every z (|Q z| <= LEVELS): the pixel-exact amplitude
#: would round to no noise, so such pixels stay clean whatever their half-resolution neighbours add.
QUIET = np.float32(0.5 / LEVELS)


def _add_noise(sub: np.ndarray, codes: np.ndarray, m: np.ndarray, table: np.ndarray, out: np.ndarray) -> None:
    """Rows of the box: ``out = table[I * 256 + ZERO + k]`` (:func:`noise_table`), and ``out = sub``
    wherever M < :data:`QUIET` (M == 0 included).

    ``sub`` uint8 (h, w, 3) clean codes I, ``codes`` uint16 (h, w, 3) ZERO + k
    (:func:`amplitude_codes`; its high bytes are overwritten), ``m`` float32 (h, w) the mask,
    ``out`` uint8 (h, w, 3) (a view into the output frame)."""
    h, w, _ = sub.shape
    if h * w <= 4:
        # (cv2 reads arrays of at most 4 elements as scalars): the same arithmetic in numpy
        index = (sub.astype(np.intp) << 8) | (codes & 0xFF)
        out[...] = np.where(m[..., None] < QUIET, sub, table[index])
        return
    # the clean code into the high byte of each index: I * 256 + ZERO + k
    cv2.mixChannels([sub], [codes.view(np.uint8)], [0, 1, 1, 3, 2, 5])
    gather(table, codes, out)
    # a pixel with M == 0 (or too small to add a level) may lie within 2 px of the half-resolution
    # samples of a patch's edge: it stays bit-identical
    cv2.copyTo(sub, cv2.compare(m, float(QUIET), cv2.CMP_LT), out)  # type: ignore[call-overload]


@register_mode("camera/local_noise")
class LocalNoise(Mode):
    params_schema = {
        "blobs": Records(BLOB_FIELDS, min_len=1, max_len=N_PATCHES[1]),
        "scale": Num(0.0, SCALE_MAX),
        "shot": Num(0.0, 1.0),
        "read": Num(0.0, 1.0),
        "demosaic": Flag(),
        "noise_seed": Int(0, 2**63 - 1),
    }

    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        n = int(rng.integers(N_PATCHES[0], N_PATCHES[1] + 1))
        blobs = draw_blobs(rng, n, size=SIZE, aspect=ASPECT, peak=PEAK)
        log_shot = rng.uniform(math.log(SHOT[0]), math.log(SHOT[1]))
        log_read = READ_SLOPE * log_shot + READ_INTERCEPT + READ_SPREAD * rng.standard_normal()
        H, W = image.shape[:2]
        guess = area_guess(blobs, H, W, GUESS_FACTOR)
        scale = solve_scale(LocalNoise, blobs, image.shape, _mask_field_at, rng=rng, K_target=K_target, scale_max=SCALE_MAX, guess=guess)
        return {
            "blobs": blobs,
            "scale": scale,
            "shot": float(math.exp(log_shot)),
            "read": float(math.exp(log_read)),
            "demosaic": True,
            "noise_seed": new_noise_seed(rng),
        }

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        blobs, scale = check_blobs(params, 1.0)
        shot, read = float(params["shot"]), float(params["read"])
        if not (shot >= 0 and read >= 0):
            raise ValueError(f"params['shot'] and params['read'] must be >= 0; got {shot}, {read}")
        lattice, rho2, peaks = blob_geometry(blobs, H, W)
        field = _mask_field_at(rho2, scale, peaks)
        mask = lattice.upsample(field)
        out = image.copy()
        # noise only where the patches are: disjoint boxes that hold the support (one per group of
        # patches that touch)
        boxes = lattice.supports(field)
        if not boxes:
            return out, mask
        demosaic = bool(params["demosaic"])
        table = noise_table(shot, read, amplitude_steps(demosaic))
        half = half_mask(field, H, W) if demosaic else None
        for r0, r1, c0, c1 in boxes:
            sub = image[r0:r1, c0:c1]
            m = half if half is not None else mask[r0:r1, c0:c1]
            codes = amplitude_codes((H, W), (r0, r1, c0, c1), int(params["noise_seed"]), demosaic, m)
            h, w, _ = sub.shape
            # in strips of rows, so the temporaries stay in cache (the frame's box is streamed once)
            rows = max(1, STRIP // (3 * w))
            for a in range(0, h, rows):
                b = min(h, a + rows)
                _add_noise(sub[a:b], codes[a:b], mask[r0 + a : r0 + b, c0:c1], table, out[r0 + a : r0 + b, c0:c1])
        return out, mask
