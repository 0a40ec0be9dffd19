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
linear code). The amplitude M z is applied as one of 255 levels (steps of ~0.037 sigma, a quantisation
variance of 1e-4 of the noise's), rounded once from int16 products (z in 1/64 of a level, M in
1/32767), through one (level, clean code) table per call. Encoded, the noise is strongest in the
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
#: The noise field is held as int16 in steps of 1 / (Z_SUB Q) sigma (Q: :func:`amplitude_steps`),
#: finer than the amplitude level it is rounded to once M is applied; M as int16 in steps of 1 / M_ONE.
Z_SUB, M_ONE = 64, 32767


@functools.cache
def _gained_levels() -> np.ndarray:
    """(1, 256, 1) float32: noise_field8's 256 normal levels times DEMOSAIC_GAIN."""
    levels = _normal_lut8() * DEMOSAIC_GAIN
    levels.setflags(write=False)
    return levels


def amplitude_steps(demosaic: bool) -> float:
    """Q: levels per unit of noise amplitude, so that the largest |z| (M <= 1) is 127 levels."""
    levels = _gained_levels() if demosaic else _normal_lut8()
    return 127.0 / float(np.abs(levels).max())


@functools.cache
def _level_codes(demosaic: bool) -> np.ndarray:
    """(1, 256, 1) int16, read-only: the 256 normal levels of a random byte (times DEMOSAIC_GAIN when
    ``demosaic``) in units of 1 / (Z_SUB Q): the largest is 127 Z_SUB."""
    levels = _gained_levels() if demosaic else _normal_lut8()
    codes = np.rint(levels.astype(np.float64) * (amplitude_steps(demosaic) * Z_SUB)).astype(np.int16)
    codes.setflags(write=False)
    return codes


def noise_table(shot: float, read: float, Q: float) -> np.ndarray:
    """uint8 (65536,): entry r * 256 + I is the sRGB code of clean code I with the linear-light noise
    sigma(I) k / Q added, k = r as a signed byte (r - 256 for r >= 128), sigma = sqrt(a x + b)
    (:func:`sigma_lut`), on the 16-bit linear code (rounded, clipped to [0, 1]). Row 0 is exactly
    the identity."""
    level = (np.arange(256, dtype=np.uint8).view(np.int8).astype(np.float32) * np.float32(1.0 / Q))[:, None]
    sigma = (sigma_lut(shot, read) * np.float32(LINEAR_LEVELS)).reshape(1, 256)
    # (the outer product as a rank-1 matmul: the same float32 products as the broadcast, half the time)
    step = np.dot(level, sigma, out=scratch("noise.tstep", (256, 256), np.float32))
    code = cv2.add(_clean_codes(), step, dtype=cv2.CV_16U, dst=scratch("noise.tcode", (256, 256), np.uint16))
    return encode_code16_into(code.ravel(), np.empty(65536, np.uint8))


@functools.cache
def _clean_codes() -> np.ndarray:
    """uint16 (256, 256), read-only: every row the 16-bit linear codes of the 256 clean codes."""
    rows = np.ascontiguousarray(np.broadcast_to(decode_lut16().reshape(1, 256), (256, 256)))
    rows.setflags(write=False)
    return rows


def _field_rows(shape: tuple[int, int, int], r0: int, r1: int, noise_seed: int) -> np.ndarray:
    """uint8 (r1 - r0, w, c): rows r0 .. r1 of the (h, w, c) field of :func:`random_bytes` (the same
    bytes: the PCG64 stream is advanced past the rows before r0 instead of drawing them)."""
    _, w, c = shape
    start, stop = r0 * w * c, r1 * w * c
    skip = start // 8
    bits = make_rng(noise_seed).bit_generator
    if skip and isinstance(bits, np.random.PCG64):  # (rng.BIT_GENERATOR; any other: draw and drop)
        bits.advance(skip)
    elif skip:
        bits.random_raw(skip)
    words = bits.random_raw(-(-stop // 8) - skip)
    return words.view(np.uint8)[start - 8 * skip : stop - 8 * skip].reshape(r1 - r0, w, c)


def sensor_noise(shape: tuple[int, int], box: tuple[int, int, int, int], noise_seed: int, demosaic: bool) -> np.ndarray:
    """int16 (r1 - r0, c1 - c0, 3) unit-variance noise in steps of 1 / (Z_SUB Q) (:func:`_level_codes`):
    the box of one full-frame field (a view of a per-thread scratch array: valid until the next call
    on this thread).

    The field covers the whole (H, W) frame, so the noise of a pixel never depends on the box asked
    for. ``demosaic``: a white field at half resolution upsampled bilinearly, the 2-pixel
    correlation (0.9 and 0.6 between neighbours, alternating, as the interpolation of a Bayer mosaic
    leaves it) of a demosaiced sensor; one padding sample on every side keeps the borders at unit
    variance. Else white per pixel. Each sample is one random byte through a 256-level inverse-CDF
    table (tails cut at +-2.9 sigma); only the rows of the box are drawn.
    """
    H, W = shape
    r0, r1, c0, c1 = box
    if not demosaic:
        bits = _field_rows((H, W, 3), r0, r1, noise_seed)[:, c0:c1]
        return cv2.LUT(bits, _level_codes(False), dst=scratch("noise.z", bits.shape, np.int16))
    h2, w2 = (H + 1) // 2 + 2, (W + 1) // 2 + 2
    # rows / columns 2 .. 2 + H of the 2x field are interior (never the replicated border)
    R0, C0 = r0 // 2, c0 // 2
    R1, C1 = min(h2, (r1 + 1) // 2 + 3), min(w2, (c1 + 1) // 2 + 3)
    # the block of the half-resolution field, the demosaic gain folded into its table (before the
    # upsampling, which is linear)
    bits = _field_rows((h2, w2, 3), R0, R1, noise_seed)[:, C0:C1]
    block = cv2.LUT(bits, _level_codes(True), dst=scratch("noise.z2", bits.shape, np.int16))
    up = cv2.resize(block, (2 * (C1 - C0), 2 * (R1 - R0)), dst=scratch("noise.up", (2 * (R1 - R0), 2 * (C1 - C0), 3), np.int16), interpolation=cv2.INTER_LINEAR)
    oy, ox = 2 + r0 - 2 * R0, 2 + c0 - 2 * C0
    return up[oy : oy + r1 - r0, ox : ox + c1 - c0]


#: Elements (pixels x channels) per strip of :func:`_add_noise`'s work.
STRIP = 131072


def _add_noise(sub: np.ndarray, z: np.ndarray, m: np.ndarray, table: np.ndarray, out: np.ndarray) -> None:
    """Rows of the box: ``out = table[k, sub]`` with k = round(Q M z) (:func:`noise_table`).

    ``sub`` uint8 (h, w, 3) clean codes, ``z`` int16 (h, w, 3) the noise (:func:`sensor_noise`),
    ``m`` float32 (h, w) the mask, ``out`` uint8 (h, w, 3) (a view into the output frame)."""
    h, w, _ = sub.shape
    if h * w <= 4:
        # (cv2 reads arrays of at most 4 elements as scalars): the same arithmetic in numpy
        m_codes = np.rint(m * np.float32(M_ONE)).astype(np.int16)
        levels = np.rint(z * (m_codes[..., None] * np.float32(1.0 / (Z_SUB * M_ONE)))).astype(np.int8)
        out[...] = table[levels.view(np.uint8).astype(np.intp) * 256 + sub]
        return
    # the noise amplitude M z in units of the sensor noise, as one of 255 levels k / Q, k a signed
    # byte (a step of 1/Q ~ 0.037 sigma; |M z| never exceeds the largest level, so nothing clips):
    # int16 M z products rounded straight to int8
    m16 = cv2.multiply(m, float(M_ONE), dtype=cv2.CV_16S, dst=scratch("noise.m", (h, w), np.int16))
    m3 = cv2.merge([m16, m16, m16], dst=scratch("noise.m3", (h, w, 3), np.int16))
    k = cv2.multiply(z, m3, scale=1.0 / (Z_SUB * M_ONE), dtype=cv2.CV_8S, dst=scratch("noise.k", (h, w, 3), np.int8))
    # one table over (level k, clean code I): the 16-bit linear code of I plus sigma(I) k / Q,
    # rounded and clipped to [0, 1], encoded to sRGB. Level 0 (M == 0) adds an exact zero and the
    # code of I encodes back to I: those pixels stay
    pair = cv2.merge([np.ascontiguousarray(sub).reshape(h, 3 * w), k.view(np.uint8).reshape(h, 3 * w)], dst=scratch("noise.pair", (h, 3 * w, 2), np.uint8))
    gather(table, pair.view(np.uint16).reshape(h, w, 3), out)  # (every uint16 is a row of the table)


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
        for r0, r1, c0, c1 in boxes:
            sub = image[r0:r1, c0:c1]
            z = sensor_noise((H, W), (r0, r1, c0, c1), int(params["noise_seed"]), demosaic)
            h, w, _ = sub.shape
            # in strips of rows, so the temporaries stay in cache (the frame's box is streamed once)
            rows = max(1, STRIP // (3 * w))
            for a in range(0, h, rows):
                b = min(h, a + rows)
                _add_noise(sub[a:b], z[a:b], mask[r0 + a : r0 + b, c0:c1], table, out[r0 + a : r0 + b, c0:c1])
        return out, mask
