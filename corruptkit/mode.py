"""The typed base class of every corruption mode.

A mode is one file under ``corruptkit/camera/`` or ``corruptkit/lidar/`` holding a subclass of
:class:`Mode` decorated with :func:`corruptkit.registry.register_mode`::

    @register_mode("camera/ghosting")
    class Ghosting(Mode):
        params_schema = {"shift_px": Num(0.0, 64.0), ...}

        @staticmethod
        def sample(image, *, rng, K_target): ...   # params (plain JSON) drawn from rng, K solved

        @staticmethod
        def apply(image, params): ...              # the pure kernel: (data, mask[, extras])

Registration fills the class attributes that come from the catalog row (``spec``, ``qualified``,
``mode_id``, ``inputs``); nothing a mode file types repeats the catalog.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from corruptkit.catalog import INPUT_FORMS, ModeSpec
from corruptkit.params import Field

__all__ = ["Mode", "ApplyResult", "INPUT_FORMS", "input_form"]

#: What ``Mode.apply`` returns: ``(data, mask)`` or ``(data, mask, extras)`` with extras a dict of
#: mode-specific companions (e.g. the BEV of a corrupted point cloud).
ApplyResult = tuple[Any, ...]


def input_form(modality: str, x: np.ndarray) -> str:
    """The catalog's name of the form of a validated input: ``"image"``, ``"bev"`` or ``"points"``."""
    if modality == "camera":
        return "image"
    return "points" if x.ndim == 2 else "bev"


class Mode:
    """Base class of a corruption mode: a thin sampler and a pure kernel (STYLE.md rule 1).

    Attributes:
        spec: the mode's catalog row (:class:`corruptkit.catalog.ModeSpec`).
        qualified: ``"<modality>/<name>"``, e.g. ``"camera/motion_blur"``.
        mode_id: the stable identifier of the catalog row (``"camera.motion_blur"``), never reused.
        inputs: the input forms the mode accepts, from the catalog: ``("image",)`` for camera modes,
            ``("bev", "points")`` or ``("bev",)`` for LiDAR modes.
        params_schema: the declared params table checked by :func:`corruptkit.replay` before
            :meth:`apply` (see :mod:`corruptkit.params`); None only while a mode has not declared one.
    """

    spec: ClassVar[ModeSpec]
    qualified: ClassVar[str]
    mode_id: ClassVar[str]
    inputs: ClassVar[tuple[str, ...]]
    params_schema: ClassVar[Mapping[str, Field] | None] = None

    @classmethod
    def accepts(cls, form: str) -> bool:
        """Whether the mode acts on inputs of ``form`` (``"image"``, ``"bev"`` or ``"points"``)."""
        return form in cls.spec.inputs

    @staticmethod
    def sample(x: np.ndarray, *, rng: np.random.Generator, K_target: float | None) -> dict[str, Any]:
        """Draw the mode's params from ``rng``, solving its strength so that K hits ``K_target``.

        Args:
            x: the validated input (see :meth:`apply`).
            rng: the only source of randomness.
            K_target: target K in percent, or None to draw K from the catalog's training range.

        Returns:
            Plain JSON data (no arrays) that :meth:`apply` turns into the corruption.
        """
        raise NotImplementedError

    @staticmethod
    def apply(x: np.ndarray, params: dict[str, Any]) -> ApplyResult:
        """The pure kernel: no RNG, the same params give the same bytes.

        Args:
            x: a uint8 (H, W, 3) frame (camera), a float32 (2, 256, 256) BEV or a float32 (N, 4+)
                point cloud (LiDAR).
            params: what :meth:`sample` drew (checked against :attr:`params_schema` by ``replay``).

        Returns:
            ``(data, mask)`` or ``(data, mask, extras)``; mask float32 (H, W) in [0, 1].
        """
        raise NotImplementedError
