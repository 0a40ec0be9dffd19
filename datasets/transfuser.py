"""TransFuser / CARLA route-folder reader.

Layout (``TransfuserSource(path)``): a route folder with ``rgb/`` (or ``rgb_front/``) ``*.png``,
``lidar/*.npy`` and ``measurements/*.json`` sharing stems (``0000``, ``0001``, ...), or a folder of
such route folders (routes in sorted order, frames in stem order).

Points: each ``lidar/*.npy`` is the raw CARLA ``sensor.lidar.ray_cast`` output, (N, 4) x, y, z,
intensity in the sensor's Unreal frame (x forward, y right, z up; intensity already in [0, 1]). The
reader rotates by the sensor's mounting yaw (``lidar_yaw_deg``, default -90 degrees as in
TransFuser's data-collection agent) and flips y, giving SPEC's x forward, y left.
``ground_z = -lidar_height_m`` with TransFuser's mounting height 2.5 m (sensor at x = 1.3, z = 2.5).

Labels from measurements (keys ``x``, ``y``, ``theta``, ``x_command``, ``y_command``; a NaN theta is
read as 0 like TransFuser's loader): ``goal`` is the command point and ``waypoints`` the positions of
the next 4 frames of the route, both in the current ego frame (x forward, y left); they equal
TransFuser's local (x right, y down) targets rotated into SPEC's axes: forward = cos(theta) dx +
sin(theta) dy, left = sin(theta) dx - cos(theta) dy. The last 4 frames of a route have no waypoints.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from corruptkit.datasets._io import check_image_size, finite_points, read_image, read_npy_points, read_text, require_dir, stems
from corruptkit.datasets.frame import DataError, Frame, Source

__all__ = ["TransfuserSource", "LIDAR_HEIGHT_M", "LIDAR_YAW_DEG", "N_WAYPOINTS", "to_ego"]

#: TransFuser's LiDAR mounting height above the ground, metres.
LIDAR_HEIGHT_M = 2.5
#: TransFuser's LiDAR mounting yaw in CARLA (degrees).
LIDAR_YAW_DEG = -90.0
#: Future waypoints per frame.
N_WAYPOINTS = 4


def _is_route(d: Path) -> bool:
    return (d / "lidar").is_dir() or (d / "rgb").is_dir() or (d / "rgb_front").is_dir()


def to_ego(x: float, y: float, theta: float, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """World points (px, py) -> float32 (M, 2) in the ego frame at (x, y, theta): x forward, y left."""
    dx, dy = np.asarray(px, np.float64) - x, np.asarray(py, np.float64) - y
    c, s = math.cos(theta), math.sin(theta)
    return np.column_stack([c * dx + s * dy, s * dx - c * dy]).astype(np.float32)


class TransfuserSource(Source):
    """Frames of TransFuser/CARLA route folders (see the module docstring)."""

    name = "transfuser"

    def __init__(self, path: str | Path, *, lidar_yaw_deg: float = LIDAR_YAW_DEG,
                 lidar_height_m: float = LIDAR_HEIGHT_M, image_size: tuple[int, int] | None = None) -> None:
        self.image_size = check_image_size(image_size)
        root = require_dir(path, "TransFuser route folder")
        routes = [root] if _is_route(root) else sorted(d for d in root.iterdir() if d.is_dir() and _is_route(d))
        if not routes:
            raise DataError(root, "not a TransFuser route folder: no lidar/ or rgb/ subfolder (nor routes containing them)")
        self.lidar_yaw_deg, self.lidar_height_m = float(lidar_yaw_deg), float(lidar_height_m)
        self._frames: list[tuple[Path, str, list[str], int]] = []  # (route, stem, route stems, position)
        ids = []
        for r in routes:
            rgb = r / "rgb" if (r / "rgb").is_dir() else r / "rgb_front"
            names = stems(r / "lidar", ".npy") if (r / "lidar").is_dir() else stems(rgb, ".png")
            order = sorted(names)
            if not order:
                raise DataError(r, "route folder holds no lidar/*.npy or rgb/*.png frames")
            for k, stem in enumerate(order):
                self._frames.append((r, stem, order, k))
                ids.append(f"{r.name}/{stem}" if len(routes) > 1 else stem)
        super().__init__(ids)

    def _lidar(self, path: Path) -> np.ndarray:
        raw = finite_points(read_npy_points(path), path)
        lo, hi = float(raw[:, 3].min()), float(raw[:, 3].max())
        if lo < 0 or hi > 1:
            raise DataError(path, f"intensity (column 4) outside CARLA's [0, 1] ({lo:g}..{hi:g})")
        yaw = math.radians(self.lidar_yaw_deg)
        c, s = np.float32(math.cos(yaw)), np.float32(math.sin(yaw))
        out = np.empty((raw.shape[0], 4), np.float32)
        out[:, 0] = c * raw[:, 0] - s * raw[:, 1]  # sensor -> vehicle (Unreal, y right)
        out[:, 1] = -(s * raw[:, 0] + c * raw[:, 1])  # ... then y right -> y left
        out[:, 2:4] = raw[:, 2:4]
        return out

    def _load(self, i: int) -> Frame:
        route, stem, order, k = self._frames[i]
        rgb = route / "rgb" if (route / "rgb").is_dir() else route / "rgb_front"
        lidar_p, img_p, meas_p = route / "lidar" / f"{stem}.npy", rgb / f"{stem}.png", route / "measurements" / f"{stem}.json"
        points = self._lidar(lidar_p) if lidar_p.exists() else None
        image = read_image(img_p, self.image_size) if img_p.exists() else None
        if points is None and image is None:
            raise DataError(lidar_p, "neither this scan nor its rgb image exists")
        labels: dict[str, Any] = {}
        if meas_p.exists():
            m = _measurement(meas_p)
            labels["measurements"] = m
            ex, ey, th = m["x"], m["y"], m["theta"]
            if "x_command" in m and "y_command" in m:
                labels["goal"] = to_ego(ex, ey, th, [m["x_command"]], [m["y_command"]])[0]
            future = order[k + 1 : k + 1 + N_WAYPOINTS]
            paths = [route / "measurements" / f"{s}.json" for s in future]
            if len(future) == N_WAYPOINTS and all(p.exists() for p in paths):
                fut = [_measurement(p) for p in paths]
                labels["waypoints"] = to_ego(ex, ey, th, [f["x"] for f in fut], [f["y"] for f in fut])
        calib = {"lidar_height_m": self.lidar_height_m, "lidar_yaw_deg": self.lidar_yaw_deg,
                 "axes": "CARLA sensor frame (x forward, y right) rotated by the mounting yaw, y flipped to left"}
        return Frame(source="transfuser", frame_id=self.ids[i], image=image, points=points,
                     ground_z=-self.lidar_height_m, calib=calib, labels=labels, sequence=route.name)


def _measurement(path: Path) -> dict[str, Any]:
    try:
        m = json.loads(read_text(path, "measurements JSON"))
    except json.JSONDecodeError as exc:
        raise DataError(path, f"unreadable measurements JSON ({str(exc).splitlines()[0]})") from None
    if not isinstance(m, dict):
        raise DataError(path, f"measurements must be a JSON object; got {type(m).__name__}")
    for key in ("x", "y", "theta"):
        if not isinstance(m.get(key), (int, float)):
            raise DataError(path, f"measurements lack a numeric {key!r}")
    if math.isnan(m["theta"]):
        m["theta"] = 0.0
    return m
