"""Frame labels -> the experts' targets at head resolution (numpy, computed once per clean frame).

The task heads sit at stride ``s`` (4 for both configs): 40 x 176 for a 160 x 704 frame and 64 x 64
for the 256 x 256 BEV.

- Camera segmentation: the class of the top-left pixel of each s x s cell, which is exactly what
  ``corruptkit.torch.losses.resize_labels`` (nearest) would pick.
- Camera depth: metres along the optical axis divided by :data:`DEPTH_RANGE_M` and clipped to [0, 1]
  (the expert's depth is a sigmoid), then area-averaged over each cell. Sky (inf or 0) counts as 1.
- BEV segmentation: nearest, as above.
- CenterNet (Zhou et al., 2019): one heatmap class ("object"); each box centre inside the grid gets
  a Gaussian of the CenterNet radius for its footprint (min IoU 0.7) on the head grid, with the peak
  set to exactly 1 at the centre cell; the regression targets at the centre cell are the sub-cell
  offset (2), log length and log width in metres (2) and (sin, cos) of the yaw (2).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from corruptkit.datasets.bev import GRID_SIZE, PX_PER_M

__all__ = ["DEPTH_RANGE_M", "camera_targets", "lidar_targets", "gaussian_radius"]

#: Depth normalisation: depth 1.0 means this many metres or more.
DEPTH_RANGE_M = 80.0


def _nearest(labels: np.ndarray, stride: int) -> np.ndarray:
    return np.ascontiguousarray(labels[::stride, ::stride]).astype(np.int64)


def camera_targets(semantics: np.ndarray, depth: np.ndarray, stride: int) -> dict[str, np.ndarray]:
    """Camera targets at head resolution.

    Args:
        semantics: uint8 (H, W) class ids. depth: float32 (H, W) metres (inf / 0 for sky).
        stride: the head stride (H and W must be multiples of it).

    Returns:
        ``{"seg": int64 (H/s, W/s), "depth": float32 (H/s, W/s) in [0, 1]}``.

    Raises:
        ValueError: shapes that differ or do not divide by ``stride``.
    """
    if semantics.shape != depth.shape or semantics.ndim != 2:
        raise ValueError(f"semantics and depth must be (H, W) of one shape; got {semantics.shape} and {depth.shape}")
    h, w = semantics.shape
    if h % stride or w % stride:
        raise ValueError(f"label size {h}x{w} must be a multiple of the head stride {stride}")
    d = depth.astype(np.float32) / DEPTH_RANGE_M
    d = np.where(np.isfinite(d) & (d > 0), d, 1.0)
    d = np.clip(d, 0.0, 1.0).astype(np.float32)
    d = cv2.resize(d, (w // stride, h // stride), interpolation=cv2.INTER_AREA)
    return {"seg": _nearest(semantics, stride), "depth": np.ascontiguousarray(d, dtype=np.float32)}


def gaussian_radius(height: float, width: float, min_overlap: float = 0.7) -> float:
    """CenterNet's radius (in cells) within which a shifted box keeps IoU >= ``min_overlap``."""
    a1, b1 = 1.0, height + width
    c1 = width * height * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + math.sqrt(b1**2 - 4 * a1 * c1)) / 2
    a2, b2 = 4.0, 2 * (height + width)
    c2 = (1 - min_overlap) * width * height
    r2 = (b2 + math.sqrt(b2**2 - 4 * a2 * c2)) / 2
    a3, b3 = 4 * min_overlap, -2 * min_overlap * (height + width)
    c3 = (min_overlap - 1) * width * height
    r3 = (b3 + math.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return min(r1, r2, r3)


def lidar_targets(bev_seg: np.ndarray, boxes: np.ndarray | None, stride: int, box_channels: int = 6) -> dict[str, np.ndarray]:
    """LiDAR targets at head resolution.

    Args:
        bev_seg: uint8 (256, 256) BEV classes.
        boxes: float32 (M, 7) x, y, z, length, width, height, yaw in the sensor frame, or None.
        stride: the head stride. box_channels: 6 (offset 2, log size 2, sin/cos yaw 2).

    Returns:
        ``{"bev": int64 (g, g), "heatmap": float32 (1, g, g), "boxes": float32 (6, g, g)}`` with
        g = 256 / stride.
    """
    if bev_seg.shape != (GRID_SIZE, GRID_SIZE):
        raise ValueError(f"bev_seg must be ({GRID_SIZE}, {GRID_SIZE}); got {bev_seg.shape}")
    if box_channels != 6:
        raise ValueError(f"box_channels must be 6 (offset, log size, sin/cos yaw); got {box_channels}")
    g = GRID_SIZE // stride
    heat = np.zeros((g, g), np.float32)
    reg = np.zeros((6, g, g), np.float32)
    boxes = np.zeros((0, 7), np.float32) if boxes is None else np.asarray(boxes, np.float32).reshape(-1, 7)
    cells_per_m = PX_PER_M / stride
    for x, y, _z, length, width, _height, yaw in boxes:
        # continuous head-grid coordinates of the centre (SPEC grid: row = 255 - 8x, col = 128 - 8y)
        u = (GRID_SIZE - PX_PER_M * x) / stride
        v = (GRID_SIZE / 2 - PX_PER_M * y) / stride
        r, c = int(math.floor(u)), int(math.floor(v))
        if not (0 <= r < g and 0 <= c < g):
            continue
        # footprint extent on the grid along rows (forward) and columns (left), after yaw
        ext_r = (abs(length * math.cos(yaw)) + abs(width * math.sin(yaw))) * cells_per_m
        ext_c = (abs(length * math.sin(yaw)) + abs(width * math.cos(yaw))) * cells_per_m
        radius = max(0, int(gaussian_radius(ext_r, ext_c)))
        sigma = (2 * radius + 1) / 6.0
        rr = np.arange(max(0, r - radius), min(g, r + radius + 1))
        cc = np.arange(max(0, c - radius), min(g, c + radius + 1))
        blob = np.exp(-((rr[:, None] - r) ** 2 + (cc[None, :] - c) ** 2) / (2 * sigma * sigma)).astype(np.float32)
        heat[rr[0] : rr[-1] + 1, cc[0] : cc[-1] + 1] = np.maximum(heat[rr[0] : rr[-1] + 1, cc[0] : cc[-1] + 1], blob)
        heat[r, c] = 1.0
        reg[:, r, c] = (u - r, v - c, math.log(max(length, 1e-2)), math.log(max(width, 1e-2)), math.sin(yaw), math.cos(yaw))
    return {"bev": _nearest(bev_seg, stride), "heatmap": heat[None], "boxes": reg}
