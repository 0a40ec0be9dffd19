"""camera/local_exposure_pulse: glare spots on the frame's light sources, added in linear light; M = A / (A + S)."""

import math

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera._ops import decode_lut
from corruptkit.camera._blobs import FULL_WELL, Lattice
from corruptkit.camera.local_exposure_pulse import FLOOR, N_SPOTS, WINDOW

from _frames import camera_frame

MODE = "camera/local_exposure_pulse"
DEC = decode_lut().ravel().astype(np.float64)


def _spot(**kw):
    s = {"x": 0.5, "y": 0.5, "a": 0.05, "peak": 4.0, "tail": 0.4, "streak_angle": 0.0, "streak_length": 3.0, "streak_width": 0.2, "streak_peak": 0.0}
    s.update(kw)
    return s


def _params(spots, scale=1.0, tint=(1.0, 1.0, 1.0)):
    return {"mode": MODE, "spots": spots, "scale": scale, "tint": list(tint), "source": "highlight"}


def test_spots_sit_on_the_brightest_region():
    x = np.full((160, 320, 3), 40, np.uint8)
    x[20:40, 240:270] = 255  # a lamp
    x[100:140, 20:80] = 200  # bright, but not the brightest
    for seed in range(6):
        r = ck.corrupt(x, MODE, K=20.0, seed=seed)
        assert r.params["source"] == "highlight"
        for s in r.params["spots"]:
            assert 230 <= s["x"] * 320 <= 280 and 10 <= s["y"] * 160 <= 50


def test_a_frame_without_light_sources_gets_an_off_frame_source():
    x = np.full((90, 200, 3), 60, np.uint8)
    r = ck.corrupt(x, MODE, K=25.0, seed=3)
    assert r.params["source"] == "off-frame"
    for s in r.params["spots"]:
        assert s["y"] < 0 or s["x"] < 0 or s["x"] > 1
    assert abs(r.K - 25.0) <= 0.05


def test_mask_is_the_flare_share_of_the_signal():
    # one round spot without streak on a flat frame: at its centre A = peak (1 + tail), so
    # M = A / (A + S + FLOOR) with S the frame's linear luminance
    x = np.full((200, 200, 3), 120, np.uint8)
    r = ck.replay(x, _params([_spot(a=0.1, peak=0.05, tail=0.4)]))
    A = 0.05 * 1.4
    # (the mask is a lattice field: the nearest lattice point is up to half a step, ~3 px, off centre)
    assert r.mask[100, 100] == pytest.approx(A / (A + DEC[120] + FLOOR), rel=0.03)
    # the light is added in linear light and tone-mapped by the soft shoulder:
    # out = 1 - (1 - S) (exp(-x) - exp(-X)) / (1 - exp(-X)), x = A / (1 - S), X = FULL_WELL
    S, X = DEC[120], FULL_WELL
    x_ = A / (1 - S)
    expected = 1 - (1 - S) * (math.exp(-x_) - math.exp(-X)) / (1 - math.exp(-X))
    assert DEC[r.data[100, 100, 1]] == pytest.approx(expected, rel=0.03)


def test_flare_only_brightens_and_is_white_where_the_scene_is_lost():
    x = camera_frame(2)
    r = ck.corrupt(x, MODE, K=45.0, seed=5)
    assert N_SPOTS[0] <= len(r.params["spots"]) <= N_SPOTS[1]
    assert np.all(r.data >= x)
    lost = r.mask >= 0.995
    assert np.all(r.data[lost] == 255)
    assert np.array_equal(r.data[r.mask == 0], x[r.mask == 0])


def test_glare_tail_falls_off_like_one_over_r_squared():
    # on a black frame M = A / (A + FLOOR), so the mask gives the added light A exactly; beyond
    # 3 core radii A = peak tail / (1 + r^2) (1 - r^2 / WINDOW^2)^2
    x = np.zeros((301, 301, 3), np.uint8)
    r = ck.replay(x, _params([_spot(a=0.02, peak=1.0, tail=0.5)], scale=1.0))
    core = math.hypot(301, 301) * 0.02  # the core radius, px
    m = r.mask[150].astype(np.float64)
    for rr in (3.0, 4.0, 5.0, 6.0):
        i = 150 + int(round(rr * core))
        d = (i - 150) / core
        A = m[i] * FLOOR / (1.0 - m[i])
        assert A * (1 + d * d) / (1 - d * d / WINDOW**2) ** 2 == pytest.approx(0.5, rel=0.1)
    # bounded: nothing beyond WINDOW core radii (plus one mask-lattice step each side)
    step = 301 / Lattice.for_frame(301, 301).shape[1]
    assert (r.mask[150] > 0).sum() < 2 * (WINDOW * core + step) + 2


def test_bloom_streak_is_directional():
    x = np.zeros((201, 201, 3), np.uint8)
    spot = _spot(a=0.03, peak=2.0, tail=0.3, streak_length=5.0, streak_width=0.2, streak_peak=0.5)
    r = ck.replay(x, _params([spot]))
    along = (r.mask[100] > 0.5).sum()
    across = (r.mask[:, 100] > 0.5).sum()
    assert along > 2 * across
    r90 = ck.replay(x, _params([dict(spot, streak_angle=math.pi / 2)]))
    assert (r90.mask[:, 100] > 0.5).sum() > 2 * (r90.mask[100] > 0.5).sum()


def test_table_ii_severity_is_not_a_white_frame():
    x = camera_frame(2)
    r = ck.corrupt(x, MODE, K=70.0, seed=1)
    assert abs(r.K - 70.0) <= 0.05
    white = (r.data == 255).all(axis=2).mean()
    assert white < 0.5  # the complaint: 97 % of the frame flat white


def test_warm_tint():
    x = np.full((100, 100, 3), 60, np.uint8)
    r = ck.replay(x, _params([_spot(a=0.2, peak=0.3)], tint=(1.0, 0.9, 0.7)))
    px = r.data[50, 50].astype(int)
    assert px[0] > px[1] > px[2]


def test_same_seed_higher_K_grows_the_same_spots():
    x = camera_frame(4)
    lo, hi = ck.corrupt(x, MODE, K=15.0, seed=2), ck.corrupt(x, MODE, K=40.0, seed=2)
    assert lo.params["spots"] == hi.params["spots"]
    assert np.all(hi.mask >= lo.mask - 1e-6)
    assert np.all(hi.data >= lo.data)


@pytest.mark.parametrize("size", [(4, 4), (5, 9), (48, 96)])
def test_eval_target_on_tiny_frames(size):
    r = ck.corrupt(camera_frame(0, *size), MODE, K=70.0, seed=1)
    assert abs(r.K - 70.0) <= 0.25 and np.all(r.data >= camera_frame(0, *size))
