"""The fixed cost around a mode's kernel, kept exact: normalise_params' plain-type fast path is the
JSON round trip, and a uniform (zero-stride) mask's analytic K is severity_of of its fill."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import corruptkit as ck
from corruptkit.core import normalise_params
from corruptkit.severity import settle_mask, severity_of, uniform_mask

_json = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-(2**80), max_value=2**80)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=6),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=4), kids, max_size=4),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(_json)
def test_fast_path_is_the_json_round_trip(value):
    params = {"mode": "camera/x", "v": value}
    fast, slow = normalise_params(params), json.loads(json.dumps(params, allow_nan=False))
    assert repr(fast) == repr(slow)  # repr tells -0.0 from 0.0 and 1 from 1.0 and True
    if isinstance(value, (list, dict)):
        assert fast["v"] is not value  # a copy: later changes to the mode's own objects cannot leak in


def test_non_plain_params_take_the_round_trip_and_bad_ones_are_a_mode_bug():
    assert normalise_params({"a": (1, 2), "b": np.float64(0.25), 3: [4]}) == {"a": [1, 2], "b": 0.25, "3": [4]}
    for bad in ({"a": float("nan")}, {"a": [float("inf")]}, {"a": np.arange(3)}, {"a": [np.int64(4)]}):
        with pytest.raises(RuntimeError, match="not plain JSON"):
            normalise_params(bad)


@pytest.mark.parametrize("shape", [(1, 1), (160, 704), (375, 1242), (900, 1600)])
def test_uniform_mask_K_is_severity_of_its_fill(shape):
    rng = np.random.default_rng(1)
    for v in [0.0, 1.0, 1e-45, 0.07, 0.45, *rng.uniform(0, 1, 40)]:
        mask, K = settle_mask(uniform_mask(shape, v))
        assert mask.flags.writeable and mask.flags.c_contiguous and mask.flags.aligned and mask.flags.owndata
        assert mask.dtype == np.float32
        assert np.array_equal(mask, np.full(shape, np.float32(v)))
        assert K == severity_of(mask) == 100.0 * np.mean(mask, dtype=np.float64)


def test_other_masks_pass_through_untouched():
    m = np.random.default_rng(0).uniform(0, 1, (16, 9)).astype(np.float32)
    out, K = settle_mask(m)
    assert out is m and K == severity_of(m)
    row = np.broadcast_to(m[:1], m.shape)  # constant down the columns only: not one value
    assert settle_mask(row)[0] is row


def test_corrupt_hands_back_the_K_of_the_mask_it_returns():
    x = np.random.default_rng(2).integers(0, 256, (40, 64, 3), dtype=np.uint8)
    for mode in ck.modes():
        if not mode.startswith("camera/"):
            continue
        c = ck.corrupt(x, mode, seed=4)
        assert c.mask.flags.writeable and c.K == severity_of(c.mask)
        r = ck.replay(x, c.params)
        assert r.K == c.K and np.array_equal(r.mask, c.mask)


def test_uniform_mask_is_a_read_only_zero_stride_view_of_one_float32():
    m = uniform_mask((160, 704), 0.3)
    assert m.shape == (160, 704) and m.dtype == np.float32 and m.strides == (0, 0)
    assert not m.flags.writeable and m.base.size == 1 and m[159, 703] == np.float32(0.3)
    with pytest.raises(ValueError, match="read-only"):
        m[0, 0] = 1.0
    assert np.array_equal(m, np.broadcast_to(np.float32(0.3), (160, 704)))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**63 - 1), st.floats(-1e6, 1e6), st.floats(0.0, 1e6))
def test_random_is_the_double_uniform_draws(seed, lo, width):
    # the samplers draw rng.random() where they used rng.uniform(lo, hi): the same stream, the same values
    from corruptkit.rng import make_rng

    a, b = make_rng(seed), make_rng(seed)
    hi = lo + width
    assert a.uniform() == b.random()
    assert a.uniform(lo, hi) == lo + (hi - lo) * b.random()
    assert a.uniform(size=5).tolist() == b.random(5).tolist()
    assert a.integers(0, 2**63 - 1) == b.integers(0, 2**63 - 1)  # still aligned


def test_get_mode_fast_path_and_names():
    from corruptkit.registry import resolve_name

    for q in ck.modes():
        assert ck.get_mode(q) is ck.modes()[q] and resolve_name(q) == q
    assert ck.get_mode("night_lowlight") is ck.get_mode("camera/night_lowlight")
    with pytest.raises(TypeError, match="mode must be a string"):
        ck.get_mode(["camera/night_lowlight"])
    with pytest.raises(ValueError, match="unknown mode"):
        ck.get_mode("camera/nightlowlight")


def test_corrupt_and_replay_records_are_whole_frozen_corruptions():
    # ck.corrupt / replay write the record's fields straight into its __dict__: every field is there,
    # equal to what the dataclass constructor makes of them, and the record stays frozen
    import dataclasses

    from corruptkit.core import Corruption

    x = np.random.default_rng(5).integers(0, 256, (24, 40, 3), dtype=np.uint8)
    c = ck.corrupt(x, "camera/color_shift", K=4.0, seed=1)
    for r in (c, ck.replay(x, c.params)):
        assert type(r) is Corruption and set(vars(r)) == {f.name for f in dataclasses.fields(Corruption)}
        built = Corruption(**vars(r))
        assert all(getattr(built, f) is getattr(r, f) for f in vars(r))
        with pytest.raises(dataclasses.FrozenInstanceError):
            r.K = 0.0


def test_make_rng_is_numpys_seeded_generator():
    # make_rng's SeedSequence skips numpy's np.errstate wrapper: the same state for ints, big ints and lists
    from corruptkit.rng import make_rng

    for seed in [0, 1, 3, 2**32, 2**63 - 1, 2**70 + 5, [7, 1, 2], [2**40, 3, 2**33, 5, 6]]:
        ours, theirs = make_rng(seed), np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
        assert ours.bit_generator.state == theirs.bit_generator.state
        assert ours.spawn(1)[0].random() == theirs.spawn(1)[0].random()
