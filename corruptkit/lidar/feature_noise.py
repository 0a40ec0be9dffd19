"""LiDAR ``feature_noise``: range and angle measurement noise of a degraded receiver (points move).

Physical fault: the receiver's timing electronics get noisy (temperature, ageing, EMI, a weak laser),
so every return's measured range scatters about the true one, and the encoder / beam steering
jitters the measured direction. Range noise is radial and grows with range and as the echo weakens
(timing jitter scales with 1 / SNR, and the SNR falls with distance and with a darker target), as in
the range-noise models of Velodyne-class sensors (centimetres: a few cm at short range, more at
range and on dark targets). Per return at range ``R`` (3-D, metres) with intensity ``I``:

    dR ~ N(0, (s * (S0 + S1 * R) * f(I))^2),   f(I) = clip(sqrt(I_REF / max(I, I_FLOOR)), F_MIN, F_MAX)
    d_azimuth, d_elevation ~ N(0, (s * ANGLE)^2)

with the fault severity ``s`` in [0, 1] (``S0`` = 10 cm, ``S1`` = 5 mm per metre, ``ANGLE`` = 0.2 deg
at s = 1). The point is moved along its own ray and across it, so it can land in another BEV cell
(0.125 m): the BEV sees returns migrate along the ray, blur across it, and heights shift by the
vertical component of the move (centimetres), never the metre-scale height noise of a
feature-channel model. Intensity is not perturbed; a cell's mean intensity changes only as returns
enter and leave it.

Mask: the relative range-noise level at the cell for a reference target (``I = I_REF``),
``M = s * (S0 + S1 * R_cell) / (S0 + S1 * R_MAX)`` with ``R_cell`` the cell centre's distance and
``R_MAX`` the grid's far corner (35.8 m): a global, sensor-wide fault whose M spans the frame and
varies with range like the noise does. ``K = 100 * s * mean(g)``, solved exactly for ``s``; K up to
~75 % is reachable on any frame (s = 1).

Points (N, 4+): the jittered cloud (same rows, same order, extra columns unchanged), the grid mask,
extras ``bev`` / ``occupancy`` (the jittered cloud encoded at the recorded ``ground_z``),
``point_damage`` (M at each point's own planar range) and ``kept`` (all True).
BEV (2, 256, 256): an emulation of the same process: each occupied cell stands for ``N_SUB`` = 2
returns at two opposite quadrant centres, at the cell's height above a ground at ``SENSOR_HEIGHT`` below
the sensor and with its intensity; they are jittered exactly as points are and re-encoded (max
height, mean intensity), so readings move between neighbouring cells along and across the ray.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from corruptkit._kernels import gaussian_field, new_noise_seed
from corruptkit.datasets.bev import GRID_SIZE, MAX_RANGE_M, PX_PER_M, cell_centres, encode_bev, occupancy_of
from corruptkit.errors import SeverityError
from corruptkit.inputs import is_points
from corruptkit.lidar import _points
from corruptkit.params import Int, Num, Opt
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target

#: Range noise at s = 1: sigma = S0 + S1 * R metres for a reference target.
S0, S1 = 0.05, 0.002
#: Angular (azimuth and elevation) jitter at s = 1, radians (0.2 deg).
ANGLE = math.radians(0.2)
#: Intensity factor f(I) = sqrt(I_REF / max(I, I_FLOOR)), clipped to [F_MIN, F_MAX].
I_REF, I_FLOOR, F_MIN, F_MAX = 0.3, 0.02, 0.5, 3.0
#: BEV form: height of the sensor above the ground (KITTI's HDL-64E: 1.73 m).
SENSOR_HEIGHT = 1.73
#: BEV form: returns one occupied cell stands for, at two opposite quadrant centres (on ray-cast
#: synthetic scenes, 2 matches the occupancy growth and IoU of jittered points best: 1 under-, 4
#: over-spreads; see benchmarks/fidelity_lidar.py).
N_SUB = 2


def noise_level(r: np.ndarray) -> np.ndarray:
    """g(r) = (S0 + S1 R) / (S0 + S1 R_MAX) of a normalised planar range ``r``, float32."""
    g = np.asarray(r, np.float32) * np.float32(S1 * MAX_RANGE_M)
    g += np.float32(S0)
    g *= np.float32(1.0 / (S0 + S1 * MAX_RANGE_M))
    return np.minimum(g, 1.0, out=g)


@functools.cache
def _level_grid() -> tuple[np.ndarray, float]:
    from corruptkit.datasets.bev import normalised_range

    g = noise_level(normalised_range())
    g.setflags(write=False)
    return g, float(np.mean(g, dtype=np.float64))


def jitter(xyz: np.ndarray, intensity: np.ndarray, s: float, noise_seed: int) -> np.ndarray:
    """The measured positions of returns under the fault, float32 (n, 3).

    Args:
        xyz: (n, 3) float32 true positions in the sensor frame (metres).
        intensity: (n,) float32 in [0, 1].
        s: severity in [0, 1].
        noise_seed: seed of the (3, n) standard normals (range, azimuth, elevation).
    """
    n = xyz.shape[0]
    z = gaussian_field((3, n), noise_seed)
    x, y, h = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rho = np.hypot(x, y)
    R = np.hypot(rho, h)
    f = np.maximum(intensity, np.float32(I_FLOOR))
    np.divide(np.float32(I_REF), f, out=f)
    np.sqrt(f, out=f)
    np.clip(f, F_MIN, F_MAX, out=f)
    sigma = R * np.float32(s * S1)
    sigma += np.float32(s * S0)
    sigma *= f
    # k = 1 + dR / R moves the point along its ray; the angular terms move it across
    k = z[0] * sigma
    k /= np.maximum(R, np.float32(1e-3))
    k += np.float32(1.0)
    d_az = z[1] * np.float32(s * ANGLE)
    d_el = z[2] * np.float32(s * ANGLE)
    tilt = d_el * h
    tilt /= np.maximum(rho, np.float32(1e-3))  # d_el * z / rho
    out = np.empty((n, 3), np.float32)
    out[:, 0] = x * (k - tilt) - d_az * y
    out[:, 1] = y * (k - tilt) + d_az * x
    out[:, 2] = h * k + d_el * rho
    return out


@functools.cache
def _sub_offsets() -> np.ndarray:
    q = 0.25 / PX_PER_M  # quadrant centres, metres from the cell centre
    return np.array([[q, q], [-q, -q]], np.float32)


def _bev_returns(x: np.ndarray) -> np.ndarray:
    """The pseudo-returns an occupied-cell BEV stands for, float32 (n * N_SUB, 4), ground at z = -SENSOR_HEIGHT."""
    occ = np.flatnonzero(occupancy_of(x))
    cx, cy = cell_centres()
    flat = x.reshape(2, -1)
    pts = np.empty((occ.size, N_SUB, 4), np.float32)
    off = _sub_offsets()
    pts[:, :, 0] = cx.ravel()[occ, None].astype(np.float32) + off[None, :, 0]
    pts[:, :, 1] = cy.ravel()[occ, None].astype(np.float32) + off[None, :, 1]
    pts[:, :, 2] = (flat[0, occ] - np.float32(SENSOR_HEIGHT))[:, None]
    pts[:, :, 3] = flat[1, occ][:, None]
    return pts.reshape(-1, 4)


@register_mode("lidar/feature_noise")
class FeatureNoise:
    accepts_points = True
    params_schema = {"strength": Num(0.0, 1.0), "noise_seed": Int(0, 2**63 - 1), "ground_z": Opt(Num(-100.0, 100.0))}

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None, ground_z: float | None = None) -> dict[str, Any]:
        noise_seed = new_noise_seed(rng)
        mean_g = _level_grid()[1]
        K = draw_target(FeatureNoise.spec.train_K, rng, K_target, (0.0, 100.0 * mean_g))
        s = K / (100.0 * mean_g)
        if s > 1.0 + 1e-9:
            raise SeverityError(FeatureNoise.qualified, K, (0.0, 100.0 * mean_g))
        ground = (float(ground_z) if ground_z is not None else _points.ground_of(x)) if is_points(x) else None
        return {"strength": min(s, 1.0), "noise_seed": noise_seed, "ground_z": ground}

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, ...]:
        s, seed = float(params["strength"]), int(params["noise_seed"])
        mask = _level_grid()[0] * np.float32(s)
        if is_points(x):
            pts = _points.checked_points(x)
            g = params["ground_z"]
            if g is None:
                raise ValueError("params['ground_z'] must be a finite number for a point cloud (z of the ground in the sensor frame); got None")
            data = pts.copy()
            if s > 0.0:
                data[:, :3] = jitter(pts[:, :3], pts[:, 3], s, seed)
            bev, occupancy = encode_bev(data, ground_z=float(g), checked=True)
            rng_ = np.hypot(data[:, 0], data[:, 1]) * np.float32(1.0 / MAX_RANGE_M)
            damage = noise_level(rng_) * np.float32(s)
            keep = np.ones(pts.shape[0], bool)
            return data, mask, {"bev": bev, "occupancy": occupancy, "point_damage": damage, "kept": keep}
        if s == 0.0:
            return x.copy(), mask
        sub = _bev_returns(x)
        sub[:, :3] = jitter(sub[:, :3], sub[:, 3], s, seed)
        out, _ = encode_bev(sub, ground_z=-SENSOR_HEIGHT, checked=True)
        return out, mask
