"""A small line-plot helper drawn with OpenCV (matplotlib is not a dependency).

:func:`line_plot` returns one panel (axes, "nice" ticks, grid, axis labels, title, a legend) as a
uint8 RGB array; :func:`side_by_side` joins panels. No file I/O here: callers encode and write.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Series", "line_plot", "bar_plot", "side_by_side", "nice_ticks", "PALETTE"]

#: Line colours (RGB), colour-blind-safe (Okabe-Ito).
PALETTE = [(0, 114, 178), (213, 94, 0), (0, 158, 115), (204, 121, 167), (230, 159, 0), (86, 180, 233), (0, 0, 0)]
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class Series:
    """One line: its legend label, x and y values (NaN y values leave a gap), and style."""

    label: str
    x: Sequence[float]
    y: Sequence[float]
    color: tuple[int, int, int] | None = None
    dashed: bool = False


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    """About ``n`` round tick values (steps of 1, 2 or 5 times a power of ten) covering [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"tick range must be finite; got [{lo}, {hi}]")
    if hi <= lo:
        hi = lo + (abs(lo) if lo else 1.0)
    raw = (hi - lo) / max(n - 1, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(s * mag for s in (1, 2, 2.5, 5, 10) if s * mag >= raw)
    start = math.floor(lo / step + 1e-9) * step
    ticks = []
    t = start
    while t <= hi + 1e-9 * step:
        ticks.append(round(t, 10))
        t += step
    if ticks[-1] < hi - 1e-9 * step:
        ticks.append(round(t, 10))
    return ticks


def _fmt(v: float) -> str:
    if v == 0:
        return "0"
    if abs(v) >= 1000 or abs(v) < 0.01:
        return f"{v:.1e}"
    return f"{v:.3g}"


def _text(img: np.ndarray, s: str, org: tuple[int, int], scale: float = 0.4, color: tuple[int, int, int] = (30, 30, 30), anchor: str = "left") -> None:
    (w, h), _ = cv2.getTextSize(s, _FONT, scale, 1)
    x, y = org
    if anchor == "center":
        x -= w // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, s, (int(x), int(y + h // 2)), _FONT, scale, color, 1, cv2.LINE_AA)


def _dashed(img: np.ndarray, p0: tuple[int, int], p1: tuple[int, int], color: tuple[int, int, int], thickness: int) -> None:
    length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
    n = max(int(length // 8), 1)
    for i in range(0, n, 2):
        a = (int(p0[0] + (p1[0] - p0[0]) * i / n), int(p0[1] + (p1[1] - p0[1]) * i / n))
        b = (int(p0[0] + (p1[0] - p0[0]) * (i + 1) / n), int(p0[1] + (p1[1] - p0[1]) * (i + 1) / n))
        cv2.line(img, a, b, color, thickness, cv2.LINE_AA)


def line_plot(
    series: Sequence[Series],
    *,
    title: str = "",
    xlabel: str = "",
    ylabel: str = "",
    size: tuple[int, int] = (560, 400),
    xlim: tuple[float, float] | None = None,
    ylim: tuple[float, float] | None = None,
    log_y: bool = False,
) -> np.ndarray:
    """Draw one line-plot panel.

    Args:
        series: the lines; each gets a marker at every finite point and a legend entry.
        title, xlabel, ylabel: panel texts.
        size: (width, height) in pixels.
        xlim, ylim: axis ranges; by default the data range (y padded by 5 %).
        log_y: plot log10(y) (positive values only), with ticks labelled in y.

    Returns:
        (height, width, 3) uint8 RGB image.

    Raises:
        ValueError: no series, or a series whose x and y lengths differ.
    """
    if not series:
        raise ValueError("series must hold at least one Series; got none")
    for s in series:
        if len(s.x) != len(s.y):
            raise ValueError(f"series {s.label!r}: x has {len(s.x)} values but y has {len(s.y)}")
    width, height = size
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 64, 16, 30, 46

    def tr(v: float) -> float:
        return math.log10(v) if log_y else v

    xs = [float(v) for s in series for v in s.x]
    ys = [tr(float(v)) for s in series for v in s.y if math.isfinite(float(v)) and (not log_y or float(v) > 0)]
    x0, x1 = xlim if xlim else (min(xs), max(xs))
    if ylim:
        y0, y1 = tr(ylim[0]), tr(ylim[1])
    elif ys:
        y0, y1 = min(ys), max(ys)
        pad = 0.05 * (y1 - y0 or abs(y1) or 1.0)
        # non-negative data keep a zero floor (no ticks below 0 for an attention or an error)
        y0, y1 = (y0 - pad if log_y or y0 - pad >= 0 or y0 < 0 else 0.0), y1 + pad
    else:
        y0, y1 = 0.0, 1.0
    xt = nice_ticks(x0, x1, 6)
    yt = [t for t in nice_ticks(y0, y1, 5) if log_y or not (t < 0 <= y0)]
    x0, x1 = min(x0, xt[0]), max(x1, xt[-1])
    y0, y1 = min(y0, yt[0]), max(y1, yt[-1])
    pw, ph = width - left - right, height - top - bottom

    def px(x: float, y: float) -> tuple[int, int]:
        u = left + (x - x0) / ((x1 - x0) or 1.0) * pw
        v = top + ph - (y - y0) / ((y1 - y0) or 1.0) * ph
        return int(round(u)), int(round(v))

    for t in xt:
        u, _ = px(t, y0)
        cv2.line(img, (u, top), (u, top + ph), (232, 232, 232), 1)
        cv2.line(img, (u, top + ph), (u, top + ph + 4), (60, 60, 60), 1)
        _text(img, _fmt(t), (u, top + ph + 12), anchor="center")
    for t in yt:
        _, v = px(x0, t)
        cv2.line(img, (left, v), (left + pw, v), (232, 232, 232), 1)
        cv2.line(img, (left - 4, v), (left, v), (60, 60, 60), 1)
        _text(img, _fmt(10**t if log_y else t), (left - 6, v), anchor="right")
    cv2.rectangle(img, (left, top), (left + pw, top + ph), (60, 60, 60), 1)
    _text(img, title, (width // 2, 12), scale=0.5, anchor="center")
    _text(img, xlabel, (left + pw // 2, height - 12), anchor="center")
    if ylabel:  # rotated: draw horizontally on a strip, then turn it
        (tw, th), _ = cv2.getTextSize(ylabel, _FONT, 0.4, 1)
        strip = np.full((th + 8, tw + 8, 3), 255, np.uint8)
        cv2.putText(strip, ylabel, (4, th + 3), _FONT, 0.4, (30, 30, 30), 1, cv2.LINE_AA)
        strip = np.ascontiguousarray(np.rot90(strip))
        y_top = max(top + ph // 2 - strip.shape[0] // 2, 0)
        h_fit = min(strip.shape[0], height - y_top)
        img[y_top : y_top + h_fit, 2 : 2 + strip.shape[1]] = strip[:h_fit]

    all_pts = []
    for i, s in enumerate(series):
        color = s.color or PALETTE[i % len(PALETTE)]
        pts = []
        all_pts.append(pts)
        for x, y in zip(s.x, s.y):
            y = float(y)
            ok = math.isfinite(y) and (not log_y or y > 0)
            pts.append(px(float(x), tr(y)) if ok else None)
        for a, b in zip(pts, pts[1:]):
            if a is not None and b is not None:
                (_dashed if s.dashed else lambda im, p, q, c, t: cv2.line(im, p, q, c, t, cv2.LINE_AA))(img, a, b, color, 2)
        for p in pts:
            if p is not None:
                cv2.circle(img, p, 3, color, -1, cv2.LINE_AA)
    # legend inside the axes, in the corner that covers the fewest data points
    labels = [s.label for s in series]
    lw = max(cv2.getTextSize(lab, _FONT, 0.38, 1)[0][0] for lab in labels) + 34
    lh = 16 * len(labels) + 4
    drawn = [p for pts_ in all_pts for p in pts_ if p is not None]
    corners = [(left + pw - lw - 6, top + 6), (left + 6, top + 6), (left + pw - lw - 6, top + ph - lh - 6), (left + 6, top + ph - lh - 6)]
    lx, ly = min(corners, key=lambda c: sum(c[0] - 4 <= u <= c[0] + lw + 4 and c[1] - 4 <= v <= c[1] + lh + 4 for u, v in drawn))
    cv2.rectangle(img, (lx, ly), (lx + lw, ly + lh), (255, 255, 255), -1)
    cv2.rectangle(img, (lx, ly), (lx + lw, ly + lh), (150, 150, 150), 1)
    for i, s in enumerate(series):
        color = s.color or PALETTE[i % len(PALETTE)]
        yy = ly + 11 + 16 * i
        if s.dashed:
            _dashed(img, (lx + 5, yy), (lx + 25, yy), color, 2)
        else:
            cv2.line(img, (lx + 5, yy), (lx + 25, yy), color, 2, cv2.LINE_AA)
        _text(img, s.label, (lx + 30, yy), scale=0.38)
    return img


def bar_plot(
    labels: Sequence[str],
    values: Sequence[float],
    *,
    title: str = "",
    xlabel: str = "",
    colors: Sequence[tuple[int, int, int]] | None = None,
    reference: float | None = None,
    reference_label: str = "",
    log_x: bool = False,
    size: tuple[int, int] = (560, 420),
) -> np.ndarray:
    """Horizontal bars, one per label, with the value printed at each bar's end.

    Args:
        labels, values: one bar each (non-finite values draw no bar and print "n/a").
        colors: one colour per bar (default the first palette colour).
        reference: draw a dashed vertical line at this value (e.g. the 3x threshold).
        log_x: logarithmic value axis (positive values only).

    Returns:
        (height, width, 3) uint8 RGB image.
    """
    if len(labels) != len(values) or not labels:
        raise ValueError(f"labels and values must be non-empty and of one length; got {len(labels)} and {len(values)}")
    width, height = size
    img = np.full((height, width, 3), 255, np.uint8)
    left = 12 + max(cv2.getTextSize(lab, _FONT, 0.38, 1)[0][0] for lab in labels)
    right, top, bottom = 56, 30, 42
    finite = [float(v) for v in values if math.isfinite(float(v)) and (not log_x or float(v) > 0)]
    tr = (lambda v: math.log10(v)) if log_x else (lambda v: v)
    hi = max([tr(v) for v in finite] + ([tr(reference)] if reference else []) + [tr(1.0) if log_x else 0.0])
    lo = min([0.0] if not log_x else [min(tr(v) for v in finite) if finite else 0.0, 0.0])
    if log_x and reference is not None and reference > 0:
        lo = min(lo, tr(reference))
    if log_x:  # 1-2-5 ticks, which read better than powers of 10**0.2
        ticks = [math.log10(m * 10.0**e) for e in range(math.floor(lo) - 1, math.ceil(hi) + 1) for m in (1, 2, 5)]
        ticks = [t for t in ticks if lo - 0.31 <= t <= hi + 0.31]
    else:
        ticks = nice_ticks(lo, hi, 5)
    lo, hi = ticks[0], ticks[-1]
    pw, ph = width - left - right, height - top - bottom

    def ux(v: float) -> int:
        return int(round(left + (tr(v) - lo) / ((hi - lo) or 1.0) * pw))

    for t in ticks:
        u = int(round(left + (t - lo) / ((hi - lo) or 1.0) * pw))
        cv2.line(img, (u, top), (u, top + ph), (232, 232, 232), 1)
        _text(img, _fmt(10**t if log_x else t), (u, top + ph + 12), anchor="center")
    row = ph / len(labels)
    for i, (lab, v) in enumerate(zip(labels, values)):
        yc = int(top + (i + 0.5) * row)
        _text(img, lab, (left - 6, yc), scale=0.38, anchor="right")
        v = float(v)
        if math.isfinite(v) and (not log_x or v > 0):
            color = colors[i] if colors else PALETTE[0]
            x0 = ux(1.0) if log_x else ux(0.0)  # a log-axis bar grows from 1 (a ratio below 1 points left)
            cv2.rectangle(img, (min(x0, ux(v)), int(yc - 0.35 * row)), (max(x0, ux(v)), int(yc + 0.35 * row)), color, -1)
            if ux(v) < x0:  # a bar pointing left carries its value on its left
                _text(img, _fmt(v), (ux(v) - 4, yc), scale=0.36, anchor="right")
            else:
                _text(img, _fmt(v), (ux(v) + 4, yc), scale=0.36)
        else:
            _text(img, "n/a", (left + 4, yc), scale=0.36)
    if reference is not None:
        u = ux(reference)
        _dashed(img, (u, top), (u, top + ph), (200, 0, 0), 1)
        _text(img, reference_label, (u + 4, top + 8), scale=0.36, color=(200, 0, 0))
    cv2.rectangle(img, (left, top), (left + pw, top + ph), (60, 60, 60), 1)
    _text(img, title, (width // 2, 12), scale=0.5, anchor="center")
    _text(img, xlabel, (left + pw // 2, height - 12), anchor="center")
    return img


def side_by_side(panels: Sequence[np.ndarray], gap: int = 6) -> np.ndarray:
    """Join panels of equal height left to right on a white background."""
    if not panels:
        raise ValueError("panels must hold at least one image; got none")
    h = max(p.shape[0] for p in panels)
    parts = []
    for i, p in enumerate(panels):
        if p.shape[0] < h:
            p = np.vstack([p, np.full((h - p.shape[0], p.shape[1], 3), 255, np.uint8)])
        parts.append(p)
        if i < len(panels) - 1:
            parts.append(np.full((h, gap, 3), 255, np.uint8))
    return np.hstack(parts)
