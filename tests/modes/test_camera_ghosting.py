"""camera/ghosting: translucent shifted copies; an invalid strip where a ghost's source leaves the frame."""

import math

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera.ghosting import N_GHOSTS, SHIFT, ghost_K

from _frames import camera_frame

MODE = "camera/ghosting"


def _params(s):
    # ghost 1 shifts right, ghost 2 shifts down
    return {
        "mode": MODE,
        "ghosts": [{"angle": 0.0, "magnitude": 1.0, "opacity": 0.2}, {"angle": math.pi / 2, "magnitude": 0.5, "opacity": 0.25}],
        "strength": s,
    }


def test_invalid_strips_where_the_ghost_source_leaves_the_frame():
    H, W = 120, 200
    s = 0.8
    r = ck.replay(camera_frame(1, H, W), _params(s))
    d = s * SHIFT * math.hypot(H, W)
    dx, dy = d, 0.5 * d
    A = s * 0.45
    m = r.mask
    assert np.all(m[:, : int(dx)] == 1.0) and np.all(m[: int(dy), :] == 1.0)
    # the right and bottom edges read inside the frame: valid, at the ghosts' total opacity
    assert np.allclose(m[int(dy) + 1 :, int(dx) + 1 :], A, atol=1e-6)
    # the strips are fractional at their inner edge: their area is the shift exactly
    assert (1.0 - (1.0 - m[H - 1]) / (1.0 - A)).sum() == pytest.approx(dx, abs=1e-4)
    assert r.K == pytest.approx(ghost_K((H, W), _params(s), s), abs=1e-4)


def test_ghost_copies_appear_at_the_shift_with_their_opacity():
    x = np.zeros((100, 200, 3), np.uint8)
    x[50, 60] = 250
    s = 0.5
    r = ck.replay(x, _params(s))
    d = s * SHIFT * math.hypot(100, 200)
    out = r.data[..., 0].astype(float)
    assert out[50, 60] == pytest.approx(250 * (1 - s * 0.45), abs=1)
    # the right-shifted ghost, spread over the two columns around 60 + d
    c = 60 + d
    ghost1 = out[50, int(math.floor(c)) : int(math.floor(c)) + 2].sum()
    assert ghost1 == pytest.approx(250 * s * 0.2, abs=2)
    r0 = 50 + 0.5 * d
    ghost2 = out[int(math.floor(r0)) : int(math.floor(r0)) + 2, 60].sum()
    assert ghost2 == pytest.approx(250 * s * 0.25, abs=2)


def test_sampled_ghosts_and_targets():
    x = camera_frame(2)
    r = ck.corrupt(x, MODE, K=25.0, seed=4)
    assert N_GHOSTS[0] <= len(r.params["ghosts"]) <= N_GHOSTS[1]
    assert abs(r.K - 25.0) <= 0.05
    assert (r.mask == 1.0).any() and r.mask.min() > 0  # invalid strips plus a uniform ghost opacity
