"""Camera ``ghosting``: 2-3 shifted translucent copies of the frame.

Physical fault: internal reflections between lens elements or a cracked cover glass (or a sensor
that fails to clear, "image persistence") superimpose faint displaced copies of the scene. Ghost i
is the frame shifted by d_i (sub-pixel, ``cv2.warpAffine``) at opacity alpha_i:
``out = (1 - sum alpha_i) I + sum alpha_i I(p - d_i)``. Shifts and opacities grow together with the
strength s: ``d_i = s * r_i * SHIFT * diagonal * (cos theta_i, sin theta_i)``, ``alpha_i = s * a_i``.

Mask: the total ghost opacity ``A = sum alpha_i`` everywhere the ghosts' sources lie inside the frame
(uniform: the fault is sensor-wide), and 1 where a ghost's source falls outside the frame, since that
pixel's content is undefined. The invalid strips are fractional at their inner edge (a sub-pixel
shift leaves the boundary pixel partly undefined), so M, and K, vary continuously with s:
``M = 1 - (1 - c(x)) (1 - r(y)) (1 - A)`` with c, r the column and row invalidity, and K has the
closed form ``100 * (1 - (1 - A) mean(1 - c) mean(1 - r))``, solved for s in O(H + W).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import scratch
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, unit_strength, solve_strength

#: Number of ghosts (inclusive), largest shift at s = 1 (fraction of the frame diagonal), relative
#: shift magnitudes, total opacity at s = 1 and relative opacities.
N_GHOSTS = (2, 3)
SHIFT, MAGNITUDE, OPACITY, RELATIVE_OPACITY = 0.06, (0.4, 1.0), (0.4, 0.6), (0.5, 1.0)


def ghost_geometry(shape: tuple[int, int], params: dict[str, Any], s: float) -> tuple[list[tuple[float, float, float]], np.ndarray, np.ndarray]:
    """At strength s: the ghosts as (dx, dy, alpha), and the column / row invalidity c (W,), r (H,)."""
    H, W = shape
    diag = math.hypot(H, W)
    ghosts = []
    for g in params["ghosts"]:
        d = s * g["magnitude"] * SHIFT * diag
        ghosts.append((d * math.cos(g["angle"]), d * math.sin(g["angle"]), s * g["opacity"]))
    return ghosts, _invalid(W, [g[0] for g in ghosts]), _invalid(H, [g[1] for g in ghosts])


def _invalid(n: int, shifts: list[float]) -> np.ndarray:
    """float64 (n,): how much of each pixel's ghost sources fall outside [0, n) along one axis.

    Pixel x reads x - d; for d > 0 the first d pixels read outside (the one at floor(d) partly).
    """
    x = np.arange(n, dtype=np.float64)
    lead = max([0.0, *shifts])
    trail = max([0.0, *(-d for d in shifts)])
    c = np.clip(lead - x, 0.0, 1.0) + np.clip(x + 1.0 - (n - trail), 0.0, 1.0)
    return np.minimum(c, 1.0)


def ghost_K(shape: tuple[int, int], params: dict[str, Any], s: float) -> float:
    ghosts, c, r = ghost_geometry(shape, params, s)
    A = min(1.0, sum(g[2] for g in ghosts))
    return float(100.0 * (1.0 - (1.0 - A) * (1.0 - c.mean()) * (1.0 - r.mean())))


@register_mode("camera/ghosting")
class Ghosting:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        shape = image.shape[:2]
        n = int(rng.integers(N_GHOSTS[0], N_GHOSTS[1] + 1))
        total = float(rng.uniform(*OPACITY))
        raw = []
        for _ in range(n):
            angle, mag, op = rng.uniform(size=3)
            raw.append((2.0 * math.pi * angle, MAGNITUDE[0] + mag * (MAGNITUDE[1] - MAGNITUDE[0]), RELATIVE_OPACITY[0] + op * (RELATIVE_OPACITY[1] - RELATIVE_OPACITY[0])))
        weight = sum(r[2] for r in raw)
        params: dict[str, Any] = {
            "ghosts": [{"angle": a, "magnitude": m, "opacity": total * o / weight} for a, m, o in raw]
        }
        K_max = ghost_K(shape, params, 1.0)
        K = draw_target(Ghosting.spec.train_K, rng, K_target, feasible=(0.0, K_max))
        params["strength"] = solve_strength(
            lambda s: ghost_K(shape, params, s), K, 0.0, 1.0, mode=Ghosting.qualified, tol=0.01, K_lo=0.0, K_hi=K_max
        )
        return params

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        s = unit_strength(params)
        ghosts, c, r = ghost_geometry((H, W), params, s)
        A = sum(g[2] for g in ghosts)
        if not 0.0 <= A <= 1.0:
            raise ValueError(f"params['ghosts'] opacities must sum to at most 1; got {A}")
        mask = np.multiply.outer((1.0 - r).astype(np.float32), ((1.0 - c) * (1.0 - A)).astype(np.float32))
        np.subtract(np.float32(1.0), mask, out=mask)
        if s == 0.0:
            return image.copy(), mask
        # running blends acc = (1 - b_i) acc + b_i ghost_i leave ghost i with weight alpha_i and the
        # clean frame with 1 - A when b_i = alpha_i / (1 - sum of the alphas blended after it)
        later = 0.0
        betas = []
        for _, _, alpha in reversed(ghosts):
            betas.append(alpha / (1.0 - later) if later < 1.0 else 0.0)
            later += alpha
        betas.reverse()
        moved = scratch("ghost.moved", image.shape, np.uint8)
        acc = scratch("ghost.acc", image.shape, np.float32)
        for i, ((dx, dy, _), beta) in enumerate(zip(ghosts, betas)):
            # dst(p) = I(p - d); outside the frame the border is replicated (and marked invalid)
            shift = np.float32([[1, 0, dx], [0, 1, dy]])
            cv2.warpAffine(image, shift, (W, H), dst=moved, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            if i == 0:
                cv2.addWeighted(image, 1.0 - beta, moved, beta, 0.0, dst=acc, dtype=cv2.CV_32F)
            else:
                cv2.accumulateWeighted(moved, acc, beta)
        return cv2.convertScaleAbs(acc), mask
