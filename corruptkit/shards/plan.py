"""What a dataset is: :class:`GenerateConfig`, the shard plan, and the rows of one shard.

Everything a row holds is a pure function of the config and the row's position: row ``r`` is frame
``r // M`` of the source in modality ``modalities[r % M]``. Train rows are drawn by the curriculum's
:class:`~corruptkit.curriculum.Augmentor`, eval rows by the held-out protocol
(:class:`~corruptkit.protocol.HeldoutProtocol`, with route-level persistent corruption), each from
the split's own seed pool. So a shard comes out byte-identical whichever process, engine or attempt
produces it.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from corruptkit.catalog import MODALITIES
from corruptkit.protocol import SPLITS, HeldoutProtocol, SeedPool, replay
from corruptkit.shards.schema import array_cells, array_columns, labels_json

__all__ = ["GenerateConfig", "shard_name", "frame_input", "open_frames", "RowMaker"]

#: Rows per Parquet row group: the unit a torch DataLoader worker reads at once.
ROW_GROUP_ROWS = 32
#: Largest ``n`` (samples per modality) a config may ask for: 10^8, beyond any dataset this tool
#: writes in sensible time; a manifest claiming more is refused, never planned.
MAX_SAMPLES = 10**8
#: Most shards a dataset can have: the five digits of ``{split}-{index:05d}-of-{count:05d}.parquet``.
MAX_SHARDS = 99_999
#: Synthetic streets per route (frames of one street; an eval route shares one corruption).
FRAMES_PER_ROUTE = 8
#: What a LiDAR row corrupts and stores (see :class:`GenerateConfig`).
LIDAR_FORMS = ("bev", "points", "both")


@dataclass(frozen=True)
class GenerateConfig:
    """The full recipe of a dataset. Two runs with equal configs write byte-identical shards.

    Attributes:
        source: ``"synthetic"``, ``"kitti:DIR"``, ``"nuscenes:DIR"``, ``"transfuser:DIR"`` (any spec of
            :func:`corruptkit.datasets.open_source`).
        split: ``"train"`` (curriculum sampling) or ``"eval"`` (held-out protocol).
        n: samples per modality; the dataset has ``n * len(modalities)`` rows.
        corruptions_per_frame: how many consecutive samples share one clean frame (train split):
            the source supplies ``ceil(n / corruptions_per_frame)`` frames, each corrupted that many
            times with independent draws. 1 (the default) gives every sample its own frame.
        seed: dataset seed; the split's :class:`~corruptkit.protocol.SeedPool` is derived from it.
        phase, epoch: curriculum phase or epoch (train: exactly one; eval: neither is used).
        rows_per_shard: rows per Parquet file.
        recipe_only: store no arrays (they are regenerated from source, seed and params).
        with_clean: also store the clean input of every row.
        modalities: which modalities to corrupt, each frame gives one row per modality.
        frames_per_route: frames of one route (synthetic streets; eval routes share their corruption).
        hard_weight: Phase 4 hard-mode mass override (None: the catalog's default).
        eval_K: eval split severities: ``"table"`` (Table II ``eval_K`` of each mode) or ``"beyond"``
            (drawn above each mode's training range); see :class:`~corruptkit.protocol.HeldoutProtocol`.
        row_group_rows: rows per Parquet row group.
        lidar_form: what a LiDAR row corrupts and stores: ``"bev"`` (the BEV (2, 256, 256) in
            ``data``), ``"points"`` (the cloud through the mode's point form; ``data`` holds the
            corrupted cloud (N', 4) float32) or ``"both"`` (the point form; ``data`` holds the BEV of
            the corrupted cloud and ``points`` the cloud). The mask is the (256, 256) grid mask in
            every form. Left out of :meth:`to_dict` when ``"bev"``.
        size: (H, W) every camera frame is brought to (the synthetic camera renders at it; real
            images are decoded reduced where the target allows, then resized), or None for the
            source's native size. Left out of :meth:`to_dict` when None, so datasets made before
            the option keep their config.
    """

    source: str
    split: str
    n: int
    seed: int
    phase: int | None = None
    epoch: float | None = None
    rows_per_shard: int = 256
    recipe_only: bool = False
    with_clean: bool = False
    modalities: tuple[str, ...] = MODALITIES
    frames_per_route: int = FRAMES_PER_ROUTE
    corruptions_per_frame: int = 1
    hard_weight: float | None = None
    eval_K: str = "table"
    row_group_rows: int = ROW_GROUP_ROWS
    size: tuple[int, int] | None = None
    lidar_form: str = "bev"

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {list(SPLITS)}; got {self.split!r}")
        for name in ("n", "rows_per_shard", "frames_per_route", "corruptions_per_frame", "row_group_rows"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1; got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int; got {self.seed!r}")
        if self.lidar_form not in LIDAR_FORMS:
            raise ValueError(f"lidar_form must be one of {list(LIDAR_FORMS)}; got {self.lidar_form!r}")
        if self.eval_K not in ("table", "beyond"):
            raise ValueError(f"eval_K must be 'table' or 'beyond'; got {self.eval_K!r}")
        if self.split == "train" and (self.phase is None) == (self.epoch is None):
            raise ValueError("a train split needs exactly one of --phase or --epoch")
        if self.split == "eval" and self.corruptions_per_frame != 1:
            raise ValueError("corruptions_per_frame applies to the train split; eval routes give every frame one corruption")
        if self.size is not None:
            from corruptkit.datasets._io import check_image_size

            object.__setattr__(self, "size", check_image_size(tuple(self.size)))
        bad = [m for m in self.modalities if m not in MODALITIES] or (not self.modalities and ["(none)"])
        if bad or len(set(self.modalities)) != len(self.modalities):
            raise ValueError(f"modalities must be distinct values of {list(MODALITIES)}; got {list(self.modalities)}")
        if self.n > MAX_SAMPLES:
            raise ValueError(f"n must be at most {MAX_SAMPLES:,} samples per modality; got {self.n:,}")
        if self.shard_count > MAX_SHARDS:
            raise ValueError(f"n={self.n:,} x {len(self.modalities)} modalities at rows_per_shard={self.rows_per_shard:,} makes "
                             f"{self.shard_count:,} shards; the shard names allow at most {MAX_SHARDS:,}: raise rows_per_shard")

    # --- the plan ---

    @property
    def rows(self) -> int:
        return self.n * len(self.modalities)

    @property
    def frames(self) -> int:
        """Distinct clean frames the source supplies."""
        return -(-self.n // self.corruptions_per_frame)

    def frame_of(self, i: int) -> int:
        """The source frame of sample ``i``."""
        return i // self.corruptions_per_frame

    @property
    def shard_count(self) -> int:
        return -(-self.rows // self.rows_per_shard)

    def shard_rows(self, j: int) -> range:
        return range(j * self.rows_per_shard, min((j + 1) * self.rows_per_shard, self.rows))

    def shard_names(self) -> list[str]:
        return [shard_name(self.split, j, self.shard_count) for j in range(self.shard_count)]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["modalities"] = list(self.modalities)
        if self.lidar_form == "bev":
            del d["lidar_form"]
        if self.size is None:
            del d["size"]
        else:
            d["size"] = list(self.size)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GenerateConfig:
        d = dict(d)
        d["modalities"] = tuple(d["modalities"])
        if d.get("size") is not None:
            d["size"] = tuple(d["size"])
        return cls(**d)

    def array_columns(self) -> tuple[str, ...]:
        return array_columns(recipe_only=self.recipe_only, with_clean=self.with_clean, points=self.lidar_form == "both")


def shard_name(split: str, j: int, count: int) -> str:
    """``{split}-{index:05d}-of-{count:05d}.parquet`` (SPEC section 7)."""
    return f"{split}-{j:05d}-of-{count:05d}.parquet"


def open_frames(config: GenerateConfig) -> Any:
    """The frame source of a config: random access ``src[i] -> Frame``.

    The synthetic source renders streets seeded from the split's pool root, so a train and an eval
    dataset never share a street (their roots differ in the split bit). Real recordings are opened
    as they are; frame ``i`` of the dataset is frame ``i % len(src)`` of the recording.
    """
    from corruptkit.datasets import open_source

    if config.source == "synthetic":
        routes = -(-config.frames // config.frames_per_route)
        if routes >= 100_000:
            raise ValueError(f"the synthetic source holds at most 99,999 routes; n={config.n} needs {routes}")
        sized = {} if config.size is None else {"camera_size": config.size}
        return open_source("synthetic", seed=SeedPool(config.split, config.seed).root, routes=routes,
                           frames_per_route=config.frames_per_route, **sized)
    return open_source(config.source, **({} if config.size is None else {"image_size": config.size}))


def frame_input(frame: Any, modality: str, lidar_form: str = "bev") -> np.ndarray:
    """The array a modality corrupts: the camera image (H, W, 3) uint8, the BEV (2, 256, 256) float32,
    or (``lidar_form`` ``"points"`` / ``"both"``) the point cloud (N, 4) float32."""
    if modality == "camera":
        if frame.image is None:
            raise ValueError(f"frame {frame.source}:{frame.frame_id} has no camera image")
        return frame.image
    if lidar_form != "bev":
        if frame.points is None:
            raise ValueError(f"frame {frame.source}:{frame.frame_id} has no point cloud for --lidar-form {lidar_form}")
        return frame.points
    return frame.bev()[0]


def lidar_bev_of(c: Any, frame: Any) -> np.ndarray:
    """The BEV of a point-form LiDAR corruption: the mode's own encoding of its corrupted cloud
    (``extras["bev"]``), else (clean records, generic schemes) the cloud encoded with the frame's ground."""
    bev = c.extras.get("bev") if c.extras else None
    if bev is None:
        from corruptkit.datasets.bev import encode_bev

        bev = encode_bev(c.data, ground_z=frame.ground_z)[0]
    return bev


class RowMaker:
    """Produces the rows of a config, one at a time, caching the frame shared by consecutive rows."""

    def __init__(self, config: GenerateConfig, source: Any | None = None) -> None:
        self.config = config
        self.source = source if source is not None else open_frames(config)
        self.n_source = len(self.source)
        self.root = SeedPool(config.split, config.seed).root
        self._frame: tuple[int, Any] | None = None
        self._route_params: dict[tuple[int, str], Any] = {}
        if config.split == "train":
            from corruptkit.curriculum import Augmentor

            overrides: dict[str, Any] = {} if config.hard_weight is None else {"hard_weight": config.hard_weight}
            self.augs = {
                m: Augmentor(m, phase=config.phase, epoch=config.epoch, seed=self.root, **overrides)
                for m in config.modalities
            }
            self.phase: int | None = next(iter(self.augs.values())).phase
        else:
            self.protocol = HeldoutProtocol(K_policy=config.eval_K)
            self.phase = None

    def frame(self, i: int) -> Any:
        """The clean frame of sample ``i`` (consecutive samples that share it reuse one render)."""
        f = self.config.frame_of(i)
        if self._frame is None or self._frame[0] != f:
            self._frame = (f, self.source[f % self.n_source])
        return self._frame[1]

    def position(self, r: int) -> tuple[int, str]:
        M = len(self.config.modalities)
        return r // M, self.config.modalities[r % M]

    def corruption(self, i: int, modality: str, x: np.ndarray, ground_z: float | None = None) -> Any:
        """The corruption of sample ``i`` in ``modality`` on its input ``x`` (``ground_z``: the
        source's ground plane, used by the point form of a LiDAR mode instead of fitting one)."""
        if self.config.split == "train":
            return self.augs[modality](x, index=i, ground_z=ground_z)
        # held out: one corruption per route, drawn on the route's first frame and replayed after it
        L = self.config.frames_per_route
        start = (i // L) * L
        key = (start, modality)
        if key not in self._route_params:
            f0 = None if start == i else self.source[start % self.n_source]
            x0, g0 = (x, ground_z) if f0 is None else (frame_input(f0, modality, self.config.lidar_form), f0.ground_z)
            first = self.protocol(x0, modality, seed=self.root, index=start, ground_z=g0)
            # keep only the current route (of every modality): rows walk the frames in order
            self._route_params = {k: v for k, v in self._route_params.items() if k[0] == start}
            self._route_params[key] = (first.params, first.K_target, first.seed)
            if start == i:
                return first
        params, K_target, seed = self._route_params[key]
        return dataclasses.replace(replay(x, params), K_target=K_target, seed=seed)

    def sample_id(self, i: int, modality: str) -> str:
        return f"{self.config.split}-{self.config.seed}-{i:09d}-{modality}"

    def row(self, r: int) -> dict[str, Any]:
        """Row ``r`` of the dataset as a dict of column values (array columns as :func:`array_cells`:
        the arrays themselves, which the shard writer copies into the column)."""
        i, modality = self.position(r)
        frame = self.frame(i)
        x = frame_input(frame, modality, self.config.lidar_form)
        c = self.corruption(i, modality, x, frame.ground_z)

        row: dict[str, Any] = {
            "sample_id": self.sample_id(i, modality),
            "split": self.config.split,
            "source": self.config.source,
            "sample_index": i,
            "frame_index": self.config.frame_of(i),
            "frame_id": str(frame.frame_id),
            "modality": modality,
            "mode": c.mode,
            "scope": c.scope,
            "seed": int(c.seed),
            "params": json.dumps(c.params, sort_keys=True, allow_nan=False),
            "K_target": None if c.K_target is None else float(c.K_target),
            "K": float(c.K),
            "phase": self.phase,
            "labels": labels_json(getattr(frame, "labels", None)),
        }
        cols = self.config.array_columns()
        if "points" in cols and modality == "lidar":  # --lidar-form both: the BEV in data, the cloud beside
            row |= array_cells("mask", c.mask) | array_cells("data", lidar_bev_of(c, frame)) | array_cells("points", c.data)
        elif "mask" in cols:
            row |= array_cells("mask", c.mask) | array_cells("data", c.data)
            if "points" in cols:  # camera rows of a --lidar-form both dataset: no cloud
                row |= array_cells("points", np.zeros((0, 4), np.float32))
        if "clean" in cols:
            row |= array_cells("clean", x)
        return row

    def rows(self, rows: range, on_row: Callable[[], None] | None = None) -> Iterator[dict[str, Any]]:
        for r in rows:
            yield self.row(r)
            if on_row is not None:
                on_row()

