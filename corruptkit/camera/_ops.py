"""Camera-only kernel helpers (channel replication, luma). The shared scratch buffers and noise
fields live in :mod:`corruptkit._kernels`."""

from __future__ import annotations

import cv2
import numpy as np

from corruptkit._kernels import scratch

__all__ = ["gray3", "luminance"]


def gray3(mask: np.ndarray, slot: str | None = None) -> np.ndarray:
    """(H, W) -> (H, W, 3) copy, same dtype (cv2 arithmetic is far faster than numpy broadcasting).

    With ``slot`` the result lands in that :func:`scratch` array."""
    mask = np.ascontiguousarray(mask)
    if slot is None:
        return cv2.cvtColor(mask, cv2.COLOR_GRAY2RGB)
    return cv2.cvtColor(mask, cv2.COLOR_GRAY2RGB, dst=scratch(slot, (*mask.shape, 3), mask.dtype))


def luminance(image: np.ndarray) -> np.ndarray:
    """float32 (H, W) Rec. 601 luma in [0, 1] of a uint8 RGB frame."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) * np.float32(1.0 / 255.0)
