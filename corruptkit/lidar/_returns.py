"""What a false return looks like, on the BEV and as a point: plausible height and intensity per fault.

Each fault's false returns come from a different physical scatterer, so they get a different height
and intensity range (heights in metres above the ground, intensities in [0, 1]). Values are drawn
from a seed, so a kernel regenerates them from params; the BEV and the point form of a mode use the
same seed and therefore give a false return the same height and intensity in both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from corruptkit.datasets.bev import GRID_SIZE, PX_PER_M
from corruptkit.rng import make_rng

__all__ = ["Appearance", "SPURIOUS", "BACKSCATTER", "MUD", "DUST", "values", "write_cells", "false_points"]


@dataclass(frozen=True)
class Appearance:
    """Uniform ranges of a false return's height above ground (m) and intensity ([0, 1])."""

    height: tuple[float, float]
    intensity: tuple[float, float]


#: Jamming: injected pulses at arbitrary times and power, so any height and intensity.
SPURIOUS = Appearance(height=(0.05, 3.0), intensity=(0.02, 1.0))
#: Rain/fog droplets near the dome: weak echoes at about sensor height.
BACKSCATTER = Appearance(height=(0.3, 1.9), intensity=(0.01, 0.12))
#: Mud or debris on the dome: scattered light from the blockage itself, moderate echoes.
MUD = Appearance(height=(0.3, 1.8), intensity=(0.05, 0.35))
#: Airborne dust or insects: faint echoes from ground level up to a few metres.
DUST = Appearance(height=(0.1, 2.2), intensity=(0.01, 0.10))


def values(n: int, noise_seed: Any, look: Appearance) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heights, intensities and in-cell offsets of ``n`` false returns.

    Returns:
        height (n,) float32 m above ground, intensity (n,) float32, offset (n, 2) float32 in
        [-0.45, 0.45] (position inside the cell, in cells; used by the point form).
    """
    u = make_rng(noise_seed).random((n, 4), dtype=np.float32)
    h = np.float32(look.height[0]) + u[:, 0] * np.float32(look.height[1] - look.height[0])
    i = np.float32(look.intensity[0]) + u[:, 1] * np.float32(look.intensity[1] - look.intensity[0])
    offset = (u[:, 2:] - np.float32(0.5)) * np.float32(0.9)
    return h, i, offset


def write_cells(out: np.ndarray, cells: np.ndarray, noise_seed: Any, look: Appearance) -> None:
    """Write false returns into the flat cell indices ``cells`` of a (2, 256, 256) BEV, in place.

    A false return replaces whatever the cell held: a single-return LiDAR reports the first echo, and
    the scatterer (droplet, dust, jammer pulse) answers before the true surface.
    """
    h, i, _ = values(cells.size, noise_seed, look)
    flat = out.reshape(2, -1)
    flat[0, cells] = h
    flat[1, cells] = i


def false_points(cells: np.ndarray, noise_seed: Any, look: Appearance, ground_z: float, ncols: int) -> np.ndarray:
    """The false returns of :func:`write_cells` as points (one per cell), float32 (n, ncols).

    x, y lie inside the cell (so :func:`corruptkit.datasets.bev.encode_bev` bins them there), z is
    ``ground_z`` plus the drawn height, column 3 the intensity, extra columns (ring, time...) 0.
    """
    h, i, offset = values(cells.size, noise_seed, look)
    rows, cols = np.divmod(cells, GRID_SIZE)
    pts = np.zeros((cells.size, ncols), np.float32)
    pts[:, 0] = (np.float32(GRID_SIZE - 0.5) - rows + offset[:, 0]) / np.float32(PX_PER_M)
    pts[:, 1] = (np.float32(GRID_SIZE // 2 - 0.5) - cols + offset[:, 1]) / np.float32(PX_PER_M)
    pts[:, 2] = np.float32(ground_z) + h
    pts[:, 3] = i
    return pts
