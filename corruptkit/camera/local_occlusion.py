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

from corruptkit._kernels import last_result, new_noise_seed, scratch
from corruptkit.camera._blobs import _TINY, area_guess, blob_fields, blob_geometry, check_blobs, draw_blobs, solve_scale, value_noise
from corruptkit.camera._ops import LINEAR_LEVELS, decode_lut, encode_code16_into, srgb_eotf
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
    """:func:`outline_noise`, shared by the sampler and the kernel of one corruption (read-only):
    remembered for the last arguments on this thread. The noise is a function of the frame's size,
    never its content, so the key is exact without comparing frames (``_blobs.frame_memo``'s
    full-frame compare cost ~15 us a call) and the same array object comes back, which
    :func:`_transmittance_at` keys on."""
    H, W = image.shape[:2]
    key = (H, W, noise_seed, tuple(shape), tuple((b["a"], b["roughness"]) for b in blobs))
    return last_result("occlusion.outline", (), key, lambda: outline_noise(blobs, shape, H, W, noise_seed))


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



def _transmittance_at(rho2: np.ndarray, scale: float, peaks: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """:func:`transmittance`, remembered for the last arguments on this thread (read-only,
    :func:`last_result`): the solver's last evaluation is the kernel's, at the scale it returns.
    ``rho2`` and ``noise`` are the cached read-only arrays of the geometry and the outline (the same
    objects for the same blobs), the rest keyed exactly."""
    return last_result("occlusion.T", (rho2, noise), (scale, peaks.tobytes()), lambda: transmittance(rho2, scale, peaks, noise))


def mask_field(T: np.ndarray, g: float) -> np.ndarray:
    """(gh, gw) M = 1 - T (1 - g (1 - T)): what is left is the sharp share of the transmitted light."""
    return 1.0 - T * (1.0 - np.float32(g) * (1.0 - T))


#: The scatter blur runs on the frame reduced f-fold, f chosen so that the Gaussian there has about
#: this standard deviation in reduced pixels (a short kernel on few pixels).
SMALL_SIGMA = 1.2
#: ... and reads the scene this many standard deviations around each box (a splash scatters the
#: light of the scene beside it, not a mirror image of its own box).
HALO = 3.0


def _scatter_blur(image: np.ndarray, box: tuple[int, int, int, int], sigma: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The scene in linear light over ``box`` (r0, r1, c0, c1) of the uint8 frame, sharp and blurred
    by a Gaussian of ``sigma`` px: two lists of three float32 (r1 - r0, c1 - c0) planes (R, G, B;
    per-thread scratch arrays, valid until the next call).

    The frame around the box (HALO sigma, inside the frame) is decoded, averaged f x f
    (``cv2.INTER_AREA``, an exact integer reduction), blurred there and interpolated back
    bilinearly: the box average and the bilinear step add (f^2 / 12 + f^2 / 6) px^2 of variance,
    which the reduced Gaussian leaves out, so the whole is a blur of variance sigma^2. Planes, not
    interleaved pixels: the per-pixel weights of :func:`_render` then apply without a 3-channel copy."""
    H, W = image.shape[:2]
    r0, r1, c0, c1 = box
    h, w = r1 - r0, c1 - c0
    pad = int(math.ceil(HALO * sigma))
    R0, R1, C0, C1 = max(0, r0 - pad), min(H, r1 + pad), max(0, c0 - pad), min(W, c1 + pad)
    region = image[R0:R1, C0:C1]
    linear = cv2.LUT(region, decode_lut(), dst=scratch("occ.halo", region.shape, np.float32))
    hh, ww = linear.shape[:2]
    # (every temporary in one per-thread scratch block: fresh arrays cost more in page faults
    # than the arithmetic on them; cv2.mixChannels fills given planes, cv2.split allocates)
    planes = scratch("occ.planes", (6, h, w), np.float32)
    sharp = list(planes[:3])
    cv2.mixChannels([linear[r0 - R0 : r1 - R0, c0 - C0 : c1 - C0]], sharp, [0, 0, 1, 1, 2, 2])
    f = max(1, min(int(sigma / SMALL_SIGMA), hh, ww))
    if f == 1:
        whole = cv2.GaussianBlur(linear, (0, 0), max(sigma, 1e-3), borderType=cv2.BORDER_REFLECT)
        return sharp, list(cv2.split(whole[r0 - R0 : r1 - R0, c0 - C0 : c1 - C0], list(planes[3:])))
    # (the last hh mod f rows and ww mod f columns are left out of the reduction and read from
    # their neighbours on the way back up)
    small = cv2.resize(linear[: hh // f * f, : ww // f * f], (ww // f, hh // f), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), math.sqrt(max(sigma * sigma - f * f / 4.0, 0.0)) / f, borderType=cv2.BORDER_REFLECT)
    # box pixel (x, y) is region pixel (x + c0 - C0, y + r0 - R0), at reduced coordinate (u + 0.5) / f - 0.5
    back = np.array([[1.0 / f, 0, (c0 - C0 + 0.5) / f - 0.5], [0, 1.0 / f, (r0 - R0 + 0.5) / f - 0.5]], np.float32)
    blurred: list[np.ndarray] = [
        cv2.warpAffine(plane, back, (w, h), dst=planes[3 + c], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        for c, plane in enumerate(cv2.split(small, list(scratch("occ.small", (3, *small.shape[:2]), np.float32))))
    ]
    return sharp, blurred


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
            return mask_field(_transmittance_at(rho2, scale, peaks, noise), scatter)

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
        T = _transmittance_at(rho2, scale, peaks, _outline_noise(image, blobs, lattice.shape, noise_seed))
        field = mask_field(T, g)
        T = T.copy()  # (the rendered transmittance is edited below)
        mask = lattice.upsample(field)
        out = image.copy()
        boxes = lattice.supports(field)
        if not boxes:
            return out, mask
        # rendered transmittance: 1 exactly where there is no debris, and ramped to 0 as M nears
        # 1 - OPAQUE, so that where the mask calls the scene lost the film is opaque
        T[(1.0 - T < _TINY) | (field < _TINY)] = 1.0
        # (frame-sized temporaries in per-thread scratch arrays: fresh ones cost more in page faults;
        # _render edits each box of Tfull in place)
        Tfull = T if T.shape == (H, W) else cv2.resize(T, (W, H), dst=scratch("occ.Tfull", (H, W), np.float32), interpolation=cv2.INTER_LINEAR)
        # the pixels the ramp can touch: M above 1 - OPAQUE - RAMP, and MARGIN px around them
        near = lattice.above(field, 1.0 - OPAQUE - RAMP, MARGIN)
        color = srgb_eotf(np.asarray(params["color"], np.float64) / 255.0).astype(np.float32).tolist()
        sigma = float(params["scatter_sigma"]) * math.hypot(H, W)
        # each group of splashes in its own box (the pixels between groups have M == 0)
        for r0, r1, c0, c1 in boxes:
            ramp = None
            if near is not None and near[0] < r1 and r0 < near[1] and near[2] < c1 and c0 < near[3]:
                ramp = (max(near[0], r0) - r0, min(near[1], r1) - r0, max(near[2], c0) - c0, min(near[3], c1) - c0)
            sharp, blurred = _scatter_blur(image, (r0, r1, c0, c1), sigma)
            _render(sharp, blurred, Tfull[r0:r1, c0:c1], mask[r0:r1, c0:c1], out[r0:r1, c0:c1], g, float(params["darkening"]), color, ramp)
        return out, mask


#: The MARGIN neighbourhood as a cv2.dilate kernel.
_MARGIN_KERNEL = np.ones((2 * MARGIN + 1, 2 * MARGIN + 1), np.uint8)


def _render(
    sharp: list[np.ndarray], blurred: list[np.ndarray], T: np.ndarray, m: np.ndarray, dst: np.ndarray, g: float, darkening: float, color: list[float],
    ramp_box: tuple[int, int, int, int] | None,
) -> None:
    """Composite the debris over one box: ``sharp`` and ``blurred`` the box in linear light (three
    float32 (h, w) planes each, from :func:`_scatter_blur`; ``sharp`` is overwritten), ``T`` (h, w)
    its transmittance (overwritten: the kernel's own scratch box) and ``m`` its mask, ``dst`` the uint8 (h, w, 3) output box (written);
    ``ramp_box`` (r0, r1, c0, c1) within the box: where M may exceed 1 - OPAQUE - RAMP, with
    MARGIN px around (there the ramp and margin apply; None: nowhere)."""
    Tpx = T  # (edited in place: the boxes of one frame are disjoint)
    alpha, film, w_blur = scratch("occ.weights", (3, *T.shape), np.float32)
    if ramp_box is not None:
        # the largest M within MARGIN px: every pixel near one the mask calls lost is opaque too,
        # so no neighbourhood of a lost pixel holds scene light (every pixel above the ramp's
        # start and its MARGIN neighbourhood lie in ramp_box: the dilation there is the box's)
        a0, a1, b0, b1 = ramp_box
        mr = m[a0:a1, b0:b1]
        near = cv2.dilate(mr, _MARGIN_KERNEL, dst=scratch("occ.near", mr.shape, np.float32), borderType=cv2.BORDER_REPLICATE)
        ramp = np.subtract(np.float32(1.0 - OPAQUE), near, out=near)
        ramp *= np.float32(1.0 / RAMP)
        np.maximum(ramp, 0.0, out=ramp)  # (the clip as two ufuncs: np.clip's Python wrapper costs more than the work)
        np.minimum(ramp, 1.0, out=ramp)
        ramp[mr == 0] = 1.0  # (never where M == 0: those pixels stay untouched)
        Tpx[a0:a1, b0:b1] *= ramp
    # per pixel: the sharp and the scattered scene weigh T (1 - beta) and T beta, beta = g (1 - T);
    # the debris a (1 - 4 d a T), a = 1 - T: one mud colour, darker at the rim where the film
    # is half opaque
    np.subtract(np.float32(1.0), Tpx, out=alpha)
    np.multiply(alpha, Tpx, out=film)  # a T
    np.multiply(film, np.float32(g), out=w_blur)
    w_sharp = np.subtract(Tpx, w_blur, out=Tpx)
    film *= alpha
    film *= np.float32(-4.0 * darkening)
    shade = np.add(alpha, film, out=alpha)  # a - 4 d a^2 T
    # per channel, on the 16-bit linear code of corruptkit.camera._ops.encode_srgb: sharp and
    # scattered scene, then the debris added and the code rounded in one cv2.addWeighted; no
    # debris: the weights are exactly (1, 0) and the shade 0, so encode(decode(I)) == I
    codes = scratch("occ.codes", (3, *T.shape), np.uint16)
    for c in range(3):
        lin = cv2.multiply(sharp[c], w_sharp, dst=sharp[c])
        cv2.accumulateProduct(blurred[c], w_blur, lin)
        cv2.addWeighted(lin, float(LINEAR_LEVELS), shade, float(LINEAR_LEVELS) * color[c], 0.0, dst=codes[c], dtype=cv2.CV_16U)
    encode_code16_into(cv2.merge(list(codes), dst=scratch("occ.code", (*T.shape, 3), np.uint16)), dst)
