"""Pictures of a scene frame as uint8 RGB arrays (no file I/O; ``corruptkit scene`` writes them)."""

from __future__ import annotations

import cv2
import numpy as np

from corruptkit.datasets import bev as _bev
from corruptkit.datasets.frame import Frame

__all__ = ["SEMANTIC_PALETTE", "BEV_PALETTE", "semantics_image", "depth_image", "bev_labels_image", "pictures"]

#: RGB per camera class (road, lane marking, sidewalk, building, vehicle, pedestrian, other), Cityscapes-like.
SEMANTIC_PALETTE = np.array([[128, 64, 128], [255, 255, 255], [244, 35, 232], [70, 70, 70], [0, 0, 142],
                             [220, 20, 60], [107, 142, 35]], np.uint8)
#: RGB per BEV class (other, road, vehicle).
BEV_PALETTE = np.array([[20, 20, 20], [110, 110, 110], [60, 90, 255]], np.uint8)


def semantics_image(sem: np.ndarray) -> np.ndarray:
    """(H, W) uint8 class map -> (H, W, 3) uint8 RGB."""
    return SEMANTIC_PALETTE[np.clip(sem, 0, len(SEMANTIC_PALETTE) - 1)]


def depth_image(depth: np.ndarray, max_depth: float = 100.0) -> np.ndarray:
    """(H, W) metres -> (H, W, 3) uint8 RGB on a log scale (near yellow, far dark blue, no surface black)."""
    d = np.clip(1.0 - np.log1p(np.maximum(depth, 0)) / np.log1p(max_depth), 0.0, 1.0)
    rgb = cv2.cvtColor(cv2.applyColorMap((d * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)
    rgb[depth <= 0] = 0
    return rgb


def bev_labels_image(frame: Frame) -> np.ndarray:
    """(256, 256, 3) uint8: BEV segmentation colours, LiDAR occupancy dots, box footprints (vehicles
    blue outline, pedestrians red), waypoints yellow, the goal direction cyan."""
    seg = frame.labels.get("bev_seg")
    img = BEV_PALETTE[seg] if seg is not None else np.zeros((256, 256, 3), np.uint8)
    if frame.points is not None:
        _, occ = frame.bev()
        img[occ] = np.maximum(img[occ], 170)
    for box, cls in zip(frame.labels.get("boxes", np.zeros((0, 7))), frame.labels.get("box_classes", [])):
        x, y, _, length, width, _, yaw = (float(v) for v in box)
        c, s = np.cos(yaw), np.sin(yaw)
        corners = np.array([[x + c * a * length / 2 - s * b * width / 2, y + s * a * length / 2 + c * b * width / 2]
                            for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
        px = np.column_stack([128 - corners[:, 1] * _bev.PX_PER_M, 256 - corners[:, 0] * _bev.PX_PER_M])
        colour = (80, 160, 255) if cls in ("vehicle", "Car", "Van", "Truck") else (255, 60, 60)
        cv2.polylines(img, [np.round(px).astype(np.int32)], True, colour, 1)
    for key, colour in (("waypoints", (255, 230, 0)), ("goal", (0, 255, 255))):
        if key in frame.labels:
            pts = np.atleast_2d(np.asarray(frame.labels[key], np.float64))
            rows, cols, valid = _bev.cell_index(pts)
            for r, c in zip(rows[valid], cols[valid]):
                cv2.circle(img, (int(c), int(r)), 2, colour, -1)
    cv2.circle(img, (128, 255), 3, (255, 255, 255), -1)
    return img


def pictures(frame: Frame) -> dict[str, np.ndarray]:
    """camera, semantics, depth, bev, bev_labels and a combined preview of one frame (those it has)."""
    from corruptkit import viz

    out: dict[str, np.ndarray] = {}
    if frame.image is not None:
        out["camera"] = frame.image
    if "semantics" in frame.labels:
        out["semantics"] = semantics_image(frame.labels["semantics"])
    if "depth" in frame.labels:
        out["depth"] = depth_image(frame.labels["depth"])
    if frame.points is not None:
        out["bev"] = viz.bev_image(frame.bev()[0])
        out["bev_labels"] = bev_labels_image(frame)
    cams = [out[k] for k in ("camera", "semantics", "depth") if k in out]
    bevs = [out[k] for k in ("bev", "bev_labels") if k in out]
    parts = []
    if cams:
        parts.append(viz.panel([np.vstack(cams)], [f"{frame.source}:{frame.frame_id}  camera / semantics / depth"]))
    if bevs:
        parts.append(viz.panel(bevs, ["BEV (height, intensity)", "BEV labels, boxes, waypoints"][: len(bevs)]))
    if parts:
        width = max(p.shape[1] for p in parts)
        parts = [np.hstack([p, np.full((p.shape[0], width - p.shape[1], 3), 255, np.uint8)]) for p in parts]
        out["preview"] = np.vstack(parts)
    return out
