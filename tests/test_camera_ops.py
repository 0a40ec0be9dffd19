"""corruptkit.camera._ops: the sRGB <-> linear-light pair every linear-light camera mode goes through."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from corruptkit.camera._ops import decode_lut, decode_srgb, encode_srgb, srgb_eotf, srgb_oetf


def test_transfer_functions_hand_values():
    # IEC 61966-2-1: linear toe below 0.04045 (encoded) / 0.0031308 (linear), 2.4 power above
    assert srgb_eotf(0.04045) == pytest.approx(0.04045 / 12.92)
    assert srgb_eotf(0.5) == pytest.approx(((0.5 + 0.055) / 1.055) ** 2.4)
    assert srgb_eotf(1.0) == pytest.approx(1.0) and srgb_oetf(1.0) == pytest.approx(1.0)
    assert srgb_oetf(0.0031308) == pytest.approx(0.0031308 * 12.92)
    assert srgb_oetf(0.18) == pytest.approx(1.055 * 0.18 ** (1 / 2.4) - 0.055)
    assert srgb_oetf(-0.5) == 0.0 and srgb_oetf(2.0) == pytest.approx(1.0)
    v = np.linspace(0, 1, 1001)
    assert np.allclose(srgb_oetf(srgb_eotf(v)), v, atol=1e-12)


def test_round_trip_is_the_identity_on_every_code():
    x = np.arange(256, dtype=np.uint8).reshape(16, 16, 1).repeat(3, axis=2)
    lin = decode_srgb(x)
    assert lin.dtype == np.float32 and np.allclose(lin[..., 0].ravel(), decode_lut().ravel())
    assert np.array_equal(encode_srgb(lin), x)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_encode_is_the_nearest_code_clipped(seed):
    v = np.random.default_rng(seed).uniform(-0.2, 1.2, (8, 64, 3)).astype(np.float32)
    out = encode_srgb(v).astype(int)
    exact = 255.0 * srgb_oetf(v.astype(np.float64))
    # the nearest code up to half a 16-bit linear step: at most 0.025 codes more, in the steep toe
    assert np.abs(out - exact).max() <= 0.5 + 255 * 12.92 * 0.5 / 65535 + 1e-6
    assert out[v <= 0].max(initial=0) == 0 and out[v >= 1].min(initial=255) == 255


@pytest.mark.parametrize("shape", [(7, 5), (300, 700, 3), (1, 200_000), (4000, 20)])
def test_gather_in_blocks_equals_take(shape):
    from corruptkit.camera._ops import gather

    rng = np.random.default_rng(len(shape))
    table = rng.integers(0, 256, 65536).astype(np.uint8)
    index = rng.integers(0, 65536, shape).astype(np.uint16)
    assert np.array_equal(gather(table, index, np.empty(shape, np.uint8)), table[index])
    frame = np.zeros((shape[0] + 2, *shape[1:]), np.uint8)
    gather(table, index, frame[1:-1])  # into a view of a larger array
    assert np.array_equal(frame[1:-1], table[index]) and not frame[0].any() and not frame[-1].any()
