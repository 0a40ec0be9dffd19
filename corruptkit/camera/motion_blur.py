"""Camera ``motion_blur``: the exposure integrates light along the camera's motion, in linear light.

Physical fault: the camera rotates (vibration of a loose mount, pitch on a rough road, a sharp turn)
during the exposure, so each pixel integrates the scene along a short straight path: the image is
the clean frame convolved with a normalised line segment of length L at angle theta. The sum is one
of light, so it runs in linear light (inverse sRGB, blur, sRGB): a bright lamp streaks into a bright
line instead of a dim grey smear, as in a real long exposure.

Length cap (the stated physical assumption): the path is the angular rate times the exposure time
times the focal length in pixels, ``L_max = OMEGA_MAX * T_EXPOSURE * f_px`` with OMEGA_MAX = 2 rad/s
(115 deg/s, a violent shake: car yaw rates stay below 0.5 rad/s), T_EXPOSURE = 1/30 s (the longest
exposure of a 30 fps camera) and ``f_px = W / (2 tan(HFOV / 2))`` for an assumed 90 deg horizontal
field of view: L_max = W / 30, 23.5 px on the 704-px-wide network input, 41 px on a 1242-px KITTI
frame. L = s * L_max.

Optional forward ego-motion (``radial`` > 0): driving forward at speed v toward scenery at depth Z
magnifies the image by v t / Z during the exposure, so points also streak radially away from the
vanishing point ``(vp_x, vp_y)`` (fractions of W, H) with a length growing with the distance from it;
``radial`` is that length at the farthest frame corner as a share of L. It is applied after the shake
as an average of magnified copies (exactly uniform over a geometric series of scales, built by
repeated doubling; the two blurs compose, where a single exposure would add their velocities).

Mask: uniform blur extent s = L / L_max over the frame (every pixel's reading is smeared, whether or
not the local texture shows it), so K = 100 * s exactly.

The kernel is anti-aliased: the segment is integrated against linear interpolation (exactly along its
major axis, by splitting between the two nearest rows across it), so the kernel, and the output,
vary continuously with L and theta and tend to the identity as L -> 0. It is run as direct taps
(``cv2.filter2D`` iterates only the non-zero taps, about two per pixel of length), on the linear
light of the 8-bit frame padded once: a DFT (what ``filter2D`` switches to from 130 taps of kernel
area, and what ``A.MotionBlur`` pays for its longer kernels) costs more than the direct sum at
every length this cap allows (a 900 x 1600 frame: 14.5 ms per channel against 20-30 ms for all
three as taps), so a longer kernel is cut into pieces under that size, each run on the view of the
padded frame it reads, and summed in float32. A long line is chosen per call, by an estimate of
taps and calls, to run as a line of L / n followed by n copies of it end to end (two passes, about
half the taps; :func:`_plan`), which keeps its length, weight and centroid and adds at most
0.27 px**2 of spread across it. The last sum is scaled to the 16-bit linear code that the sRGB
encode looks up, in the same pass. On frames of 10**6 pixels or more a plan of several calls runs
in bands of 128 output rows, each decoded, blurred and encoded from the padded rows it reads (the
same sums, so the same bytes), which keeps its intermediates in cache: 0.82-0.93x the whole-frame
run at 900 x 1600 (mid and Table II K).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import scratch
from corruptkit.camera._ops import LINEAR_LEVELS, decode_lut, decode_srgb, encode_code16_into, encode_srgb, encode_srgb_into
from corruptkit.params import Num
from corruptkit.mode import Mode
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, uniform_mask, unit_strength

#: Largest angular rate of the camera (rad/s), longest exposure (s), assumed horizontal field of view.
OMEGA_MAX, T_EXPOSURE, HFOV_DEG = 2.0, 1.0 / 30.0, 90.0
#: Share of draws with forward ego-motion, its radial length range (share of L), vanishing point range.
RADIAL_SHARE, RADIAL, VP_X, VP_Y = 0.3, (0.3, 1.0), (0.4, 0.6), (0.35, 0.55)
#: OpenCV runs filter2D as a DFT from this kernel area on; pieces stay below it.
_DFT_AREA = 130
#: Most magnified copies of the radial blur (2 ** 4).
_RADIAL_STEPS = 4
#: Cost of one ``filter2D`` call and of one accumulating add, in taps (a tap costs 0.03-0.05 ns per
#: value, a call's own pass over the frame about 9 taps' worth, an add about 6; CPU time, 160 x 704 to
#: 900 x 1600), and the most segments a long kernel is factored into (:func:`_plan`).
_CALL_TAPS, _ADD_TAPS, _MAX_SEGMENTS = 9, 6, 6
#: Frames of at least this many pixels run a plan of more than one ``filter2D`` call in bands of this
#: many output rows (:func:`streak`), each band's float intermediates a few MB instead of the frame's
#: 17-50 MB: 0.82-0.93x at 900 x 1600 (mid and Table II K), where 375 x 1242 ran 0.97-1.15x (the
#: margin rows each band recomputes cost more there than the cache saves; CPU time, A/B in one process).
_BAND_MIN_PIXELS, _BAND_ROWS = 1_000_000, 128


def max_length(width: int) -> float:
    """L_max in pixels for a frame ``width`` pixels wide: OMEGA_MAX * T_EXPOSURE * f_px."""
    f_px = width / (2.0 * math.tan(math.radians(HFOV_DEG) / 2.0))
    return OMEGA_MAX * T_EXPOSURE * f_px


def _axes(length: float, angle: float) -> tuple[bool, float, float]:
    """(major_is_x, Lm, slope): whether the line runs more along x than y, its extent Lm along that
    major axis, and its offset across it per step along it (|slope| <= 1)."""
    c, s = math.cos(angle), math.sin(angle)
    major_is_x = abs(c) >= abs(s)
    Lm = length * (abs(c) if major_is_x else abs(s))
    slope = (s / c) if major_is_x else (c / s)
    return major_is_x, Lm, slope


def _across(u: int, slope: float) -> list[tuple[int, float]]:
    """The line's point at major-axis tap ``u`` split between the two nearest rows (columns) across
    it: [(offset, share)], shares above 1e-7."""
    v = u * slope
    v0 = math.floor(v)
    f = v - v0
    return [(dv, wv) for dv, wv in ((v0, 1.0 - f), (v0 + 1, f)) if wv > 1e-7]


def _square(rows: list[int], cols: list[int], weights: list[float], R: int) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """Distinct taps written into a float32 (2R+1, 2R+1) square normalised to sum 1, and their box
    (r_lo, r_hi, c_lo, c_hi)."""
    k = np.zeros((2 * R + 1, 2 * R + 1), np.float64)
    k[rows, cols] = weights
    k /= k.sum()
    return k.astype(np.float32), (min(rows), max(rows), min(cols), max(cols))


def _line(length: float, angle: float) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """:func:`line_kernel` and the bounding box (r_lo, r_hi, c_lo, c_hi) of its non-zero taps.

    The taps are worked out on Python floats (a few dozen) and written into the square at once; the
    loop inlines the tent's CDF and :func:`_across` (it runs on every call: function calls were
    half its time)."""
    major_is_x, Lm, slope = _axes(length, angle)
    half = 0.5 * Lm
    R = int(math.ceil(half)) + 1
    major: list[int] = []
    minor: list[int] = []
    weight: list[float] = []
    for u in range(-R, R + 1):
        # mean of the tent centred on tap u over the segment [-half, half] (the tent itself at Lm = 0)
        if Lm < 1e-6:
            w = max(0.0, 1.0 - abs(u))
        else:  # the integral of the unit tent max(0, 1 - |t|) up to each end of the segment
            hi, lo = half - u, -half - u
            cdf_hi = 0.0 if hi <= -1.0 else 0.5 * (hi + 1.0) ** 2 if hi <= 0.0 else 1.0 - 0.5 * (1.0 - hi) ** 2 if hi <= 1.0 else 1.0
            cdf_lo = 0.0 if lo <= -1.0 else 0.5 * (lo + 1.0) ** 2 if lo <= 0.0 else 1.0 - 0.5 * (1.0 - lo) ** 2 if lo <= 1.0 else 1.0
            w = (cdf_hi - cdf_lo) / Lm
        if w <= 1e-7:
            continue
        v = u * slope  # split between the two nearest rows (columns) across: _across
        v0 = math.floor(v)
        f = v - v0
        if 1.0 - f > 1e-7:
            major.append(R + u)
            minor.append(R + v0)
            weight.append(w * (1.0 - f))
        if f > 1e-7:
            major.append(R + u)
            minor.append(R + v0 + 1)
            weight.append(w * f)
    rows, cols = (minor, major) if major_is_x else (major, minor)
    # distinct cells: one column (row) per tap u, two rows (columns) apart
    return _square(rows, cols, weight, R)


def line_kernel(length: float, angle: float) -> np.ndarray:
    """Anti-aliased normalised line kernel, float32 (2R+1, 2R+1), centred, sum 1.

    The segment of ``length`` pixels through the centre is integrated against linear (tent)
    interpolation: along its major axis exactly, across it by splitting each column's weight between
    the two nearest rows. The kernel is continuous in length and angle and is the identity at length 0.

    Args:
        length: segment length in pixels (>= 0).
        angle: direction in radians (0 = horizontal, pi/2 = vertical).
    """
    return _line(length, angle)[0]


def _comb(length: float, angle: float, n: int) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """n points spaced ``length / n`` along the line through the centre (centred), each spread over
    the grid as the line kernel spreads its own points (a tent along the major axis, a split between
    the two nearest rows across it); float32 (2R+1, 2R+1) summing to 1, and its tap box as in
    :func:`_line`. ``_line(length / n) * _comb(length, n)`` (a convolution) is the line of ``length``
    up to the grid spreading of the points: :func:`_plan`."""
    major_is_x, Lm, slope = _axes(length, angle)
    R = int(math.ceil(0.5 * Lm)) + 2
    taps: dict[tuple[int, int], float] = {}
    for j in range(n):
        t = (j - 0.5 * (n - 1)) * Lm / n  # along the major axis, the centre of the j-th segment
        u0 = math.floor(t)
        g = t - u0
        for u, wu in ((u0, 1.0 - g), (u0 + 1, g)):
            if wu <= 1e-7:
                continue
            for dv, wv in _across(u, slope):
                cell = (R + dv, R + u) if major_is_x else (R + u, R + dv)
                taps[cell] = taps.get(cell, 0.0) + wu * wv
    return _square([r for r, _ in taps], [c for _, c in taps], list(taps.values()), R)


def _calls(major: float, slope: float) -> int:
    """``filter2D`` calls that :func:`_pieces` makes of a line's taps spanning ``major`` pixels along
    its major axis at ``slope`` across (an estimate from the greedy rule, without building it)."""
    width, height = math.ceil(major) + 2, math.ceil(major * abs(slope)) + 2
    if width * height < _DFT_AREA:
        return 1
    p = 1  # columns per piece: the most whose box stays below the DFT size
    while (p + 2) * (math.ceil((p + 1) * abs(slope)) + 2) < _DFT_AREA:
        p += 1
    return math.ceil(width / p)


def _plan(length: float, angle: float) -> list[tuple[np.ndarray, tuple[int, int, int, int]]]:
    """The stages (kernel, tap box) that blur along a line of ``length`` at ``angle``, chosen per call:
    the line kernel alone, or, for long lines where it costs less (fewer taps and ``filter2D``
    calls, estimated in taps: :data:`_CALL_TAPS`), the line of ``length / n`` followed by
    :func:`_comb` of n copies end to end. The estimate holds on frames of every size: 160 x 704 ran
    0.90-0.93x of the line kernel alone at the Table II K (``ck.corrupt``, seeds cycling; 0.80-0.83x
    for lines 10-15 degrees off an axis, never above 1.00x at any of 16 angles), 375 x 1242 and
    900 x 1600 0.73-0.93x, frames of 64 x 256 to 128 x 512 0.97-1.01x (CPU time, A/B in one process).

    The factored blur has the line's length, weight and centroid; where the copies fall between
    pixels their spreading adds up to 0.27 px**2 of variance across the streak (0.42 px**2 in all, a
    0.65 px std, where the line's own anti-aliasing has up to 0.25 px**2; nothing at 0 and 45
    degrees) and up to 0.54 px**2 along it (against the line's L**2 / 12): the extremes over lengths
    5-53.5 px (steps of 0.25) at every degree."""
    c, s = math.cos(angle), math.sin(angle)
    Lm, slope = (length * abs(c), s / c) if abs(c) >= abs(s) else (length * abs(s), c / s)

    def cost(major: float, taps: float) -> float:
        calls = _calls(major, slope)
        return _CALL_TAPS * calls + _ADD_TAPS * (calls - 1) + taps

    line = _line(length, angle)
    r_lo, r_hi, c_lo, c_hi = line[1]
    if (r_hi - r_lo + 1) * (c_hi - c_lo + 1) < _DFT_AREA:
        return [line]  # one call: nothing to gain
    best_n, best = 1, cost(Lm + 1, 2 * (Lm + 1))
    for n in range(2, _MAX_SEGMENTS + 1):
        # the short line's taps, then n points of (up to) four taps spanning (n - 1) / n of the line
        total = cost(Lm / n + 1, 2 * (Lm / n + 1)) + cost(Lm * (n - 1) / n + 1, 4 * n)
        if total < best:
            best_n, best = n, total
    if best_n == 1:
        return [line]
    return [_line(length / best_n, angle), _comb(length, angle, best_n)]


def _pieces(kernel: np.ndarray) -> list[tuple[int, int, np.ndarray]]:
    """Split a kernel into (row, col, sub-kernel) rectangles of area < :data:`_DFT_AREA` covering
    all its non-zero taps (greedy along whichever axis the taps spread over more: each piece takes
    the next line of taps while its bounding box stays below the area). The sub-kernels are
    C-contiguous copies (what ``filter2D`` takes without a copy of its own).

    The taps' extent per line is read from one ``np.nonzero`` in Python (a few dozen taps: a numpy
    reduction per statistic costs more)."""
    rows, cols = np.nonzero(kernel)
    rows_l, cols_l = rows.tolist(), cols.tolist()
    along_cols = bool(cols_l and max(cols_l) - min(cols_l) >= max(rows_l) - min(rows_l))
    majors, minors = (cols_l, rows_l) if along_cols else (rows_l, cols_l)
    first: dict[int, int] = {}  # major index -> first and last minor index of its taps
    last: dict[int, int] = {}
    for j, m in zip(majors, minors):
        if j not in first or m < first[j]:
            first[j] = m
        if j not in last or m > last[j]:
            last[j] = m
    pieces = []
    start, j_max = min(majors), max(majors)
    while start <= j_max:
        lo, hi = (first[start], last[start]) if start in first else (kernel.size, -1)
        end = start
        while end + 1 <= j_max:
            nlo, nhi = (min(lo, first[end + 1]), max(hi, last[end + 1])) if end + 1 in first else (lo, hi)
            if (end + 2 - start) * (nhi - nlo + 1) >= _DFT_AREA:
                break
            lo, hi, end = nlo, nhi, end + 1
        if lo <= hi:
            sub = kernel[lo : hi + 1, start : end + 1] if along_cols else kernel[start : end + 1, lo : hi + 1]
            pieces.append((lo, start, sub.copy()) if along_cols else (start, lo, sub.copy()))
        start = end + 1
    return pieces


def _crop(kernel: np.ndarray, box: tuple[int, int, int, int] | None = None) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The kernel cropped to its non-zero taps (a line's bounding box, not the square) and the
    margins (top, bottom, left, right) its taps reach beyond a pixel; ``box`` (r_lo, r_hi, c_lo,
    c_hi), where the caller knows it (:func:`_line`), saves the search for the taps."""
    if box is None:
        rows, cols = np.nonzero(kernel)
        box = (int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max()))
    r_lo, r_hi, c_lo, c_hi = box
    R = kernel.shape[0] // 2
    margins = (max(0, R - r_lo), max(0, r_hi - R), max(0, R - c_lo), max(0, c_hi - R))
    return np.ascontiguousarray(kernel[r_lo : r_hi + 1, c_lo : c_hi + 1]), margins


def _sum_pieces(padded: np.ndarray, crop: np.ndarray, shape: tuple[int, int, int], code16: np.ndarray | None = None, slot: str = "blur") -> np.ndarray:
    """Direct-tap convolution of a frame of ``shape`` from ``padded`` (the frame with the margins of
    :func:`_crop` around it) with ``crop``, cut into :func:`_pieces` below the DFT size.

    Each piece runs on the view of ``padded`` it reads (anchor (0, 0), so no border is ever
    extrapolated) and the first piece's output is the accumulator: one ``filter2D`` per piece and
    one add per piece after the first. Returns a float32 (H, W, 3) view into a scratch array; or,
    with ``code16`` (uint16 (H, 3 W)), the last add writes the sum as 16-bit linear codes there
    (scaled by :data:`LINEAR_LEVELS`, rounded and clipped in the same pass) and returns it (a
    single piece returns its float32 sum even then). ``slot`` names the scratch arrays."""
    H, W, _ = shape
    pieces = _pieces(crop)
    acc = None
    for i, (r0, c0, sub) in enumerate(pieces):
        sh, sw = sub.shape
        # tap (r0 + a, c0 + b) of the crop reads padded(p + (r0 + a, c0 + b)) for output pixel p
        src = padded[r0 : r0 + H + sh - 1, c0 : c0 + W + sw - 1]
        part = scratch(f"{slot}.acc" if i == 0 else f"{slot}.part", src.shape, np.float32)
        cv2.filter2D(src, -1, sub, dst=part, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        if acc is None:
            acc = part[:H, :W]
        elif code16 is not None and i == len(pieces) - 1:
            levels = float(LINEAR_LEVELS)
            # (H, W, 3) views of wider rows merge to (H, 3 W) without a copy: one channel, so the scalars scale every value
            cv2.addWeighted(acc.reshape(H, -1), levels, part[:H, :W].reshape(H, -1), levels, 0.0, dst=code16, dtype=cv2.CV_16U)
            return code16
        else:
            cv2.add(acc, part[:H, :W], dst=acc)
    assert acc is not None
    return acc


def directional_blur(linear: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Convolve a float32 (H, W, 3) frame with ``kernel`` (reflect-101 borders), as direct taps.

    The kernel is cropped to its non-zero taps first, so most kernels run as one ``cv2.filter2D``
    call; longer ones run piece by piece on the padded frame (:func:`_sum_pieces`). Returns a float32
    (H, W, 3) scratch array (or a view into one)."""
    crop, (top, bottom, left, right) = _crop(kernel)
    if crop.size < _DFT_AREA:
        out = scratch("blur.acc", linear.shape, np.float32)
        return cv2.filter2D(linear, -1, crop, dst=out, anchor=(left, top), borderType=cv2.BORDER_REFLECT_101)
    H, W, _ = linear.shape
    padded = cv2.copyMakeBorder(linear, top, bottom, left, right, cv2.BORDER_REFLECT_101,
                                dst=scratch("blur.pad", (H + top + bottom, W + left + right, 3), np.float32))
    return _sum_pieces(padded, crop, linear.shape)


def _padded_linear(image: np.ndarray, margins: tuple[int, int, int, int]) -> np.ndarray:
    """Linear light of a uint8 (H, W, 3) frame with reflect-101 ``margins`` (top, bottom, left,
    right) around it, float32: padded while still 8-bit (a quarter of the bytes), then decoded,
    since the decode commutes with the reflection. A scratch array."""
    top, bottom, left, right = margins
    H, W, _ = image.shape
    shape = (H + top + bottom, W + left + right, 3)
    padded8 = cv2.copyMakeBorder(image, top, bottom, left, right, cv2.BORDER_REFLECT_101, dst=scratch("blur.pad8", shape, np.uint8))
    return cv2.LUT(padded8, decode_lut(), dst=scratch("blur.pad", shape, np.float32))


def _blur_linear(image: np.ndarray, crop: np.ndarray, margins: tuple[int, int, int, int]) -> np.ndarray:
    """:func:`blur_srgb` on a kernel already cropped by :func:`_crop` (``crop`` and its ``margins``)."""
    if crop.size < _DFT_AREA:
        out = scratch("blur.acc", image.shape, np.float32)
        linear = decode_srgb(image, slot="blur.lin")
        return cv2.filter2D(linear, -1, crop, dst=out, anchor=(margins[2], margins[0]), borderType=cv2.BORDER_REFLECT_101)
    return _sum_pieces(_padded_linear(image, margins), crop, image.shape)


def blur_srgb(image: np.ndarray, kernel: np.ndarray, box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """:func:`directional_blur` of a uint8 sRGB (H, W, 3) frame's linear light, float32 (H, W, 3).

    The same values as ``directional_blur(decode_srgb(image), kernel)``, the padding of long kernels
    done on the 8-bit frame (:func:`_padded_linear`). ``box`` as for :func:`_crop`. Returns a
    scratch array (or a view into one)."""
    return _blur_linear(image, *_crop(kernel, box))


def blur_encode(image: np.ndarray, kernel: np.ndarray, box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """``encode_srgb(blur_srgb(image, kernel, box))``, uint8 (H, W, 3), a new array.

    Where the kernel runs in pieces, the last sum is scaled to the 16-bit linear code in the same
    pass (:func:`_sum_pieces`), one pass less; its float rounding differs from summing first and
    scaling after, which moves about one 16-bit code in 10**4 by one (1.5e-5 in linear light)."""
    crop, margins = _crop(kernel, box)
    if crop.size < _DFT_AREA:
        return encode_srgb(_blur_linear(image, crop, margins))
    H, W, _ = image.shape
    code = _sum_pieces(_padded_linear(image, margins), crop, image.shape, code16=scratch("blur.code16", (H, 3 * W), np.uint16))
    return encode_code16_into(code, np.empty(image.shape, np.uint8).reshape(H, -1)).reshape(image.shape)


def _run_stages(region: np.ndarray, stages: list[tuple[np.ndarray, tuple[int, int, int, int]]], margins: list[tuple[int, int, int, int]],
                rows: int, W: int, code16: np.ndarray | None) -> np.ndarray:
    """The cropped ``stages`` run in turn on ``region`` (the float32 linear light of ``rows`` output
    rows padded by ``margins[0]``), each on the region the next one reads (``margins[j]``: what
    stages j onward reach). Returns the float32 (rows, W, 3) result, or with ``code16`` (uint16
    (rows, 3 W)) the 16-bit linear codes where the last stage runs in pieces (:func:`_sum_pieces`)."""
    for j, (crop, _) in enumerate(stages):
        last = j == len(stages) - 1
        rest = (0, 0, 0, 0) if last else margins[j + 1]
        shape = (rows + rest[0] + rest[1], W + rest[2] + rest[3], 3)
        region = _sum_pieces(region, crop, shape, code16=code16 if last else None, slot=f"blur.stage{j % 2}")
    return region


def streak(image: np.ndarray, length: float, angle: float, encode: bool = True) -> np.ndarray:
    """Blur a uint8 sRGB (H, W, 3) frame along a line of ``length`` px at ``angle``, in linear light.

    Runs the stages of :func:`_plan` as direct taps on one frame padded (as 8-bit) by all their
    margins, each stage on the region the next one reads; on frames of :data:`_BAND_MIN_PIXELS` or
    more, a plan of more than one ``filter2D`` call runs band by band (:data:`_BAND_ROWS` output rows,
    each band decoded, blurred and encoded from the rows of the padded frame it reads: the same sums,
    so the same bytes). Returns uint8 (H, W, 3) (a new array), or with ``encode=False`` the float32
    linear light (a scratch array or a view into one)."""
    H, W, _ = image.shape
    stages = [_crop(*stage) for stage in _plan(length, angle)]
    if len(stages) == 1 and stages[0][0].size < _DFT_AREA:  # one filter2D call on the unpadded frame
        linear = _blur_linear(image, *stages[0])
        return encode_srgb(linear) if encode else linear
    margins: list[tuple[int, int, int, int]] = [
        (sum(m[0] for _, m in stages[j:]), sum(m[1] for _, m in stages[j:]), sum(m[2] for _, m in stages[j:]), sum(m[3] for _, m in stages[j:]))
        for j in range(len(stages))
    ]
    if not encode:
        return _run_stages(_padded_linear(image, margins[0]), stages, margins, H, W, None)
    out = np.empty(image.shape, np.uint8)
    rows = _BAND_ROWS if H * W >= _BAND_MIN_PIXELS else H
    bands: Iterable[tuple[int, int, np.ndarray]]  # (first output row, rows, the decoded padded rows they read)
    if rows >= H:
        bands = [(0, H, _padded_linear(image, margins[0]))]
    else:
        top, bottom, left, right = margins[0]
        padded8 = cv2.copyMakeBorder(image, top, bottom, left, right, cv2.BORDER_REFLECT_101,
                                     dst=scratch("blur.pad8", (H + top + bottom, W + left + right, 3), np.uint8))

        def band(y0: int) -> tuple[int, int, np.ndarray]:
            n = min(rows, H - y0)
            src = padded8[y0 : y0 + n + top + bottom]  # the padded rows this band's outputs read
            return y0, n, cv2.LUT(src, decode_lut(), dst=scratch("blur.pad", src.shape, np.float32))

        bands = (band(y0) for y0 in range(0, H, rows))
    for y0, n, region in bands:
        result = _run_stages(region, stages, margins, n, W, scratch("blur.code16", (n, 3 * W), np.uint16))
        if result.dtype == np.uint16:
            encode_code16_into(result, out[y0 : y0 + n].reshape(n, -1))
        else:
            encode_srgb_into(result, out[y0 : y0 + n])
    return out


def radial_blur(linear: np.ndarray, zoom: float, vp: tuple[float, float]) -> np.ndarray:
    """Average of magnified copies of a float32 (H, W, 3) frame about ``vp`` (pixels); a scratch array.

    The copies' scales form a geometric series from ``(1 + zoom) ** -0.5`` to ``(1 + zoom) ** 0.5``;
    2 ** n of them (n <= 4, about one per pixel of streak at the frame's edge), built by doubling:
    each step averages the frame so far with itself magnified by the series' current span."""
    H, W, _ = linear.shape
    r_max = max(math.hypot(x - vp[0], y - vp[1]) for x in (0, W) for y in (0, H))
    n = min(_RADIAL_STEPS, max(1, math.ceil(math.log2(max(zoom * r_max, 2.0)))))
    step = (1.0 + zoom) ** (1.0 / (2**n - 1)) if zoom > 0 else 1.0

    acc = scratch("blur.radial.acc", linear.shape, np.float32)
    tmp = scratch("blur.radial.tmp", linear.shape, np.float32)

    def warp(img: np.ndarray, scale: float, dst: np.ndarray) -> np.ndarray:
        A = np.array([[scale, 0.0, (1.0 - scale) * vp[0]], [0.0, scale, (1.0 - scale) * vp[1]]])
        # inverse map: dst(p) = img(vp + (p - vp) * scale), i.e. img magnified by 1 / scale
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        return cv2.warpAffine(img, A, (W, H), dst=dst, flags=flags, borderMode=cv2.BORDER_REPLICATE)

    # first step: the two ends of the centred span, so the series stays centred on scale 1
    first = (1.0 + zoom) ** -0.5
    warp(linear, 1.0 / first, acc)
    cv2.addWeighted(acc, 0.5, warp(linear, 1.0 / (first * step), tmp), 0.5, 0.0, dst=acc)
    for j in range(1, n):
        span = step ** (2**j)
        cv2.addWeighted(acc, 0.5, warp(acc, 1.0 / span, tmp), 0.5, 0.0, dst=acc)
    return acc


@register_mode("camera/motion_blur")
class MotionBlur(Mode):
    params_schema = {
        "angle": Num(-10.0, 10.0),
        "radial": Num(0.0, 2.0),
        "vp_x": Num(0.0, 1.0),
        "vp_y": Num(0.0, 1.0),
        "strength": Num(0.0, 1.0),
    }

    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        angle = float(rng.uniform(0.0, math.pi))
        forward, radial, vx, vy = rng.uniform(size=4)
        K = draw_target(MotionBlur.spec.train_K, rng, K_target)
        return {
            "angle": angle,
            "radial": float(RADIAL[0] + radial * (RADIAL[1] - RADIAL[0])) if forward < RADIAL_SHARE else 0.0,
            "vp_x": float(VP_X[0] + vx * (VP_X[1] - VP_X[0])),
            "vp_y": float(VP_Y[0] + vy * (VP_Y[1] - VP_Y[0])),
            "strength": K / 100.0,
        }

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """Blur a uint8 (H, W, 3) frame along the camera's motion, in linear light.

        Returns:
            (H, W, 3) uint8 output and the (H, W) float32 mask: strength everywhere, as a read-only zero-stride view (``severity.uniform_mask``).
        """
        H, W, _ = image.shape
        s, angle = unit_strength(params), float(params["angle"])
        if not math.isfinite(angle):
            raise ValueError(f"params['angle'] must be a finite angle in radians; got {angle}")
        mask = uniform_mask((H, W), s)
        if s == 0.0:
            return image.copy(), mask
        L = s * max_length(W)
        radial = float(params["radial"])
        if radial == 0.0:
            return streak(image, L, angle), mask
        vp = (float(params["vp_x"]) * W, float(params["vp_y"]) * H)
        r_max = max(math.hypot(x - vp[0], y - vp[1]) for x in (0, W) for y in (0, H))
        return encode_srgb(radial_blur(streak(image, L, angle, encode=False), radial * L / r_max, vp)), mask
