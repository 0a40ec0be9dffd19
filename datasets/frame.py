"""The one record every scene source returns (:class:`Frame`), the random-access :class:`Source`
protocol they share, and :class:`DataError` for unreadable files.

Conventions every reader follows (SPEC section 3):

- ``image``: uint8 RGB (H, W, 3), or None when the source has no camera.
- ``points``: float32 (N, 4) x, y, z, intensity in the sensor frame (x forward, y left, z up, metres),
  intensity normalised to [0, 1] per source; None when the source has no LiDAR.
- ``ground_z``: z of the ground plane in that sensor frame (negative for a roof sensor), from the
  source's mounting metadata where known; None means "estimate it" (:func:`bev.estimate_ground_z`).
- ``labels`` (all optional):
  ``boxes`` float32 (M, 7) x, y, z (box centre), length, width, height, yaw (radians about z, 0 along
  +x, counter-clockwise) in the sensor frame, with ``box_classes`` (list of M str);
  ``semantics`` uint8 (H, W) camera classes; ``depth`` float32 (H, W) metres along the optical axis;
  ``bev_seg`` uint8 (256, 256); ``waypoints`` float32 (T, 2) future ego positions x, y in the
  current ego frame; ``goal`` float32 (2,) navigation goal in the ego frame.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from corruptkit.datasets import bev as _bev

__all__ = ["Frame", "Source", "DataError", "check_index"]


class DataError(ValueError):
    """A recording file or folder cannot be read. The message names the path and the problem."""

    def __init__(self, path: Any, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclasses.dataclass(eq=False)
class Frame:
    """One synchronised sensor frame. Treat it as immutable: :meth:`bev` caches its result.

    Attributes:
        source: where it came from ("synthetic", "kitti", "nuscenes", "transfuser", "generic").
        frame_id: unique within the source (e.g. "000000", a file stem, "seed3-f0002").
        image: uint8 (H, W, 3) RGB or None.
        points: float32 (N, 4) x, y, z, intensity in [0, 1], SPEC sensor frame, or None.
        ground_z: ground plane z in the sensor frame, metres, or None (estimated when needed).
        calib: source-specific calibration (camera matrices, mounting height, axis conventions).
        labels: optional ground truth (see the module docstring for keys and layouts).
        sequence: the route / log / drive this frame belongs to ("" when unknown); consecutive
            frames of one sequence share it (used for route-level persistent corruption).
    """

    source: str
    frame_id: str
    image: np.ndarray | None = None
    points: np.ndarray | None = None
    ground_z: float | None = None
    calib: dict[str, Any] = dataclasses.field(default_factory=dict)
    labels: dict[str, Any] = dataclasses.field(default_factory=dict)
    sequence: str = ""
    _cache: dict[str, Any] = dataclasses.field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.image is not None:
            img = self.image
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(f"Frame.image must be uint8 RGB (H, W, 3); got {_describe(img)}")
        if self.points is not None:
            pts = self.points
            if not isinstance(pts, np.ndarray) or pts.dtype != np.float32 or pts.ndim != 2 or pts.shape[1] != 4:
                raise ValueError(f"Frame.points must be float32 (N, 4) x, y, z, intensity; got {_describe(pts)}")
        if self.ground_z is not None:
            self.ground_z = float(self.ground_z)

    def bev(self) -> tuple[np.ndarray, np.ndarray]:
        """The paper's BEV of :attr:`points` and its occupancy (:func:`bev.encode_bev`), cached.

        Returns:
            (bev float32 (2, 256, 256), occupancy bool (256, 256)).

        Raises:
            ValueError: the frame has no point cloud.
        """
        if "bev" not in self._cache:
            self._cache["bev"] = _bev.encode_bev(self._require_points(), ground_z=self.ground_z)
        return self._cache["bev"]

    def bev_transfuser(self) -> np.ndarray:
        """The TransFuser-compatible BEV (:func:`bev.encode_transfuser`), float32 (2, 256, 256), cached."""
        if "bev_transfuser" not in self._cache:
            self._cache["bev_transfuser"] = _bev.encode_transfuser(self._require_points(), ground_z=self.ground_z)
        return self._cache["bev_transfuser"]

    def _require_points(self) -> np.ndarray:
        if self.points is None:
            raise ValueError(f"frame {self.source}:{self.frame_id} has no point cloud, so no BEV")
        return self.points

    def summary(self) -> str:
        """One line: id, image size, point count, label keys."""
        img = "no image" if self.image is None else f"image {self.image.shape[1]}x{self.image.shape[0]}"
        pts = "no points" if self.points is None else f"{self.points.shape[0]} points"
        return f"{self.source}:{self.frame_id} {img}, {pts}, labels [{', '.join(sorted(self.labels))}]"


def check_index(index: Any, name: str = "index") -> int:
    """A frame index as an int: Python and NumPy integers only (no floats, strings, bools, slices)."""
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
        raise TypeError(f"{name} must be an int; got {type(index).__name__} {index!r}")
    return int(index)


class Source(Sequence[Frame]):
    """Random access to the frames of one recording, in a fixed order: ``len(s)``, ``s[i]``, iteration.

    Subclasses list their frames cheaply in ``__init__`` (set :attr:`ids`) and read one frame in
    :meth:`_load`; a frame is read from disk every time it is indexed.
    """

    name: str = "source"

    def __init__(self, ids: Sequence[str]) -> None:
        # a list, or a Sequence that computes its ids (the synthetic source's may be long)
        self.ids: Sequence[str] = list(ids) if isinstance(ids, (list, tuple)) or not isinstance(ids, Sequence) else ids

    def __len__(self) -> int:
        return len(self.ids)

    def __getitem__(self, index: int) -> Frame:  # type: ignore[override]
        i = check_index(index, f"{type(self).__name__} index")
        n = len(self.ids)
        if not -n <= i < n:
            raise IndexError(f"frame index {index} out of range for {self.name} with {n} frames")
        return self._load(i % n)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self._load(i)

    def _load(self, i: int) -> Frame:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}: {len(self)} frames>"


def _describe(x: Any) -> str:
    return f"{x.dtype} {tuple(x.shape)}" if isinstance(x, np.ndarray) else type(x).__name__
