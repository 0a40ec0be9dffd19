"""Camera ``local_exposure_pulse``: 1-3 flare spots from the frame's light sources, with directional bloom.

Physical fault: a strong light source (low sun, a specular reflection, oncoming headlights) floods
part of the sensor. Each spot sits on one of the brightest regions of the frame (the source itself),
or, when the frame has none, on a source just outside its edge. Its light spreads through the lens
with a glare point-spread function, a saturating core plus the ~1/r^2 veiling tail of scattered light
(``exp(-r^2) + tau / (1 + r^2)`` with r in core radii, the form of the CIE glare-spread function;
Vos 1984, Spencer et al. 1995 "Physically-based glare effects"), and bleeds along one direction in a
bloom streak (charge spilling along the readout direction, lens streaks). The flare light, tinted
warm, is added to the scene in linear light (inverse sRGB), then the sum is tone-mapped with a soft
shoulder (:func:`corruptkit.camera._blobs.light_table`: slope ~1 at A = 0, white once the flare is
twice the pixel's headroom) and re-encoded. The profile is cut smoothly to zero at WINDOW core
radii, so the spots are bounded. The severity solver grows the spots' size (one scale on every
radius); their positions, peaks and shapes are drawn first, so a higher K is the same flare, larger.

Mask: M is the share of the pixel's signal that the flare replaces, ``M = A / (A + S + FLOOR)``,
with A the added flare luminance, S the scene's linear luminance averaged over the mask lattice
cell (~10 px) and FLOOR the black level and stray light every pixel carries; M = 1 where the flare
swamps the scene (M >= 0.995 is saturated white, as is every pixel within MARGIN px of one), M == 0
outside every spot (bit-identical there).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import last_result
from corruptkit.camera._blobs import LUMA, Lattice, add_light, area_guess, frame_memo, light_code, scene_luminance, solve_lattice, unit_rho2, upsample_code
from corruptkit.params import Choice, Num, Records, Seq
from corruptkit.mode import Mode
from corruptkit.registry import register_mode

#: Number of spots (inclusive); core radius (fraction of the diagonal at scale 1); flare peak
#: intensity in units of the scene's white; glare tail weight tau.
N_SPOTS = (1, 3)
SIZE, PEAK, TAIL = (0.5, 1.0), (3.0, 10.0), (0.25, 0.6)
#: Bloom streak: length and width in core radii, peak relative to the core's.
STREAK_LENGTH, STREAK_WIDTH, STREAK_PEAK = (2.5, 5.0), (0.15, 0.35), (0.3, 0.6)
#: The profile falls smoothly to 0 at this many core (or streak) radii.
WINDOW = 8.0
#: Tint of the flare's light (red is 1): warm.
TINT_G, TINT_B = (0.92, 1.0), (0.75, 0.92)
#: A lattice cell at least this bright (linear luminance) is a light source; spots sit on cells at
#: least SOURCE_SHARE of the brightest one, drawn with weight luminance^SOURCE_POWER.
BRIGHT, SOURCE_SHARE, SOURCE_POWER = 0.5, 0.85, 8.0
#: An off-frame source sits this far outside the edge (fraction of the frame's height or width).
OFFSET = (0.02, 0.2)
#: Signal floor (linear light) every pixel carries besides the scene: black level and stray light.
FLOOR = 0.01
#: Where M >= 1 - LOST_SHARE the mask calls the scene lost; pixels within MARGIN px of one are white.
LOST_SHARE, MARGIN = 0.005, 3
#: Mask lattice points: the glare is smooth, so half the default lattice (a 10.6 px step at 160 x 704).
LATTICE = 1000
#: Largest scale: every core radius then exceeds the frame diagonal.
SCALE_MAX = 4.0
#: The severity solver's first scale, as a multiple of :func:`corruptkit.camera._blobs.area_guess`
#: over the cores (the median ratio of the solved scale to it, training range and Table II K on
#: synthetic and real frames: 0.39, 5-95 % 0.29-0.58; it sets only how many steps the solver takes).
GUESS_FACTOR = 0.39


def _blobs_of(spots: list[dict[str, float]]) -> tuple[list[dict[str, float]], np.ndarray]:
    """The cores and streaks as blob records (core, streak, core, ...) and their peaks (2n,)."""
    blobs, peaks = [], []
    for s in spots:
        blobs.append({"x": s["x"], "y": s["y"], "a": s["a"], "b": s["a"], "angle": 0.0})
        blobs.append({"x": s["x"], "y": s["y"], "a": s["a"] * s["streak_length"], "b": s["a"] * s["streak_width"], "angle": s["streak_angle"]})
        peaks += [s["peak"], s["peak"] * s["streak_peak"]]
    return blobs, np.array(peaks, np.float32)


def glare(rho2: np.ndarray, scale: float, peaks: np.ndarray, tails: np.ndarray) -> np.ndarray:
    """(2n, gh, gw) squared radii at scale 1 -> (gh, gw) added flare luminance A on the lattice."""
    if scale <= 0:
        return np.zeros(rho2.shape[1:], np.float32)
    # (few, fused ufunc calls: the severity solver evaluates this ~9 times per draw)
    u = rho2 * np.float32(1.0 / (scale * scale))
    window = np.subtract(np.float32(1.0), u * np.float32(1.0 / WINDOW**2))
    np.maximum(window, 0.0, out=window)
    window *= window
    psf = np.minimum(u, np.float32(80.0))  # exp(-80) ~ 2e-35, still a normal float: no underflow
    np.negative(psf, out=psf)
    np.exp(psf, out=psf)
    u += np.float32(1.0)
    np.divide(tails[:, None, None], u, out=u)
    psf += u
    psf *= window
    # (np.tensordot's own steps, without its Python bookkeeping: the same BLAS product)
    return np.dot(peaks.reshape(1, -1), psf.reshape(len(peaks), -1)).reshape(psf.shape[1:])


def share(A: np.ndarray, scene: np.ndarray) -> np.ndarray:
    """(gh, gw) M = A / (A + S + FLOOR): the share of the signal that is flare light (0 where A == 0)."""
    total = A + scene
    total += np.float32(FLOOR)
    return np.divide(A, total, out=total)


def find_sources(scene: np.ndarray, lattice: Lattice) -> tuple[np.ndarray, np.ndarray, tuple[float, float]] | None:
    """Lattice cells that are light sources: their centres as (x, y) frame fractions (k, 2), the
    cumulative draw weights (k,) and the cell size (frame fractions)."""
    lum = scene  # (already smoothed over about one cell)
    top = float(lum.max())
    if top < BRIGHT:
        return None
    iy, ix = np.nonzero(lum >= SOURCE_SHARE * top)
    w = (lum[iy, ix] / top).astype(np.float64) ** SOURCE_POWER
    # a spot lands anywhere in its source's cell (never exactly on a lattice point, where K would
    # jump as the scale leaves 0)
    xy = np.stack([(ix + 0.5) / lattice.shape[1], (iy + 0.5) / lattice.shape[0]], axis=1).astype(np.float64)
    return xy, np.cumsum(w) / w.sum(), (1.0 / lattice.shape[1], 1.0 / lattice.shape[0])


def _frame_fields(image: np.ndarray, lattice: Lattice) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, tuple[float, float]] | None]:
    """The frame's lattice luminance (:func:`scene_luminance`) and its light sources (:func:`find_sources`),
    remembered together for the last frame (:func:`frame_memo`: one frame compare for both; read-only)."""

    def compute() -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, tuple[float, float]] | None]:
        scene = scene_luminance(image, lattice.shape)
        return scene, find_sources(scene, lattice)

    return frame_memo(image, ("exposure.frame", lattice.shape), compute)


def draw_spots(rng: np.random.Generator, sources: tuple[np.ndarray, np.ndarray, tuple[float, float]] | None, H: int, W: int) -> list[dict[str, float]]:
    """Spots on the light sources (or just outside the frame when there are none): 12 draws each."""
    n = int(rng.integers(N_SPOTS[0], N_SPOTS[1] + 1))
    u = rng.uniform(size=(n, 12))  # (the stream of n draws of 12)
    pick, along, off, jx, jy = u[:, 0], u[:, 1], u[:, 2], u[:, 10], u[:, 11]
    if sources is not None:
        # (the source cells of all spots at once: the same float64 operations as spot by spot)
        xy, cdf, (cw, ch) = sources
        cell = xy[np.minimum(np.searchsorted(cdf, pick), len(cdf) - 1)]
        centres = list(zip((cell[:, 0] + (jx - 0.5) * cw).tolist(), (cell[:, 1] + (jy - 0.5) * ch).tolist()))
    else:
        centres = []
        for p, a, d in zip(pick.tolist(), along.tolist(), (OFFSET[0] + off * (OFFSET[1] - OFFSET[0])).tolist()):
            side = int(3 * p)  # above the frame, or beyond its left or right edge (upper half)
            centres.append([(a, -d), (-d, 0.5 * a), (1.0 + d, 0.5 * a)][min(side, 2)])
    size, peak, tail, angle, length, width, speak = (u[:, 3:10] * _SPAN + _LOW).T.tolist()
    return [
        {"x": float(x), "y": float(y), "a": a, "peak": pk, "tail": t, "streak_angle": ang, "streak_length": ln, "streak_width": wd, "streak_peak": sp}
        for (x, y), a, pk, t, ang, ln, wd, sp in zip(centres, size, peak, tail, angle, length, width, speak)
    ]


#: The ranges of the seven shape draws of a spot (size, peak, tail, streak angle, length, width,
#: peak): a draw u in [0, 1) maps to LOW + u SPAN.
_LOW = np.array([SIZE[0], PEAK[0], TAIL[0], 0.0, STREAK_LENGTH[0], STREAK_WIDTH[0], STREAK_PEAK[0]])
_SPAN = np.array([SIZE[1] - SIZE[0], PEAK[1] - PEAK[0], TAIL[1] - TAIL[0], math.pi, STREAK_LENGTH[1] - STREAK_LENGTH[0], STREAK_WIDTH[1] - STREAK_WIDTH[0], STREAK_PEAK[1] - STREAK_PEAK[0]])


def _geometry(spots: list[dict[str, float]], H: int, W: int) -> tuple[Lattice, np.ndarray, np.ndarray, np.ndarray]:
    blobs, peaks = _blobs_of(spots)
    lattice = Lattice.for_frame(H, W, LATTICE)
    tails = np.repeat(np.array([s["tail"] for s in spots], np.float32), 2)
    key = (H, W, tuple((b["x"], b["y"], b["a"], b["b"], b["angle"]) for b in blobs))
    return lattice, _rho2(key), peaks, tails


def _glare_at(rho2: np.ndarray, scale: float, peaks: np.ndarray, tails: np.ndarray) -> np.ndarray:
    """:func:`glare`, remembered for the last arguments on this thread (read-only, :func:`last_result`):
    the solver's last evaluation is the kernel's, at the scale it returns. ``rho2`` is one of
    :func:`_rho2`'s read-only arrays (the same object for the same geometry), the rest keyed exactly."""
    return last_result("exposure.glare", (rho2,), (scale, peaks.tobytes(), tails.tobytes()), lambda: glare(rho2, scale, peaks, tails))


@functools.lru_cache(maxsize=16)
def _rho2(key: tuple[Any, ...]) -> np.ndarray:
    # the sampler and the kernel of one corruption evaluate the same spots: computed once (read-only)
    H, W, geo = key
    rho2 = unit_rho2([{"x": x, "y": y, "a": a, "b": b, "angle": t} for x, y, a, b, t in geo], Lattice.for_frame(H, W, LATTICE), H, W)
    rho2.setflags(write=False)
    return rho2


@register_mode("camera/local_exposure_pulse")
class LocalExposurePulse(Mode):
    params_schema = {
        "spots": Records(
            {
                "x": Num(-1.0, 2.0),
                "y": Num(-1.0, 2.0),
                "a": Num(1e-3, 2.0),
                "peak": Num(0.0, 100.0),
                "tail": Num(0.0, 10.0),
                "streak_angle": Num(-2.0 * math.pi, 2.0 * math.pi),
                "streak_length": Num(0.01, 20.0),
                "streak_width": Num(0.01, 20.0),
                "streak_peak": Num(0.0, 10.0),
            },
            min_len=1,
            max_len=N_SPOTS[1],
        ),
        "scale": Num(0.0, SCALE_MAX),
        "tint": Seq(Num(0.01, 1.0), 3, 3),
        "source": Choice("highlight", "off-frame"),
    }

    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        H, W = image.shape[:2]
        lattice = Lattice.for_frame(H, W, LATTICE)
        scene, sources = _frame_fields(image, lattice)
        spots = draw_spots(rng, sources, H, W)
        tg, tb = rng.uniform(size=2)
        _, rho2, peaks, tails = _geometry(spots, H, W)
        cores = [{"a": s["a"], "b": s["a"]} for s in spots]
        scale = solve_lattice(
            LocalExposurePulse, lattice, lambda s: share(_glare_at(rho2, s, peaks, tails), scene), rng=rng, K_target=K_target, scale_max=SCALE_MAX,
            guess=area_guess(cores, H, W, GUESS_FACTOR),
        )
        return {
            "spots": spots,
            "scale": scale,
            "tint": [1.0, float(TINT_G[0] + tg * (TINT_G[1] - TINT_G[0])), float(TINT_B[0] + tb * (TINT_B[1] - TINT_B[0]))],
            "source": "highlight" if sources is not None else "off-frame",
        }

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        spots, scale, tint = params["spots"], float(params["scale"]), [float(t) for t in params["tint"]]
        lattice, rho2, peaks, tails = _geometry(spots, H, W)
        A = _glare_at(rho2, scale, peaks, tails)
        field = share(A, _frame_fields(image, lattice)[0])
        mask = lattice.upsample(field)
        box = lattice.support(field)
        if box is None:
            return image.copy(), mask
        r0, r1, c0, c1 = box
        # (add_light writes the whole box: the frame is copied only where the box leaves some of it)
        out = np.empty_like(image) if box == (0, H, 0, W) else image.copy()
        # the flare's light per channel (luminance A, tint normalised to unit luminance), coded on
        # the lattice and upsampled: a smooth field, so bilinear interpolation of the code is exact enough
        t = np.asarray(tint, np.float32)
        t /= np.float32(t @ LUMA)
        # (no light where the share is below 1e-6: A zeroed there first, which codes to 0 as light_code's
        # zero= does; the channels as three products merged, the same float32 values as a broadcast)
        lit = np.where(field < np.float32(1e-6), np.float32(0.0), A)
        code = upsample_code(light_code(cv2.merge([lit * t[0], lit * t[1], lit * t[2]])), H, W, box, slot="flare.code")
        # where the mask calls the scene lost the flare has saturated the pixel; so it has within
        # MARGIN px of it (the shoulder is within ~1 % of white there already). Looked for only
        # in the box of lattice cells near saturation, MARGIN px wider (every lost pixel and its
        # neighbourhood lie inside it, so the dilation there is the dilation of the whole box)
        lost = lattice.above(field, 1.0 - LOST_SHARE, MARGIN)
        if lost is not None:
            l0, l1, k0, k1 = max(lost[0], r0), min(lost[1], r1), max(lost[2], c0), min(lost[3], c1)
            m = mask[l0:l1, k0:k1]
            near = cv2.dilate(m, np.ones((2 * MARGIN + 1, 2 * MARGIN + 1), np.uint8), borderType=cv2.BORDER_REPLICATE)
            code[l0 - r0 : l1 - r0, k0 - c0 : k1 - c0][(near >= np.float32(1.0 - LOST_SHARE)) & (m > 0)] = 255
        add_light(image[r0:r1, c0:c1], code, out=out[r0:r1, c0:c1])
        return out, mask
