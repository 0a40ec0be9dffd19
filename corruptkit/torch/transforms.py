"""corruptkit on torch tensors: :func:`corrupt_batch` for image batches and :class:`Corrupt`, an
``nn.Module`` for torchvision v2 pipelines (torchvision itself is optional).

The corruption runs in numpy on the CPU (each mode's kernel is defined on uint8 RGB); tensors are
moved there and back. K is the K of the mask as returned: after a later crop or resize, recompute it
from the transformed mask, ``K = 100 * mask.float().mean()``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch

import corruptkit as ck

__all__ = ["BatchCorruption", "corrupt_batch", "item_seeds", "Corrupt"]


class BatchCorruption(NamedTuple):
    """What :func:`corrupt_batch` returns.

    Attributes:
        data: the corrupted images, the input's shape, dtype and device.
        mask: float32 (B, H, W) in [0, 1] on the input's device.
        K: float64 (B,), ``100 * mask[i].mean()`` of each item.
        seeds: the per-item seeds (replay item i with ``ck.corrupt(x_i, mode, ..., seed=seeds[i])``).
        params: the per-item ``Corruption.params`` (for ``ck.replay``).
    """

    data: torch.Tensor
    mask: torch.Tensor
    K: torch.Tensor
    seeds: list[int]
    params: list[dict[str, Any]]


def item_seeds(seed: int, n: int) -> list[int]:
    """``n`` independent 63-bit seeds from one seed, via ``SeedSequence(seed).spawn(n)``."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TypeError(f"seed must be a non-negative int; got {seed!r}")
    return [int(c.generate_state(1, np.uint64)[0] >> np.uint64(1)) for c in np.random.SeedSequence(int(seed)).spawn(n)]


def _to_uint8_hwc(images: torch.Tensor) -> np.ndarray:
    x = images.detach().to("cpu")
    if x.dtype == torch.uint8:
        arr = x.numpy()
    elif x.dtype.is_floating_point:
        if not torch.isfinite(x).all() or float(x.min()) < 0.0 or float(x.max()) > 1.0:
            raise ValueError("float images must be finite and in [0, 1]")
        arr = torch.round(x.float() * 255.0).to(torch.uint8).numpy()
    else:
        raise TypeError(f"images must be uint8 or float in [0, 1]; got {x.dtype}")
    return np.ascontiguousarray(arr.transpose(0, 2, 3, 1))


def corrupt_batch(
    images: torch.Tensor,
    mode: str,
    K: float | str | None = None,
    level: int | None = None,
    seed: int = 0,
) -> BatchCorruption:
    """Corrupt every image of a batch with one camera mode, item i with its own seed.

    Args:
        images: (B, 3, H, W) uint8, or float in [0, 1] (converted to 8 bits for the kernel; where the
            mask is 0 the float input is returned unchanged, bit for bit).
        mode: a camera mode (``"camera/<name>"`` or a unique bare name).
        K: target severity in percent (``45.0`` or ``"45%"``); None draws it per item.
        level: a benchmark level 1-5 instead of ``K``.
        seed: the batch seed; item seeds are :func:`item_seeds` ``(seed, B)``.

    Returns:
        BatchCorruption: data (B, 3, H, W) like ``images``, mask (B, H, W) float32, K (B,) float64,
        seeds, params.

    Raises:
        TypeError / ValueError: not a (B, 3, H, W) tensor, a bad dtype or range, not a camera mode,
            K and level both given.
        SeverityError: a target one item cannot reach.
    """
    if not isinstance(images, torch.Tensor):
        raise TypeError(f"images must be a torch.Tensor (B, 3, H, W); got {type(images).__name__}")
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be (B, 3, H, W); got {tuple(images.shape)}")
    qualified = ck.resolve_name(mode)
    if not qualified.startswith("camera/"):
        raise ValueError(f"mode must be a camera mode for image tensors; got {qualified!r}")
    hwc = _to_uint8_hwc(images)
    seeds = item_seeds(seed, images.shape[0])
    outs, masks, params = [], [], []
    for x, s in zip(hwc, seeds):
        r = ck.corrupt(x, qualified, K=K, level=level, seed=s)
        outs.append(r.data)
        masks.append(r.mask)
        params.append(r.params)
    data_np = np.stack(outs).transpose(0, 3, 1, 2)
    mask = torch.from_numpy(np.stack(masks))
    K_t = torch.from_numpy(100.0 * np.stack(masks).mean(axis=(1, 2), dtype=np.float64))
    if images.dtype == torch.uint8:
        data = torch.from_numpy(np.ascontiguousarray(data_np))
    else:
        damaged = torch.from_numpy(np.ascontiguousarray(data_np)).to(images.dtype) / 255.0
        keep = (mask == 0).unsqueeze(1)
        data = torch.where(keep, images.detach().to("cpu"), damaged)
    return BatchCorruption(data=data.to(images.device), mask=mask.to(images.device), K=K_t, seeds=seeds, params=params)


class Corrupt(torch.nn.Module):
    """A torch module corrupting (3, H, W) or (B, 3, H, W) images, for torchvision v2 pipelines.

    Each call draws new seeds from a stream fixed by ``seed`` (call j uses
    ``SeedSequence([seed, j])``), so a pipeline is reproducible. Works without torchvision; with it,
    ``return_mask=True`` returns the mask as a ``tv_tensors.Mask`` so later v2 geometric transforms
    move it with the image.

    Args:
        mode: a camera mode.
        K: target in percent, None (drawn per image), or ``(lo, hi)`` drawn uniformly per call.
        level: a benchmark level 1-5 instead of ``K``.
        seed: the stream's seed.
        return_mask: return ``(image, mask)`` instead of the image alone.
        p: probability of corrupting on a call (else the input and an all-zero mask).
    """

    def __init__(self, mode: str, K: float | str | tuple[float, float] | None = None, level: int | None = None,
                 seed: int = 0, return_mask: bool = False, p: float = 1.0) -> None:
        super().__init__()
        self.mode = ck.resolve_name(mode)
        if not self.mode.startswith("camera/"):
            raise ValueError(f"mode must be a camera mode for image tensors; got {self.mode!r}")
        if K is not None and level is not None:
            raise ValueError(f"give K or level, not both; got K={K!r} and level={level!r}")
        if not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"p must be in [0, 1]; got {p!r}")
        self.K, self.level, self.seed, self.return_mask, self.p = K, level, int(seed), bool(return_mask), float(p)
        item_seeds(self.seed, 0)  # validates the seed
        self.calls = 0

    def forward(self, image: torch.Tensor) -> Any:
        single = image.ndim == 3
        batch = image.unsqueeze(0) if single else image
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([self.seed, self.calls])))
        self.calls += 1
        K = self.K
        if isinstance(K, (tuple, list)):
            K = float(rng.uniform(float(K[0]), float(K[1])))
        apply = rng.uniform() < self.p
        if apply:
            r = corrupt_batch(batch, self.mode, K=K, level=self.level, seed=int(rng.integers(0, 2**63 - 1)))
            out, mask = r.data, r.mask
        else:
            out, mask = batch, torch.zeros(batch.shape[0], *batch.shape[2:], dtype=torch.float32, device=batch.device)
        if single:
            out, mask = out[0], mask[0]
        if hasattr(image, "as_subclass") and type(image) is not torch.Tensor:  # keep a tv_tensors.Image an Image
            out = out.as_subclass(type(image))
        if not self.return_mask:
            return out
        try:
            from torchvision import tv_tensors

            mask = tv_tensors.Mask(mask)
        except ImportError:
            pass
        return out, mask

    def extra_repr(self) -> str:
        return f"mode={self.mode!r}, K={self.K!r}, level={self.level!r}, seed={self.seed}, p={self.p}"
