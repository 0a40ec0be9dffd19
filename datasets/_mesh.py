"""Triangle-mesh primitives for the synthetic scene, built straight into numpy arrays.

Every triangle carries a material row: camera class, BEV class, RGB albedo and LiDAR reflectivity,
so one ray cast tells the camera and the LiDAR everything about the surface they hit.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

__all__ = ["Material", "MeshBuilder", "Mesh"]

# The 12 triangles of a unit box with corners 0..7 (bit 0: x, bit 1: y, bit 2: z), outward winding.
_BOX_TRIS = np.array(
    [[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
     [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]], np.int64)
_BOX_CORNERS = np.array([[(i & 1) - 0.5, ((i >> 1) & 1) - 0.5, (i >> 2) & 1] for i in range(8)], np.float64)


@dataclass(frozen=True)
class Material:
    """Surface properties: camera class (0-6), BEV class (0-2), albedo RGB in [0, 1], LiDAR reflectivity."""

    cam_class: int
    bev_class: int
    albedo: tuple[float, float, float]
    reflectivity: float
    emissive: float = 0.0  # added radiance (lit lamps), in albedo units


@dataclass
class Mesh:
    """A triangle soup with per-triangle material attributes."""

    vertices: np.ndarray  # float32 (V, 3)
    triangles: np.ndarray  # uint32 (T, 3)
    cam_class: np.ndarray  # uint8 (T,)
    bev_class: np.ndarray  # uint8 (T,)
    albedo: np.ndarray  # float32 (T, 3)
    reflectivity: np.ndarray  # float32 (T,)
    emissive: np.ndarray  # float32 (T,)

    @staticmethod
    def concat(meshes: list[Mesh]) -> Mesh:
        offs = np.cumsum([0] + [m.vertices.shape[0] for m in meshes[:-1]])
        return Mesh(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.triangles + np.uint32(o) for m, o in zip(meshes, offs)]),
            *(np.concatenate([getattr(m, k) for m in meshes]) for k in ("cam_class", "bev_class", "albedo", "reflectivity", "emissive")),
        )


@functools.cache
def _unit_sphere() -> tuple[np.ndarray, np.ndarray]:
    """An icosphere (1 subdivision, 80 triangles) of radius 1, built without open3d."""
    t = (1 + 5**0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], np.float64)
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6],
         [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10],
         [8, 6, 7], [9, 8, 1]]
    verts = list(v / np.linalg.norm(v, axis=1, keepdims=True))
    cache: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in cache:
            m = verts[a] + verts[b]
            verts.append(m / np.linalg.norm(m))
            cache[key] = len(verts) - 1
        return cache[key]

    faces = []
    for a, b, c in f:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        faces += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
    return np.array(verts), np.array(faces, np.int64)


@functools.cache
def _prism_ring(sides: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """cos and sin of the ``sides`` ring angles, and the triangles (side quads, then the top cap) of a
    prism whose vertices are the bottom ring then the top ring. Cached: read-only."""
    a = np.arange(sides) * (2 * np.pi / sides)
    i = np.arange(sides)
    j = (i + 1) % sides
    side = np.vstack([np.column_stack([i, j, i + sides]), np.column_stack([j, j + sides, i + sides])])
    cap = np.column_stack([np.full(sides - 2, sides), sides + np.arange(1, sides - 1), sides + np.arange(2, sides)])
    out = np.cos(a), np.sin(a), np.vstack([side, cap])
    for arr in out:
        arr.flags.writeable = False
    return out


@functools.lru_cache(maxsize=64)
def _strip_triangles(k: int) -> np.ndarray:
    """The triangles of a ribbon between two polylines of ``k`` stations each (left, then right). Cached: read-only."""
    i = np.arange(k - 1)
    tris = np.vstack([np.column_stack([i, i + k, i + 1]), np.column_stack([i + 1, i + k, i + k + 1])])
    tris.flags.writeable = False
    return tris


class MeshBuilder:
    """Accumulates primitives (world coordinates, z up) and their materials."""

    def __init__(self) -> None:
        self._v: list[np.ndarray | None] = []
        self._t: list[np.ndarray] = []
        self._m: list[tuple[Material, int]] = []
        self._n = 0
        self._box_slots: list[int] = []  # boxes wait in build() for their corners: their slots in _v
        self._boxes: list[tuple[float, ...]] = []  # and their cx, cy, z0, length, width, height, yaw

    def _add(self, verts: np.ndarray | None, tris: np.ndarray, mat: Material, n_verts: int = 0) -> None:
        self._v.append(verts)
        self._t.append(tris + self._n)
        self._m.append((mat, tris.shape[0]))
        self._n += verts.shape[0] if verts is not None else n_verts

    def box(self, centre_xy: tuple[float, float], z0: float, size: tuple[float, float, float], yaw: float, mat: Material) -> None:
        """A box of (length along yaw, width, height) whose bottom face is at z0 (its corners are computed
        for all boxes at once in :meth:`build`, with the same float64 operations as one at a time)."""
        self._box_slots.append(len(self._v))
        self._boxes.append((centre_xy[0], centre_xy[1], z0, *size, yaw))
        self._add(None, _BOX_TRIS, mat, n_verts=8)

    def _box_corners(self) -> None:
        """Fill the slots of the pending boxes: corners (8, 3) at x = cx + cos(yaw) lx - sin(yaw) ly,
        y = cy + sin(yaw) lx + cos(yaw) ly, z = z0 + lz of the unit corners scaled by the size."""
        if not self._boxes:
            return
        b = np.array(self._boxes, np.float64)
        c, s = np.cos(b[:, 6:7]), np.sin(b[:, 6:7])
        local = _BOX_CORNERS * b[:, None, 3:6]  # (B, 8, 3)
        corners = np.empty(local.shape)
        corners[..., 0] = b[:, 0:1] + c * local[..., 0] - s * local[..., 1]
        corners[..., 1] = b[:, 1:2] + s * local[..., 0] + c * local[..., 1]
        corners[..., 2] = b[:, 2:3] + local[..., 2]
        for slot, v in zip(self._box_slots, corners):
            self._v[slot] = v
        self._box_slots, self._boxes = [], []

    def prism(self, centre_xy: tuple[float, float], z0: float, radius: float, height: float, mat: Material, sides: int = 8) -> None:
        """A vertical n-sided prism (poles, trunks)."""
        cos_a, sin_a, tris = _prism_ring(sides)
        verts = np.empty((2 * sides, 3))
        verts[:sides, 0] = centre_xy[0] + radius * cos_a
        verts[:sides, 1] = centre_xy[1] + radius * sin_a
        verts[sides:, :2] = verts[:sides, :2]
        verts[:sides, 2] = z0
        verts[sides:, 2] = z0 + height
        self._add(verts, tris, mat)

    def sphere(self, centre: tuple[float, float, float], radii: tuple[float, float, float], mat: Material) -> None:
        """An ellipsoid (tree canopies, heads)."""
        v, f = _unit_sphere()
        self._add(v * np.array(radii) + np.array(centre), f, mat)

    def strip(self, left: np.ndarray, right: np.ndarray, mat: Material) -> None:
        """A ribbon of quads between two polylines (K, 3) sampled at the same stations (road, lanes)."""
        self._add(np.vstack([left, right]), _strip_triangles(left.shape[0]), mat)

    def build(self) -> Mesh:
        self._box_corners()
        mats = [m for m, _ in self._m]
        counts = np.array([n for _, n in self._m])
        rep = np.repeat(np.arange(len(mats)), counts)
        return Mesh(
            np.vstack([v for v in self._v if v is not None]).astype(np.float32),  # every box slot is filled by now
            np.vstack(self._t).astype(np.uint32),
            np.array([m.cam_class for m in mats], np.uint8)[rep],
            np.array([m.bev_class for m in mats], np.uint8)[rep],
            np.array([m.albedo for m in mats], np.float32)[rep],
            np.array([m.reflectivity for m in mats], np.float32)[rep],
            np.array([m.emissive for m in mats], np.float32)[rep],
        )
