"""Camera ``local_occlusion``: 2-4 alpha-blended elliptical occluders (mud, debris) on the lens.

Physical fault: foreign matter sticks to the lens or windscreen in front of it. Being far out of
focus, each splash shows as a soft-edged ellipse of its own colour (brown-grey mud of drawn
brightness, with a blotchy texture) that is opaque in its middle, darker at its rim where the film
is thickest and refracts light away (edge darkening), and fades out over a soft edge. Splashes
composite over the scene and over each other with the usual "over" operator.

Mask: M is the total alpha (opacity) of the debris over the pixel, ``1 - prod(1 - alpha_i)``, with
alpha_i = peak_i * profile_i; the output is ``I (1 - M) + C`` with C the premultiplied debris
colour (in 8-bit fixed point), so M = 1 hides the scene and M == 0 leaves the pixel untouched.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from corruptkit.camera._blobs import blob_geometry, check_blobs, draw_blobs, plateau, solve_scale
from corruptkit._kernels import new_noise_seed, scratch, uniform_field
from corruptkit.camera._ops import gray3
from corruptkit.registry import register_mode

#: Number of occluders (inclusive), sizes (fraction of the diagonal at scale 1), aspect, peak alpha.
N_OCCLUDERS = (2, 4)
SIZE, ASPECT, PEAK = (0.5, 1.0), (0.45, 1.0), (0.75, 1.0)
#: Soft edge width (fraction of rho^2) and the largest scale (the smallest occluder spans the frame).
EDGE = 0.35
SCALE_MAX = 6.0
#: Debris colours: a blend between dark grey and mud brown (RGB), at a drawn brightness.
GREY, BROWN, BRIGHTNESS = (62.0, 60.0, 58.0), (112.0, 84.0, 56.0), (0.5, 1.3)
#: Rim darkening (fraction of the colour removed where the alpha is halfway) and texture depth.
DARKENING, TEXTURE = (0.3, 0.6), 0.25


def alphas(rho2: np.ndarray, scale: float, peaks: np.ndarray) -> np.ndarray:
    """(n, gh, gw) per-occluder alpha on the lattice."""
    f = plateau(rho2, scale, EDGE)
    f *= peaks
    return f


def occlusion_mask_field(rho2: np.ndarray, scale: float, peaks: np.ndarray) -> np.ndarray:
    """(gh, gw) total alpha 1 - prod(1 - alpha_i) on the lattice."""
    a = alphas(rho2, scale, peaks)
    np.subtract(1.0, a, out=a)
    return 1.0 - a.prod(axis=0)


@register_mode("camera/local_occlusion")
class LocalOcclusion:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        n = int(rng.integers(N_OCCLUDERS[0], N_OCCLUDERS[1] + 1))
        blobs = draw_blobs(rng, n, size=SIZE, aspect=ASPECT, peak=PEAK)
        for b in blobs:
            hue, value, dark = rng.uniform(size=3)
            k = BRIGHTNESS[0] + value * (BRIGHTNESS[1] - BRIGHTNESS[0])
            b["color"] = [float(k * (g + hue * (m - g))) for g, m in zip(GREY, BROWN)]
            b["darkening"] = float(DARKENING[0] + dark * (DARKENING[1] - DARKENING[0]))
        scale = solve_scale(LocalOcclusion, blobs, image.shape, occlusion_mask_field, rng=rng, K_target=K_target, scale_max=SCALE_MAX)
        return {"blobs": blobs, "scale": scale, "noise_seed": new_noise_seed(rng)}

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        blobs, scale = check_blobs(params, 1.0)
        lattice, rho2, peaks = blob_geometry(blobs, H, W)
        profile = plateau(rho2, scale, EDGE)
        gh, gw = lattice.shape
        # composite on the lattice: T = prod(1 - alpha_i), C = premultiplied colour, back to front
        T = np.ones((gh, gw), np.float32)
        C = np.zeros((gh, gw, 3), np.float32)
        texture = 1.0 + TEXTURE * (uniform_field((gh, gw), int(params["noise_seed"])) * np.float32(1.0 / 255.0) - 0.5)
        for b, f, p in zip(blobs, profile, peaks[:, 0, 0]):
            alpha = f * p
            shade = (1.0 - float(b["darkening"]) * 4.0 * f * (1.0 - f)) * texture * alpha
            C *= (1.0 - alpha)[..., None]
            C += shade[..., None] * np.asarray(b["color"], np.float32)
            T *= 1.0 - alpha
        field = 1.0 - T
        mask = lattice.upsample(field)
        out = image.copy()
        box = lattice.support(field)
        if box is None:
            return out, mask
        r0, r1, c0, c1 = box
        # 8-bit fixed point: the scene keeps (1 - M) in 1/255 steps (exactly 1 where M == 0), the
        # premultiplied colour is upsampled like the mask (exact zeros where M == 0), saturating add
        C8 = cv2.convertScaleAbs(C)
        color = C8 if C8.shape[:2] == (H, W) else cv2.resize(C8, (W, H), interpolation=cv2.INTER_LINEAR, dst=scratch("occ.color", (H, W, 3), np.uint8))
        m = mask[r0:r1, c0:c1]
        keep = scratch("occ.keep", m.shape, np.float32)
        np.subtract(1.0, m, out=keep)
        keep8 = gray3(cv2.convertScaleAbs(keep, alpha=255.0, dst=scratch("occ.keep8", m.shape, np.uint8)), slot="occ.keep3")
        sub = image[r0:r1, c0:c1]
        scene = cv2.multiply(sub, keep8, scale=1.0 / 255.0, dst=scratch("occ.scene", sub.shape, np.uint8))
        cv2.add(scene, color[r0:r1, c0:c1], dst=out[r0:r1, c0:c1])
        return out, mask
