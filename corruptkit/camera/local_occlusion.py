"""Camera ``local_occlusion``: 2-4 splashes of mud or debris on the lens, opaque cores and scattering films.

Physical fault: foreign matter sticks to the lens or windscreen in front of it. Being far out of
focus, the splashes of one event show as soft-edged blots of one mud colour (brown-grey, of drawn
brightness), opaque where the film is thick, darker at the rim where it thins and refracts light
away (edge darkening). Each outline is irregular: the splash is the level set
``1 - rho^2 + roughness * n`` of an elliptical bump plus fractal value noise n, whose grain is a
fixed fraction of the splash's axis (the same at every image resolution, and fixed as the splash
grows with K). Where the film is thin it is semi-transparent and *scatters*: of the light it
transmits, a share beta = g * alpha is forward-scattered, i.e. gathered from around the pixel (the
scene blurred over a drawn fraction of the frame diagonal, at least 0.65 of a mask-lattice cell),
which both blurs and veils the scene behind it (the soiled-lens model of e.g. Uricar et al. 2021,
"Let's get dirty", WoodScape soiling).
The same noise makes the thin film blotchy (its thickness, so its opacity, varies at that grain);
thick mud is flat, as a defocused blot is. All compositing is in linear light (inverse sRGB, then
re-encoded)::

    out = T ((1 - beta) I + beta blur(I)) + a (1 - 4 d a T) C,   a = 1 - T,  beta = g a

with T = prod(1 - alpha_i) the debris transmittance, C the mud colour and d the rim darkening. Where
the film, dilated by MARGIN px, comes within RAMP of 1 - OPAQUE the transmittance ramps to 0 (the
mask includes the ramp), and every pixel within MARGIN px of one at M >= 1 - OPAQUE shows the flat
mud colour. T, beta and the debris term are smooth at the mask lattice's stride, so they are
composed there, with the blurred scene sampled at the lattice points, and upsampled bilinearly as
the mask is: per pixel only ``(1 - M) I`` plus that layer (``T (1 - beta)`` is ``1 - M`` exactly).

Mask: M is the share of the pixel's signal that is no longer the sharp scene point behind it,
``M = 1 - T (1 - beta)``: the debris plus the scattered light. M = 1 hides the scene (nothing of it is
left there, not even scattered light: where M >= 0.995 the film is opaque); M == 0 outside every
splash, where the frame is bit-identical.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import last_result, new_noise_seed, scratch
from corruptkit.camera._blobs import _TINY, _cubic_matrix, area_guess, blob_fields, blob_geometry, check_blobs, draw_blobs, solve_scale
from corruptkit.camera._ops import LINEAR_LEVELS, _encode_table, decode_lut16, encode_code16_into
from corruptkit.params import Int, Num, Records, Seq
from corruptkit.mode import Mode
from corruptkit.registry import register_mode
from corruptkit.rng import make_rng

#: Number of occluders (inclusive), sizes (fraction of the diagonal at scale 1), aspect, peak alpha
#: (clipped at 1: about 40 % of the splashes are opaque mud, the rest thinner films).
N_OCCLUDERS = (2, 4)
SIZE, ASPECT, PEAK = (0.5, 1.0), (0.45, 1.0), (0.8, 1.15)
#: Soft edge width (in units of the level-set value) and the largest scale.
EDGE = 0.35
SCALE_MAX = 6.0
#: Debris colours (8-bit sRGB): a blend between dark grey and mud brown, at a drawn brightness.
GREY, BROWN, BRIGHTNESS = (62.0, 60.0, 58.0), (112.0, 84.0, 56.0), (0.5, 1.3)
#: Rim darkening (fraction of the colour removed where the film is half opaque).
DARKENING = (0.3, 0.6)
#: Outline: roughness (noise amplitude in level-set units) and grain (noise cell, fraction of the axis).
ROUGHNESS, OUTLINE_CELL = (0.3, 0.6), 0.12
#: Scattering: share g of the transmitted light scattered per unit alpha, and the scatter blur's
#: standard deviation as a fraction of the frame diagonal.
SCATTER, SCATTER_SIGMA = (0.3, 0.7), (0.006, 0.02)
#: Where M >= 1 - OPAQUE the mask calls the scene lost: the transmittance ramps to 0 where the film,
#: dilated by MARGIN px, is within RAMP of that (a film passing < 2 % of the light is taken as opaque).
OPAQUE, RAMP = 0.005, 0.03
#: ... and every pixel within MARGIN px of such a pixel is opaque (the 7 x 7 neighbourhood that the
#: leakage measure of corruptkit.fidelity reads).
MARGIN = 3
#: The severity solver's first scale, as a multiple of :func:`corruptkit.camera._blobs.area_guess`'s
#: (the solved scale over it at the training range's ends and middle and the Table II K on synthetic
#: 160 x 704 and 375 x 1242 frames: median 1.31-1.35, 5-95 % 1.04-2.0; of 1.23, 1.28 and 1.35, 1.28
#: takes the fewest steps, 3.2-3.4 lattice evaluations a solve; it sets only how many steps the
#: solver takes, not where it lands).
GUESS_FACTOR = 1.28


#: Sub-stream of ``noise_seed`` the outline grids are drawn from (a stream key: see corruptkit.rng).
_OUTLINE_STREAM = 1


def outline_noise(blobs: list[dict[str, Any]], shape: tuple[int, int], H: int, W: int, noise_seed: int) -> np.ndarray:
    """float32 (n, gh, gw): each splash's roughness times its value noise on the lattice.

    Two octaves of :func:`corruptkit.camera._blobs.value_noise` per splash (cell OUTLINE_CELL x its
    axis) from one stream, with every grid drawn in one call (the same values as one draw per grid,
    in the same order) and value_noise's arithmetic: the same bytes for less call overhead."""
    diag = math.hypot(H, W)
    gh, gw = shape
    sizes = []  # (ny, nx) of every grid, splash by splash, coarse octave first
    for b in blobs:
        for k in range(2):
            c = max(2.0, OUTLINE_CELL * b["a"] * diag / 2**k)
            sizes.append((max(2, math.ceil(H / c) + 1), max(2, math.ceil(W / c) + 1)))
    rng = make_rng([noise_seed, _OUTLINE_STREAM])  # one stream for every splash's grids (a SeedSequence costs ~20 us)
    values = rng.uniform(-1.0, 1.0, sum(ny * nx for ny, nx in sizes)).astype(np.float32)
    out = np.zeros((len(blobs), gh, gw), np.float32)
    start = 0
    for j, (ny, nx) in enumerate(sizes):
        grid = values[start : start + ny * nx].reshape(ny, nx)
        start += ny * nx
        out[j // 2] += np.float32(0.5 ** (j % 2)) * (_cubic_matrix(ny, gh) @ grid @ _cubic_matrix_t(nx, gw))
    for i, b in enumerate(blobs):
        out[i] *= np.float32(1.0 / 1.5)
        out[i] *= np.float32(b["roughness"])
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=128)
def _cubic_matrix_t(n_in: int, n_out: int) -> np.ndarray:
    """``_blobs._cubic_matrix(n_in, n_out).T`` as a contiguous read-only array (the product on a
    transposed view costs ~2 us more, the same values)."""
    m = np.ascontiguousarray(_cubic_matrix(n_in, n_out).T)
    m.setflags(write=False)
    return m


def _outline_offset(image: np.ndarray, blobs: list[dict[str, Any]], shape: tuple[int, int], noise_seed: int) -> np.ndarray:
    """float32 (n, gh, gw), read-only: ``(1 + outline_noise) / EDGE``, the part of each splash's level
    set (in edge units) that does not change with the scale, shared by the sampler and the kernel
    of one corruption: remembered for the last arguments on this thread. It is a function of the
    frame's size, never its content, so the key is exact without comparing frames
    (``_blobs.frame_memo``'s full-frame compare cost ~15 us a call) and the same array object comes
    back, which :func:`_film_at` keys on."""
    H, W = image.shape[:2]
    key = (H, W, noise_seed, tuple(shape), tuple((b["a"], b["roughness"]) for b in blobs))

    def compute() -> np.ndarray:
        offset = outline_noise(blobs, shape, H, W, noise_seed) + np.float32(1.0)
        offset *= np.float32(1.0 / EDGE)
        return offset

    return last_result("occlusion.offset", (), key, compute)


def transmittance(rho2: np.ndarray, scale: float, peaks: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(gh, gw) T = prod(1 - peak_i * smoothstep(level set_i / EDGE)) of the splashes at ``scale``:
    the level set over EDGE is ``offset - rho2 / (scale^2 EDGE)`` (``offset`` from :func:`_outline_offset`)."""
    if scale <= 0:
        return np.ones(rho2.shape[1:], np.float32)
    t = rho2 * np.float32(-1.0 / (scale * scale * EDGE))
    t += offset
    np.maximum(t, 0.0, out=t)  # (the clip as two ufuncs: np.clip's Python wrapper costs more than the work)
    np.minimum(t, 1.0, out=t)
    u = np.float32(3.0) - np.float32(2.0) * t
    t *= t
    t *= u
    t *= -peaks
    t += np.float32(1.0)
    return t.prod(axis=0)


def mask_field(T: np.ndarray, g: float) -> np.ndarray:
    """(gh, gw) M = 1 - T (1 - g (1 - T)): what is left is the sharp share of the transmitted light."""
    return 1.0 - T * (1.0 - np.float32(g) * (1.0 - T))


def film(T: np.ndarray, g: float, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """(gh, gw) the rendered transmittance and its mask field (:func:`mask_field`): ``T`` times a
    ramp that reaches 0 where the largest field of ``T`` within ``reach`` lattice steps (MARGIN px)
    comes within RAMP of 1 - OPAQUE.

    A film passing under 2 % of the light is taken as opaque, and so is a band of about MARGIN px
    around it: no scene light is left there, not even scattered, and the mask, made from this
    transmittance, says so (M = 1). The largest field within a fraction t of a step is read as
    (1 - t) f + t max(3 x 3 neighbours of f), a dilation by t steps along the lattice's bilinear
    field (a whole-step dilation would square the outlines off at the lattice's stride); it is
    monotone in f, so a thicker film never gives a higher rendered transmittance."""
    field = mask_field(T, g)
    if float(field.max()) <= 1.0 - OPAQUE - RAMP:
        return T, field  # (the ramp is 1 everywhere: thin films only)
    steps = max(1, math.ceil(reach))
    t = min(1.0, reach - (steps - 1))
    inner = field if steps == 1 else cv2.dilate(field, _square(2 * steps - 1), borderType=cv2.BORDER_REPLICATE)
    outer = cv2.dilate(field, _square(2 * steps + 1), borderType=cv2.BORDER_REPLICATE)
    # (1 - OPAQUE - (t outer + (1 - t) inner)) / RAMP in one pass, clipped to [0, 1]
    ramp = cv2.addWeighted(outer, -t / RAMP, inner, -(1.0 - t) / RAMP, (1.0 - OPAQUE) / RAMP)
    np.maximum(ramp, 0.0, out=ramp)  # (the clip as two ufuncs: np.clip's Python wrapper costs more than the work)
    np.minimum(ramp, 1.0, out=ramp)
    ramp *= T
    return ramp, mask_field(ramp, g)


@functools.cache
def _square(n: int) -> np.ndarray:
    """An n x n cv2.dilate kernel (read-only)."""
    k = np.ones((n, n), np.uint8)
    k.setflags(write=False)
    return k


def _reach(H: int, W: int, shape: tuple[int, int]) -> float:
    """MARGIN px in lattice steps on an (H, W) frame with a ``shape`` lattice (the larger of the two axes')."""
    return MARGIN * max(shape[0] / H, shape[1] / W)


def _film_at(rho2: np.ndarray, scale: float, peaks: np.ndarray, offset: np.ndarray, g: float, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`film` of the :func:`transmittance` at ``scale``, remembered for the last arguments on
    this thread (read-only arrays, :func:`last_result`): the solver's last evaluation is the
    kernel's, at the scale it returns. ``rho2`` and ``offset`` are the cached read-only arrays of the
    geometry and the outline (the same objects for the same blobs), the rest keyed exactly."""

    def compute() -> tuple[np.ndarray, np.ndarray]:
        T, field = film(transmittance(rho2, scale, peaks, offset), g, reach)
        for a in (T, field):
            a.setflags(write=False)
        return T, field

    return last_result("occlusion.film", (rho2, offset), (scale, peaks.tobytes(), g, reach), compute)


#: The scattered light is the scene this many standard deviations of the blur around the splashes.
HALO = 3.0
#: The scene blur runs on the frame reduced f-fold (f a power of 2, at most this many times the
#: blur's standard deviation: the 2 x 2 averages and the bilinear reading carry up to f^2 / 4 of its
#: variance, the Gaussian there the rest, at least 0.44 reduced px: a short kernel on few pixels).
REDUCTION = 1.5


def scene_cells(
    image: np.ndarray, shape: tuple[int, int], sigma: float, box: tuple[int, int, int, int] | None = None
) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The scene in linear light blurred and sampled at the points of a ``shape`` lattice, so that
    once upsampled bilinearly (as the mask is) it is the scene blurred by about a Gaussian of
    ``sigma`` px, or of 0.65 lattice cells where ``sigma`` is smaller than that (a finer blur sampled
    at the lattice stride would alias).

    With ``box`` (r0, r1, c0, c1) only the lattice points inside it are meant (the rest are left
    undefined), and only the frame within HALO standard deviations of it is read.

    Returns:
        the float32 (gh, gw, 3) samples (linear light, white = 1); the frame region read, decoded to
        the 16-bit linear code (``_ops.decode_lut16``, white = 65535: a uint16 (h, w, 3) per-thread
        scratch array, valid until the next call; the kernel reads the sharp scene from it); and that
        region's top-left pixel (row, column).

    The region is decoded (half the bytes of float32 for the same ``cv2.LUT`` work, and 2 x 2
    averages of 16-bit codes run twice as fast), reduced f-fold by exact 2 x 2 averages (``cv2.INTER_LINEAR``
    at scale 1/2, faster than ``cv2.INTER_AREA`` for the same mean), blurred there and read at the
    lattice points bilinearly: all in linear light (averaging sRGB codes first would dim the light
    scattered from highlights, by 1.5-3 % of the blurred scene on average on KITTI and up to 27 %
    beside them). The reduction and that reading add about f^2 / 4 px^2 of variance and the
    upsampling to pixels c^2 / 6 for a c px cell, which the Gaussian leaves out."""
    H, W = image.shape[:2]
    gh, gw = shape
    cells = (W / gw, H / gh)
    var = [max(sigma * sigma - c * c / 6.0, c * c / 4.0) for c in cells]  # what the blur on the frame must add
    r0, r1, c0, c1 = (0, H, 0, W) if box is None else box
    pad = math.ceil(HALO * math.sqrt(max(var)))
    r0, r1, c0, c1 = max(0, r0 - pad), min(H, r1 + pad), max(0, c0 - pad), min(W, c1 + pad)
    region = image[r0:r1, c0:c1]
    code = cv2.LUT(region, decode_lut16(), dst=scratch("occ.code16", region.shape, np.uint16))
    f = 1
    while 2 * f <= REDUCTION * math.sqrt(min(var)) and min(r1 - r0, c1 - c0) >= 4 * f:
        f *= 2
    small = code
    for _ in range(int(math.log2(f))):
        h, w = small.shape[:2]
        small = cv2.resize(small[: h // 2 * 2, : w // 2 * 2], (w // 2, h // 2), interpolation=cv2.INTER_LINEAR)
    # float32 linear light (cv2.GaussianBlur on float32 is 2.5x faster than on uint16)
    small = np.multiply(small, np.float32(1.0 / LINEAR_LEVELS), dtype=np.float32)
    sx, sy = (max(math.sqrt(v - f * f / 4.0) / f, 1e-3) for v in var)  # (1e-3: the 1-tap identity)
    small = cv2.GaussianBlur(small, (0, 0), sx, sigmaY=sy, borderType=cv2.BORDER_REFLECT)
    # lattice point i is frame coordinate (i + 0.5) H / gh, reduced coordinate ((i + 0.5) H / gh - r0) / f - 0.5
    to_small = np.array([[W / (gw * f), 0.0, (0.5 * W / gw - c0) / f - 0.5], [0.0, H / (gh * f), (0.5 * H / gh - r0) / f - 0.5]])
    cells3 = cv2.warpAffine(small, to_small, (gw, gh), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
    return cells3, code, (r0, c0)


@register_mode("camera/local_occlusion")
class LocalOcclusion(Mode):
    params_schema = {
        "blobs": Records(blob_fields(1.0, roughness=Num(0.0, 1.0)), min_len=1, max_len=N_OCCLUDERS[1]),
        "scale": Num(0.0, SCALE_MAX),
        "color": Seq(Num(0.0, 255.0), 3, 3),
        "darkening": Num(0.0, 1.0),
        "scatter": Num(0.0, 0.95),
        "scatter_sigma": Num(0.0, 0.1),
        "noise_seed": Int(0, 2**63 - 1),
    }

    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        H, W = image.shape[:2]
        n = int(rng.integers(N_OCCLUDERS[0], N_OCCLUDERS[1] + 1))
        blobs = draw_blobs(rng, n, size=SIZE, aspect=ASPECT, peak=PEAK)
        for b in blobs:
            b["peak"] = min(1.0, b["peak"])
            b["roughness"] = float(ROUGHNESS[0] + rng.uniform() * (ROUGHNESS[1] - ROUGHNESS[0]))
        hue, value, dark, g, sig = rng.uniform(size=5)
        k = BRIGHTNESS[0] + value * (BRIGHTNESS[1] - BRIGHTNESS[0])
        scatter = float(SCATTER[0] + g * (SCATTER[1] - SCATTER[0]))
        noise_seed = new_noise_seed(rng)
        offset = _outline_offset(image, blobs, blob_geometry(blobs, H, W)[0].shape, noise_seed)

        reach = _reach(H, W, offset.shape[1:])

        def field(rho2: np.ndarray, scale: float, peaks: np.ndarray) -> np.ndarray:
            return _film_at(rho2, scale, peaks, offset, scatter, reach)[1]

        scale = solve_scale(
            LocalOcclusion, blobs, image.shape, field, rng=rng, K_target=K_target, scale_max=SCALE_MAX, guess=area_guess(blobs, H, W, GUESS_FACTOR)
        )
        return {
            "blobs": blobs,
            "scale": scale,
            "color": [float(min(255.0, k * (gr + hue * (br - gr)))) for gr, br in zip(GREY, BROWN)],
            "darkening": float(DARKENING[0] + dark * (DARKENING[1] - DARKENING[0])),
            "scatter": scatter,
            "scatter_sigma": float(SCATTER_SIGMA[0] + sig * (SCATTER_SIGMA[1] - SCATTER_SIGMA[0])),
            "noise_seed": noise_seed,
        }

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        blobs, scale = check_blobs(params, 1.0)
        g, darkening, noise_seed = float(params["scatter"]), float(params["darkening"]), int(params["noise_seed"])
        lattice, rho2, peaks = blob_geometry(blobs, H, W)
        offset = _outline_offset(image, blobs, lattice.shape, noise_seed)
        T, field = _film_at(rho2, scale, peaks, offset, g, _reach(H, W, lattice.shape))
        mask = lattice.upsample(field)
        out = image.copy()
        boxes = lattice.supports(field)
        if not boxes:
            return out, mask
        # the film on the lattice (smooth at its stride, so upsampled bilinearly like the mask): the
        # sharp scene weighs T (1 - beta) = 1 - M; the rest is a layer of linear light, the
        # scattered scene T beta = g a T plus the debris a (1 - 4 d a T), a = 1 - T: one mud
        # colour, darker at the rim where the film is half opaque
        color = np.array([_eotf(c / 255.0) for c in params["color"]], np.float32)
        a = np.float32(1.0) - T
        film = a * T
        clear = field < _TINY  # (no debris: weight 1 and no layer, exactly)
        sharp = np.float32(1.0) - field
        sharp[clear] = 1.0
        shade = a * (np.float32(1.0) - np.float32(4.0 * darkening) * film)
        shade[clear] = 0.0
        film *= np.float32(g)
        film[clear] = 0.0
        # (per channel plane and cv2.merge: numpy broadcasting over a trailing axis of 3 costs ~10x more)
        around = (min(b[0] for b in boxes), max(b[1] for b in boxes), min(b[2] for b in boxes), max(b[3] for b in boxes))
        cells, code, origin = scene_cells(image, lattice.shape, float(params["scatter_sigma"]) * math.hypot(H, W), around)
        layer = cv2.merge([film * cells[..., c] + shade * color[c] for c in range(3)])
        sharp3 = cv2.merge([sharp, sharp, sharp])
        lost = lattice.above(field, 1.0 - OPAQUE, MARGIN)
        mud = _encode_table()[np.rint(np.float32(LINEAR_LEVELS) * color).astype(np.intp)]  # (cv2's rounding: half to even)
        # each group of splashes in its own box (the pixels between groups have M == 0)
        for box in boxes:
            _render(image, code, origin, out, mask, box, sharp3, layer, mud, lost)
        return out, mask


def _eotf(v: float) -> float:
    """:func:`corruptkit.camera._ops.srgb_eotf` of one value, in plain floats (numpy's costs ~15 us
    for the three of a colour)."""
    return v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4


#: The MARGIN neighbourhood as a cv2.dilate kernel.
_MARGIN_KERNEL = np.ones((2 * MARGIN + 1, 2 * MARGIN + 1), np.uint8)


def _render(
    image: np.ndarray, code: np.ndarray, origin: tuple[int, int], out: np.ndarray, mask: np.ndarray, box: tuple[int, int, int, int],
    sharp3: np.ndarray, layer: np.ndarray, mud: np.ndarray, lost: tuple[int, int, int, int] | None,
) -> None:
    """Composite the film over one (r0, r1, c0, c1) box of ``out`` (uint8 (H, W, 3), written in place):
    ``image`` the frame, ``code`` a region of it holding the box as 16-bit linear codes, with its
    top-left pixel at ``origin`` (from :func:`scene_cells`), ``mask`` the (H, W) mask, ``sharp3`` (gh, gw, 3) the weight of the sharp
    scene on the lattice (three equal channels) and ``layer`` (gh, gw, 3) the film's linear light,
    both upsampled as the mask is; ``mud`` the uint8 (3,) mud colour and ``lost`` a box holding every
    pixel within MARGIN px of one at M >= 1 - OPAQUE (None: there is none): those show the flat mud."""
    H, W = mask.shape
    r0, r1, c0, c1 = box
    h, w = r1 - r0, c1 - c0
    gh, gw = sharp3.shape[:2]
    # box pixel (x, y) is frame pixel (x + c0, y + r0), read at lattice coordinate (u + 0.5) gw / W - 0.5,
    # as cv2.resize maps it
    to_lattice = np.array([[gw / W, 0.0, (c0 + 0.5) * gw / W - 0.5], [0.0, gh / H, (r0 + 0.5) * gh / H - 0.5]])

    def upsampled(field: np.ndarray, slot: str) -> np.ndarray:
        return cv2.warpAffine(field, to_lattice, (w, h), dst=scratch(slot, (h, w, 3), np.float32),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)

    # in linear light: the sharp scene times its weight, plus the layer; on the 16-bit linear code of
    # corruptkit.camera._ops.encode_srgb, rounded in one cv2.addWeighted
    src = image[r0:r1, c0:c1]
    y0, x0 = r0 - origin[0], c0 - origin[1]
    # (uint16 times float32 into float32, as fast as float32 times float32, in place: one buffer
    # fewer for the cache)
    weight = upsampled(sharp3, "occ.sharp")
    lin = cv2.multiply(code[y0 : y0 + h, x0 : x0 + w], weight, dst=weight, dtype=cv2.CV_32F)
    codes = cv2.addWeighted(lin, 1.0, upsampled(layer, "occ.layer"), float(LINEAR_LEVELS), 0.0,
                            dst=scratch("occ.codes", (h, w, 3), np.uint16), dtype=cv2.CV_16U)
    dst = out[r0:r1, c0:c1]
    encode_code16_into(codes, dst)
    m = mask[r0:r1, c0:c1]
    if lost is not None and lost[0] < r1 and r0 < lost[1] and lost[2] < c1 and c0 < lost[3]:
        # nothing of the scene within MARGIN px of a pixel the mask calls lost (the 7 x 7
        # neighbourhood corruptkit.fidelity's leakage reads): the flat mud of a thick blot. The
        # lost pixels are looked for MARGIN px beyond the box too (on small frames a lattice cell,
        # the least gap between boxes, is narrower than that)
        e0, e1, f0, f1 = max(lost[0], r0 - MARGIN), min(lost[1], r1 + MARGIN), max(lost[2], c0 - MARGIN), min(lost[3], c1 + MARGIN)
        # (numpy's comparison: cv2.compare reads a 1 x 1 array as a scalar and returns 4 x 1)
        hit = cv2.dilate(np.greater_equal(mask[e0:e1, f0:f1], np.float32(1.0 - OPAQUE)).view(np.uint8), _MARGIN_KERNEL)
        a0, a1, b0, b1 = max(e0, r0), min(e1, r1), max(f0, c0), min(f1, c1)
        if a0 < a1 and b0 < b1:
            hit = hit[a0 - e0 : a1 - e0, b0 - f0 : b1 - f0]
            cv2.copyTo(cv2.repeat(mud.reshape(1, 1, 3), a1 - a0, b1 - b0), hit, dst[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0])
    # and M == 0: the frame as it was (bit-identical; cv2.copyTo writes into the view in place)
    cv2.copyTo(src, np.equal(m, 0.0).view(np.uint8), dst)
