"""KITTI object-benchmark reader.

Layouts accepted (``KittiSource(path)``):

- the object layout: ``path/velodyne/*.bin``, ``path/image_2/*.png``, ``path/calib/*.txt``,
  ``path/label_2/*.txt`` (any of image_2 / calib / label_2 may be absent); frames are the sorted stems
  of ``velodyne/`` (or of ``image_2/`` when there is no velodyne folder);
- the flat single-frame layout: ``path/velodyne.bin``, ``path/image_2.png``, ``path/calib.txt``,
  ``path/label_2.txt`` (one frame, id = the folder name);
- a folder of flat single-frame folders (``kitti/000000/``, ``kitti/000001/``, ...).

Points: KITTI's velodyne frame already is SPEC's sensor frame (x forward, y left, z up) and its
reflectance is in [0, 1]. ``ground_z = -1.73``: the HDL-64E sits 1.73 m above the road.
Labels: each label_2 object (DontCare skipped) becomes a box in the velodyne frame: the camera-frame
bottom centre is moved up by h / 2, mapped through inv(R0_rect @ Tr_velo_to_cam), and the yaw is
``-rotation_y - pi / 2`` (KITTI's ry turns about the camera's downward y axis, 0 along camera x).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from corruptkit.datasets._io import check_image_size, finite_points, read_bin, read_image_sized, read_text, require_dir, stems
from corruptkit.datasets.frame import DataError, Frame, Source

__all__ = ["KittiSource", "read_calib", "read_labels", "labels_to_boxes", "LIDAR_HEIGHT_M"]

#: Height of the Velodyne HDL-64E above the road (KITTI setup), metres.
LIDAR_HEIGHT_M = 1.73

_CALIB_SHAPES = {"P0": (3, 4), "P1": (3, 4), "P2": (3, 4), "P3": (3, 4), "R0_rect": (3, 3),
                 "Tr_velo_to_cam": (3, 4), "Tr_imu_to_velo": (3, 4)}


def read_calib(path: str | Path) -> dict[str, np.ndarray]:
    """KITTI calib.txt -> {"P2": (3, 4), "R0_rect": (3, 3), "Tr_velo_to_cam": (3, 4), ...} float64."""
    p = Path(path)
    text = read_text(p, "calibration file")
    out: dict[str, np.ndarray] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise DataError(p, f"line {n} is not 'KEY: values'")
        try:
            vals = np.array([float(v) for v in rest.split()], np.float64)
        except ValueError:
            raise DataError(p, f"line {n} ({key.strip()}) has a non-numeric value") from None
        key = key.strip()
        shape = _CALIB_SHAPES.get(key)
        if shape is not None:
            if vals.size != shape[0] * shape[1]:
                raise DataError(p, f"{key} has {vals.size} values, expected {shape[0] * shape[1]}")
            vals = vals.reshape(shape)
        if not np.isfinite(vals).all():
            raise DataError(p, f"{key} has NaN/Inf values (line {n})")
        out[key] = vals
    for key in ("P2", "R0_rect", "Tr_velo_to_cam"):
        if key not in out:
            raise DataError(p, f"calibration lacks {key}")
    for key in ("R0_rect", "Tr_velo_to_cam"):  # the velodyne <-> camera transform must be invertible
        if not np.isfinite(np.linalg.cond(out[key][:, :3])) or np.linalg.cond(out[key][:, :3]) > 1e12:
            raise DataError(p, f"{key} is singular (its rotation part cannot be inverted); labels cannot reach the velodyne frame")
    return out


def read_labels(path: str | Path) -> list[dict[str, Any]]:
    """KITTI label_2 lines -> dicts with type, truncated, occluded, alpha, bbox, dimensions (h, w, l),
    location (x, y, z camera frame, bottom centre), rotation_y."""
    p = Path(path)
    lines = read_text(p, "label file").splitlines()
    objs = []
    for n, line in enumerate(lines, 1):
        f = line.split()
        if not f:
            continue
        if len(f) < 15:
            raise DataError(p, f"line {n} has {len(f)} fields, expected 15 (type ... rotation_y)")
        try:
            v = [float(x) for x in f[1:15]]
        except ValueError:
            raise DataError(p, f"line {n} has a non-numeric field") from None
        objs.append({"type": f[0], "truncated": v[0], "occluded": int(v[1]), "alpha": v[2], "bbox": v[3:7],
                     "dimensions": v[7:10], "location": v[10:13], "rotation_y": v[13]})
    return objs


def _cam_to_velo(calib: dict[str, np.ndarray]) -> np.ndarray:
    """4x4 matrix taking rectified-camera coordinates to velodyne coordinates."""
    r0 = np.eye(4)
    r0[:3, :3] = calib["R0_rect"]
    tr = np.eye(4)
    tr[:3, :4] = calib["Tr_velo_to_cam"]
    return np.linalg.inv(r0 @ tr)


def labels_to_boxes(objs: list[dict[str, Any]], calib: dict[str, np.ndarray]) -> tuple[np.ndarray, list[str]]:
    """Boxes (M, 7) x, y, z (centre), length, width, height, yaw in the velodyne frame, and classes."""
    keep = [o for o in objs if o["type"] != "DontCare"]
    boxes = np.zeros((len(keep), 7), np.float32)
    if keep:
        m = _cam_to_velo(calib)
        h, w, length = (np.array([o["dimensions"][i] for o in keep]) for i in range(3))
        loc = np.array([o["location"] for o in keep], np.float64)
        loc[:, 1] -= h / 2  # camera y points down: bottom centre -> box centre
        centre = (m @ np.column_stack([loc, np.ones(len(keep))]).T).T[:, :3]
        ry = np.array([o["rotation_y"] for o in keep])
        yaw = np.arctan2(np.sin(-ry - np.pi / 2), np.cos(-ry - np.pi / 2))
        boxes[:] = np.column_stack([centre, length, w, h, yaw])
    return boxes, [o["type"] for o in keep]


class KittiSource(Source):
    """Frames of a KITTI object-benchmark folder (see the module docstring for the layouts)."""

    name = "kitti"

    def __init__(self, path: str | Path, *, image_size: tuple[int, int] | None = None) -> None:
        root = require_dir(path, "KITTI folder")
        self.root = root
        self.image_size = check_image_size(image_size)
        self._files: list[dict[str, Path]] = []
        if (root / "velodyne").is_dir() or (root / "image_2").is_dir():
            primary = "velodyne" if (root / "velodyne").is_dir() else "image_2"
            ids = sorted(stems(root / primary, ".bin" if primary == "velodyne" else ".png"))
            if not ids:
                raise DataError(root / primary, "no frames (.bin / .png files) in this folder")
            for i in ids:
                self._files.append({k: root / k / f"{i}{ext}" for k, ext in
                                    (("velodyne", ".bin"), ("image_2", ".png"), ("calib", ".txt"), ("label_2", ".txt"))})
        elif _is_flat(root):
            ids = [root.name]
            self._files.append(_flat_files(root))
        else:
            subs = sorted(d for d in root.iterdir() if d.is_dir() and _is_flat(d))
            if not subs:
                raise DataError(root, "not a KITTI folder: no velodyne/ or image_2/ folder and no velodyne.bin")
            ids = [d.name for d in subs]
            self._files = [_flat_files(d) for d in subs]
        super().__init__(ids)

    def _load(self, i: int) -> Frame:
        files = self._files[i]
        vel, img, cal, lab = (files[k] for k in ("velodyne", "image_2", "calib", "label_2"))
        points = None
        if vel.exists():
            points = finite_points(read_bin(vel, 4), vel)
            lo, hi = float(points[:, 3].min()), float(points[:, 3].max())
            if lo < 0 or hi > 1:
                raise DataError(vel, f"reflectance (column 4) outside [0, 1] ({lo:g}..{hi:g}); not a KITTI scan")
        image, native = read_image_sized(img, self.image_size) if img.exists() else (None, None)
        if points is None and image is None:
            raise DataError(vel, "neither this scan nor its image exists")
        calib: dict[str, Any] = {"lidar_height_m": LIDAR_HEIGHT_M}
        if cal.exists():
            calib.update(read_calib(cal))
        if image is not None and self.image_size is not None:
            _rescale_projections(calib, native, self.image_size)
        labels: dict[str, Any] = {}
        if lab.exists():
            if not cal.exists():
                raise DataError(lab, f"labels need the calibration {cal.name} to reach the velodyne frame; it is missing")
            objs = read_labels(lab)
            labels["boxes"], labels["box_classes"] = labels_to_boxes(objs, calib)
            labels["kitti_objects"] = objs
        return Frame(source="kitti", frame_id=self.ids[i], image=image, points=points,
                     ground_z=-LIDAR_HEIGHT_M, calib=calib, labels=labels, sequence=self.ids[i])


def _rescale_projections(calib: dict[str, Any], native: tuple[int, int] | None, size: tuple[int, int]) -> None:
    """Scale the camera projections P0-P3 to an image resized from ``native`` to ``size`` (H, W), so
    they still map velodyne points onto its pixels; ``native_image_size`` records the file's size
    (the label_2 2-D boxes in ``kitti_objects`` stay in its pixels)."""
    if native is None:
        return
    sy, sx = size[0] / native[0], size[1] / native[1]
    for key in ("P0", "P1", "P2", "P3"):
        if key in calib:
            P = calib[key].copy()  # pixel centres map as u' + 0.5 = sx (u + 0.5), as in cv2.resize
            P[0] = sx * P[0] + 0.5 * (sx - 1.0) * P[2]
            P[1] = sy * P[1] + 0.5 * (sy - 1.0) * P[2]
            calib[key] = P
    calib["native_image_size"] = tuple(native)


def _is_flat(d: Path) -> bool:
    return (d / "velodyne.bin").is_file() or (d / "image_2.png").is_file()


def _flat_files(d: Path) -> dict[str, Path]:
    return {"velodyne": d / "velodyne.bin", "image_2": d / "image_2.png", "calib": d / "calib.txt",
            "label_2": d / "label_2.txt"}
