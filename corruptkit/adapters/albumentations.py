"""corruptkit as an albumentations transform, with the damage mask as a named mask target.

>>> import albumentations as A
>>> from corruptkit.adapters.albumentations import Compose, Corrupt
>>> aug = Compose([Corrupt("camera/local_occlusion", level=3), A.RandomCrop(128, 128)], seed=0)
>>> out = aug(image=image)                                                      # doctest: +SKIP
>>> out["image"], out["corruption_mask"]   # the mask was cropped with the image  # doctest: +SKIP
>>> K = 100 * out["corruption_mask"].mean()  # K of the mask as returned, after the crop  # doctest: +SKIP

The mask travels through later geometric transforms as an albumentations *mask* target named
``corruption_mask``: that name must be declared to ``A.Compose`` as
``additional_targets={"corruption_mask": "mask"}``, which :func:`Compose` here does for you (a plain
``A.Compose`` without it passes the mask on untransformed). ``out["corruption"]`` holds the record
(mode, K and K_target at the input's size, seed, params) for ``ck.replay`` on the uncropped input.
Requires ``pip install 'corruptkit[albumentations]'`` (albumentations >= 2.0).
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import albumentations as A
    from albumentations.core.transforms_interface import DualTransform
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "corruptkit.adapters.albumentations needs albumentations: pip install 'corruptkit[albumentations]'"
    ) from exc

import corruptkit as ck
from corruptkit.levels import check_level
from corruptkit.severity import check_K

__all__ = ["Corrupt", "Compose", "MASK_KEY", "TARGETS"]

#: The name the damage mask travels under, and the additional_targets entry that declares it.
MASK_KEY = "corruption_mask"
TARGETS = {MASK_KEY: "mask"}


class Corrupt(DualTransform):
    """Corrupt the image with one corruptkit camera mode and add its damage mask.

    Args:
        mode: a camera mode, ``"camera/<name>"`` or a unique bare name.
        K: None (drawn from the mode's training range), a target in percent (``45.0`` or ``"45%"``), or
            a range ``(lo, hi)`` to draw the target uniformly from.
        level: a benchmark level 1-5 instead of ``K``.
        p: probability of applying; when not applied the mask is all zeros and the image untouched.

    Targets: ``image`` (uint8 (H, W, 3) RGB) is corrupted; ``mask``/``masks`` and any other mask
    target pass through unchanged (the corruption moves no pixel). Adds ``corruption_mask``, float32
    (H, W) in [0, 1], and ``corruption`` (the JSON record, None when not applied).

    Raises:
        ValueError / TypeError: not a camera mode, K and level both given, a bad K or level.
    """

    def __init__(self, mode: str, K: float | str | tuple[float, float] | None = None, level: int | None = None, p: float = 1.0) -> None:
        super().__init__(p=p)
        self.mode = ck.resolve_name(mode)
        if not self.mode.startswith("camera/"):
            raise ValueError(f"mode must be a camera mode for an image transform; got {self.mode!r}")
        if K is not None and level is not None:
            raise ValueError(f"give K or level, not both; got K={K!r} and level={level!r}")
        if isinstance(K, (tuple, list)):
            if len(K) != 2:
                raise ValueError(f"K as a range must be (lo, hi); got {K!r}")
            lo, hi = check_K(K[0], "K[0]"), check_K(K[1], "K[1]")
            if lo > hi:
                raise ValueError(f"K range must have lo <= hi; got {K!r}")
            self.K: Any = (lo, hi)
        else:
            self.K = None if K is None else check_K(K)
        self.level = None if level is None else check_level(level)
        self.add_targets(TARGETS)

    def get_params(self) -> dict[str, Any]:
        # albumentations' per-transform Generator (seeded by A.Compose(seed=...)): no global RNG
        seed = int(self.random_generator.integers(0, 2**63 - 1))
        K = self.K
        if isinstance(K, tuple):
            K = float(self.random_generator.uniform(K[0], K[1]))
        return {"ck_seed": seed, "ck_K": K}

    def apply_with_params(self, params: dict[str, Any], *args: Any, **kwargs: Any) -> dict[str, Any]:
        image = kwargs.get("image")
        if image is None:
            raise ValueError("Corrupt needs an 'image' target (uint8 (H, W, 3) RGB)")
        r = ck.corrupt(image, self.mode, K=params.get("ck_K"), level=self.level, seed=params["ck_seed"])
        res = {k: v for k, v in kwargs.items()}
        res["image"] = r.data
        res[MASK_KEY] = r.mask
        res["corruption"] = r.record()
        return res

    def __call__(self, *args: Any, force_apply: bool = False, **kwargs: Any) -> Any:
        out = super().__call__(*args, force_apply=force_apply, **kwargs)
        if MASK_KEY not in out and out.get("image") is not None:  # not applied (p): an honest zero mask
            out[MASK_KEY] = np.zeros(out["image"].shape[:2], np.float32)
            out["corruption"] = None
        return out

    def apply(self, img: np.ndarray, **params: Any) -> np.ndarray:  # used only through apply_with_params
        return img

    def apply_to_mask(self, mask: np.ndarray, **params: Any) -> np.ndarray:
        return mask

    def get_transform_init_args_names(self) -> tuple[str, ...]:
        return ("mode", "K", "level")


def Compose(transforms: list[Any], **kwargs: Any) -> A.Compose:
    """``A.Compose`` with ``corruption_mask`` declared as a mask target, so geometric transforms after
    :class:`Corrupt` move the damage mask with the image. Other keyword arguments go to ``A.Compose``."""
    targets = {**TARGETS, **(kwargs.pop("additional_targets", None) or {})}
    return A.Compose(transforms, additional_targets=targets, **kwargs)
