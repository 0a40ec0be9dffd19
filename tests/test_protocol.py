"""The held-out evaluation protocol: disjoint seed pools, persistent routes, K beyond training,
and the two generic mask schemes on both modalities."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import corruptkit as ck
from corruptkit import protocol as P
from corruptkit.catalog import catalog

from _frames import camera_frame, lidar_bev

SEEDS = st.integers(0, 2**63 - 1)


@settings(max_examples=200, deadline=None)
@given(a=SEEDS, b=SEEDS, i=st.integers(0, 2**40), j=st.integers(0, 2**40))
def test_pools_are_disjoint_for_any_seeds_and_indices(a, b, i, j):
    t, e = P.SeedPool("train", a), P.SeedPool("eval", b)
    assert t[i] != e[j]
    assert t[i] in t and t[i] not in e and e[j] in e and e[j] not in t
    assert P.split_of(t.root) == "train" and P.split_of(e.root) == "eval"
    assert 0 <= t[i] < 2**63 and 0 <= e[j] < 2**63


def test_pools_from_the_same_dataset_seed_share_nothing():
    train = {P.pool_seed("train", s, i) for s in range(4) for i in range(5000)}
    ev = {P.pool_seed("eval", s, i) for s in range(4) for i in range(5000)}
    assert len(train) == 20000 and len(ev) == 20000  # no collisions inside a pool either
    assert not train & ev
    # the bit is the only thing that separates them, and it is always set the same way
    assert {s >> 62 for s in train} == {0} and {s >> 62 for s in ev} == {1}


def test_pool_arguments():
    with pytest.raises(ValueError, match="split must be one of"):
        P.SeedPool("test", 0)
    with pytest.raises(TypeError, match="seed must be a non-negative int"):
        P.pool_seed("train", -1)
    assert P.SeedPool("train", 3)[7] == P.pool_seed("train", 3, 7)


FRAMES = {"camera": lambda s: camera_frame(s), "lidar": lambda s: lidar_bev(s)}


@pytest.mark.parametrize("modality", ["camera", "lidar"])
@pytest.mark.parametrize("scheme", [P.uniform_mask, P.elliptical_occlusion])
@pytest.mark.parametrize("K", [0.0, 3.0, 25.0, 61.7, 100.0])
def test_generic_schemes_hit_K_and_replay(modality, scheme, K):
    x = FRAMES[modality](1)
    r = scheme(x, modality, K, seed=4)
    assert abs(r.K - K) <= 0.01
    assert r.K == 100.0 * np.mean(r.mask, dtype=np.float64)
    assert r.mask.dtype == np.float32 and set(np.unique(r.mask)) <= {0.0, 1.0}
    assert r.data.dtype == x.dtype and r.data.shape == x.shape
    hit = r.mask > 0
    if modality == "camera":
        assert (r.data[~hit] == x[~hit]).all() and (r.data[hit] == 0).all()
    else:
        assert (r.data[:, ~hit] == x[:, ~hit]).all() and (r.data[:, hit] == 0).all()
    again = P.replay(x, json.loads(json.dumps(r.params)))
    assert again.data.tobytes() == r.data.tobytes() and again.mask.tobytes() == r.mask.tobytes()
    assert r.mode in P.GENERIC_MODES and r.K_target == K and r.modality == modality


def test_generic_scheme_shapes():
    x = camera_frame(2)
    e = P.elliptical_occlusion(x, "camera", 30.0, seed=1, fill="grey")
    assert (e.data[e.mask > 0] == 128).all()
    # ellipses: the masked region is a few compact blobs, not salt-and-pepper
    import cv2

    n_blobs, _ = cv2.connectedComponents((e.mask > 0).astype(np.uint8))
    assert n_blobs - 1 <= 4
    u = P.uniform_mask(x, "camera", 30.0, seed=1)
    n_u, _ = cv2.connectedComponents((u.mask > 0).astype(np.uint8))
    assert n_u > 100
    p = P.uniform_mask(x, "camera", 30.0, seed=1, patch=16)
    assert abs(p.K - 30.0) <= 100 * 16 * 16 / (160 * 704) / 2 + 1e-9
    assert (p.mask[:16, :16] == p.mask[0, 0]).all()
    with pytest.raises(ValueError, match="fill must be one of"):
        P.uniform_mask(x, "camera", 10.0, seed=1, fill="pink")
    with pytest.raises(ValueError, match="modality"):
        P.uniform_mask(x, "radar", 10.0, seed=1)
    with pytest.raises(TypeError, match="image must be uint8"):
        P.uniform_mask(lidar_bev(0), "camera", 10.0, seed=1)


@pytest.mark.parametrize("mode", ["camera/local_occlusion", "lidar/frustum_occlusion", "generic/elliptical_occlusion"])
def test_route_persistent_corruption_keeps_a_local_fault_in_place(mode):
    modality = "lidar" if mode.startswith("lidar") else "camera"
    if mode not in P.GENERIC_MODES and mode not in ck.modes():
        pytest.skip(f"{mode} is not registered yet")
    frames = [FRAMES[modality](s) for s in range(4)]
    route = P.persistent_route(frames, mode, seed=8, K=20.0, modality=modality)
    assert len(route) == 4
    params = [json.dumps(r.params, sort_keys=True) for r in route]
    assert len(set(params)) == 1, "one parameter set for the whole route"
    assert all(r.K_target == 20.0 and r.seed == 8 for r in route)
    # the damaged region stays put: every frame's mask support is the first frame's
    support = [r.mask > 0 for r in route]
    for s in support[1:]:
        overlap = (s & support[0]).sum() / max(1, (s | support[0]).sum())
        assert overlap > 0.9, f"the fault moved between frames (IoU {overlap:.2f})"
    assert route[1].data.tobytes() != route[0].data.tobytes()
    assert abs(route[0].K - 20.0) <= 0.25


def test_route_with_a_registered_global_mode_replays_the_same_settings():
    frames = [camera_frame(s) for s in range(3)]
    route = P.persistent_route(frames, "camera/signal_drop", seed=2)
    assert all(r.params == route[0].params for r in route)
    assert all(r.mask.tobytes() == route[0].mask.tobytes() for r in route)
    with pytest.raises(ValueError, match="at least one frame"):
        P.persistent_route([], "camera/signal_drop", seed=2)


def test_heldout_K_is_table_II_or_beyond_training():
    for spec in catalog():
        if spec.qualified not in ck.modes():
            continue
        assert P.heldout_K(spec.qualified) == spec.eval_K
        rng = np.random.default_rng(0)
        ks = [P.heldout_K(spec.qualified, policy="beyond", rng=rng) for _ in range(50)]
        lo, hi = spec.train_K
        if hi < 100:
            assert min(ks) > hi and max(ks) <= 100
        else:
            assert set(ks) == {100.0}
    with pytest.raises(ValueError, match="policy"):
        P.heldout_K("camera/signal_drop", policy="sometimes")


def test_heldout_protocol_mixes_named_and_generic_modes():
    proto = P.HeldoutProtocol()
    root = P.SeedPool("eval", 0).root
    picks = [proto.choose("camera", seed=root, index=i) for i in range(600)]
    names = {m for m, _, _ in picks}
    assert names == set(proto.modes("camera"))
    assert picks == [proto.choose("camera", seed=root, index=i) for i in range(600)]
    for m, K, _ in picks:
        if m in P.GENERIC_MODES:
            assert 10.0 <= K <= 70.0
        else:
            assert K == P.heldout_K(m)
    x = camera_frame(3)
    for i in range(6):
        r = proto(x, "camera", seed=root, index=i)
        again = P.replay(x, r.params)
        assert again.data.tobytes() == r.data.tobytes() and abs(r.K - r.K_target) <= 0.25
