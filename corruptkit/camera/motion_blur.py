"""Camera ``motion_blur``: directional convolution with a randomly oriented line kernel.

Physical fault: the camera moves (ego-motion, vibration of a loose mount) during the exposure, so
each pixel integrates the scene along a short straight path; the image is the clean frame convolved
with a normalised line segment of length L at angle theta. L = s * L_max with
``L_max = LMAX_FRACTION * min(H, W)``.

Mask: uniform blur extent s = L / L_max over the frame (every pixel's reading is smeared, whether or
not the local texture shows it), so K = 100 * s exactly.

The kernel is anti-aliased: the segment is integrated against linear interpolation (exactly along its
major axis, by splitting between the two nearest rows across it), so the kernel, and the output,
vary continuously with L and theta and tend to the identity as L -> 0.
``cv2.filter2D`` switches to a DFT for kernels of 130 taps or more (3-4 ms at 160 x 704); the
kernel is therefore cut into pieces under that size, each run directly (its cost grows with the
non-zero taps only, about two per pixel of length) and summed exactly in int16.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import scratch
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, unit_strength

#: Longest blur at full severity, as a fraction of the frame's shorter side.
LMAX_FRACTION = 0.15
#: Fixed-point scale of the int16 partial sums (255 * 128 < 32767).
_FIX = 128.0
#: OpenCV runs filter2D as a DFT from this kernel area on; pieces stay below it.
_DFT_AREA = 130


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


def directional_blur(image: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """Convolve a uint8 (H, W, 3) frame with ``kernel`` (reflect-101 borders), returning uint8."""
    if kernel.shape[0] * kernel.shape[1] < _DFT_AREA:
        return cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT_101)
    H, W, _ = image.shape
    R = kernel.shape[0] // 2
    padded = cv2.copyMakeBorder(image, R, R, R, R, cv2.BORDER_REFLECT_101, dst=scratch("blur.pad", (H + 2 * R, W + 2 * R, 3), np.uint8))
    part = scratch("blur.part", padded.shape, np.int16)
    acc = scratch("blur.acc", image.shape, np.int16)
    for i, (r0, c0, sub) in enumerate(_pieces(kernel)):
        # anchor (0, 0): dst(p) = sum sub(i, j) * padded(p + (i, j)); kernel tap (r0 + i, c0 + j)
        # reads image(p + (r0 + i - R, c0 + j - R)) = padded(p + (r0 + i, c0 + j))
        cv2.filter2D(padded, cv2.CV_16S, sub * np.float32(_FIX), dst=part, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        view = part[r0 : r0 + H, c0 : c0 + W]
        if i == 0:
            np.copyto(acc, view)
        else:
            cv2.add(acc, view, dst=acc)
    return cv2.convertScaleAbs(acc, alpha=1.0 / _FIX)


@register_mode("camera/motion_blur")
class MotionBlur:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        angle = float(rng.uniform(0.0, math.pi))
        K = draw_target(MotionBlur.spec.train_K, rng, K_target)
        return {"angle": angle, "strength": K / 100.0}

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        s, angle = unit_strength(params), float(params["angle"])
        if not math.isfinite(angle):
            raise ValueError(f"params['angle'] must be a finite angle in radians; got {angle}")
        mask = np.full((H, W), s, np.float32)
        if s == 0.0:
            return image.copy(), mask
        kernel = line_kernel(s * LMAX_FRACTION * min(H, W), angle)
        return directional_blur(image, kernel), mask
