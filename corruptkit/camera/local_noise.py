"""Camera ``local_noise``: 2-6 soft patches of low-light sensor noise (photon shot + read-out).

Physical fault: parts of the sensor run at a high analogue gain (a hot, badly lit or failing region),
so their pixels carry the heteroscedastic noise of a low-light exposure: Poisson photon noise, whose
variance grows with the signal, plus signal-independent Gaussian read-out noise. With the usual
Gaussian approximation of the Poisson term (Foi et al., 2008) the full-strength noise at intensity I
(0-255) has standard deviation ``sigma(I) = sqrt(shot**2 * I / 255 + read**2)``; the mode draws the
mix of the two (``shot``, ``read``) and adds ``M * sigma(I) * z`` per channel, z standard normal.

Mask: M is the local noise amplitude relative to that full-strength noise; inside a patch it is the
patch's peak, it falls off with a smoothstep over the patch's soft edge, and overlapping patches add
in variance (M = sqrt(sum of squares), clipped at 1). M == 0 outside every patch.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from corruptkit.camera._blobs import blob_geometry, check_blobs, draw_blobs, plateau, solve_scale
from corruptkit._kernels import new_noise_seed, noise_field8, scratch
from corruptkit.camera._ops import gray3
from corruptkit.registry import register_mode

#: Number of patches (inclusive), sizes (semi-axes, fraction of the frame diagonal at scale 1),
#: aspect ratios and peak amplitudes of the patches.
N_PATCHES = (2, 6)
SIZE, ASPECT, PEAK = (0.5, 1.0), (0.45, 1.0), (0.7, 1.0)
#: Width of the soft edge, as a fraction of rho^2 (0.6: the outer ~37 % of the radius fades out).
EDGE = 0.6
#: Largest scale: the smallest patch then spans more than the frame.
SCALE_MAX = 6.0
#: Full-strength noise standard deviations in 8-bit levels: photon noise at I = 255, read-out noise.
SHOT, READ = (30.0, 55.0), (8.0, 22.0)


def noise_mask_field(rho2: np.ndarray, scale: float, peaks: np.ndarray) -> np.ndarray:
    """(n, gh, gw) squared radii at scale 1 -> (gh, gw) noise amplitude on the lattice."""
    f = plateau(rho2, scale, EDGE)
    f *= peaks
    f *= f
    m = np.sqrt(f.sum(axis=0))
    return np.minimum(m, 1.0, out=m)


def sigma_lut(shot: float, read: float) -> np.ndarray:
    """(1, 256, 1) float32: the full-strength noise standard deviation at each 8-bit intensity."""
    level = np.arange(256, dtype=np.float64)
    return np.sqrt(shot * shot * level / 255.0 + read * read).astype(np.float32).reshape(1, 256, 1)


@register_mode("camera/local_noise")
class LocalNoise:
    @staticmethod
    def sample(image: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        n = int(rng.integers(N_PATCHES[0], N_PATCHES[1] + 1))
        blobs = draw_blobs(rng, n, size=SIZE, aspect=ASPECT, peak=PEAK)
        shot = float(rng.uniform(*SHOT))
        read = float(rng.uniform(*READ))
        scale = solve_scale(LocalNoise, blobs, image.shape, noise_mask_field, rng=rng, K_target=K_target, scale_max=SCALE_MAX)
        return {"blobs": blobs, "scale": scale, "shot": shot, "read": read, "noise_seed": new_noise_seed(rng)}

    @staticmethod
    def apply(image: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        H, W, _ = image.shape
        blobs, scale = check_blobs(params, 1.0)
        shot, read = float(params["shot"]), float(params["read"])
        if not (shot >= 0 and read >= 0):
            raise ValueError(f"params['shot'] and params['read'] must be >= 0; got {shot}, {read}")
        lattice, rho2, peaks = blob_geometry(blobs, H, W)
        field = noise_mask_field(rho2, scale, peaks)
        mask = lattice.upsample(field)
        out = image.copy()
        box = lattice.support(field)
        if box is None:
            return out, mask
        # noise only where the patches are: the bounding box of the support
        r0, r1, c0, c1 = box
        sub = image[r0:r1, c0:c1]
        z = noise_field8(sub.shape, int(params["noise_seed"]), slot="noise.z")
        sigma = cv2.LUT(sub, sigma_lut(shot, read), dst=scratch("noise.sigma", sub.shape, np.float32))
        cv2.multiply(z, sigma, dst=z)
        cv2.multiply(z, gray3(mask[r0:r1, c0:c1], slot="noise.m3"), dst=z)
        # M == 0 adds an exact zero, so those pixels round back to themselves
        cv2.add(sub, z, dst=out[r0:r1, c0:c1], dtype=cv2.CV_8U)
        return out, mask
