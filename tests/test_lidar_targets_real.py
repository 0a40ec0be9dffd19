"""Severity targets of every LiDAR mode on real BEVs (KITTI, nuScenes), the synthetic scene and the
test BEVs: each training-range value and the Table II value within +-0.25 pp, and the reachable
range stated when a target is out of reach."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import corruptkit as ck

from _frames import REAL, lidar_bev

LIDAR = [s.qualified for s in ck.catalog("lidar")]


@functools.cache
def _real_bev(kind: str) -> np.ndarray:
    from corruptkit.datasets import open_source

    return open_source(f"{kind}:{REAL / kind}")[0].bev()[0]


def _frame(name: str) -> np.ndarray:
    if name in ("kitti", "nuscenes"):
        if not (REAL / name).exists():
            pytest.skip(f"real data folder {REAL / name} is absent")
        return _real_bev(name)
    if name == "synthetic":
        try:
            from corruptkit.datasets.synthetic import default_frame
        except ImportError:
            pytest.skip("corruptkit.datasets.synthetic is not available")
        return default_frame().bev()[0]
    return lidar_bev(int(name[-1]))


def _targets(mode: str) -> list[float]:
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K
    return sorted({lo, 0.5 * (lo + hi), hi, spec.eval_K})


@pytest.mark.parametrize("frame", ["kitti", "nuscenes", "synthetic", "test0", "test1"])
@pytest.mark.parametrize("mode", LIDAR)
def test_training_and_table_ii_targets(mode, frame):
    x = _frame(frame)
    for K in _targets(mode):
        for seed in (0, 1):
            r = ck.corrupt(x, mode, K=K, seed=seed)
            assert abs(r.K - K) <= 0.25, (mode, frame, K, r.K)
    r = ck.corrupt(x, mode, seed=7)
    lo, hi = ck.get_mode(mode).spec.train_K
    assert lo - 0.25 <= r.K <= hi + 0.25


@pytest.mark.parametrize("frame", ["kitti", "nuscenes"])
def test_occupancy_of_real_bevs_is_low(frame):
    """SPEC section 1: real BEVs are 7-19 % occupied, which is why the global masks span the frame."""
    occ = (_frame(frame) != 0).any(axis=0).mean()
    assert 0.05 < occ < 0.2


def test_unreachable_target_names_the_feasible_range():
    x = lidar_bev(0, occupancy=0.3)
    with pytest.raises(ck.SeverityError) as info:
        ck.corrupt(x, "lidar/feature_noise", K=95.0, seed=0)  # M is the noise level relative to the far corner's
    lo, hi = info.value.feasible
    assert lo == 0.0 and hi < 95.0 and "feasible range" in str(info.value)


def test_higher_target_gives_higher_K_for_the_same_seed():
    x = _frame("test0")
    for mode in LIDAR:
        Ks = [ck.corrupt(x, mode, K=K, seed=3).K for K in (6.0, 12.0, 18.0, 24.0)]
        assert all(b > a for a, b in zip(Ks, Ks[1:])), (mode, Ks)
