"""The mode contract (SPEC sections 1-2), driven by the registry: every registered mode is checked
here, and the suite fails when a catalog entry has no mode or a mode has no test file of its own."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import corruptkit as ck
from corruptkit.inputs import is_points

from _frames import camera_frame, lidar_bev, point_cloud

MODES = list(ck.modes())
TESTS_DIR = Path(__file__).parent / "modes"


def frame_for(mode: str, seed: int, size: tuple[int, int] | None = None) -> np.ndarray:
    if mode.startswith("camera/"):
        h, w = size or (160, 704)
        return camera_frame(seed, h, w)
    return lidar_bev(seed)


def test_catalog_and_registry_agree():
    assert {s.qualified for s in ck.catalog()} == set(MODES)
    assert len(MODES) == 13


@pytest.mark.parametrize("mode", MODES)
def test_every_mode_has_its_own_test_file(mode):
    modality, name = mode.split("/")
    path = TESTS_DIR / f"test_{modality}_{name}.py"
    assert path.exists(), f"{mode} has no physics test file {path.name}"
    assert "def test_" in path.read_text()


@pytest.mark.parametrize("mode", MODES)
def test_result_record(mode):
    x = frame_for(mode, 0)
    r = ck.corrupt(x, mode, seed=5)
    assert r.mode == mode and r.modality == mode.split("/")[0]
    assert r.scope == ck.get_mode(mode).spec.scope
    assert r.K_target is None and r.seed == 5
    assert r.data.shape == x.shape and r.data.dtype == x.dtype
    assert r.mask.dtype == np.float32
    assert r.mask.shape == (x.shape[-2:] if r.modality == "lidar" else x.shape[:2])
    lo, hi = ck.get_mode(mode).spec.train_K
    assert lo - 0.25 <= r.K <= hi + 0.25, "an untargeted draw lands in the training range"
    json.dumps(r.params)  # plain JSON


@pytest.mark.parametrize("mode", MODES)
def test_replay_from_json_is_bit_identical(mode):
    x = frame_for(mode, 1)
    r = ck.corrupt(x, mode, seed=11)
    again = ck.replay(x, json.loads(json.dumps(r.params)))
    assert again.data.tobytes() == r.data.tobytes()
    assert again.mask.tobytes() == r.mask.tobytes()
    assert again.K == r.K


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("which", ["lo", "mid", "hi", "eval"])
def test_targets_on_default_frame(mode, which):
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K
    K = {"lo": lo, "mid": 0.5 * (lo + hi), "hi": hi, "eval": spec.eval_K}[which]
    r = ck.corrupt(frame_for(mode, 2), mode, K=K, seed=3)
    assert abs(r.K - K) <= 0.25
    assert r.K_target == K


def _check_invariants(x, r):
    m = r.mask
    assert m.dtype == np.float32
    assert m.shape == (x.shape[-2:] if x.ndim == 3 and x.shape[0] == 2 else x.shape[:2])
    assert np.isfinite(m).all() and m.min() >= 0.0 and m.max() <= 1.0
    assert abs(r.K - 100.0 * m.astype(np.float64).mean()) < 1e-9
    untouched = m == 0
    if x.shape[0] == 2 and x.ndim == 3:  # BEV (2, 256, 256)
        assert np.array_equal(r.data[:, untouched], x[:, untouched])
    else:
        assert np.array_equal(r.data[untouched], x[untouched])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    mode=st.sampled_from([m for m in MODES if m.startswith("camera/")]),
    h=st.integers(4, 200),
    w=st.integers(4, 320),
    seed=st.integers(0, 2**32 - 1),
    frame_seed=st.integers(0, 1000),
)
def test_camera_invariants(mode, h, w, seed, frame_seed):
    x = camera_frame(frame_seed, h, w)
    r = ck.corrupt(x, mode, seed=seed)
    _check_invariants(x, r)
    r2 = ck.corrupt(x, mode, seed=seed)
    assert r2.data.tobytes() == r.data.tobytes() and r2.mask.tobytes() == r.mask.tobytes()
    r3 = ck.replay(x, r.params)
    assert r3.data.tobytes() == r.data.tobytes() and r3.mask.tobytes() == r.mask.tobytes()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    mode=st.sampled_from([m for m in MODES if m.startswith("lidar/")]),
    seed=st.integers(0, 2**32 - 1),
    frame_seed=st.integers(0, 1000),
    occupancy=st.floats(0.03, 0.3),
)
def test_lidar_bev_invariants(mode, seed, frame_seed, occupancy):
    x = lidar_bev(frame_seed, occupancy)
    r = ck.corrupt(x, mode, seed=seed)
    _check_invariants(x, r)
    r3 = ck.replay(x, r.params)
    assert r3.data.tobytes() == r.data.tobytes() and r3.mask.tobytes() == r.mask.tobytes()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    mode=st.sampled_from(MODES),
    seed=st.integers(0, 2**32 - 1),
    u1=st.floats(0.0, 1.0),
    u2=st.floats(0.0, 1.0),
    small=st.booleans(),
)
def test_targets_reached_and_monotone(mode, seed, u1, u2, small):
    """Any target in [train low, max(train high, eval K)] is reached, or the SeverityError names a
    feasible range that excludes it; a higher target gives a higher K for the same seed."""
    spec = ck.get_mode(mode).spec
    lo, hi = spec.train_K[0], max(spec.train_K[1], spec.eval_K)
    size = (48, 96) if small else None
    x = frame_for(mode, seed % 97, size)
    results = []
    for K in sorted({lo + u1 * (hi - lo), lo + u2 * (hi - lo)}):
        try:
            r = ck.corrupt(x, mode, K=K, seed=seed)
        except ck.SeverityError as e:
            assert not (e.feasible[0] + 0.25 < K < e.feasible[1] - 0.25), str(e)
            return
        assert abs(r.K - K) <= 0.25
        _check_invariants(x, r)
        results.append(r.K)
    if len(results) == 2 and results[1] - results[0] > 0.5:
        assert results[1] > results[0]


# --- bad input ------------------------------------------------------------------------------------

CAMERA_BAD = [
    (np.zeros((16, 16, 3), np.float32), TypeError, "uint8"),
    (np.zeros((16, 16), np.uint8), ValueError, "(H, W, 3)"),
    (np.zeros((16, 16, 4), np.uint8), ValueError, "(H, W, 3)"),
    (np.zeros((0, 16, 3), np.uint8), ValueError, "non-empty"),
    ([[1, 2, 3]], TypeError, "numpy"),
]


@pytest.mark.parametrize("x,exc,needle", CAMERA_BAD)
def test_camera_bad_input(x, exc, needle):
    with pytest.raises(exc) as info:
        ck.corrupt(x, "camera/motion_blur", seed=0)
    msg = str(info.value)
    assert needle in msg and "image" in msg and "\n" not in msg


LIDAR_BAD = [
    (np.zeros((256, 256), np.float32), ValueError, "(2, 256, 256)"),
    (np.zeros((3, 256, 256), np.float32), ValueError, "(2, 256, 256)"),
    (np.zeros((2, 256, 256), np.float64), TypeError, "float32"),
    (np.full((2, 256, 256), np.nan, np.float32), ValueError, "NaN"),
    (np.full((2, 256, 256), np.inf, np.float32), ValueError, "NaN or Inf"),
    (np.zeros((0, 4), np.float32), ValueError, "empty"),
    (np.zeros((10, 2), np.float32), ValueError, "(N, 4+)"),
]


@pytest.mark.parametrize("x,exc,needle", LIDAR_BAD)
def test_lidar_bad_input(x, exc, needle):
    with pytest.raises(exc) as info:
        ck.corrupt(x, "lidar/frustum_occlusion", seed=0)
    msg = str(info.value)
    assert needle in msg and "lidar" in msg and "\n" not in msg


@pytest.mark.parametrize("K,exc", [(-1, ValueError), (101, ValueError), ("abc", TypeError), (float("nan"), ValueError), (None, None)])
def test_bad_K(K, exc):
    x = camera_frame(0, 32, 32)
    if exc is None:
        ck.corrupt(x, "camera/color_shift", K=K, seed=0)
        return
    with pytest.raises(exc) as info:
        ck.corrupt(x, "camera/color_shift", K=K, seed=0)
    assert "K" in str(info.value) and "\n" not in str(info.value)


def test_names():
    assert ck.resolve_name("frustum_occlusion") == "lidar/frustum_occlusion"
    assert ck.resolve_name("camera/local_exp") == "camera/local_exposure_pulse"
    with pytest.raises(ValueError, match="camera/signal_drop, lidar/signal_drop"):
        ck.resolve_name("signal_drop")
    with pytest.raises(ValueError, match="did you mean"):
        ck.resolve_name("motion_blurr")
    with pytest.raises(TypeError, match="mode must be a string"):
        ck.resolve_name(3)


def test_severity_error_states_range():
    from corruptkit.severity import solve_strength

    with pytest.raises(ck.SeverityError) as info:
        solve_strength(lambda s: 10.0 * s, 50.0, 0.0, 1.0, mode="camera/test")
    assert "feasible range is 0.00-10.00%" in str(info.value)
    assert info.value.feasible == (0.0, 10.0)
    assert abs(solve_strength(lambda s: 10.0 * s**2, 7.0, 0.0, 1.0, mode="camera/test") ** 2 * 10 - 7.0) <= 0.05


def test_registering_twice_raises():
    from corruptkit.mode import Mode
    from corruptkit.registry import register_mode

    with pytest.raises(ValueError, match="registered twice"):
        register_mode("camera/signal_drop")(type("Dup", (Mode,), {}))
    with pytest.raises(ValueError, match="no entry in catalog"):
        register_mode("camera/not_a_mode")(type("X", (Mode,), {}))


def test_points_input_kind():
    assert is_points(point_cloud(0, 10))


@pytest.mark.parametrize("mode", MODES)
def test_replay_with_incomplete_params_names_the_missing_key(mode):
    x = frame_for(mode, 0)
    params = dict(ck.corrupt(x, mode, seed=1).params)
    key = sorted(k for k in params if k != "mode")[0]
    del params[key]
    # the declared params_schema names it as params['key'] (corruptkit.params); a mode without one, as 'key'
    with pytest.raises(ValueError, match=rf"missing '{key}'|params\['{key}'\] is missing"):
        ck.replay(x, params)
    with pytest.raises(TypeError, match="params must be a dict"):
        ck.replay(x, [1, 2])
