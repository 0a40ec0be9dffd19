"""Camera ``local_occlusion``: 2-4 splashes of mud or debris on the lens, opaque cores and scattering films.

Physical fault: foreign matter sticks to the lens or windscreen in front of it. Being far out of
focus, the splashes of one event show as soft-edged blots of one mud colour (brown-grey, of drawn
brightness), opaque where the film is thick, darker at the rim where it thins and refracts light
away (edge darkening). Each outline is irregular: the splash is the level set
``1 - rho^2 + roughness * n`` of an elliptical bump plus fractal value noise n, whose grain is a
fixed fraction of the splash's axis (the same at every image resolution, and fixed as the splash
grows with K). Where the film is thin it is semi-transparent and *scatters*: of the light it
transmits, a share beta = g * alpha is forward-scattered, i.e. gathered from around the pixel (the
scene blurred over a drawn fraction of the frame diagonal), which both blurs and veils the scene
behind it (the soiled-lens model of e.g. Uricar et al. 2021, "Let's get dirty", WoodScape soiling).
The same noise makes the thin film blotchy (its thickness, so its opacity, varies at that grain);
thick mud is flat, as a defocused blot is. All compositing is in linear light (inverse sRGB, then
re-encoded)::

    out = T ((1 - beta) I + beta blur(I)) + a (1 - 4 d a T) C,   a = 1 - T,  beta = g a

with T = prod(1 - alpha_i) the debris transmittance, C the mud colour and d the rim darkening. Where
M comes within RAMP of 1 - OPAQUE the rendered transmittance ramps to 0, and it is 0 within MARGIN
px of any pixel at M >= 1 - OPAQUE.

Mask: M is the share of the pixel's signal that is no longer the sharp scene point behind it,
``M = 1 - T (1 - beta)``: the debris plus the scattered light. M = 1 hides the scene (nothing of it is
left there, not even scattered light: where M >= 0.995 the film is opaque); M == 0 outside every
splash, where the frame is bit-identical.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import new_noise_seed, scratch
from corruptkit.camera._blobs import _TINY, area_guess, blob_fields, blob_geometry, check_blobs, draw_blobs, frame_memo, solve_scale, value_noise
from corruptkit.camera._ops import decode_lut, encode_srgb_into, gray3, srgb_eotf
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
#: Thin-film texture: relative depth and grain (noise cell as a fraction of the mean splash axis).
TEXTURE, TEXTURE_CELL = 0.3, 0.05
#: Where M >= 1 - OPAQUE the mask calls the scene lost: the rendered transmittance ramps to 0 over
#: the last RAMP of M below that (a film passing < 2 % of the light is taken as opaque).
OPAQUE, RAMP = 0.005, 0.03
#: ... and every pixel within MARGIN px of such a pixel is opaque (the 7 x 7 neighbourhood that the
#: leakage measure of corruptkit.fidelity reads).
MARGIN = 3
#: The severity solver's first scale, as a multiple of :func:`corruptkit.camera._blobs.area_guess`'s
#: (the median ratio of the solved scale to it over the training range on synthetic and real frames
#: is 1.23, 5-95 % 1.06-1.47; it sets only how many steps the solver takes, not where it lands).
GUESS_FACTOR = 1.23


#: Sub-stream of ``noise_seed`` the outline grids are drawn from (a stream key: see corruptkit.rng).
_OUTLINE_STREAM = 1


def outline_noise(blobs: list[dict[str, Any]], shape: tuple[int, int], H: int, W: int, noise_seed: int) -> np.ndarray:
    """float32 (n, gh, gw): each splash's roughness times its value noise on the lattice."""
    diag = math.hypot(H, W)
    out = np.empty((len(blobs), *shape), np.float32)
    rng = make_rng([noise_seed, _OUTLINE_STREAM])  # one stream for every splash's grids (a SeedSequence costs ~20 us)
    for i, b in enumerate(blobs):
        out[i] = value_noise(shape, H, W, OUTLINE_CELL * b["a"] * diag, rng)
        out[i] *= np.float32(b["roughness"])
    out.setflags(write=False)
    return out


def _outline_noise(image: np.ndarray, blobs: list[dict[str, Any]], shape: tuple[int, int], noise_seed: int) -> np.ndarray:
    """:func:`outline_noise`, shared by the sampler and the kernel of one frame (read-only)."""
    H, W = image.shape[:2]
    key = ("occ.outline", noise_seed, tuple(shape), tuple((b["a"], b["roughness"]) for b in blobs))
    return frame_memo(image, key, lambda: outline_noise(blobs, shape, H, W, noise_seed))


def transmittance(rho2: np.ndarray, scale: float, peaks: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """(gh, gw) T = prod(1 - peak_i * smoothstep(level set_i / EDGE)) of the splashes at ``scale``."""
    if scale <= 0:
        return np.ones(rho2.shape[1:], np.float32)
    t = rho2 * np.float32(-1.0 / (scale * scale))
    t += np.float32(1.0)
    t += noise
    t *= np.float32(1.0 / EDGE)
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


def _scatter_blur(linear: np.ndarray, sigma: float) -> np.ndarray:
    """(h, w, 3), the dtype of ``linear``: the box blurred by a Gaussian of ``sigma`` px (computed at
    reduced size; then a per-thread scratch array, valid until the next call)."""
    h, w = linear.shape[:2]
    if sigma <= 0:
        return linear.copy()
    f = max(1, min(int(sigma // 2), h, w))
    if f > 1:
        # an exact integer reduction (the fast INTER_AREA path); the last h mod f rows and w mod f
        # columns are left out of it and read from their neighbours on the way back up
        small = cv2.resize(linear[: h // f * f, : w // f * f], (w // f, h // f), interpolation=cv2.INTER_AREA)
    else:
        small = linear
    small = cv2.GaussianBlur(small, (0, 0), sigma / f, borderType=cv2.BORDER_REFLECT)
    if f > 1:
        small = cv2.warpAffine(
            small, np.array([[1.0 / f, 0, 0.5 / f - 0.5], [0, 1.0 / f, 0.5 / f - 0.5]], np.float32), (w, h), dst=scratch("occ.blur", linear.shape, linear.dtype),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE,
        )
    return small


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
        noise = _outline_noise(image, blobs, blob_geometry(blobs, H, W)[0].shape, noise_seed)

        def field(rho2: np.ndarray, scale: float, peaks: np.ndarray) -> np.ndarray:
            return mask_field(transmittance(rho2, scale, peaks, noise), scatter)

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
        g, noise_seed = float(params["scatter"]), int(params["noise_seed"])
        lattice, rho2, peaks = blob_geometry(blobs, H, W)
        T = transmittance(rho2, scale, peaks, _outline_noise(image, blobs, lattice.shape, noise_seed))
        field = mask_field(T, g)
        mask = lattice.upsample(field)
        out = image.copy()
        box = lattice.support(field)
        if box is None:
            return out, mask
        # rendered transmittance: 1 exactly where there is no debris, and ramped to 0 as M nears
        # 1 - OPAQUE, so that where the mask calls the scene lost the film is opaque
        T[(1.0 - T < _TINY) | (field < _TINY)] = 1.0
        r0, r1, c0, c1 = box
        # (frame-sized temporaries in per-thread scratch arrays: fresh ones cost more in page faults)
        Tfull = T if T.shape == (H, W) else cv2.resize(T, (W, H), dst=scratch("occ.Tfull", (H, W), np.float32), interpolation=cv2.INTER_LINEAR)
        Tpx = scratch("occ.T", (r1 - r0, c1 - c0), np.float32)
        np.copyto(Tpx, Tfull[r0:r1, c0:c1])
        m = mask[r0:r1, c0:c1]
        if float(field.max()) > 1.0 - OPAQUE - RAMP:
            # the largest M within MARGIN px: every pixel near one the mask calls lost is opaque
            # too, so no neighbourhood of a lost pixel holds scene light
            near = cv2.dilate(m, np.ones((2 * MARGIN + 1, 2 * MARGIN + 1), np.uint8), dst=scratch("occ.near", m.shape, np.float32), borderType=cv2.BORDER_REPLICATE)
            ramp = np.subtract(np.float32(1.0 - OPAQUE), near, out=near)
            ramp *= np.float32(1.0 / RAMP)
            np.clip(ramp, 0.0, 1.0, out=ramp)
            ramp[m == 0] = 1.0  # (never where M == 0: those pixels stay untouched)
            Tpx *= ramp
        # per pixel: the sharp and the scattered scene weigh T (1 - beta) and T beta, beta = g (1 - T);
        # the debris a (1 - 4 d a T), a = 1 - T: one mud colour, darker at the rim where the film
        # is half opaque
        alpha = np.subtract(np.float32(1.0), Tpx, out=scratch("occ.alpha", Tpx.shape, np.float32))
        film = np.multiply(alpha, Tpx, out=scratch("occ.film", Tpx.shape, np.float32))  # a T
        w_blur = np.multiply(film, np.float32(g), out=scratch("occ.wblur", Tpx.shape, np.float32))
        w_sharp = np.subtract(Tpx, w_blur, out=Tpx)
        film *= alpha
        film *= np.float32(-4.0 * float(params["darkening"]))
        shade = np.add(alpha, film, out=alpha)  # a - 4 d a^2 T
        color = srgb_eotf(np.asarray(params["color"], np.float64) / 255.0)
        sub = image[r0:r1, c0:c1]
        linear = cv2.LUT(sub, decode_lut(), dst=scratch("occ.lin", sub.shape, np.float32))
        blurred = _scatter_blur(linear, float(params["scatter_sigma"]) * math.hypot(H, W))
        cv2.multiply(linear, gray3(w_sharp, slot="occ.ws"), dst=linear)
        cv2.accumulateProduct(blurred, gray3(w_blur, slot="occ.wb"), linear)
        # shade x colour per channel (cv2.transform with a 3 x 1 matrix takes 3x as long)
        debris = cv2.multiply(gray3(shade, slot="occ.shade"), (*color.astype(np.float32).tolist(), 0.0), dst=blurred)
        cv2.add(linear, debris, dst=linear)
        # no debris: the weights are exactly (1, 0) and the shade 0, so encode(decode(I)) == I
        encode_srgb_into(linear, out[r0:r1, c0:c1])
        return out, mask
