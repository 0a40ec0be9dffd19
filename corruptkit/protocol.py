"""The held-out evaluation protocol (SPEC section 5): evaluation never sees what training saw.

Four pieces:

- **Disjoint seed pools.** :class:`SeedPool` gives the seeds of a split. Every seed of a pool is a
  63-bit integer whose bit 62 is the split's code (train 0, eval 1), the other 62 bits drawn from a
  :class:`numpy.random.SeedSequence` rooted at ``(POOL_ROOT, split code, dataset seed)``. A train
  seed and an eval seed therefore differ in bit 62 whatever the dataset seeds and indices are: the
  pools are disjoint by construction, not by luck.
- **Route-level persistent corruption.** :func:`persistent_route` samples one mode and parameter set
  on the first frame of a route and replays the same parameters on every later frame, so a local
  fault (a mud splash, an occluded frustum) stays where it is.
- **K beyond the training ranges.** :func:`heldout_K` gives the Table II severity of a mode
  (``eval_K`` of the catalog, beyond the training range for most modes) or a draw above the range.
- **Two generic mask schemes**, not tied to any named mode, on either modality at a requested K:
  :func:`uniform_mask` (independent random pixels / cells, or patches) and :func:`elliptical_occlusion`
  (a union of random ellipses grown until the requested share is covered). Camera pixels under the
  mask are set to a fill grey level, LiDAR cells under the mask are emptied. Both return a
  :class:`~corruptkit.Corruption` whose ``params`` replay bit-identically through :func:`replay`.

:func:`corrupt_any` / :func:`replay` dispatch over registered modes, the generic schemes and the
curriculum's ``"clean"`` record, so a shard row of any kind can be regenerated from its params.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from corruptkit.catalog import MODALITIES, catalog
from corruptkit.core import Corruption, corrupt, normalise_params
from corruptkit.core import replay as mode_replay
from corruptkit.curriculum import CLEAN, clean_corruption
from corruptkit.errors import SeverityError
from corruptkit.params import Choice, Int, Num, Seq, check_params
from corruptkit.registry import get_mode, validator
from corruptkit.rng import HELDOUT_K_CODE, POOL_ROOT, SPLIT_CODES, make_rng, sample_rng
from corruptkit.severity import check_K, severity_of

__all__ = [
    "SPLITS",
    "SeedPool",
    "pool_seed",
    "split_of",
    "GENERIC_MODES",
    "uniform_mask",
    "elliptical_occlusion",
    "corrupt_any",
    "replay",
    "persistent_route",
    "heldout_K",
    "HeldoutProtocol",
]

SPLITS: tuple[str, ...] = ("train", "eval")
_SPLIT_CODES = SPLIT_CODES  # stream keys: corruptkit.rng (POOL_ROOT is the first word of every pool)
_SPLIT_BIT = 62
_LOW_BITS = (1 << _SPLIT_BIT) - 1

#: The generic schemes' names (they are not registry modes; the catalog has no entry for them).
GENERIC_MODES: tuple[str, ...] = ("generic/uniform_mask", "generic/elliptical_occlusion")
#: Fill grey levels for masked camera pixels.
FILLS = {"black": 0, "grey": 128}


def _check_split(split: object) -> int:
    if split not in _SPLIT_CODES:
        raise ValueError(f"split must be one of {list(SPLITS)}; got {split!r}")
    return _SPLIT_CODES[split]  # type: ignore[index]


def _check_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise TypeError(f"{name} must be a non-negative int; got {value!r}")
    return int(value)


def pool_seed(split: str, seed: int, *index: int) -> int:
    """A 63-bit seed of ``split``'s pool: bit 62 is the split code, bits 0-61 a SeedSequence draw.

    Args:
        split: ``"train"`` or ``"eval"``.
        seed: the dataset seed.
        *index: further keys (a frame or route index); none gives the pool's root seed.
    """
    code = _check_split(split)
    words = [POOL_ROOT, code, _check_int(seed, "seed"), *(_check_int(i, "index") for i in index)]
    low = int(np.random.SeedSequence(words).generate_state(1, np.uint64)[0]) & _LOW_BITS
    return (code << _SPLIT_BIT) | low


def split_of(seed: int) -> str:
    """The split whose pool a seed belongs to (read from bit 62)."""
    s = _check_int(seed, "seed")
    if s >> 63:
        raise ValueError(f"pool seeds are 63-bit; got {seed}")
    return SPLITS[(s >> _SPLIT_BIT) & 1]


@dataclass(frozen=True)
class SeedPool:
    """The seeds of one split: ``pool.root`` (the dataset-level seed) and ``pool[i]`` (frame seeds).

    ``s in pool`` is true exactly for the seeds carrying the split's bit, so
    ``SeedPool("train", a)[i] in SeedPool("eval", b)`` is False for every a, b, i.
    """

    split: str
    seed: int

    def __post_init__(self) -> None:
        _check_split(self.split)
        _check_int(self.seed, "seed")

    @property
    def root(self) -> int:
        return pool_seed(self.split, self.seed)

    def __getitem__(self, index: int) -> int:
        return pool_seed(self.split, self.seed, index)

    def __contains__(self, s: object) -> bool:
        return isinstance(s, (int, np.integer)) and 0 <= int(s) < (1 << 63) and split_of(int(s)) == self.split


# --- the generic mask schemes ---------------------------------------------------------------------


def _grid_shape(x: np.ndarray, modality: str) -> tuple[int, int]:
    if modality == "lidar":
        if x.ndim == 2:  # a point cloud: the scheme masks cells of its BEV grid
            from corruptkit.inputs import BEV_SHAPE

            return BEV_SHAPE[1], BEV_SHAPE[2]
        return x.shape[1], x.shape[2]
    return x.shape[0], x.shape[1]


def _check_modality(modality: object) -> str:
    if modality not in MODALITIES:
        raise ValueError(f"modality must be one of {list(MODALITIES)}; got {modality!r}")
    return modality  # type: ignore[return-value]


def _apply_mask(x: np.ndarray, modality: str, mask: np.ndarray, fill: str) -> np.ndarray:
    if modality == "lidar" and x.ndim == 2:
        # a point cloud loses every return that falls in a masked cell (the BEV's "cell loses every
        # return"); points outside the grid and in unmasked cells are kept bit for bit, in order
        from corruptkit.datasets.bev import cell_index

        rows, cols, valid = cell_index(x)
        hit_pt = valid & (mask[np.maximum(rows, 0), np.maximum(cols, 0)] > 0)
        return x[~hit_pt].copy()
    out = x.copy()
    hit = mask > 0
    if modality == "camera":
        out[hit] = FILLS[fill]
    else:
        out[:, hit] = 0.0  # the cell loses every return
    return out


def _uniform_mask_field(shape: tuple[int, int], params: dict[str, Any]) -> np.ndarray:
    H, W = shape
    p = int(params["patch"])
    gh, gw = -(-H // p), -(-W // p)
    order = make_rng(int(params["mask_seed"])).permutation(gh * gw)
    chosen = np.zeros(gh * gw, bool)
    chosen[order[: int(params["n_masked"])]] = True
    grid = chosen.reshape(gh, gw)
    return np.repeat(np.repeat(grid, p, 0), p, 1)[:H, :W].astype(np.float32)


def uniform_mask(
    x: np.ndarray, modality: str, K: float, *, seed: int, patch: int = 1, fill: str = "black"
) -> Corruption:
    """Uniform random masking at severity K: independently chosen pixels / cells (or square patches).

    Exactly the number of patches whose area comes closest to K percent of the frame is masked, so
    the achieved K is within half a patch of the target (exact to 1/(H*W) for ``patch=1``).

    Args:
        x: camera uint8 (H, W, 3) or LiDAR BEV float32 (2, 256, 256).
        modality: ``"camera"`` or ``"lidar"``.
        K: target severity, percent.
        seed: seed of the draw.
        patch: side of the square patches in pixels / cells.
        fill: camera fill, ``"black"`` or ``"grey"`` (LiDAR cells are always emptied).

    Returns:
        Corruption with ``mode == "generic/uniform_mask"``, a binary mask and replayable params.
    """
    modality = _check_modality(modality)
    x = validator(modality)(x)
    K = check_K(K)
    if isinstance(patch, bool) or not isinstance(patch, int) or patch < 1:
        raise ValueError(f"patch must be an int >= 1; got {patch!r}")
    if fill not in FILLS:
        raise ValueError(f"fill must be one of {list(FILLS)}; got {fill!r}")
    H, W = _grid_shape(x, modality)
    mask_seed = int(make_rng(_check_int(seed, "seed")).integers(0, 2**63 - 1))
    gh, gw = -(-H // patch), -(-W // patch)
    # area of each patch in draw order (edge patches are cut by the frame), then the count whose
    # cumulative area is closest to the target
    area = np.full((gh, gw), patch * patch, np.int64)
    area[-1, :] = (H - (gh - 1) * patch) * np.minimum(patch, W - np.arange(gw) * patch)
    area[:, -1] = np.minimum(patch, H - np.arange(gh) * patch) * (W - (gw - 1) * patch)
    order = make_rng(mask_seed).permutation(gh * gw)
    cum = np.concatenate([[0], np.cumsum(area.ravel()[order])])
    n = int(np.argmin(np.abs(cum - K / 100.0 * H * W)))
    params = {"mode": GENERIC_MODES[0], "modality": modality, "patch": patch, "n_masked": n, "mask_seed": mask_seed, "fill": fill}
    r = replay(x, params)
    return dataclasses.replace(r, K_target=K, seed=int(seed))


def _ellipse_field(shape: tuple[int, int], params: dict[str, Any]) -> np.ndarray:
    # min over ellipses of the normalised squared distance ((u/a)^2 + (v/b)^2), in frame-height units
    H, W = shape
    yy = (np.arange(H, dtype=np.float64) + 0.5) / H
    xx = (np.arange(W, dtype=np.float64) + 0.5) / H
    d = np.full((H, W), np.inf)
    for cx, cy, a, b, theta in params["ellipses"]:
        c, s = math.cos(theta), math.sin(theta)
        dx = (xx - cx)[None, :]
        dy = (yy - cy)[:, None]
        u = (dx * c + dy * s) / a
        v = (dy * c - dx * s) / b
        np.minimum(d, u * u + v * v, out=d)
    return d


def elliptical_occlusion(
    x: np.ndarray, modality: str, K: float, *, seed: int, n_ellipses: tuple[int, int] = (1, 4), fill: str = "black"
) -> Corruption:
    """Elliptical occlusions at severity K: 1-4 random ellipses grown about their centres together.

    The ellipses' shapes, centres and angles are drawn from ``seed``; the common growth factor is the
    quantile of the normalised distance field that covers K percent of the frame, so K is met to
    within a few pixels (far inside the 0.25 pp contract).

    Args:
        x: camera uint8 (H, W, 3) or LiDAR BEV float32 (2, 256, 256).
        modality: ``"camera"`` or ``"lidar"``.
        K: target severity, percent.
        seed: seed of the draw.
        n_ellipses: (min, max) number of ellipses, inclusive.
        fill: camera fill, ``"black"`` or ``"grey"``.
    """
    modality = _check_modality(modality)
    x = validator(modality)(x)
    K = check_K(K)
    if fill not in FILLS:
        raise ValueError(f"fill must be one of {list(FILLS)}; got {fill!r}")
    H, W = _grid_shape(x, modality)
    rng = make_rng(_check_int(seed, "seed"))
    n = int(rng.integers(n_ellipses[0], n_ellipses[1] + 1))
    ellipses = []
    for _ in range(n):
        cx, cy = rng.uniform(0, W / H), rng.uniform(0, 1)
        a = rng.uniform(0.15, 0.5)
        ellipses.append([float(cx), float(cy), float(a), float(a * rng.uniform(0.4, 1.0)), float(rng.uniform(0, math.pi))])
    params: dict[str, Any] = {"mode": GENERIC_MODES[1], "modality": modality, "ellipses": ellipses, "fill": fill}
    d = _ellipse_field((H, W), params)
    count = int(round(K / 100.0 * H * W))
    flat = np.sort(d, axis=None)
    # threshold between the count-th and (count+1)-th smallest distance: exactly `count` cells inside
    if count <= 0:
        threshold = -1.0
    elif count >= flat.size:
        threshold = math.inf
    else:
        threshold = float(0.5 * (flat[count - 1] + flat[count]))
    params["threshold"] = threshold if math.isfinite(threshold) else 1e300
    r = replay(x, params)
    return dataclasses.replace(r, K_target=K, seed=int(seed))


#: The declared params of the two generic schemes (corruptkit.params), checked before either runs.
GENERIC_SCHEMAS = {
    "generic/uniform_mask": {
        "modality": Choice(*MODALITIES),
        "patch": Int(1, 4096),
        "n_masked": Int(0, 2**31 - 1),
        "mask_seed": Int(0, 2**63 - 1),
        "fill": Choice(*FILLS),
    },
    "generic/elliptical_occlusion": {
        "modality": Choice(*MODALITIES),
        "ellipses": Seq(Seq(Num(-1e3, 1e3), min_len=5, max_len=5), min_len=0, max_len=64),
        "fill": Choice(*FILLS),
        "threshold": Num(-1.0, 1e300),
    },
}


def _generic_replay(x: np.ndarray, params: dict[str, Any]) -> Corruption:
    check_params(params, GENERIC_SCHEMAS[params["mode"]])
    modality = _check_modality(params.get("modality"))
    x = validator(modality)(x)
    shape = _grid_shape(x, modality)
    name = params["mode"]
    if name == GENERIC_MODES[0]:
        mask = _uniform_mask_field(shape, params)
        scope = "global"
    else:
        mask = (_ellipse_field(shape, params) < float(params["threshold"])).astype(np.float32)
        scope = "local"
    fill = params.get("fill", "black")
    if fill not in FILLS:
        raise ValueError(f"params['fill'] must be one of {list(FILLS)}; got {fill!r}")
    return Corruption(
        data=_apply_mask(x, modality, mask, fill),
        mask=mask,
        K=severity_of(mask),
        K_target=None,
        mode=name,
        modality=modality,
        scope=scope,
        params=normalise_params(params),
        seed=None,
    )


# --- dispatch over every kind of row ----------------------------------------------------------------


def replay(x: np.ndarray, params: dict[str, Any] | str) -> Corruption:
    """Replay any stored params: a registered mode, a generic scheme or the curriculum's clean record.

    Raises:
        TypeError / ValueError: params without a ``"mode"``, an unknown mode, bad input.
    """
    if isinstance(params, (str, bytes)):
        import json

        try:
            params = json.loads(params)
        except RecursionError:
            raise ValueError("params JSON is nested too deeply to be Corruption.params") from None
        except ValueError as exc:
            raise ValueError(f"params is not valid JSON ({exc})") from None
    if not isinstance(params, dict) or "mode" not in params:
        raise TypeError(f"params must be a dict with a 'mode' key; got {type(params).__name__}")
    name = params["mode"]
    if name == CLEAN:
        return clean_corruption(x, _check_modality(params.get("modality")))
    if name in GENERIC_MODES:
        return _generic_replay(x, params)
    return mode_replay(x, params)


def corrupt_any(x: np.ndarray, mode: str, K: float | None, *, seed: int, modality: str | None = None,
                ground_z: float | None = None) -> Corruption:
    """:func:`corruptkit.corrupt` extended to the generic schemes (which need ``K`` and ``modality``);
    ``ground_z`` (a point cloud's known ground plane) goes to a registered mode's point form."""
    if mode in GENERIC_MODES:
        if K is None:
            raise ValueError(f"{mode} needs a target K")
        fn = uniform_mask if mode == GENERIC_MODES[0] else elliptical_occlusion
        return fn(x, _check_modality(modality), K, seed=seed)
    if mode == CLEAN:
        return clean_corruption(x, _check_modality(modality), seed=seed)
    return corrupt(x, mode, K, seed=seed, ground_z=ground_z if ground_z is not None and x.ndim == 2 else None)


def persistent_route(
    frames: Sequence[np.ndarray], mode: str, *, seed: int, K: float | None = None, modality: str | None = None
) -> list[Corruption]:
    """Corrupt a whole route with one mode and one parameter set.

    The parameters are drawn on the first frame (at ``K`` when given) and replayed unchanged on every
    frame after it: a local fault stays at the same place of the image / grid for the whole route,
    a global one keeps its settings. Each record carries the first frame's ``K_target`` and ``seed``;
    its ``K`` is what the replay reached on that frame.

    Args:
        frames: the route's inputs in order (camera frames or BEVs of one modality).
        mode: a registered mode or a generic scheme.
        seed: seed of the parameter draw.
        K: target severity for the first frame, percent (None: drawn from the training range).
        modality: needed for the generic schemes.
    """
    if len(frames) == 0:
        raise ValueError("frames must hold at least one frame of the route; got an empty sequence")
    first = corrupt_any(frames[0], mode, K, seed=seed, modality=modality)
    out = [first]
    for f in frames[1:]:
        r = replay(f, first.params)
        out.append(dataclasses.replace(r, K_target=first.K_target, seed=first.seed))
    return out


def heldout_K(mode: str, *, policy: str = "table", rng: np.random.Generator | None = None, span: float = 0.5) -> float:
    """The evaluation severity of a named mode, percent.

    Args:
        mode: a registered mode name.
        policy: ``"table"``: the catalog's Table II ``eval_K``; ``"beyond"``: uniform over
            (hi, min(100, hi + span * (100 - hi))] above the training range [lo, hi].
        rng: the generator for ``"beyond"``.
    """
    spec = get_mode(mode).spec
    if policy == "table":
        return spec.eval_K
    if policy != "beyond":
        raise ValueError(f"policy must be 'table' or 'beyond'; got {policy!r}")
    if rng is None:
        raise TypeError("policy='beyond' needs rng= (a numpy.random.Generator)")
    hi = spec.train_K[1]
    top = min(100.0, hi + span * (100.0 - hi))
    return float(hi + (top - hi) * (1.0 - rng.uniform()))


@dataclass(frozen=True)
class HeldoutProtocol:
    """How an evaluation sample is drawn.

    Attributes:
        K_policy: ``"table"`` (Table II severities) or ``"beyond"`` (above each training range).
        generic_K: (lo, hi) severity range of the generic schemes, percent.
        include_generic: whether the two generic schemes join the mode mix.
    """

    K_policy: str = "table"
    generic_K: tuple[float, float] = (10.0, 70.0)
    include_generic: bool = True

    def modes(self, modality: str) -> tuple[str, ...]:
        names = tuple(s.qualified for s in catalog(_check_modality(modality)))
        return names + (GENERIC_MODES if self.include_generic else ())

    def choose(self, modality: str, *, seed: int, index: int) -> tuple[str, float, int]:
        """(mode, K target, mode seed) of evaluation sample ``index``, uniform over :meth:`modes`."""
        rng = sample_rng(seed, index, modality)
        names = self.modes(modality)
        mode = names[min(int(rng.uniform() * len(names)), len(names) - 1)]
        u = float(rng.uniform())
        mode_seed = int(rng.integers(0, 2**63 - 1))
        if mode in GENERIC_MODES:
            lo, hi = self.generic_K
            K = lo + u * (hi - lo)
        elif self.K_policy == "beyond":
            K = heldout_K(mode, policy="beyond", rng=make_rng([seed, index, HELDOUT_K_CODE]))
        else:
            K = heldout_K(mode)
        return mode, K, mode_seed

    def __call__(self, x: np.ndarray, modality: str, *, seed: int, index: int, ground_z: float | None = None) -> Corruption:
        """The evaluation corruption of sample ``index`` (``ground_z``: a point cloud's known ground, see :func:`corrupt_any`).

        When the chosen severity is outside what the mode can reach on this frame, the sample is
        drawn again (same mode seed) at the nearest reachable K, 0.1 pp inside the frame's range, and
        that is the recorded ``K_target``: the row is then the hardest (or mildest) version of the
        fault the frame admits.
        """
        mode, K, mode_seed = self.choose(modality, seed=seed, index=index)
        try:
            return corrupt_any(x, mode, K, seed=mode_seed, modality=modality, ground_z=ground_z)
        except SeverityError as exc:
            lo, hi = exc.feasible
            if K > hi:
                nearest = max(lo, hi - 0.1)
            elif K < lo:
                nearest = min(hi, lo + 0.1)
            else:  # K jumps across the target on this frame: nothing nearer to retry with
                raise
            return corrupt_any(x, mode, round(nearest, 6), seed=mode_seed, modality=modality, ground_z=ground_z)
