"""nuScenes sample-file reader (no nuScenes devkit or metadata tables needed).

Layouts accepted (``NuScenesSource(path, camera="CAM_FRONT")``):

- a flat sample folder: ``path/LIDAR_TOP.pcd.bin`` and ``path/CAM_FRONT.jpg`` (one frame);
- the nuScenes ``samples`` tree: ``path/samples/LIDAR_TOP/*.pcd.bin`` (or ``path/LIDAR_TOP/*.pcd.bin``)
  with files named ``{log}__LIDAR_TOP__{timestamp_us}.pcd.bin``; each scan is paired with the
  ``{camera}`` image of the same log whose timestamp is nearest (within 0.1 s, else no image).

Points: nuScenes' .pcd.bin holds (N, 5) float32 x, y, z, intensity (0-255), ring in the LIDAR_TOP
frame, whose x points right and y forward. SPEC's frame has x forward, y left, so
``x_spec = y_nus, y_spec = -x_nus``; intensity is divided by 255; the ring index is dropped.
``ground_z = -1.84``: the calibrated LIDAR_TOP translation is z = 1.84 m above the ego frame, whose
origin nuScenes puts on the ground (the estimate on the shared sample scan gives -1.83).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from corruptkit.datasets._io import check_image_size, finite_points, read_bin, read_image, require_dir, stems
from corruptkit.datasets.frame import DataError, Frame, Source

__all__ = ["NuScenesSource", "read_lidar_top", "LIDAR_HEIGHT_M", "to_spec_frame"]

#: LIDAR_TOP mounting height above the ground (nuScenes calibrated_sensor translation z), metres.
LIDAR_HEIGHT_M = 1.84
_NAME = re.compile(r"^(?P<log>.+)__(?P<channel>[A-Z_]+)__(?P<ts>\d+)$")
_MAX_PAIR_GAP_US = 100_000


def to_spec_frame(raw: np.ndarray) -> np.ndarray:
    """(N, 5) nuScenes LIDAR_TOP x right, y forward, intensity 0-255 -> float32 (N, 4) SPEC frame."""
    out = np.empty((raw.shape[0], 4), np.float32)
    out[:, 0] = raw[:, 1]
    out[:, 1] = -raw[:, 0]
    out[:, 2] = raw[:, 2]
    out[:, 3] = raw[:, 3] / np.float32(255.0)
    return out


def read_lidar_top(path: str | Path) -> np.ndarray:
    """A LIDAR_TOP .pcd.bin as float32 (N, 4) in the SPEC sensor frame, intensity in [0, 1]."""
    raw = finite_points(read_bin(path, 5), path)
    lo, hi = float(raw[:, 3].min()), float(raw[:, 3].max())
    if lo < 0 or hi > 255:
        raise DataError(path, f"intensity (column 4) outside nuScenes' 0-255 ({lo:g}..{hi:g})")
    return to_spec_frame(raw)


class NuScenesSource(Source):
    """Frames of nuScenes sample files (see the module docstring)."""

    name = "nuscenes"

    def __init__(self, path: str | Path, camera: str = "CAM_FRONT", *, image_size: tuple[int, int] | None = None) -> None:
        root = require_dir(path, "nuScenes folder")
        self.root, self.camera = root, camera
        self.image_size = check_image_size(image_size)
        self._pairs: list[tuple[Path, Path | None, str]] = []
        if (root / "LIDAR_TOP.pcd.bin").exists() or (root / f"{camera}.jpg").exists():
            img = root / f"{camera}.jpg"
            self._pairs.append((root / "LIDAR_TOP.pcd.bin", img if img.exists() else None, root.name))
            ids = [root.name]
        else:
            base = root / "samples" if (root / "samples").is_dir() else root
            lidar_dir = base / "LIDAR_TOP"
            if not lidar_dir.is_dir():
                raise DataError(root, "not a nuScenes folder: no LIDAR_TOP.pcd.bin, samples/LIDAR_TOP/ or LIDAR_TOP/")
            scans = stems(lidar_dir, ".pcd.bin")
            if not scans:
                raise DataError(lidar_dir, "no .pcd.bin scans in this folder")
            cams = _by_log(stems(base / camera, ".jpg")) if (base / camera).is_dir() else {}
            ids = sorted(scans)
            for stem in ids:
                m = _NAME.match(stem)
                log, ts = (m["log"], int(m["ts"])) if m else ("", -1)
                self._pairs.append((scans[stem], _nearest(cams.get(log, []), ts), log))
        super().__init__(ids)

    def _load(self, i: int) -> Frame:
        lidar, img, log = self._pairs[i]
        points = read_lidar_top(lidar) if lidar.exists() else None
        image = read_image(img, self.image_size) if img is not None else None
        if points is None and image is None:
            raise DataError(lidar, "neither this scan nor its camera image exists")
        calib: dict[str, Any] = {
            "lidar_height_m": LIDAR_HEIGHT_M,
            "axes": "converted from nuScenes LIDAR_TOP (x right, y forward) to x forward, y left",
            "camera": self.camera if image is not None else None,
        }
        return Frame(source="nuscenes", frame_id=self.ids[i], image=image, points=points,
                     ground_z=-LIDAR_HEIGHT_M, calib=calib, labels={}, sequence=log or self.ids[i])


def _by_log(files: dict[str, Path]) -> dict[str, list[tuple[int, Path]]]:
    out: dict[str, list[tuple[int, Path]]] = {}
    for stem, p in files.items():
        m = _NAME.match(stem)
        if m:
            out.setdefault(m["log"], []).append((int(m["ts"]), p))
    return out


def _nearest(cands: list[tuple[int, Path]], ts: int) -> Path | None:
    if ts < 0 or not cands:
        return None
    gap, path = min((abs(t - ts), p) for t, p in cands)
    return path if gap <= _MAX_PAIR_GAP_US else None
