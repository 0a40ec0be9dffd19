"""Scene sources (installed as ``corruptkit.datasets``): the built-in synthetic driving scene, readers
for real recordings, and the BEV encoders.

>>> from corruptkit.datasets import open_source
>>> src = open_source("kitti:../shared/data/real/kitti")       # doctest: +SKIP
>>> frame = src[0]; bev, occupancy = frame.bev()                 # doctest: +SKIP

Every source is a random-access sequence of :class:`Frame` (``len(src)``, ``src[i]``, fixed order).
Specs: ``"synthetic"`` / ``"synthetic:SEED"``, ``"kitti:DIR"``, ``"nuscenes:DIR"``,
``"transfuser:DIR"``, ``"generic:PATH"``, or a bare path whose layout is recognised (see :func:`load`).
Submodules load lazily: open3d (synthetic scene, .pcd/.ply) is imported only when used.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from corruptkit.datasets.frame import DataError, Frame, Source, check_index

__all__ = ["Frame", "Source", "DataError", "load", "load_frame", "open_source", "detect", "KINDS", "MAX_PIXELS"]


def _max_pixels_from_env(default: int) -> int:
    text = os.environ.get("CORRUPTKIT_MAX_PIXELS")
    if text is None:
        return default
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError(f"CORRUPTKIT_MAX_PIXELS must be a positive integer (pixels); got {text!r}")
    return value


#: Largest image (height x width, in pixels) a reader decodes: checked from the PNG IHDR / JPEG SOF
#: header before decoding, so a small file that claims a huge frame (a decompression bomb: 379 kB of
#: PNG that decodes to 1.2 GB) is a DataError instead. 50 Mpx holds an 8K frame (33 Mpx); set
#: ``corruptkit.datasets.MAX_PIXELS`` or the environment variable ``CORRUPTKIT_MAX_PIXELS`` to change it.
MAX_PIXELS: int = _max_pixels_from_env(50_000_000)

#: Source kinds a spec may name.
KINDS = ("synthetic", "kitti", "nuscenes", "transfuser", "generic")


def detect(path: str | Path) -> str:
    """The source kind of a path: 'kitti', 'nuscenes', 'transfuser' or 'generic' (by its layout)."""
    p = Path(path)
    if not p.exists():
        raise DataError(p, "file or folder does not exist")
    if p.is_file():
        return "generic"
    if any((p / n).exists() for n in ("velodyne", "image_2", "velodyne.bin", "image_2.png")):
        return "kitti"
    if any((p / n).exists() for n in ("LIDAR_TOP.pcd.bin", "LIDAR_TOP", "samples", "CAM_FRONT.jpg")):
        return "nuscenes"
    if any((p / n).is_dir() for n in ("lidar", "rgb", "rgb_front", "measurements")):
        return "transfuser"
    subs = [d for d in sorted(p.iterdir()) if d.is_dir()]
    for d in subs:
        if (d / "velodyne.bin").exists() or (d / "image_2.png").exists():
            return "kitti"
        if (d / "lidar").is_dir() or (d / "rgb").is_dir() or (d / "rgb_front").is_dir():
            return "transfuser"
    return "generic"


def open_source(spec: str | Path, **options: Any) -> Source:
    """Open a source from a spec string or a path.

    Args:
        spec: ``"synthetic"``, ``"synthetic:SEED"``, ``"kitti:DIR"``, ``"nuscenes:DIR"``,
            ``"transfuser:DIR"``, ``"generic:PATH"`` or a bare path (layout detected by :func:`detect`).
        **options: passed to the source class (``SyntheticSource(seed, routes, frames_per_route, ...)``,
            ``NuScenesSource(camera=...)``, ``TransfuserSource(lidar_yaw_deg=..., lidar_height_m=...)``,
            ``GenericSource(columns=...)``); every real reader takes ``image_size=(H, W)`` (camera frames
            decoded reduced where the target allows, then resized), the synthetic source ``camera_size``.

    Returns:
        A :class:`Source`: ``len()``, ``src[i] -> Frame``, deterministic order.

    Raises:
        DataError: a missing or unrecognisable folder or file.
        ValueError: an unknown kind in the spec.
    """
    text = str(spec)
    kind, sep, rest = text.partition(":")
    if sep and kind not in KINDS and len(kind) > 1 and kind.replace("_", "").isalnum() and not Path(text).exists():
        # "foo:DIR": a scheme we do not know (a one-letter "C:" is a Windows drive, not a scheme)
        known = ", ".join(["synthetic", "synthetic:SEED", *(f"{k}:{'PATH' if k == 'generic' else 'DIR'}" for k in KINDS if k != "synthetic")])
        raise ValueError(f"unknown source kind {kind!r} in {text!r}; known: {known}, or a bare path")
    if not sep or kind not in KINDS:
        if text == "synthetic":
            kind, rest = "synthetic", ""
        else:
            kind, rest = detect(text), text
    if kind == "synthetic":
        from corruptkit.datasets.synthetic import SyntheticSource

        if rest:
            try:
                options.setdefault("seed", int(rest))
            except ValueError:
                raise ValueError(f"spec must be 'synthetic' or 'synthetic:SEED' with an integer seed; got {text!r}") from None
        return SyntheticSource(**options)
    if not rest:
        raise ValueError(f"spec {text!r} names no path; write {kind}:DIR")
    if kind == "kitti":
        from corruptkit.datasets.kitti import KittiSource

        return KittiSource(rest, **options)
    if kind == "nuscenes":
        from corruptkit.datasets.nuscenes import NuScenesSource

        return NuScenesSource(rest, **options)
    if kind == "transfuser":
        from corruptkit.datasets.transfuser import TransfuserSource

        return TransfuserSource(rest, **options)
    from corruptkit.datasets.generic import GenericSource

    return GenericSource(rest, **options)


def load(path_or_spec: str | Path, **options: Any) -> Source:
    """Alias of :func:`open_source` (the dataset generator's entry point)."""
    return open_source(path_or_spec, **options)


def load_frame(path_or_spec: str | Path, index: int = 0, **options: Any) -> Frame:
    """One frame of a source: ``open_source(path_or_spec, **options)[index]`` (the CLI's ``--input``).

    Raises:
        TypeError: ``index`` is not an int.
    """
    index = check_index(index)
    return open_source(path_or_spec, **options)[index]
