"""Held-out evaluation data: scenes from the evaluation seed pool, grouped in routes, and their
route-persistent corrupted views.

- :class:`EvalScenes`: ``routes`` routes of ``frames`` consecutive frames each, from the evaluation
  seed pool of :mod:`corruptkit.protocol` (disjoint from every training pool); items as
  :func:`corruptkit.torch.train.data.scene_item`.
- :class:`RouteViews`: route-persistent corrupted views (one mode and parameter set per route,
  :func:`corruptkit.protocol.persistent_route`) of a catalog mode in its upper severity tertile
  (:func:`tertile`), or of the protocol's generic uniform / elliptical masks at a requested K.

Evaluation streams use their own purpose code, so they never coincide with a training draw.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

import corruptkit as ck
from corruptkit.rng import EVAL_CODE, EVAL_GENERIC_OFFSET, EVAL_MODALITY_CODES, EVAL_SCHEME_CODES, make_rng
from corruptkit.torch.config import VGSAFConfig
from corruptkit.torch.train.data import scene_item
from corruptkit.torch.train.settings import scene_seeds

__all__ = ["EvalScenes", "RouteViews", "View", "tertile"]

# stream keys of evaluation draws: corruptkit.rng
_EVAL_CODE = EVAL_CODE
_SCHEME_CODES = EVAL_SCHEME_CODES
_MODALITY_CODES = EVAL_MODALITY_CODES


def tertile(spec: Any) -> tuple[float, float]:
    """The upper third of a mode's evaluation severity range [train_lo, max(train_hi, eval_K)]:
    the range Table II samples, which includes the paper's extrapolation severities (e.g. camera
    local_noise 10-45 % -> 33.3-45 %; signal_drop 100 -> 100)."""
    lo, hi = spec.train_K[0], max(spec.train_K[1], spec.eval_K)
    return lo + 2.0 * (hi - lo) / 3.0, hi


class EvalScenes(torch.utils.data.Dataset):
    """Held-out clean scenes in routes; rendered on first access and cached.

    Args:
        routes: number of routes. frames: frames per route.
        cfg: the model config. base: base of the evaluation seed pool.
        route_fn: ``(seed, n) -> list of Frame`` (default the synthetic scene's ``route``).
    """

    def __init__(self, routes: int, frames: int, cfg: VGSAFConfig, *, base: int = 0, route_fn: Any = None) -> None:
        if routes < 1 or frames < 1:
            raise ValueError(f"routes and frames must be >= 1; got {routes} and {frames}")
        self.cfg = cfg
        self.route_seeds = scene_seeds("eval", routes, base)
        self.frames = frames
        self.route_fn = route_fn or _synthetic_route(cfg)
        self._items: dict[int, list[dict[str, Any]]] = {}

    def __len__(self) -> int:
        return len(self.route_seeds) * self.frames

    def route_of(self, index: int) -> int:
        return index // self.frames

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not 0 <= index < len(self):
            raise IndexError(f"index must be in [0, {len(self)}); got {index}")
        r = self.route_of(index)
        if r not in self._items:
            frames = self.route_fn(self.route_seeds[r], self.frames)
            self._items[r] = [scene_item(f, self.cfg) for f in frames]
        return self._items[r][index % self.frames]


def _synthetic_route(cfg: VGSAFConfig) -> Any:
    from corruptkit.datasets import synthetic

    def route(seed: int, n: int) -> list[Any]:
        return list(synthetic.route(int(seed), n, camera_size=tuple(cfg.rgb_size)))

    return route


@dataclass(frozen=True)
class View:
    """A corrupted view: the data, its damage mask M (H, W) float32, the achieved K, the K target of
    the route, and whether that target had to be moved into the mode's reach on the route's first
    frame (``clipped``)."""

    data: np.ndarray
    K: float
    K_target: float
    clipped: bool
    mask: np.ndarray | None = None


def _route_rng(seed: int, route: int, *codes: int) -> np.random.Generator:
    return make_rng([int(seed), _EVAL_CODE, int(route), *codes])


class RouteViews:
    """Route-persistent corrupted views of one modality: ``views[i]`` for scene ``i``.

    The mode and its parameters are drawn once per route on the route's first frame and replayed on
    the others (:func:`corruptkit.protocol.persistent_route`); the route's K target is ``K`` or,
    with ``K=None``, a draw in the mode's upper tertile (:func:`tertile`). Views are computed a
    route at a time, so read them in index order.

    Args:
        scenes: the held-out scenes.
        modality: ``"camera"`` or ``"lidar"``.
        mode: a catalog mode (qualified) or a generic scheme ``"uniform"`` / ``"elliptical"``.
        K: the target severity (required for the generic schemes).
        seed: seed of the evaluation draws.
    """

    def __init__(self, scenes: EvalScenes, modality: str, mode: str, K: float | None = None, *, seed: int = 0) -> None:
        from corruptkit.protocol import GENERIC_MODES

        self.scenes, self.modality, self.seed = scenes, modality, int(seed)
        if mode in _SCHEME_CODES:
            if K is None:
                raise ValueError(f"the generic scheme {mode!r} needs a target K")
            self.mode = GENERIC_MODES[_SCHEME_CODES[mode] - 1]
            self.codes: tuple[int, ...] = (EVAL_GENERIC_OFFSET + _MODALITY_CODES[modality], _SCHEME_CODES[mode], int(round(K * 100)))
            self.spec = None
        else:
            self.spec = ck.get_mode(mode).spec
            if self.spec.modality != modality:
                raise ValueError(f"mode {mode!r} is a {self.spec.modality} mode, not {modality}")
            self.mode = self.spec.qualified
            self.codes = (_MODALITY_CODES[modality], self.spec.id)
        self.K = K
        self._route = -1
        self._views: list[View] = []

    def _compute(self, route: int) -> list[View]:
        from corruptkit.protocol import persistent_route

        rng = _route_rng(self.seed, route, *self.codes)
        if self.K is not None:
            K_target = float(self.K)
        else:
            lo, hi = tertile(self.spec)
            K_target = float(rng.uniform(lo, hi)) if hi > lo else float(hi)
        mode_seed = int(rng.integers(0, 2**63 - 1))
        key = "image" if self.modality == "camera" else "bev"
        n = self.scenes.frames
        frames = [self.scenes[route * n + k][key] for k in range(n)]
        clipped = False
        try:
            rs = persistent_route(frames, self.mode, seed=mode_seed, K=K_target, modality=self.modality)
        except ck.SeverityError as exc:
            lo_f, hi_f = exc.feasible
            clipped = True
            rs = persistent_route(frames, self.mode, seed=mode_seed, K=float(min(max(K_target, lo_f), hi_f)), modality=self.modality)
        return [View(data=r.data, K=float(r.K), K_target=K_target, clipped=clipped, mask=r.mask) for r in rs]

    def __getitem__(self, index: int) -> View:
        route = self.scenes.route_of(index)
        if route != self._route:
            self._views, self._route = self._compute(route), route
        return self._views[index % self.scenes.frames]
