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
vary continuously with L and theta and tend to the identity as L -> 0. It is run as direct taps:
``cv2.filter2D`` switches to a DFT for kernels of 130 taps or more, which costs more than the direct
sum at every length this cap allows (3.5 ms at 160 x 704 against 0.3 ms for 20 taps), so the kernel
is cut into pieces under that size, each run directly (its cost grows with the non-zero taps only,
about two per pixel of length) and summed in float32.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import scratch
from corruptkit.camera._ops import decode_srgb, encode_srgb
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


def max_length(width: int) -> float:
    """L_max in pixels for a frame ``width`` pixels wide: OMEGA_MAX * T_EXPOSURE * f_px."""
    f_px = width / (2.0 * math.tan(math.radians(HFOV_DEG) / 2.0))
    return OMEGA_MAX * T_EXPOSURE * f_px


def _tent_cdf(x: float) -> float:
    """Integral of the unit tent max(0, 1 - |t|) from -inf to x."""
    if x <= -1.0:
        return 0.0
    if x <= 0.0:
        return 0.5 * (x + 1.0) ** 2
    if x <= 1.0:
        return 1.0 - 0.5 * (1.0 - x) ** 2
    return 1.0


def line_kernel(length: float, angle: float) -> np.ndarray:
    """Anti-aliased normalised line kernel, float32 (2R+1, 2R+1), centred, sum 1.

    The segment of ``length`` pixels through the centre is integrated against linear (tent)
    interpolation: along its major axis exactly, across it by splitting each column's weight between
    the two nearest rows. The kernel is continuous in length and angle and is the identity at length 0.

    Args:
        length: segment length in pixels (>= 0).
        angle: direction in radians (0 = horizontal, pi/2 = vertical).
    """
    c, s = math.cos(angle), math.sin(angle)
    major_is_x = abs(c) >= abs(s)
    # project onto the major axis: extent Lm along it, offset `slope` across it per step (|slope| <= 1)
    Lm = length * (abs(c) if major_is_x else abs(s))
    slope = (s / c) if major_is_x else (c / s)
    half = 0.5 * Lm
    R = int(math.ceil(half)) + 1
    k = np.zeros((2 * R + 1, 2 * R + 1), np.float64)
    for u in range(-R, R + 1):
        # mean of the tent centred on tap u over the segment [-half, half] (the tent itself at Lm = 0)
        if Lm < 1e-6:
            w = max(0.0, 1.0 - abs(u))
        else:
            w = (_tent_cdf(half - u) - _tent_cdf(-half - u)) / Lm
        if w <= 1e-7:
            continue
        v = u * slope
        v0 = math.floor(v)
        f = v - v0
        for dv, wv in ((v0, 1.0 - f), (v0 + 1, f)):
            if wv > 1e-7:
                if major_is_x:
                    k[R + dv, R + u] += w * wv
                else:
                    k[R + u, R + dv] += w * wv
    k /= k.sum()
    return k.astype(np.float32)


def _pieces(kernel: np.ndarray) -> list[tuple[int, int, np.ndarray]]:
    """Split a kernel into (row, col, sub-kernel) rectangles of area < :data:`_DFT_AREA` covering
    all its non-zero taps (greedy along whichever axis the taps spread over more)."""
    rows, cols = np.nonzero(kernel)
    along_cols = (cols.max() - cols.min()) >= (rows.max() - rows.min())
    major, minor = (cols, rows) if along_cols else (rows, cols)
    pieces = []
    start = major.min()
    while start <= major.max():
        end = start
        while end + 1 <= major.max():
            sel = (major >= start) & (major <= end + 1)
            if (end + 2 - start) * (minor[sel].max() - minor[sel].min() + 1) >= _DFT_AREA:
                break
            end += 1
        sel = (major >= start) & (major <= end)
        if sel.any():
            lo, hi = minor[sel].min(), minor[sel].max()
            if along_cols:
                pieces.append((int(lo), int(start), kernel[lo : hi + 1, start : end + 1]))
            else:
                pieces.append((int(start), int(lo), kernel[start : end + 1, lo : hi + 1]))
        start = end + 1
    return pieces


def directional_blur(linear: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Convolve a float32 (H, W, 3) frame with ``kernel`` (reflect-101 borders), as direct taps.

    The kernel is cropped to its non-zero taps first (a line's bounding box, not the square), so most
    kernels run as one ``cv2.filter2D`` call. Returns a float32 (H, W, 3) scratch array."""
    rows, cols = np.nonzero(kernel)
    r_lo, r_hi, c_lo, c_hi = rows.min(), rows.max(), cols.min(), cols.max()
    R = kernel.shape[0] // 2
    if (r_hi - r_lo + 1) * (c_hi - c_lo + 1) < _DFT_AREA:
        crop = np.ascontiguousarray(kernel[r_lo : r_hi + 1, c_lo : c_hi + 1])
        out = scratch("blur.acc", linear.shape, np.float32)
        return cv2.filter2D(linear, -1, crop, dst=out, anchor=(int(R - c_lo), int(R - r_lo)), borderType=cv2.BORDER_REFLECT_101)
    H, W, _ = linear.shape
    padded = cv2.copyMakeBorder(linear, R, R, R, R, cv2.BORDER_REFLECT_101, dst=scratch("blur.pad", (H + 2 * R, W + 2 * R, 3), np.float32))
    part = scratch("blur.part", padded.shape, np.float32)
    acc = scratch("blur.acc", linear.shape, np.float32)
    for i, (r0, c0, sub) in enumerate(_pieces(kernel)):
        # anchor (0, 0): dst(p) = sum sub(i, j) * padded(p + (i, j)); kernel tap (r0 + i, c0 + j)
        # reads image(p + (r0 + i - R, c0 + j - R)) = padded(p + (r0 + i, c0 + j))
        cv2.filter2D(padded, -1, np.ascontiguousarray(sub), dst=part, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        view = part[r0 : r0 + H, c0 : c0 + W]
        if i == 0:
            np.copyto(acc, view)
        else:
            cv2.add(acc, view, dst=acc)
    return acc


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
        linear = directional_blur(decode_srgb(image, slot="blur.lin"), line_kernel(L, angle))
        radial = float(params["radial"])
        if radial > 0.0:
            vp = (float(params["vp_x"]) * W, float(params["vp_y"]) * H)
            r_max = max(math.hypot(x - vp[0], y - vp[1]) for x in (0, W) for y in (0, H))
            linear = radial_blur(linear, radial * L / r_max, vp)
        return encode_srgb(linear), mask
