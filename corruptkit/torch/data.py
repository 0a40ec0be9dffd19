"""Data loading for torch: Parquet shards, online corruption inside any dataset, and a collate.

- :class:`ShardDataset`: an ``IterableDataset`` over the row groups of a shard set
  (``corruptkit.shards.open_dataset``). Row groups are dealt round-robin to the
  ``world_size * num_workers`` readers of a run (DDP ranks times DataLoader workers), so every row
  is read exactly once per epoch, by exactly one reader.
- :class:`OnlineCorruption`: wraps a map-style dataset and corrupts each frame with a
  ``ck.Augmentor``. The draw of sample ``i`` in epoch ``e`` comes from the augmentor's stream at
  index ``e * len(dataset) + i`` (a pure function of (seed, epoch, index)), so no two samples of a run
  share a draw and batches are the same for any number of workers.
- :func:`collate`: stacks samples into (N, 3, H, W) float images in [0, 1], (N, 2, 256, 256) BEVs,
  (N, H, W) masks, K, stable mode ids and fault flags.

Everything here holds plain data (paths, ints, the augmentor's plain fields) and pickles under both
the fork and the spawn start methods; a shard reader is opened lazily inside each process.

The epoch lives in a one-element shared-memory tensor (:class:`SharedEpoch`), read per item, so
``set_epoch`` in the main process reaches the workers of a ``DataLoader(...,
persistent_workers=True)``, which keep their copy of the dataset from one epoch to the next.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset, IterableDataset, get_worker_info

import corruptkit as ck
from corruptkit.rng import ROW_ORDER_CODE, SHARD_ORDER_CODE, make_rng

__all__ = ["CLEAN_ID", "MODE_NAMES", "OnlineCorruption", "SharedEpoch", "ShardDataset", "collate", "mode_id", "reader_slot"]

#: Mode ids: 0 is a frame left clean, then the catalog's modes in ``ck.catalog()`` order (1-13).
MODE_NAMES: tuple[str, ...] = ("clean", *(s.qualified for s in ck.catalog()))
CLEAN_ID = 0
_MODE_IDS = {name: i for i, name in enumerate(MODE_NAMES)}


def mode_id(mode: str) -> int:
    """The stable integer id of a qualified mode name (``"clean"`` -> 0).

    Raises:
        ValueError: a name that is neither ``"clean"`` nor a catalog mode.
    """
    try:
        return _MODE_IDS[mode]
    except KeyError:
        raise ValueError(f"mode must be 'clean' or a qualified catalog mode such as 'camera/motion_blur'; got {mode!r}") from None


def _int_arg(name: str, value: Any, lo: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise TypeError(f"{name} must be an int >= {lo}; got {value!r}")
    return int(value)


class SharedEpoch:
    """An epoch number in shared memory: set in the main process, read in every DataLoader worker.

    A ``DataLoader`` worker holds its own copy of the dataset; with ``persistent_workers=True`` that
    copy lives across epochs, so a plain ``self.epoch = e`` set in the main process never reaches
    it. The value here is a one-element int64 tensor moved to shared memory: forked workers map the
    same pages, and spawned workers receive it through torch's multiprocessing pickler, which
    shares the storage instead of copying it. A plain ``pickle.dumps`` copies the value.
    """

    def __init__(self, epoch: int = 0) -> None:
        self._value = torch.zeros(1, dtype=torch.int64).share_memory_()
        self.set(epoch)

    def get(self) -> int:
        return int(self._value[0])

    def set(self, epoch: int) -> None:
        self._value[0] = _int_arg("epoch", epoch)


def reader_slot(rank: int | None = None, world_size: int | None = None) -> tuple[int, int]:
    """(slot, readers) of the calling process: ``rank * num_workers + worker_id`` out of ``world_size * num_workers``.

    ``rank``/``world_size`` default to the initialised ``torch.distributed`` group (else 0 / 1); the
    worker comes from ``torch.utils.data.get_worker_info()``.
    """
    if rank is None or world_size is None:
        dist = torch.distributed
        if dist.is_available() and dist.is_initialized():
            rank = dist.get_rank() if rank is None else rank
            world_size = dist.get_world_size() if world_size is None else world_size
        rank = 0 if rank is None else rank
        world_size = 1 if world_size is None else world_size
    if not 0 <= rank < world_size:
        raise ValueError(f"rank must be in [0, world_size={world_size}); got {rank}")
    info = get_worker_info()
    worker, workers = (0, 1) if info is None else (info.id, info.num_workers)
    return rank * workers + worker, world_size * workers


def _to_tensor(value: Any) -> Any:
    if isinstance(value, np.ndarray) and value.dtype != object:
        return torch.from_numpy(np.ascontiguousarray(value))
    return value


class ShardDataset(IterableDataset):
    """Rows of a Parquet shard set, split across DDP ranks and DataLoader workers.

    Each yielded row is the shard reader's decoded dict (``sample_id``, ``modality``, ``mode``, ``K``,
    ``params``, ...) with its arrays (``data``, ``mask``, ``clean``, labels) as tensors of the stored
    dtype and shape. Use :func:`collate` to batch them.

    Args:
        path: a shard directory or manifest, opened with ``corruptkit.shards.open_dataset`` inside each
            reading process; or an already opened reader (anything with ``row_groups`` and
            ``read_row_group(i)``, which must pickle).
        rank, world_size: this process's place in a distributed run; default to the initialised
            ``torch.distributed`` group, else 0 and 1.
        shuffle: permute the row-group order (and the rows inside each group) per epoch from ``seed``.
        seed: seed of the shuffle; the permutation of epoch ``e`` depends on (seed, e) only.
        modality: keep only rows of this modality (a generated dataset interleaves one row per
            modality and frame, and :func:`collate` batches one modality at a time).
        columns: read only these columns (passed to ``open_dataset``; ``modality`` must be among
            them when filtering).

    Rows are dealt by row group: the k-th row group of the (possibly permuted) order goes to reader
    ``k % (world_size * num_workers)``. Every rank must use the same ``seed`` and epoch.
    """

    def __init__(
        self,
        path: Any,
        *,
        rank: int | None = None,
        world_size: int | None = None,
        shuffle: bool = False,
        seed: int = 0,
        modality: str | None = None,
        columns: list[str] | None = None,
    ) -> None:
        super().__init__()
        if modality is not None and modality not in ("camera", "lidar"):
            raise ValueError(f"modality must be 'camera', 'lidar' or None; got {modality!r}")
        self.modality = modality
        self.columns = None if columns is None else list(columns)
        self._source = path
        self._reader: Any = None if isinstance(path, (str, bytes)) or hasattr(path, "__fspath__") else path
        if self._reader is not None and not (hasattr(path, "row_groups") and hasattr(path, "read_row_group")):
            raise TypeError(f"path must be a shard path or a reader with row_groups and read_row_group(); got {type(path).__name__}")
        if (rank is None) != (world_size is None):
            raise ValueError(f"give both rank and world_size or neither; got rank={rank!r}, world_size={world_size!r}")
        if world_size is not None:
            world_size = _int_arg("world_size", world_size, 1)
            rank = _int_arg("rank", rank)
            if rank >= world_size:
                raise ValueError(f"rank must be in [0, world_size={world_size}); got {rank}")
        self.rank, self.world_size = rank, world_size
        self.shuffle = bool(shuffle)
        self.seed = _int_arg("seed", seed)
        self._epoch = SharedEpoch()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        if isinstance(self._source, (str, bytes)) or hasattr(self._source, "__fspath__"):
            state["_reader"] = None  # reopened in the worker; readers may hold file handles
        return state

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose shuffle the next iteration uses (call it on every rank, before
        ``iter(loader)``); it reaches persistent workers too."""
        self._epoch.set(epoch)

    @property
    def epoch(self) -> int:
        """The epoch the next iteration shuffles for (read from shared memory)."""
        return self._epoch.get()

    @property
    def reader(self) -> Any:
        if self._reader is None:
            from corruptkit.shards import open_dataset

            self._reader = open_dataset(self._source, columns=self.columns)
        return self._reader

    @property
    def total_rows(self) -> int:
        """Rows in the whole shard set (all ranks and workers together, before any ``modality`` filter).

        Deliberately not ``__len__``: a DataLoader would take it for the length of this rank's share.
        """
        return sum(int(n) for _, _, n in self.reader.row_groups)

    def _order(self, epoch: int) -> list[int]:
        n = len(self.reader.row_groups)
        if not self.shuffle:
            return list(range(n))
        rng = make_rng([self.seed, epoch, SHARD_ORDER_CODE])
        return rng.permutation(n).tolist()

    def assigned_row_groups(self, epoch: int | None = None) -> list[int]:
        """Indices (into ``reader.row_groups``) this process's reader will read in ``epoch``
        (default: the current one)."""
        slot, readers = reader_slot(self.rank, self.world_size)
        return self._order(self.epoch if epoch is None else epoch)[slot::readers]

    def __iter__(self) -> Iterator[dict[str, Any]]:
        epoch = self.epoch  # once per pass: a set_epoch during an iteration waits for the next one
        for g in self.assigned_row_groups(epoch):
            rows = self.reader.read_row_group(g)
            order = range(len(rows))
            if self.shuffle:
                order = make_rng([self.seed, epoch, ROW_ORDER_CODE, g]).permutation(len(rows)).tolist()
            for i in order:
                if self.modality is not None and rows[i].get("modality") != self.modality:
                    continue
                yield {k: _to_tensor(v) for k, v in rows[i].items()}


class OnlineCorruption(Dataset):
    """Corrupt the frames of a map-style dataset on the fly with a ``ck.Augmentor``.

    ``dataset[i]`` may be a frame (camera uint8 (H, W, 3) or BEV float32 (2, 256, 256)) or a dict
    holding the frame under ``key``; the other entries of a dict (labels, ids) pass through. Sample
    ``i`` of epoch ``e`` is drawn at augmentor index ``e * len(dataset) + i``: the stream of
    (seed, epoch, index), independent of workers and processes, so every sample of a run gets its own
    draw and any number of workers gives the same batches. Epoch 0 equals ``augmentor(x, index=i)``.

    Args:
        dataset: a map-style dataset (``__len__`` and ``__getitem__``).
        augmentor: a ``ck.Augmentor``; or a callable ``epoch -> Augmentor`` so that
            :meth:`set_epoch` also moves the curriculum phase (e.g.
            ``lambda e: ck.Augmentor("camera", epoch=e + 1, seed=7)``).
        key: the dict entry holding the frame (default: ``"image"`` for camera, ``"bev"`` for LiDAR,
            falling back to ``"data"``).
        keep_clean: also return the uncorrupted frame as ``clean`` (default: when the augmentor's
            phase uses [clean | noisy] batches).

    Under the spawn start method a factory must pickle (a module-level function or a
    ``functools.partial``, not a lambda). Call :meth:`set_epoch` before ``iter(loader)``: the epoch
    is a :class:`SharedEpoch` read per item, so it also reaches ``persistent_workers=True`` workers
    (each rebuilds its factory's augmentor when it sees a new epoch).

    Each item is a dict: ``index``, ``aug_index``, ``sample_id`` (the base's, else ``str(index)``),
    ``modality``, ``data`` (tensor, the input's layout), ``mask`` (H, W) float32 tensor, ``K``,
    ``mode``, ``mode_id``, ``fault``, ``params`` (JSON-ready dict), ``seed``, and the passed-through
    entries.
    """

    def __init__(
        self,
        dataset: Any,
        augmentor: Any,
        *,
        key: str | None = None,
        keep_clean: bool | None = None,
    ) -> None:
        if not (hasattr(dataset, "__len__") and hasattr(dataset, "__getitem__")):
            raise TypeError(f"dataset must be map-style (with __len__ and __getitem__); got {type(dataset).__name__}")
        self.dataset = dataset
        self._factory: Callable[[int], Any] | None = None
        if isinstance(augmentor, ck.Augmentor):
            self._augmentor = augmentor
        elif callable(augmentor):
            self._factory = augmentor
            self._augmentor = augmentor(0)
        else:
            raise TypeError(f"augmentor must be a ck.Augmentor or a callable epoch -> Augmentor; got {type(augmentor).__name__}")
        self._augmentor_epoch = 0
        self.key = key
        self.keep_clean = keep_clean
        self._epoch = SharedEpoch()

    def set_epoch(self, epoch: int) -> None:
        """Use the draws of ``epoch`` (and, with a factory, that epoch's augmentor) from now on, in
        this process and in every DataLoader worker, persistent ones included."""
        self._epoch.set(epoch)

    @property
    def epoch(self) -> int:
        """The current epoch (read from shared memory)."""
        return self._epoch.get()

    @property
    def augmentor(self) -> Any:
        """The augmentor of the current epoch (a factory's is rebuilt when the epoch moved)."""
        return self._augmentor_for(self.epoch)

    def _augmentor_for(self, epoch: int) -> Any:
        if self._factory is not None and epoch != self._augmentor_epoch:
            self._augmentor = self._factory(epoch)
            self._augmentor_epoch = epoch
        return self._augmentor

    def __len__(self) -> int:
        return len(self.dataset)

    def aug_index(self, index: int, epoch: int | None = None) -> int:
        """The augmentor index of sample ``index`` in ``epoch`` (default: the current one)."""
        return (self.epoch if epoch is None else epoch) * len(self.dataset) + index

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = _int_arg("index", index)
        if index >= len(self):
            raise IndexError(f"index must be < {len(self)}; got {index}")
        epoch = self.epoch  # one read per item, so the draw and the augmentor agree
        augmentor = self._augmentor_for(epoch)
        item = self.dataset[index]
        modality = augmentor.modality
        if isinstance(item, dict):
            key = self.key or next((k for k in (("image" if modality == "camera" else "bev"), "data") if k in item), None)
            if key is None or key not in item:
                raise KeyError(f"dataset items must hold the frame under {self.key or 'image/bev/data'!r}; got keys {sorted(item)}")
            extras = {k: v for k, v in item.items() if k != key}
            x = np.asarray(item[key])
        else:
            extras, x = {}, np.asarray(item)
        a = self.aug_index(index, epoch)
        r = augmentor(x, index=a)
        keep = augmentor.dual if self.keep_clean is None else self.keep_clean
        out = {k: _to_tensor(v) for k, v in extras.items()}
        out.update(
            index=index,
            aug_index=a,
            sample_id=str(extras.get("sample_id", index)),
            modality=modality,
            data=_to_tensor(r.data),
            mask=_to_tensor(r.mask),
            K=float(r.K),
            mode=r.mode,
            mode_id=mode_id(r.mode),
            fault=r.mode != "clean",
            params=r.params,
            seed=r.seed,
        )
        if keep:
            out["clean"] = _to_tensor(np.ascontiguousarray(x))
        return out


def _same_size(arrays: Sequence[Any], what: str) -> None:
    """One ValueError naming every size in the batch and the option that fixes it."""
    sizes: dict[tuple[int, ...], int] = {}
    for a in arrays:
        shape = tuple(int(n) for n in a.shape)
        sizes[shape] = sizes.get(shape, 0) + 1
    if len(sizes) > 1:
        listed = ", ".join(f"{'x'.join(map(str, k))} ({n} row{'s' if n > 1 else ''})" for k, n in sizes.items())
        raise ValueError(
            f"{what} in one batch must share one size; got {listed}: generate frames of one size with "
            "`corruptkit generate --size HxW` (e.g. --size 160x704), or resize them before collate"
        )


def _image_batch(frames: Sequence[Any]) -> torch.Tensor:
    # camera frames are uint8 (H, W, 3); the model takes float (N, 3, H, W) in [0, 1]
    ts = [torch.as_tensor(np.asarray(f)) for f in frames]
    _same_size(ts, "camera frames")
    t = torch.stack(ts)
    if t.ndim != 4 or t.shape[-1] != 3:
        raise ValueError(f"camera frames must be (H, W, 3); got a batch of {tuple(t.shape)}")
    t = t.float().div_(255.0) if t.dtype == torch.uint8 else t.float()
    # a plain NCHW copy, not a permuted (channels-last) view: torch 2.13's CPU backward of a strided
    # 1 x 1 convolution was seen to corrupt the heap on such input
    return t.permute(0, 3, 1, 2).contiguous()


def collate(samples: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Batch rows of :class:`ShardDataset` or items of :class:`OnlineCorruption`.

    Returns:
        dict with ``image`` (N, 3, H, W) contiguous float32 in [0, 1] for camera rows or ``bev`` (N, 2, 256, 256)
        float32 for LiDAR rows (and ``clean_image`` / ``clean_bev`` where rows carry ``clean``);
        ``mask`` (N, H, W) float32; ``K`` (N,) float32; ``mode_id`` (N,) int64 (:data:`MODE_NAMES`
        order); ``fault`` (N,) bool (the frame was corrupted); ``sample_id``, ``mode`` and ``params``
        as lists; every other entry stacked when it is a tensor/array of one shape, else a list.

    Raises:
        ValueError: an empty batch, rows of more than one modality, or frames of different sizes
            (the message lists the sizes and names ``corruptkit generate --size HxW``).
    """
    if not samples:
        raise ValueError("samples must be a non-empty sequence of dicts; got an empty batch")
    modalities = {s["modality"] for s in samples}
    if len(modalities) != 1:
        raise ValueError(
            f"a batch must hold one modality; got {sorted(modalities)} (read with ShardDataset(..., modality=...))"
        )
    modality = modalities.pop()
    name = "image" if modality == "camera" else "bev"

    def frames(key: str) -> torch.Tensor:
        vals = [s[key] for s in samples]
        if modality == "camera":
            return _image_batch(vals)
        ts = [torch.as_tensor(np.asarray(v)) for v in vals]
        _same_size(ts, "BEV frames")
        return torch.stack(ts).float()

    out: dict[str, Any] = {name: frames("data")}
    if all("clean" in s and s["clean"] is not None for s in samples):
        out[f"clean_{name}"] = frames("clean")
    masks = [torch.as_tensor(np.asarray(s["mask"])) for s in samples]
    _same_size(masks, "masks")
    out["mask"] = torch.stack(masks).float()
    out["K"] = torch.tensor([float(s["K"]) for s in samples], dtype=torch.float32)
    out["mode_id"] = torch.tensor([mode_id(s["mode"]) for s in samples], dtype=torch.int64)
    out["fault"] = torch.tensor([s["mode"] != "clean" for s in samples], dtype=torch.bool)
    out["modality"] = modality
    handled = {"data", "clean", "mask", "K", "mode_id", "fault", "modality"}
    for key in samples[0]:
        if key in handled:
            continue
        vals = [s.get(key) for s in samples]
        if all(isinstance(v, (torch.Tensor, np.ndarray)) for v in vals):
            ts = [torch.as_tensor(np.asarray(v)) if isinstance(v, np.ndarray) else v for v in vals]
            out[key] = torch.stack(ts) if len({tuple(t.shape) for t in ts}) == 1 else ts
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            out[key] = torch.tensor(vals)
        else:
            out[key] = vals
    return out
