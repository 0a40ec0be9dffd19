"""Test inputs built from a seed (no files): structured camera frames, plausible BEVs, point clouds,
and paths to the real frames in ../shared/data/real."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"
REAL = REAL.resolve()


def camera_frame(seed: int, h: int = 160, w: int = 704) -> np.ndarray:
    """A structured uint8 RGB frame: sky/road gradient, blocks, edges and texture noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.empty((h, w, 3), np.float32)
    horizon = h * rng.uniform(0.35, 0.55)
    sky = yy < horizon
    img[..., 0] = np.where(sky, 120 + 60 * yy / max(h, 1), 90 + 40 * (yy / max(h, 1)))
    img[..., 1] = np.where(sky, 160 + 50 * yy / max(h, 1), 90 + 30 * (yy / max(h, 1)))
    img[..., 2] = np.where(sky, 230 - 20 * yy / max(h, 1), 95 + 20 * (xx / max(w, 1)))
    for _ in range(int(rng.integers(3, 9))):
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        x1, y1 = x0 + int(rng.integers(2, max(3, w // 4))), y0 + int(rng.integers(2, max(3, h // 3)))
        img[y0:y1, x0:x1] = rng.uniform(10, 250, 3)
    img += rng.normal(0, 6, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def lidar_bev(seed: int, occupancy: float = 0.12) -> np.ndarray:
    """A float32 (2, 256, 256) BEV with roughly ``occupancy`` of the cells holding returns,
    denser near the sensor (bottom centre), like a real scan."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:256, 0:256].astype(np.float32)
    dist = np.hypot(255.5 - rows, cols - 127.5) / np.hypot(255.5, 127.5)
    p = np.clip((1.0 - dist) ** 2 * occupancy * 3.0, 0, 1)
    occ = rng.uniform(size=(256, 256)) < p
    # a few solid objects (cars, walls)
    for _ in range(6):
        r0, c0 = int(rng.integers(20, 230)), int(rng.integers(10, 240))
        occ[r0 : r0 + int(rng.integers(4, 16)), c0 : c0 + int(rng.integers(4, 30))] = True
    bev = np.zeros((2, 256, 256), np.float32)
    bev[0][occ] = rng.uniform(0.05, 2.5, occ.sum()).astype(np.float32)
    bev[1][occ] = rng.uniform(0.02, 1.0, occ.sum()).astype(np.float32)
    return bev


def point_cloud(seed: int, n: int = 20000) -> np.ndarray:
    """A float32 (N, 4) cloud in the sensor frame (x forward, y left, z up): ground ring plus objects."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(2.0, 45.0, n)
    az = rng.uniform(-np.pi, np.pi, n)
    z = np.where(rng.uniform(size=n) < 0.7, -1.73 + rng.normal(0, 0.03, n), rng.uniform(-1.7, 1.5, n))
    pts = np.stack([r * np.cos(az), r * np.sin(az), z, rng.uniform(0, 1, n)], axis=1)
    return pts.astype(np.float32)


def real_image(name: str) -> np.ndarray | None:
    """RGB uint8 of a real frame ('kitti' or 'nuscenes'), or None when the folder is absent."""
    path = REAL / ("kitti/000000/image_2.png" if name == "kitti" else "nuscenes/CAM_FRONT.jpg")
    if not path.exists():
        return None
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
