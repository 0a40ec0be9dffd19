"""Camera ``ghosting``: lens ghosts of the frame's highlights, or 2-3 shifted translucent copies.

Physical fault: light reflected back and forth between lens surfaces (or by a cracked cover glass)
reaches the sensor a second time, out of place. Two variants, recorded in ``params['variant']``:

- ``"lens"``: lens ghosts (flare ghosts), after the paraxial model of Hullin et al. 2011
  ("Physically-based real-time lens flare rendering", SIGGRAPH): each pair of reflecting surfaces
  images the bright sources again, point-reflected through the optical centre (the frame centre)
  with a magnification m (negative: inverted), defocused into the shape of the aperture (a disc or
  an n-bladed polygon), tinted by the coatings and attenuated to a few per cent. The sources are
  the frame's clipped highlights (their linear luminance, weighted by a smoothstep above THRESHOLD;
  near white, so the coatings' tint alone colours the ghosts): an 8-bit frame hides how bright
  they really are, so their radiance above clipping is the strength s (in units of white) that the
  severity solver varies. The ghost light is
  added to the scene in linear light and tone-mapped with the soft shoulder of the flare mode.
  Drawn when the frame has highlights enough to reach the mode's K range (else the copies).
- ``"copies"`` (the paper's reading): 2-3 sharp copies of the frame shifted by d_i (rounded to
  whole pixels: views into one border-replicated padding of the frame) at opacity alpha_i,
  composited in linear light (16-bit codes):
  ``out = (1 - sum alpha_i) I + sum alpha_i I(p - d_i)``; shifts and opacities grow together with s.

Domain: linear light (inverse sRGB in, sRGB out). One unit of M is the whole of the pixel's signal
coming from ghost light.

Mask: the share of the pixel's signal that is ghost light. Lens: ``M = G / (G + S + FLOOR)`` with G
the ghost luminance and S the scene's, per mask-lattice cell (0 where no ghost lands, bit-identical
there). Copies: the total ghost opacity ``A = sum alpha_i``, uniform over the frame (K = 100 A). Where
a copy's source lies outside the frame its light comes from outside the field of view (the border
is replicated for it); the paper marks those strips invalid (M = 1), but the pixel still holds
1 - A of its own scene there, so the mask keeps A (measured: the strips were damaged no more than
the rest, 2.9 against 3.1 levels).
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import last_result, scratch
from corruptkit.camera._blobs import _TINY, LUMA, Lattice, add_light, cell_mean, frame_memo, light_code, linear_luminance, scene_luminance, solve_lattice, upsample_code
from corruptkit.camera._ops import decode_lut, encode_code16_into
from corruptkit.errors import SeverityError
from corruptkit.params import Choice, Int, Num, Records, Seq
from corruptkit.mode import Mode
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, unit_strength

VARIANTS = ("lens", "copies")
#: Chance of the lens variant where the frame can reach the mode's K range with it.
P_LENS = 0.6
#: Copies: number of ghosts (inclusive), largest shift at s = 1 (fraction of the frame diagonal),
#: relative shift magnitudes, total opacity at s = 1 and relative opacities.
N_GHOSTS = (2, 3)
SHIFT, MAGNITUDE, OPACITY, RELATIVE_OPACITY = 0.06, (0.4, 1.0), (0.4, 0.6), (0.5, 1.0)
#: Lens: ghosting surface pairs, magnification, defocus radius (fraction of the diagonal), aperture
#: blades (0 = a disc), per-surface gain (share of the source's light), coating tint saturation.
N_SURFACES = (2, 4)
MAGNIFICATION, DEFOCUS, BLADES, GAIN, TINT = (-1.6, -0.3), (0.01, 0.05), (0, 5, 6, 7, 8), (0.005, 0.03), 0.35
#: Highlights: smoothstep of linear luminance from THRESHOLD to 1 (encoded ~231 to 255).
THRESHOLD = 0.8
#: Largest radiance of the clipped sources above white (units of white): the strength maps to
#: s = (1 + S_MAX)^u - 1, u in [0, 1].
S_MAX = 2000.0
#: Signal floor besides the scene (black level, stray light), as in local_exposure_pulse.
FLOOR = 0.01


# --- copies --------------------------------------------------------------------------------------


def ghost_geometry(shape: tuple[int, int], params: dict[str, Any], s: float) -> list[tuple[float, float, float]]:
    """At strength s: the copies as (dx, dy, alpha) in pixels and opacity."""
    H, W = shape
    diag = math.hypot(H, W)
    ghosts = []
    for g in params["ghosts"]:
        d = s * g["magnitude"] * SHIFT * diag
        ghosts.append((d * math.cos(g["angle"]), d * math.sin(g["angle"]), s * g["opacity"]))
    return ghosts


def _draw_copies(rng: np.random.Generator) -> list[dict[str, float]]:
    n = int(rng.integers(N_GHOSTS[0], N_GHOSTS[1] + 1))
    total = float(rng.uniform(*OPACITY))
    raw = []
    for _ in range(n):
        angle, mag, op = rng.uniform(size=3)
        raw.append((2.0 * math.pi * angle, MAGNITUDE[0] + mag * (MAGNITUDE[1] - MAGNITUDE[0]), RELATIVE_OPACITY[0] + op * (RELATIVE_OPACITY[1] - RELATIVE_OPACITY[0])))
    weight = sum(r[2] for r in raw)
    return [{"angle": a, "magnitude": m, "opacity": total * o / weight} for a, m, o in raw]


def _apply_copies(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    H, W, _ = image.shape
    s = unit_strength(params)
    ghosts = ghost_geometry((H, W), params, s)
    A = sum(g[2] for g in ghosts)
    if not 0.0 <= A <= 1.0:
        raise ValueError(f"params['ghosts'] opacities must sum to at most 1; got {A}")
    mask = np.full((H, W), A, np.float32)
    if s == 0.0 or not ghosts:
        return image.copy(), mask
    # running blends acc = (1 - b_i) acc + b_i ghost_i leave ghost i with weight alpha_i and the
    # clean frame with 1 - A when b_i = alpha_i / (1 - sum of the alphas blended after it)
    later = 0.0
    betas = []
    for _, _, alpha in reversed(ghosts):
        betas.append(alpha / (1.0 - later) if later < 1.0 else 0.0)
        later += alpha
    betas.reverse()
    # each copy shifted by whole pixels, dst(p) = I(p - d) with d rounded (a sharp copy: bilinear
    # resampling would blur it by up to half a pixel, and its warp cost 3x the blend); outside the
    # frame the border is replicated: the frame is padded once, every copy is a view into it
    shifts = [(round(dx), round(dy)) for dx, dy, _ in ghosts]
    left, right = max(0, *(sx for sx, _ in shifts)), max(0, *(-sx for sx, _ in shifts))
    top, bottom = max(0, *(sy for _, sy in shifts)), max(0, *(-sy for _, sy in shifts))
    left, right, top, bottom = min(left, W - 1), min(right, W - 1), min(top, H - 1), min(bottom, H - 1)
    padded = cv2.copyMakeBorder(image, top, bottom, left, right, cv2.BORDER_REPLICATE, dst=scratch("ghost.pad", (H + top + bottom, W + left + right, 3), np.uint8))
    # linear light as 16-bit codes (half the memory traffic of float32, 1.5e-5 steps); every blend
    # is rounded back to the 16-bit code (an error of at most half a step each, 2.3e-6 of white at
    # three copies), and the last one is the code the sRGB table encodes
    linear = cv2.LUT(padded, _decode16(), dst=scratch("ghost.lin16", padded.shape, np.uint16))
    clean = linear[top : top + H, left : left + W]
    acc = scratch("ghost.acc16", image.shape, np.uint16)
    for i, ((sx, sy), beta) in enumerate(zip(shifts, betas)):
        # (a shift past the frame reads the replicated edge, as a clamped coordinate would)
        y0, x0 = min(max(top - sy, 0), top + bottom), min(max(left - sx, 0), left + right)
        cv2.addWeighted(clean if i == 0 else acc, 1.0 - beta, linear[y0 : y0 + H, x0 : x0 + W], beta, 0.0, dst=acc)
    return encode_code16_into(acc, np.empty(image.shape, np.uint8)), mask


@functools.cache
def _decode16() -> np.ndarray:
    """(1, 256, 1) uint16: linear light of each 8-bit sRGB code, in 1/65535 steps."""
    return np.rint(65535.0 * decode_lut().astype(np.float64)).astype(np.uint16)


# --- lens ghosts ---------------------------------------------------------------------------------


def highlights(image: np.ndarray, lattice: Lattice) -> np.ndarray:
    """float32 (gh, gw), read-only: the clipped highlights' linear luminance (weighted by the
    smoothstep of luminance from THRESHOLD to 1), averaged over each lattice cell (so small
    highlights keep their energy). Remembered for the last frame (:func:`frame_memo`)."""
    return frame_memo(image, ("ghost.highlights", lattice.shape), lambda: _highlights(image, lattice))


def _highlight_weights(Y: np.ndarray) -> np.ndarray:
    t = np.subtract(Y, np.float32(THRESHOLD))
    t *= np.float32(1.0 / (1.0 - THRESHOLD))
    np.clip(t, 0.0, 1.0, out=t)
    w = np.subtract(np.float32(3.0), np.float32(2.0) * t)
    w *= t
    w *= t
    w *= Y
    return w


def _highlights(image: np.ndarray, lattice: Lattice) -> np.ndarray:
    """:func:`highlights`, computed (not remembered)."""
    H, W = image.shape[:2]
    # only a pixel whose green code exceeds _highlight_green() can pass THRESHOLD (whatever its
    # red and blue): where those are few (a few per cent on road scenes) the weights are
    # computed at them alone and are exactly 0 elsewhere (the same per-pixel arithmetic)
    candidates = cv2.threshold(cv2.extractChannel(image, 1), _highlight_green(), 255, cv2.THRESH_BINARY)[1]  # (green > the code)
    if cv2.countNonZero(candidates) > SPARSE_SHARE * H * W:
        h = cell_mean(_highlight_weights(linear_luminance(image)), lattice.shape)
    elif (points := cv2.findNonZero(candidates)) is None:
        h = cell_mean(_zeroed((H, W)), lattice.shape)
    else:
        # (the candidates' flat indices, row by row: cv2.findNonZero is 6x faster than np.flatnonzero)
        xy = points.reshape(-1, 2)
        at = xy[:, 1].astype(np.intp) * W + xy[:, 0]
        Y = linear_luminance(image.reshape(H * W, 1, 3)[at], slot="ghost.hY")
        w = _zeroed((H, W))
        flat = w.reshape(-1)
        try:
            flat[at] = _highlight_weights(Y).reshape(-1)
            h = cell_mean(w, lattice.shape)
        finally:
            flat[at] = 0.0  # (the buffer stays all zeros for the next frame)
    h.setflags(write=False)
    return h


_ZEROS = threading.local()


def _zeroed(shape: tuple[int, int]) -> np.ndarray:
    """A per-thread float32 array of ``shape``, all zeros (a user writes into it and puts the
    zeros back: no frame-sized fill per call)."""
    buf = getattr(_ZEROS, "buf", None)
    if buf is None or buf.shape != shape:
        buf = _ZEROS.buf = np.zeros(shape, np.float32)
    return buf


#: The highlight weights are computed at the candidate pixels alone where they are at most this share of the frame.
SPARSE_SHARE = 0.25


@functools.cache
def _highlight_green() -> int:
    """The largest green code at which no pixel reaches THRESHOLD even with red and blue at 255
    (linear luminance <= LUMA_r + LUMA_b + LUMA_g g, with a margin far above float32 rounding)."""
    g = decode_lut().ravel().astype(np.float64)
    ok = np.flatnonzero(float(LUMA[0]) + float(LUMA[2]) + float(LUMA[1]) * g + 1e-4 < THRESHOLD)
    return int(ok[-1])


@functools.lru_cache(maxsize=64)
def aperture(radius: float, blades: int, rotation: float) -> np.ndarray:
    """float32 (k, k) kernel summing to 1: a disc (blades 0) or regular polygon of ``radius`` lattice steps."""
    if radius < 0.5:
        return np.ones((1, 1), np.float32)
    half = math.ceil(radius)
    sup = 4  # supersampled raster, then averaged down: an anti-aliased outline
    size = (2 * half + 1) * sup
    img = np.zeros((size, size), np.uint8)
    c = size / 2.0
    if blades == 0:
        cv2.circle(img, (int(c * 16), int(c * 16)), int(radius * sup * 16), 255, -1, cv2.LINE_AA, shift=4)
    else:
        t = rotation + 2.0 * math.pi * np.arange(blades) / blades
        pts = np.stack([c + radius * sup * np.cos(t), c + radius * sup * np.sin(t)], axis=1)
        cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
    k = cv2.resize(img.astype(np.float32), (2 * half + 1, 2 * half + 1), interpolation=cv2.INTER_AREA)
    total = float(k.sum())
    k = (k / total).astype(np.float32) if total > 0 else np.ones((1, 1), np.float32)
    k.setflags(write=False)
    return k


def ghost_light(source: np.ndarray, lattice: Lattice, surfaces: list[dict[str, Any]]) -> np.ndarray:
    """float32 (gh, gw, 3): the ghosts' linear light on the lattice for sources of unit strength
    (``source`` (gh, gw): the highlights' luminance; they are near white, the tint colours them)."""
    gh, gw = lattice.shape
    stride = math.sqrt((lattice.H / gh) * (lattice.W / gw))
    diag = math.hypot(lattice.H, lattice.W)
    ci, cj = (gw - 1) / 2.0, (gh - 1) / 2.0  # the optical centre in lattice indices
    planes = np.zeros((3, gh, gw), np.float32)  # (the channels apart: numpy's broadcast over a trailing 3 is slow)
    for f in surfaces:
        m = float(f["magnification"])
        # dst(p) = src(c + (p - c) / m): the sources imaged again through the centre, scaled by m;
        # the same energy over m^2 the area
        inv = 1.0 / m
        M = np.array([[inv, 0.0, ci * (1.0 - inv)], [0.0, inv, cj * (1.0 - inv)]], np.float32)
        ghost = cv2.warpAffine(source, M, (gw, gh), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        k = aperture(float(f["defocus"]) * diag / stride, int(f["blades"]), float(f["rotation"]))
        if k.size > 1:
            ghost = cv2.filter2D(ghost, -1, k, borderType=cv2.BORDER_CONSTANT)
        gain = np.asarray(f["tint"], np.float32) * np.float32(float(f["gain"]) / (m * m))
        for c in range(3):
            planes[c] += ghost * gain[c]
    total = cv2.merge(list(planes))
    np.maximum(total, 0.0, out=total)
    return total


def lens_inputs(image: np.ndarray, lattice: Lattice, surfaces: list[dict[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """(G, scene), read-only: :func:`ghost_light` of the frame's highlights and the frame's
    :func:`scene_luminance` on the lattice. Both frame fields come from one :func:`frame_memo`
    entry (one check of the frame's content), and G is remembered for the last (frame, surfaces)
    on this thread: the sampler and the kernel of one corruption ask for the same."""
    source, scene = frame_memo(image, ("ghost.sources", lattice.shape), lambda: (_highlights(image, lattice), scene_luminance(image, lattice.shape)))
    key = tuple((f["magnification"], f["defocus"], f["blades"], f["rotation"], f["gain"], tuple(f["tint"])) for f in surfaces)
    # (the entry holds the highlights array it was computed from, so an equal identity means the same
    # frame; a frame without clipped highlights has no ghosts: the zeros ghost_light would add up)
    G = last_result("ghost.light", (source,), key,
                    lambda: ghost_light(source, lattice, surfaces) if source.any() else np.zeros((*lattice.shape, 3), np.float32))
    return G, scene


def lens_strength(u: float) -> float:
    """The sources' radiance above white for strength u in [0, 1]."""
    return math.expm1(u * math.log1p(S_MAX))


def lens_field(G: np.ndarray, scene: np.ndarray, u: float) -> np.ndarray:
    """(gh, gw) M = s G_Y / (s G_Y + S + FLOOR) at strength u."""
    return lens_fields(G, scene)(u)


def lens_fields(G: np.ndarray, scene: np.ndarray) -> Callable[[float], np.ndarray]:
    """:func:`lens_field` as a function of u (for the severity solver): G_Y computed once."""
    GY = G @ LUMA

    def at(u: float) -> np.ndarray:
        A = GY * np.float32(lens_strength(u))
        m = A + scene
        m += np.float32(FLOOR)
        # (G_Y >= 0 and the denominator >= FLOOR: 0 wherever no ghost light lands)
        return np.divide(A, m, out=m)

    return at


def _draw_surfaces(rng: np.random.Generator) -> list[dict[str, Any]]:
    n = int(rng.integers(N_SURFACES[0], N_SURFACES[1] + 1))
    blades = int(BLADES[int(rng.integers(0, len(BLADES)))])
    rotation = float(rng.uniform(0.0, math.pi))
    surfaces = []
    for _ in range(n):
        m, d, g, hue = rng.uniform(size=4)
        tint = 1.0 + TINT * np.cos(2.0 * math.pi * hue - np.array([0.0, 2.0, 4.0]) * math.pi / 3.0)
        tint /= float(tint @ LUMA)
        surfaces.append(
            {
                "magnification": float(MAGNIFICATION[0] + m * (MAGNIFICATION[1] - MAGNIFICATION[0])),
                "defocus": float(DEFOCUS[0] + d * (DEFOCUS[1] - DEFOCUS[0])),
                "blades": blades,
                "rotation": rotation,
                "gain": float(GAIN[0] + g * (GAIN[1] - GAIN[0])),
                "tint": [float(t) for t in tint],
            }
        )
    return surfaces


def _apply_lens(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    H, W, _ = image.shape
    u = unit_strength(params)
    lattice = Lattice.for_frame(H, W)
    G, scene = lens_inputs(image, lattice, params["surfaces"])
    field = lens_field(G, scene, u)
    mask = lattice.upsample(field)
    out = image.copy()
    box = lattice.support(field)
    if box is None:
        return out, mask
    code = upsample_code(light_code(G * np.float32(lens_strength(u)), zero=field < _TINY), H, W, box)
    r0, r1, c0, c1 = box
    add_light(image[r0:r1, c0:c1], code, out=out[r0:r1, c0:c1])
    return out, mask


@register_mode("camera/ghosting")
class Ghosting(Mode):
    params_schema = {
        "variant": Choice(*VARIANTS),
        "ghosts": Records({"angle": Num(-2.0 * math.pi, 2.0 * math.pi), "magnitude": Num(0.0, 1.0), "opacity": Num(0.0, 1.0)}, max_len=N_GHOSTS[1]),
        "surfaces": Records(
            {
                "magnification": Num(-4.0, -0.05),  # an inverted image of the sources (never 0)
                "defocus": Num(0.0, 0.1),
                "blades": Int(0, 12),
                "rotation": Num(-2.0 * math.pi, 2.0 * math.pi),
                "gain": Num(0.0, 0.2),
                "tint": Seq(Num(0.0, 4.0), 3, 3),
            },
            max_len=N_SURFACES[1],
        ),
        "strength": Num(0.0, 1.0),
    }

    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        H, W = image.shape[:2]
        wants_lens = rng.uniform() < P_LENS
        ghosts = _draw_copies(rng)
        surfaces = _draw_surfaces(rng)
        spec = Ghosting.spec
        if wants_lens:
            # the lens variant only where its ceiling covers the mode's whole K range on this frame
            # (a property of the frame, not of the target: the same seed draws the same variant at every K)
            lattice = Lattice.for_frame(H, W)
            G, scene = lens_inputs(image, lattice, surfaces)
            field_at = lens_fields(G, scene)
            if lattice.K(field_at(1.0)) >= max(spec.train_K[1], spec.eval_K) + 1.0:
                u = solve_lattice(Ghosting, lattice, field_at, rng=rng, K_target=K_target, scale_max=1.0, why="the frame's highlights at their brightest")
                return {"variant": "lens", "ghosts": [], "surfaces": surfaces, "strength": u}
        params: dict[str, Any] = {"variant": "copies", "ghosts": ghosts, "surfaces": []}
        # M = the copies' total opacity A = s * sum of their opacities, uniform: K = 100 A, solved in closed form
        total = sum(g["opacity"] for g in ghosts)
        K_max = float(np.float32(total) * 100.0)
        K = draw_target(spec.train_K, rng, K_target, feasible=(0.0, K_max))
        if K > K_max + 0.01:
            raise SeverityError(Ghosting.qualified, K, (0.0, K_max), why="the ghosting ceiling: the copies' total opacity at full strength")
        params["strength"] = min(1.0, K / (100.0 * total))
        return params

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        if params["variant"] == "lens":
            return _apply_lens(image, params)
        return _apply_copies(image, params)
