"""Curriculum schedules (Supplementary S6): phases, ramps, mode and flag mixes checked empirically."""

from __future__ import annotations

import multiprocessing as mp
import pickle

import numpy as np
import pytest
from scipy.stats import chisquare

import corruptkit as ck
from corruptkit.catalog import catalog, curriculum_constants
from corruptkit.curriculum import (
    CLEAN,
    Augmentor,
    FusionAugmentor,
    FusionSchedule,
    PerceptionSchedule,
    fusion_flag_distribution,
    lambda_cal,
    lambda_con,
    mode_distribution,
    perception_phase,
)

from _frames import camera_frame

N_DRAWS = 6000


def _names(modality):
    return [s.qualified for s in catalog(modality)]


def _empirical(aug: Augmentor, n: int = N_DRAWS) -> dict[str, int]:
    counts: dict[str, int] = {}
    for i in range(n):
        mode, _ = aug.choose(i)
        counts[mode] = counts.get(mode, 0) + 1
    return counts


def test_phase_boundaries_match_s6():
    assert [perception_phase(e) for e in (1, 45, 46, 65, 66, 90, 91, 140)] == [1, 1, 2, 2, 3, 3, 4, 4]
    fs = FusionSchedule.from_catalog()
    assert [fs.phase(e) for e in (1, 20, 21, 40, 41, 60, 61, 100)] == [1, 1, 2, 2, 3, 3, 4, 4]
    with pytest.raises(ValueError, match=r"epoch must be in \[1, 140\]"):
        perception_phase(0)
    with pytest.raises(ValueError, match="epoch"):
        perception_phase(141)


@pytest.mark.parametrize(
    "epoch, con, cal",
    [
        (45, 0.0, 0.0),  # last Phase 1 epoch: both weights off
        (50, 0.25, 0.0),  # con half way; cal waits for 0.3 * 20 = 6 epochs into Phase 2
        (51, 0.30, 0.0),  # cal starts exactly here
        (55, 0.50, 4 / 14),  # con full after 0.5 * 20 = 10 epochs; cal 4 of 14 ramp epochs
        (65, 0.50, 1.0),  # end of Phase 2: both full
        (90, 0.50, 1.0),  # Phase 3: full weights
    ],
)
def test_ramps(epoch, con, cal):
    assert lambda_con(epoch) == pytest.approx(con, abs=1e-12)
    assert lambda_cal(epoch) == pytest.approx(cal, abs=1e-12)


def test_ramps_are_monotone_and_overridable():
    s = PerceptionSchedule.from_catalog()
    con = [s.lambda_con(e) for e in range(1, 141)]
    cal = [s.lambda_cal(e) for e in range(1, 141)]
    assert all(b >= a for a, b in zip(con, con[1:])) and all(b >= a for a, b in zip(cal, cal[1:]))
    assert max(con) == 0.5 and max(cal) == 1.0
    t = PerceptionSchedule.from_catalog(lambda_con_max=1.0, P1=30)
    assert t.lambda_con(35) == pytest.approx(0.5) and t.lambda_con(30) == 0.0
    with pytest.raises(TypeError, match="unknown PerceptionSchedule override"):
        PerceptionSchedule.from_catalog(hardweight=0.3)
    with pytest.raises(ValueError, match="hard_weight"):
        PerceptionSchedule.from_catalog(hard_weight=1.5)


def test_every_constant_comes_from_the_catalog():
    c = curriculum_constants()["perception"]
    s = PerceptionSchedule.from_catalog()
    for k, v in c.items():
        assert getattr(s, k) == v
    assert s.p_aug_of(1) == c["p_aug_phase1"] and s.p_aug_of(3) == c["p_aug"]
    assert not s.dual(1) and all(s.dual(p) for p in (2, 3, 4))


@pytest.mark.parametrize("modality", ["camera", "lidar"])
@pytest.mark.parametrize("phase", [1, 2, 3, 4])
def test_mode_distribution_is_drawn_as_declared(modality, phase):
    aug = Augmentor(modality, phase=phase, seed=11)
    counts = _empirical(aug)
    n_clean = counts.pop(CLEAN, 0)
    # p_aug: binomial, 5 sigma
    p = aug.p_aug
    assert abs(n_clean - N_DRAWS * (1 - p)) <= 5 * np.sqrt(N_DRAWS * p * (1 - p)) + 1e-9
    dist = aug.distribution
    assert set(counts) <= set(dist), f"drew modes outside the mix: {set(counts) - set(dist)}"
    observed = np.array([counts.get(m, 0) for m in dist], float)
    expected = np.array([dist[m] for m in dist]) * observed.sum()
    if len(dist) > 1:
        assert chisquare(observed, expected).pvalue > 1e-4


def test_phase_mixes_follow_s6():
    cam1 = mode_distribution("camera", 1)
    assert "camera/signal_drop" not in cam1 and len(cam1) == len(_names("camera")) - 1
    lid1 = mode_distribution("lidar", 1)
    assert lid1["lidar/signal_drop"] == pytest.approx(0.05)
    others = [v for k, v in lid1.items() if k != "lidar/signal_drop"]
    assert np.allclose(others, 0.95 / len(others))
    for modality in ("camera", "lidar"):
        for phase in (2, 3):
            d = mode_distribution(modality, phase)
            assert np.allclose(list(d.values()), 1 / len(_names(modality))) and len(d) == len(_names(modality))
        d4 = mode_distribution(modality, 4)
        hard = [s.qualified for s in catalog(modality) if s.hard]
        assert sum(d4[m] for m in hard) == pytest.approx(curriculum_constants()["perception"]["hard_weight"])
        d9 = mode_distribution(modality, 4, hard_weight=0.9)
        assert sum(d9[m] for m in hard) == pytest.approx(0.9)


def test_phase1_lidar_signal_drop_share_empirically_capped():
    counts = _empirical(Augmentor("lidar", phase=1, seed=3), n=20000)
    counts.pop(CLEAN)
    share = counts["lidar/signal_drop"] / sum(counts.values())
    n = sum(counts.values())
    assert abs(share - 0.05) <= 5 * np.sqrt(0.05 * 0.95 / n)


@pytest.mark.parametrize("phase", [1, 2, 3, 4])
def test_fusion_flags_empirically(phase):
    fa = FusionAugmentor(phase=phase, seed=5)
    dist = fusion_flag_distribution(phase)
    counts: dict[tuple[int, int], int] = {}
    for i in range(N_DRAWS):
        f = fa.flags_of(i)
        counts[f] = counts.get(f, 0) + 1
    assert set(counts) <= set(dist)
    if phase == 1:
        assert counts == {(0, 0): N_DRAWS}
        return
    if phase == 2:
        assert (1, 1) not in counts
    obs = np.array([counts.get(k, 0) for k in dist], float)
    assert chisquare(obs, np.array(list(dist.values())) * N_DRAWS).pvalue > 1e-4
    if phase >= 3:
        assert dist[(1, 1)] == pytest.approx(0.25)


def test_fusion_phase4_uses_hard_mix():
    fa = FusionAugmentor(phase=4, seed=0)
    hard = {s.qualified for s in catalog("camera") if s.hard}
    d = fa._augs["camera"].distribution
    assert sum(d[m] for m in hard) == pytest.approx(curriculum_constants()["perception"]["hard_weight"])


def test_augmentor_arguments():
    with pytest.raises(ValueError, match="exactly one of phase= or epoch="):
        Augmentor("camera", seed=1)
    with pytest.raises(ValueError, match="exactly one"):
        Augmentor("camera", phase=2, epoch=50, seed=1)
    with pytest.raises(ValueError, match="modality"):
        Augmentor("radar", phase=2)
    with pytest.raises(ValueError, match="phase must be one of"):
        Augmentor("camera", phase=5)
    with pytest.raises(TypeError, match="override"):
        Augmentor("camera", phase=2, nope=1)
    assert Augmentor("camera", epoch=91, seed=0).phase == 4
    assert Augmentor("lidar", phase=4, hard_weight=1.0).distribution.keys() == {
        s.qualified for s in catalog("lidar") if s.hard
    }


def test_augmentor_returns_corruptions_and_reproduces():
    x = camera_frame(0)
    aug = Augmentor("camera", phase=2, seed=9, modes=("camera/signal_drop",))
    r = aug(x, index=4)
    assert isinstance(r, ck.Corruption) and r.mode == "camera/signal_drop"
    again = ck.corrupt(x, r.mode, r.K_target, seed=r.seed)
    assert again.data.tobytes() == r.data.tobytes() and again.params == r.params
    assert aug(x, index=4).data.tobytes() == r.data.tobytes()
    # the clean case: same return type, mask zeros, K 0
    p1 = Augmentor("camera", phase=1, seed=9, p_aug_phase1=0.0)
    c = p1(x, index=0)
    assert c.mode == CLEAN and c.K == 0.0 and not c.mask.any() and c.data.tobytes() == x.tobytes()
    assert c.mask.shape == x.shape[:2] and c.params == {"mode": CLEAN, "modality": "camera"}
    clean, noisy = aug.branches(x, index=4)
    assert clean.mode == CLEAN and noisy.data.tobytes() == r.data.tobytes()
    assert len(p1.branches(x, index=0)) == 1


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_augmentor_pickles_and_does_not_depend_on_workers(method):
    aug = Augmentor("lidar", epoch=100, seed=21, hard_weight=0.6)
    clone = pickle.loads(pickle.dumps(aug))
    assert clone.distribution == aug.distribution and clone.phase == 4
    idx = list(range(40))
    here = [aug.choose(i) for i in idx]
    # a bound method pickles the Augmentor itself; the pool splits the indices across processes
    with mp.get_context(method).Pool(2) as pool:
        there = pool.map(aug.choose, idx[::-1], chunksize=7)[::-1]
    assert there == here
    fa = pickle.loads(pickle.dumps(FusionAugmentor(epoch=70, seed=2)))
    assert fa.phase == 4
