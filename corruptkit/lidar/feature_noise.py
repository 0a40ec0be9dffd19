"""LiDAR ``feature_noise``: channel-wise Gaussian noise on the active cells (measurement noise).

Physical fault: the receiver's timing and gain electronics get noisy (temperature, ageing, EMI), so
every return's measured height and intensity scatter about their true values, each channel with its
own spread. Only cells that hold a return carry a measurement to disturb; empty cells stay empty.

Mask: uniform ``s`` over the grid (a global, sensor-wide fault): the noise level relative to the
largest the mode uses (height sigma ``s * 1.0 m * c_h``, intensity sigma ``s * 0.5 * c_i``, with
per-channel factors ``c_h, c_i`` in [0.5, 1] drawn per sample). K = 100 * s.

BEV (2, 256, 256): ``height += N(0, sigma_h)`` clipped at 0, ``intensity += N(0, sigma_i)`` clipped
to [0, 1], on active cells only (a reading can drop to 0 when the noise pushes it there).
Points: not supported; this fault acts on the BEV's feature channels. ``ck.corrupt(points, ...)``
raises ValueError (encode the cloud first, e.g. ``corruptkit.datasets.bev.encode_bev``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from corruptkit._kernels import gaussian_field, new_noise_seed
from corruptkit.datasets.bev import occupancy_of
from corruptkit.inputs import is_points
from corruptkit.lidar._grid import GRID_SIZE
from corruptkit.registry import register_mode
from corruptkit.severity import draw_target, unit_strength

#: Largest noise standard deviations: height (metres), intensity.
SIGMA_MAX = (1.0, 0.5)


def _no_points(x: np.ndarray) -> None:
    if is_points(x):
        raise ValueError(
            f"lidar/feature_noise acts on BEV feature channels (2, 256, 256); got a point cloud {tuple(x.shape)} "
            "(encode it with corruptkit.datasets.bev.encode_bev first)"
        )


@register_mode("lidar/feature_noise")
class FeatureNoise:
    accepts_points = False

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        _no_points(x)
        channel = [float(rng.uniform(0.5, 1.0)), float(rng.uniform(0.5, 1.0))]
        noise_seed = new_noise_seed(rng)
        K = draw_target(FeatureNoise.spec.train_K, rng, K_target)
        return {"strength": K / 100.0, "channel_scale": channel, "noise_seed": noise_seed}

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        _no_points(x)
        s = unit_strength(params)
        c_h, c_i = (float(v) for v in params["channel_scale"])
        mask = np.full((GRID_SIZE, GRID_SIZE), s, np.float32)
        out = x.copy()
        active = np.flatnonzero(occupancy_of(x))
        if s == 0.0 or active.size == 0:
            return out, mask
        z = gaussian_field((2, active.size), int(params["noise_seed"]))
        flat = out.reshape(2, -1)
        h = flat[0, active] + z[0] * np.float32(s * SIGMA_MAX[0] * c_h)
        i = flat[1, active] + z[1] * np.float32(s * SIGMA_MAX[1] * c_i)
        flat[0, active] = np.maximum(h, 0.0)
        flat[1, active] = np.clip(i, 0.0, 1.0)
        return out, mask
