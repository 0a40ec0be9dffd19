"""Pictures of frames, BEVs and masks as uint8 RGB arrays (no file I/O here; the CLI writes them)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

__all__ = ["mask_heatmap", "bev_image", "label_bar", "panel", "grid"]


def mask_heatmap(mask: np.ndarray) -> np.ndarray:
    """(H, W) float mask in [0, 1] -> (H, W, 3) uint8 RGB heat map (inferno: black = untouched)."""
    m = np.clip(mask.astype(np.float32) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(m, cv2.COLORMAP_INFERNO), cv2.COLOR_BGR2RGB)


def bev_image(bev: np.ndarray, max_height: float = 3.0) -> np.ndarray:
    """(2, 256, 256) BEV -> (256, 256, 3) uint8 RGB: hue from height, brightness from intensity,
    empty cells black; forward is up, the sensor at the bottom centre."""
    height = np.clip(bev[0] / max_height, 0.0, 1.0)
    inten = np.clip(bev[1], 0.0, 1.0)
    occupied = (bev[0] != 0) | (bev[1] != 0)
    hue = (120.0 * (1.0 - height)).astype(np.uint8)  # OpenCV hue 0-180: green (low) to red (high)
    val = np.where(occupied, 110.0 + 145.0 * inten, 0.0).astype(np.uint8)
    hsv = np.stack([hue, np.full_like(hue, 230), val], axis=-1)
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    cv2.circle(rgb, (128, 255), 3, (255, 255, 255), -1)  # the sensor
    return rgb


def label_bar(width: int, text: str, height: int = 22) -> np.ndarray:
    bar = np.full((height, width, 3), 24, np.uint8)
    scale = 0.45 if width >= 200 else 0.35
    cv2.putText(bar, text, (6, height - 7), cv2.FONT_HERSHEY_SIMPLEX, scale, (240, 240, 240), 1, cv2.LINE_AA)
    return bar


def _labelled(img: np.ndarray, text: str) -> np.ndarray:
    return np.vstack([label_bar(img.shape[1], text), img])


def panel(images: Sequence[np.ndarray], labels: Sequence[str], gap: int = 4) -> np.ndarray:
    """Side-by-side images, each with a label bar above it (shorter ones padded black below)."""
    tiles = [_labelled(im, lab) for im, lab in zip(images, labels)]
    h = max(t.shape[0] for t in tiles)
    tiles = [t if t.shape[0] == h else np.vstack([t, np.zeros((h - t.shape[0], t.shape[1], 3), np.uint8)]) for t in tiles]
    return _join(tiles, gap, axis=1)


def grid(images: Sequence[np.ndarray], labels: Sequence[str], cols: int, gap: int = 4) -> np.ndarray:
    """Images of one size in a labelled grid, ``cols`` per row (empty slots are white)."""
    tiles = [_labelled(im, lab) for im, lab in zip(images, labels)]
    blank = np.full_like(tiles[0], 255)
    rows = []
    for r in range(0, len(tiles), cols):
        row = tiles[r : r + cols]
        rows.append(_join(row + [blank] * (cols - len(row)), gap, axis=1))
    return _join(rows, gap, axis=0)


def _join(parts: Sequence[np.ndarray], gap: int, axis: int) -> np.ndarray:
    """Concatenate along ``axis`` (1: side by side, 0: stacked) with white ``gap``-pixel spacers."""
    shape = list(parts[0].shape)
    shape[axis] = gap
    spacer = np.full(shape, 255, np.uint8)
    out: list[np.ndarray] = []
    for i, p in enumerate(parts):
        out.extend([spacer, p] if i else [p])
    return np.concatenate(out, axis=axis)
