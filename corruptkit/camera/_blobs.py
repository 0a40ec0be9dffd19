"""Soft elliptical blobs on a coarse lattice: the shared geometry of the local camera modes.

A local mode (noise patches, flare spots, lens debris) places n soft ellipses on the frame. Their
centres, relative sizes, aspect ratios, orientations and peaks are drawn first; one scalar *scale*
then multiplies every semi-axis, and that scale is the strength the severity solver varies, so the
mask grows monotonically and continuously with it.

The blob field is evaluated on a coarse lattice of about :data:`LATTICE_POINTS` points (one per
block of a few pixels) and upsampled bilinearly with ``cv2.resize``; that upsampled field *is* the
mask. The blobs are tens of pixels wide at any severity the catalog uses, so nothing is lost at that
stride, and because bilinear upsampling is linear, ``mean(mask) = w^T C v / (H W)`` for two fixed
weight vectors: K of a candidate scale costs one coarse evaluation, exactly (to float32 rounding).
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import scratch as _scratch
from corruptkit.errors import SeverityError
from corruptkit.mode import Mode
from corruptkit.params import Field, Num
from corruptkit.rng import make_rng
from corruptkit.severity import draw_target, solve_strength

__all__ = [
    "LATTICE_POINTS", "Lattice", "BLOB_FIELDS", "blob_fields", "draw_blobs", "unit_rho2", "blob_geometry", "plateau", "bump",
    "solve_scale", "solve_lattice", "area_guess", "check_blobs", "value_noise", "LUMA", "linear_luminance", "cell_mean", "frame_memo", "scene_luminance", "light_code", "upsample_code", "light_table", "add_light",
]

#: About how many lattice points the coarse field has (fewer on frames with fewer pixels).
LATTICE_POINTS = 2000
#: Solver tolerance on the lattice K, percentage points (the contract allows 0.25, we aim for 0.05).
LATTICE_TOL = 0.02
#: Lattice values below this are set to 0 before upsampling (see :meth:`Lattice.upsample`).
_TINY = np.float32(1e-6)


@dataclass(frozen=True)
class Lattice:
    """Coarse sample points of an (H, W) frame and the weights that give the mean of the upsampled field.

    Attributes:
        H, W: the frame size in pixels.
        ys, xs: float32 (gh,), (gw,) lattice coordinates in pixels (pixel y spans [y, y + 1)).
        wy, wx: float64 (gh,), (gw,) weights: mean(upsample(C)) = wy @ C @ wx / (H * W).
    """

    H: int
    W: int
    ys: np.ndarray
    xs: np.ndarray
    wy: np.ndarray
    wx: np.ndarray

    @classmethod
    def for_frame(cls, H: int, W: int, points: int = LATTICE_POINTS) -> Lattice:
        """The lattice of an (H, W) frame (cached: arrays are shared, never modify them)."""
        return _lattice(int(H), int(W), int(points))

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.ys), len(self.xs))

    def K(self, field: np.ndarray) -> float:
        """K (percent) of the mask that :meth:`upsample` would make from a lattice field (gh, gw)."""
        return float(100.0 * (self.wy @ field.astype(np.float64) @ self.wx) / (self.H * self.W))

    def support(self, field: np.ndarray) -> tuple[int, int, int, int] | None:
        """A (r0, r1, c0, c1) pixel box holding every non-zero of ``upsample(field)``, or None.

        Found on the lattice (cheap): pixel y interpolates lattice rows floor(u), floor(u) + 1 with
        u = (y + 0.5) gh / H - 0.5, so rows outside the box read only zero lattice values. The box
        may be slightly larger than the support; pixels with M == 0 in it stay untouched anyway.
        """
        c, r, w, h = cv2.boundingRect((field >= _TINY).view(np.uint8))  # (the live rows and columns' span in one call)
        if w == 0:
            return None
        return (*self._span(r, r + h - 1, self.H, field.shape[0]), *self._span(c, c + w - 1, self.W, field.shape[1]))

    def above(self, field: np.ndarray, threshold: float, margin: int = 0) -> tuple[int, int, int, int] | None:
        """A (r0, r1, c0, c1) pixel box holding every pixel where ``upsample(field) >= threshold``
        and ``margin`` px around each (clipped to the frame), or None where there is none.

        A bilinear value reaches the threshold only where one of its lattice neighbours does (a
        1e-5 allowance covers the float32 weights), so the box is found on the lattice, like
        :meth:`support`: kernels that treat the pixels near saturation specially (dilations)
        need look only there."""
        c, r, w, h = cv2.boundingRect((field >= np.float32(threshold - 1e-5)).view(np.uint8))
        if w == 0:
            return None
        r0, r1 = self._span(r, r + h - 1, self.H, field.shape[0])
        c0, c1 = self._span(c, c + w - 1, self.W, field.shape[1])
        return max(0, r0 - margin), min(self.H, r1 + margin), max(0, c0 - margin), min(self.W, c1 + margin)

    def supports(self, field: np.ndarray) -> list[tuple[int, int, int, int]]:
        """Disjoint (r0, r1, c0, c1) pixel boxes that hold every non-zero of ``upsample(field)``.

        One box per 8-connected group of live lattice points (:meth:`support` of each group),
        boxes that overlap merged into their bounding box until none do: where the blobs lie
        apart, far fewer pixels than the one box of :meth:`support` (at 160 x 704 and the
        training K of local_occlusion, 0.12-0.5 of the frame instead of 0.57-0.78). Every box
        edge is at least a lattice cell away from the live points of any other group."""
        live = (field >= _TINY).view(np.uint8)
        n, _, stats, _ = cv2.connectedComponentsWithStats(live, connectivity=8)
        boxes = [
            (*self._span(r, r + h - 1, self.H, field.shape[0]), *self._span(c, c + w - 1, self.W, field.shape[1]))
            for c, r, w, h, _ in stats[1:n].tolist()
        ]
        merged = True
        while merged and len(boxes) > 1:
            merged = False
            for i in range(len(boxes)):
                for j in range(i + 1, len(boxes)):
                    a, b = boxes[i], boxes[j]
                    if a[0] < b[1] and b[0] < a[1] and a[2] < b[3] and b[2] < a[3]:
                        boxes[i] = (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))
                        del boxes[j]
                        merged = True
                        break
                if merged:
                    break
        return sorted(boxes)

    @staticmethod
    def _span(i0: int, i1: int, n: int, g: int) -> tuple[int, int]:
        if g == n:
            return int(i0), int(i1) + 1
        lo = math.floor((i0 - 0.5) * n / g - 0.5) - 1
        hi = math.ceil((i1 + 1.5) * n / g - 0.5) + 1
        return max(0, lo), min(n, hi + 1)

    def upsample(self, field: np.ndarray) -> np.ndarray:
        """(gh, gw) -> (H, W) float32, bilinear, clipped to [0, 1] (exact zeros stay zeros).

        Lattice values below 1e-6 become 0 first: they change K by < 1e-4 pp, but as float32
        denormals downstream they would make every multiply on them ~100x slower.
        """
        field = np.array(field, np.float32)
        field[field < _TINY] = 0.0
        lo, hi = float(field.min()), float(field.max())
        if field.shape == (self.H, self.W):
            out = field
        else:
            out = cv2.resize(field, (self.W, self.H), interpolation=cv2.INTER_LINEAR)
        # bilinear weights are >= 0 and sum to 1 within float32 rounding: the full-frame clips are
        # no-ops (and skipped) unless the lattice field itself leaves [0, 1 - 1e-5]
        # (cv2.max / cv2.min: the same values as np.maximum / np.minimum, 2.4x faster on a frame;
        # numpy where cv2 would read an array of at most 4 elements as a scalar)
        small = out.size <= 4
        if lo < 0.0:
            np.maximum(out, 0.0, out=out) if small else cv2.max(out, 0.0, dst=out)
        if hi > 1.0 - 1e-5:
            np.minimum(out, 1.0, out=out) if small else cv2.min(out, 1.0, dst=out)
        return out


def blob_fields(peak_max: float = 1.0, **extra: Field) -> dict[str, Field]:
    """The params schema of one blob record (see :func:`draw_blobs`), plus mode-specific ``extra`` keys.

    Centres may lie up to one frame outside it (off-frame light sources); semi-axes are 0.1 % to two
    frame diagonals at scale 1."""
    return {
        "x": Num(-1.0, 2.0),
        "y": Num(-1.0, 2.0),
        "a": Num(1e-3, 2.0),
        "b": Num(1e-3, 2.0),
        "angle": Num(-2.0 * math.pi, 2.0 * math.pi),
        "peak": Num(0.0, peak_max),
        **extra,
    }


#: The schema of a plain blob record with a peak in [0, 1].
BLOB_FIELDS = blob_fields()


@functools.lru_cache(maxsize=32)
def _lattice(H: int, W: int, points: int) -> Lattice:
    stride = max(1.0, math.sqrt(H * W / points))
    gh, gw = max(1, min(H, math.ceil(H / stride))), max(1, min(W, math.ceil(W / stride)))
    # cv2.resize maps lattice index i to frame coordinate (i + 0.5) * H / gh
    ys = ((np.arange(gh) + 0.5) * (H / gh)).astype(np.float32)
    xs = ((np.arange(gw) + 0.5) * (W / gw)).astype(np.float32)
    # the upsampling operator applied to the identity gives its matrix; its column sums are the weights
    wy = cv2.resize(np.eye(gh, dtype=np.float32), (gh, H), interpolation=cv2.INTER_LINEAR).sum(0, dtype=np.float64)
    wx = cv2.resize(np.eye(gw, dtype=np.float32), (W, gw), interpolation=cv2.INTER_LINEAR).sum(1, dtype=np.float64)
    for a in (ys, xs, wy, wx):
        a.setflags(write=False)
    return Lattice(H, W, ys, xs, wy, wx)


def draw_blobs(
    rng: np.random.Generator,
    n: int,
    *,
    size: tuple[float, float],
    aspect: tuple[float, float],
    peak: tuple[float, float],
) -> list[dict[str, float]]:
    """Draw n blobs: centre (x, y as fractions of W, H), semi-axes (a, b as fractions of the frame
    diagonal at scale 1), orientation (radians) and peak value. Always n * 6 draws from ``rng``."""
    # (all n blobs' draws at once: the same stream and the same float64 operations as blob by blob)
    x, y, s, asp, angle, pk = rng.uniform(size=(n, 6)).T
    a = size[0] + s * (size[1] - size[0])
    b = a * (aspect[0] + asp * (aspect[1] - aspect[0]))
    return [
        {"x": xi, "y": yi, "a": ai, "b": bi, "angle": ti, "peak": pi}
        for xi, yi, ai, bi, ti, pi in zip(x.tolist(), y.tolist(), a.tolist(), b.tolist(), (math.pi * angle).tolist(), (peak[0] + pk * (peak[1] - peak[0])).tolist())
    ]


def check_blobs(params: dict[str, Any], peak_max: float) -> tuple[list[dict[str, float]], float]:
    """The blobs and scale of a local mode's params, validated (ValueError naming the key)."""
    blobs, scale = params["blobs"], float(params["scale"])
    if not isinstance(blobs, list) or not blobs:
        raise ValueError(f"params['blobs'] must be a non-empty list of blobs; got {blobs!r}")
    if not math.isfinite(scale) or scale < 0:
        raise ValueError(f"params['scale'] must be a finite number >= 0; got {scale}")
    for b in blobs:
        if not (b["a"] > 0 and b["b"] > 0 and 0 <= b["peak"] <= peak_max):
            raise ValueError(f"params['blobs'] entries need a, b > 0 and peak in [0, {peak_max}]; got {b!r}")
    return blobs, scale


def unit_rho2(blobs: list[dict[str, float]], lattice: Lattice, H: int, W: int) -> np.ndarray:
    """float32 (n, gh, gw): the squared elliptical radius of every lattice point for each blob at scale 1.

    At scale s the squared radius is this divided by s**2 (every semi-axis is multiplied by s).
    """
    diag = math.hypot(H, W)
    P, Q, R, X, Y = [], [], [], [], []
    for b in blobs:
        A, B = b["a"] * diag, b["b"] * diag
        c, s = math.cos(b["angle"]), math.sin(b["angle"])
        P.append(c * c / (A * A) + s * s / (B * B))
        R.append(s * s / (A * A) + c * c / (B * B))
        Q.append(2.0 * c * s * (1.0 / (A * A) - 1.0 / (B * B)))
        X.append(b["x"] * W)
        Y.append(b["y"] * H)
    P32, Q32, R32 = (np.array(v, np.float32)[:, None] for v in (P, Q, R))
    dx = lattice.xs - np.array(X, np.float32)[:, None]  # (n, gw)
    dy = lattice.ys - np.array(Y, np.float32)[:, None]  # (n, gh)
    # rho^2 = P dx^2 + Q dx dy + R dy^2, built from two 1-D terms and one outer product per blob
    # (all blobs in one broadcast each: the same float32 operations as blob by blob)
    out = (Q32 * dy)[:, :, None] * dx[:, None, :]
    out += (P32 * dx * dx)[:, None, :]
    out += (R32 * dy * dy)[:, :, None]
    return out


def blob_geometry(blobs: list[dict[str, float]], H: int, W: int) -> tuple[Lattice, np.ndarray, np.ndarray]:
    """Everything a blob field needs on an H x W frame: the lattice, the blobs' squared radii at
    scale 1 on it (n, gh, gw), and their peaks as (n, 1, 1) float32."""
    lattice = Lattice.for_frame(H, W)
    peaks = np.array([b["peak"] for b in blobs], np.float32)[:, None, None]
    key = (H, W, tuple((b["x"], b["y"], b["a"], b["b"], b["angle"]) for b in blobs))
    return lattice, _unit_rho2_cached(key), peaks


@functools.lru_cache(maxsize=16)
def _unit_rho2_cached(key: tuple[Any, ...]) -> np.ndarray:
    # the sampler and the kernel of one corruption evaluate the same blobs: computed once (read-only)
    H, W, geo = key
    rho2 = unit_rho2([{"x": x, "y": y, "a": a, "b": b, "angle": t} for x, y, a, b, t in geo], Lattice.for_frame(H, W), H, W)
    rho2.setflags(write=False)
    return rho2


def plateau(rho2: np.ndarray, scale: float, edge: float) -> np.ndarray:
    """Flat-topped soft ellipse: 1 for rho^2 <= 1 - edge, a smoothstep down to 0 at rho = 1, 0 outside."""
    if scale <= 0:
        return np.zeros_like(rho2)
    t = rho2 * np.float32(-1.0 / (scale * scale * edge))
    t += np.float32(1.0 / edge)
    np.maximum(t, 0.0, out=t)  # (the clip as two ufuncs: np.clip's Python wrapper costs more than the work)
    np.minimum(t, 1.0, out=t)
    # smoothstep t^2 (3 - 2 t): continuous slope at both ends of the edge band
    u = np.float32(3.0) - np.float32(2.0) * t
    t *= t
    t *= u
    return t


def bump(rho2: np.ndarray, scale: float) -> np.ndarray:
    """Peaked soft ellipse (1 - rho^2)^3 inside, 0 outside: a flare core with a smooth halo."""
    if scale <= 0:
        return np.zeros_like(rho2)
    t = rho2 * np.float32(-1.0 / (scale * scale))
    t += np.float32(1.0)
    np.maximum(t, 0.0, out=t)
    u = t * t
    u *= t
    return u


def solve_scale(
    mode: type[Mode],
    blobs: list[dict[str, float]],
    shape: tuple[int, ...],
    field: Callable[[np.ndarray, float, np.ndarray], np.ndarray],
    *,
    rng: np.random.Generator,
    K_target: float | None,
    scale_max: float,
    guess: Callable[[float], float] | None = None,
) -> float:
    """Draw the target (training range when ``K_target`` is None) and solve the blob scale for it.

    Args:
        mode: the registered mode class (its catalog ``spec`` and ``qualified`` name).
        blobs: the mode's drawn blobs; ``shape`` the frame's (H, W, ...).
        field: (squared radii at scale 1, scale, peaks) -> the mask field on the lattice; K is
            monotone non-decreasing in the scale.
        scale_max: the largest scale the mode allows.
        guess: target K -> a first scale to try: the secant solver of :func:`solve_lattice`
            (about 3.5 lattice evaluations instead of 9; see there). None: regula falsi.

    Returns:
        the scale, in [0, scale_max].

    Raises:
        SeverityError: the target is beyond what ``scale_max`` reaches on this frame.
    """
    lattice, rho2, peaks = blob_geometry(blobs, shape[0], shape[1])
    return solve_lattice(mode, lattice, lambda scale: field(rho2, scale, peaks), rng=rng, K_target=K_target, scale_max=scale_max, guess=guess)


def solve_lattice(
    mode: type[Mode],
    lattice: Lattice,
    field_at: Callable[[float], np.ndarray],
    *,
    rng: np.random.Generator,
    K_target: float | None,
    scale_max: float,
    why: str = "the blobs cover the frame at their largest scale",
    guess: Callable[[float], float] | None = None,
) -> float:
    """:func:`solve_scale` for any lattice field: ``field_at(scale)`` -> (gh, gw) mask field on
    ``lattice``, K monotone non-decreasing in the scale; ``why`` explains the ceiling.

    With ``guess`` (target K -> a first scale) the solve is :func:`_secant_scale`, from that
    scale, and K at ``scale_max`` is evaluated only where the draw or the ceiling needs it;
    without, a regula falsi on [0, scale_max] (~9 evaluations). Both land within LATTICE_TOL."""

    def K_at(scale: float) -> float:
        return lattice.K(field_at(scale))

    if guess is not None:
        return _secant_scale(mode, K_at, guess, rng=rng, K_target=K_target, scale_max=scale_max, why=why)
    K_max = K_at(scale_max)
    K = draw_target(mode.spec.train_K, rng, K_target, feasible=(0.0, max(0.0, K_max - 0.1)))
    if K <= 0.0:
        return 0.0
    if K > K_max + LATTICE_TOL:
        raise SeverityError(mode.qualified, K, (0.0, K_max), why=why)
    # regula falsi straight in the scale: K(scale) is smooth and saturates, which it handles in
    # ~7 lattice evaluations (solving in scale^2, the blob area, took ~8.5)
    return solve_strength(K_at, K, 0.0, scale_max, mode=mode.qualified, tol=LATTICE_TOL, K_lo=0.0, K_hi=K_max)


#: K is solved in the coordinates (log s, log(-log(1 - K / _K_CEIL))): a blob field's coverage grows
#: like 1 - exp(-c s^2) (Poisson-like overlap of areas ~ s^2), a straight line of slope ~2 there.
_K_CEIL = 100.5
#: Slope of that line for the first step (areas grow as s^2; clipping at the frame edges lowers it).
_FIRST_SLOPE = 1.8


#: Steps in a row on one side of the target after which the secant gives way to a bisection (at 3
#: the local modes' draws take 0.1-0.2 more evaluations a solve than at 4).
_STALL = 4


def _coverage(K: float) -> float:
    return math.log(-math.log1p(-min(K, 100.0) / _K_CEIL)) if K > 0 else -math.inf


def _secant_scale(
    mode: type[Mode],
    K_at: Callable[[float], float],
    guess: Callable[[float], float],
    *,
    rng: np.random.Generator,
    K_target: float | None,
    scale_max: float,
    why: str,
) -> float:
    """The scale of :func:`solve_lattice` by a safeguarded secant in the coverage coordinates.

    From ``guess(K)`` a first step of slope :data:`_FIRST_SLOPE`, then secant steps through the
    last two points (inverse quadratic through the last three), each kept strictly inside the
    bracket (a geometric bisection when it would leave it or after :data:`_STALL` steps on one side):
    3-4 evaluations on the local modes' draws. The draw (:func:`draw_target`) and the ceiling are those of the regula falsi path:
    K at ``scale_max`` is evaluated when the target is drawn (to clip it into the feasible range)
    or when the search reaches ``scale_max``; a target above it raises ``SeverityError``.
    """
    K_max = K_at(scale_max) if K_target is None else None
    K = draw_target(mode.spec.train_K, rng, K_target, feasible=None if K_max is None else (0.0, max(0.0, K_max - 0.1)))
    if K <= LATTICE_TOL:
        return 0.0  # (as the regula falsi: K(0) = 0 is within the tolerance)
    lo, hi = 0.0, scale_max  # the bracket: K(lo) < K, and K(hi) > K once hi has been evaluated
    target = _coverage(K)
    points: list[tuple[float, float]] = []  # (log s, coverage) of the evaluations with K > 0
    best_s, best_err = 0.0, K
    s = min(max(float(guess(K)), 1e-6 * scale_max), scale_max)  # (a guess at or past the ceiling tests it)
    side, run = 0, 0  # which end of the bracket the last steps moved, and how many times in a row
    for _ in range(60):
        if s >= scale_max:
            if K_max is None:
                K_max = K_at(scale_max)
            if K > K_max + LATTICE_TOL:
                raise SeverityError(mode.qualified, K, (0.0, K_max), why=why)
            k = K_max
        else:
            k = K_at(s)
        if abs(k - K) <= LATTICE_TOL:
            return s
        if abs(k - K) < best_err:
            best_s, best_err = s, abs(k - K)
        now = -1 if k < K else 1
        run = run + 1 if now == side else 1
        side = now
        if k < K:
            lo = s
        else:
            hi = s
        if hi - lo <= 1e-9 * hi:
            break
        if k > 0:
            points.append((math.log(s), _coverage(k)))
        x = _next_log_scale(points, target)
        if hi >= scale_max and K_max is None and (x is None or x >= math.log(scale_max)):
            s = scale_max  # a step past the ceiling, not yet evaluated: test the ceiling itself
            continue
        top = math.log(hi)
        if lo > 0:
            # strictly inside the bracket; a bisection (in log s) where the step would leave it,
            # or after _STALL steps on one side (a secant can crawl along a flat end)
            bottom = math.log(lo)
            if x is None or not bottom < x < top or run >= _STALL:
                x = 0.5 * (bottom + top)
        elif x is None or not top - math.log(16.0) < x < top or run >= _STALL:
            x = top - math.log(4.0)  # nothing below the target yet: down by 4x (at most 16x a step)
        s = math.exp(x)
    if best_err <= LATTICE_TOL:
        return best_s
    K_max = K_at(scale_max) if K_max is None else K_max
    raise SeverityError(mode.qualified, K, (0.0, K_max), why=f"K jumps across the target here; closest reachable {K_at(best_s):.2f}%")


def _next_log_scale(points: list[tuple[float, float]], target: float) -> float | None:
    """The next log-scale from the evaluations so far (None: no step to take from them)."""
    if not points:
        return None
    if len(points) >= 3:
        (x0, y0), (x1, y1), (x2, y2) = points[-3:]
        if y0 != y1 and y0 != y2 and y1 != y2:
            return (x0 * (target - y1) * (target - y2) / ((y0 - y1) * (y0 - y2))
                    + x1 * (target - y0) * (target - y2) / ((y1 - y0) * (y1 - y2))
                    + x2 * (target - y0) * (target - y1) / ((y2 - y0) * (y2 - y1)))
    if len(points) >= 2 and points[-1][1] != points[-2][1]:
        (x0, y0), (x1, y1) = points[-2:]
        return x1 + (target - y1) * (x1 - x0) / (y1 - y0)
    return points[-1][0] + (target - points[-1][1]) / _FIRST_SLOPE


def area_guess(blobs: list[dict[str, float]], H: int, W: int, factor: float) -> Callable[[float], float]:
    """A first scale for :func:`solve_scale` (``guess``): K -> ``factor`` times the scale at which
    the blobs' areas at peak, overlapping as random discs do, would cover K % of the frame,
    ``1 - exp(-sum(pi a_i b_i) s^2 / (H W))``. ``factor`` stands for the mode's mean M inside a
    blob and for the frame clipping (only the number of solver steps depends on it)."""
    area = sum(math.pi * b["a"] * b["b"] for b in blobs) * (H * H + W * W)
    return lambda K: factor * math.sqrt(-math.log1p(-min(K, 99.0) / 100.0) * H * W / area)


def value_noise(out_shape: tuple[int, int], H: int, W: int, cell: float, seed: int | np.random.Generator, octaves: int = 2) -> np.ndarray:
    """float32 ``out_shape`` fractal value noise, about [-1, 1], over an (H, W) frame.

    A grid of uniform random values every ``cell`` px of the frame, interpolated bicubically, plus
    ``octaves - 1`` finer grids (half the spacing and half the amplitude each). The interpolation
    (``cv2.resize``'s, as matrices) maps output pixel centres to the same frame fractions whatever
    ``out_shape`` is, so the blob lattice
    and the full-resolution frame read the same continuous pattern; with ``cell`` a fraction of the
    frame (or of a blob's axis), the pattern is the same at every resolution. ``seed``: an int, or
    a Generator to draw the grids from (several fields from one stream).
    """
    gh, gw = out_shape
    total = np.zeros((gh, gw), np.float32)
    norm = 0.0
    rng = seed if isinstance(seed, np.random.Generator) else make_rng(int(seed))
    for k in range(octaves):
        c = max(2.0, cell / 2**k)  # (a grid finer than 2 px adds nothing a frame can show, and bounds the memory)
        ny, nx = max(2, math.ceil(H / c) + 1), max(2, math.ceil(W / c) + 1)
        grid = rng.uniform(-1.0, 1.0, (ny, nx)).astype(np.float32)
        amp = 0.5**k
        # cv2.resize's bicubic interpolation as two small matrix products (a tiny cv2.resize costs
        # ~13 us in set-up; the products ~2 us), the same values to 1.5e-5
        total += np.float32(amp) * (_cubic_matrix(ny, gh) @ grid @ _cubic_matrix(nx, gw).T)
        norm += amp
    total *= np.float32(1.0 / norm)
    return total


#: cv2.INTER_CUBIC's kernel parameter (Keys' cubic convolution with a = -0.75).
_CUBIC_A = -0.75


@functools.lru_cache(maxsize=128)
def _cubic_matrix(n_in: int, n_out: int) -> np.ndarray:
    """float32 (n_out, n_in), read-only: ``cv2.resize``'s bicubic resampling of ``n_in`` samples
    to ``n_out`` as a matrix (output i reads input coordinate (i + 0.5) n_in / n_out - 0.5 with
    Keys' weights, a = -0.75, edge samples repeated)."""
    A = _CUBIC_A
    s = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    j = np.floor(s)
    f = s - j
    w = np.stack(
        [
            ((A * (f + 1) - 5 * A) * (f + 1) + 8 * A) * (f + 1) - 4 * A,
            ((A + 2) * f - (A + 3)) * f * f + 1,
            ((A + 2) * (1 - f) - (A + 3)) * (1 - f) * (1 - f) + 1,
        ],
        axis=1,
    )
    w = np.concatenate([w, 1 - w.sum(axis=1, keepdims=True)], axis=1)
    taps = np.clip(j.astype(np.int64)[:, None] + np.arange(-1, 3)[None, :], 0, n_in - 1)
    M = np.zeros((n_out, n_in))
    np.add.at(M, (np.repeat(np.arange(n_out), 4), taps.ravel()), w.ravel())
    M = M.astype(np.float32)
    M.setflags(write=False)
    return M


# --- light added to a frame (flare, lens ghosts) ---------------------------------------------------
#: Rec. 709 luminance weights of linear RGB.
LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
#: Added-light code: row q of the light table holds A(q) = LIGHT_UNIT r / (1 - r), r = (q / 255)^2,
#: fine near 0 (q = 1 adds 1.5e-5 of white) and reaching 25x white at q = 250.
LIGHT_UNIT = 1.0
#: The tone shoulder reaches white when the added light is this many times the pixel's headroom.
FULL_WELL = 2.0


def linear_luminance(image: np.ndarray, slot: str = "blobs.Y") -> np.ndarray:
    """float32 (H, W) scratch array: the Rec. 709 luminance of the frame decoded to linear light."""
    from corruptkit.camera._ops import decode_lut

    linear = cv2.LUT(image, decode_lut(), dst=_scratch(slot + "3", image.shape, np.float32))
    return cv2.transform(linear, LUMA[None, :], dst=_scratch(slot, image.shape[:2], np.float32))


def cell_mean(field: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """float32 (gh, gw): a frame-sized (H, W) field averaged over the cells of a (gh, gw) lattice.

    Exact halvings first (``cv2.INTER_AREA`` is several times faster at a factor of 2), then the
    fractional reduction."""
    gh, gw = shape
    # exact 2x halvings while at least two cells' worth remain (the last odd row / column is left out)
    while field.shape[0] >= 4 * gh and field.shape[1] >= 4 * gw:
        h, w = field.shape[:2]
        field = cv2.resize(field[: h // 2 * 2, : w // 2 * 2], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    if field.shape[:2] == (gh, gw):
        return np.array(field, np.float32)
    return cv2.resize(field, (gw, gh), interpolation=cv2.INTER_AREA)


_FRAME_MEMO = threading.local()


def frame_memo(image: np.ndarray, key: tuple[Any, ...], compute: Callable[[], Any]) -> Any:
    """``compute()``, remembered for the last frame seen on this thread under ``key``.

    A mode's sampler and its kernel both need statistics of the same frame (``corrupt`` runs one
    after the other); the memo is keyed by the frame's *content* (a copy compared with
    ``cv2.norm``, 0.01 ms at 160 x 704, against ~0.2 ms to recompute), so the result is always what
    ``compute()`` would return. Callers must not modify what it returns."""
    memo: dict[Any, Any] = _FRAME_MEMO.__dict__
    last = memo.get("image")
    if last is None or last.shape != image.shape or cv2.norm(last, image, cv2.NORM_INF) != 0:
        memo.clear()
        memo["image"] = image.copy()
    if key not in memo:
        memo[key] = compute()
    return memo[key]


def scene_luminance(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """float32 (gh, gw), read-only: the frame's linear-light luminance averaged over each lattice
    cell, then smoothed over about one cell (a ratio of fields on the lattice is otherwise blocky
    once upsampled). Remembered for the last frame (:func:`frame_memo`)."""

    def compute() -> np.ndarray:
        H, W = image.shape[:2]
        cell = min(H // shape[0], W // shape[1])
        f = 1 << max(0, int(math.log2(cell / 2))) if cell >= 4 else 1
        if f > 1:
            # decode after an f x f average, f the largest power of 2 up to half a cell (1/f^2 of the
            # work; the gamma-domain average of f x f neighbours differs from the linear one only
            # across sharp edges, and the cell mean and smoothing below average over more anyway)
            small = image
            while f > 1:  # halvings: OpenCV's 2x INTER_AREA path is 4x faster than its 4x one
                h, w = small.shape[:2]
                small = cv2.resize(small[: h // 2 * 2, : w // 2 * 2], (w // 2, h // 2), interpolation=cv2.INTER_AREA)
                f //= 2
            lum = cell_mean(linear_luminance(small, slot="blobs.Ysmall"), shape)
        else:
            lum = cell_mean(linear_luminance(image), shape)
        if min(shape) > 2:
            lum = cv2.GaussianBlur(lum, (0, 0), 1.0, borderType=cv2.BORDER_REPLICATE)
        lum.setflags(write=False)
        return lum

    return frame_memo(image, ("scene", tuple(shape)), compute)


def light_code(added: np.ndarray, zero: np.ndarray | None = None) -> np.ndarray:
    """uint8: added linear light (>= 0, white = 1), e.g. (gh, gw, 3) on the lattice, as the row of
    the light table nearest to it; 0 (no light) wherever ``zero`` is True."""
    a = np.maximum(added, 0.0).astype(np.float32)
    q = np.float32(255.0) * np.sqrt(a / (a + np.float32(LIGHT_UNIT)))
    if zero is not None:
        q[zero] = 0.0
    return np.rint(q).astype(np.uint8)


def upsample_code(code: np.ndarray, H: int, W: int, box: tuple[int, int, int, int], slot: str | None = None) -> np.ndarray:
    """uint8 (r1 - r0, c1 - c0, 3): a lattice light code upsampled bilinearly (in 8 bits, rounded) to
    the frame, cropped to ``box``; a pixel whose lattice neighbours are all 0 stays exactly 0.

    With ``slot`` the frame-sized upsampling lands in that per-thread :func:`scratch` array and
    the result may be a view of it (valid until the next call with that slot): no fresh
    frame-sized array, whose page faults cost more than the resize at 375 x 1242."""
    r0, r1, c0, c1 = box
    if code.shape[:2] != (H, W):
        dst = None if slot is None else _scratch(slot, (H, W, code.shape[2]), np.uint8)
        code = cv2.resize(code, (W, H), dst=dst, interpolation=cv2.INTER_LINEAR)
    if slot is not None:
        return code[r0:r1, c0:c1]  # (a view: add_light reads its rows as they are)
    return np.ascontiguousarray(code[r0:r1, c0:c1])


@functools.cache
def light_table() -> np.ndarray:
    """uint8 (65536,): entry q * 256 + I is the sRGB code of code I with light A(q) added.

    Light adds in linear light and a soft shoulder tone-maps the sum: with x = A / (1 - S) the light
    in units of the pixel's headroom, ``1 - (1 - S) (exp(-x) - exp(-X)) / (1 - exp(-X))`` for
    x < X = :data:`FULL_WELL`, white beyond (the sensor saturates): slope ~1 at A = 0, white once the
    light is X times the headroom. Row 0 is exactly the identity, row 255 white."""
    from corruptkit.camera._ops import srgb_eotf, srgb_oetf

    S = srgb_eotf(np.arange(256) / 255.0)[None, :]
    r = np.minimum((np.arange(256) / 255.0) ** 2, 1.0 - 1e-9)[:, None]
    A = LIGHT_UNIT * r / (1.0 - r)
    room = np.maximum(1.0 - S, 1e-12)
    x = np.minimum(A / room, FULL_WELL)
    kept = (np.exp(-x) - math.exp(-FULL_WELL)) / (1.0 - math.exp(-FULL_WELL))
    table = np.rint(255.0 * srgb_oetf(1.0 - room * kept)).astype(np.uint8)
    table[0] = np.arange(256)
    table.setflags(write=False)
    return table.ravel()


def _rows(a: np.ndarray, slot: str) -> np.ndarray:
    """uint8 (h, w, 3) -> its (h, 3 w) rows, C-contiguous: a box of a frame reshapes to them without a
    copy, but cv2.merge takes twice as long on strided rows as a copy into a contiguous per-thread
    array and a merge of that (0.10 against 0.05 ms for a 160 x 564 box of a 160 x 704 frame)."""
    h, w, _ = a.shape
    rows = a.reshape(h, 3 * w)
    if rows.flags.c_contiguous:
        return rows
    dst = _scratch(slot, rows.shape, np.uint8)
    np.copyto(dst, rows)
    return dst


def add_light(sub: np.ndarray, code: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """uint8 (h, w, 3): the frame box ``sub`` with light added, ``code`` uint8 (h, w, 3) the rows of
    the light table (:func:`light_code`, :func:`upsample_code`); code 0 leaves the pixel untouched.
    With ``out`` (uint8 (h, w, 3), e.g. the box of the output frame) the result lands there."""
    h, w, _ = sub.shape
    pair = cv2.merge([_rows(sub, "light.sub"), _rows(code, "light.code")], dst=_scratch("light.pair", (h, 3 * w, 2), np.uint8))
    # (every uint16 is a row of the 65536-entry table: 'clip' only skips numpy's bounds check)
    from corruptkit.camera._ops import gather

    return gather(light_table(), pair.view(np.uint16).reshape(h, w, 3), np.empty((h, w, 3), np.uint8) if out is None else out)
