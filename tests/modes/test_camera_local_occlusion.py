"""camera/local_occlusion: alpha-composited debris ellipses; M is exactly the alpha."""

import numpy as np

import corruptkit as ck
from corruptkit.camera.local_occlusion import N_OCCLUDERS

from _frames import camera_frame

MODE = "camera/local_occlusion"


def test_mask_is_the_alpha_of_the_composite():
    # out = I (1 - M) + C with C independent of the scene: two scenes under the same debris differ
    # by (I1 - I2)(1 - M), up to 8-bit rounding
    x1, x2 = camera_frame(4), camera_frame(5)
    r1 = ck.corrupt(x1, MODE, K=25.0, seed=3)
    r2 = ck.replay(x2, r1.params)
    assert np.array_equal(r1.mask, r2.mask)
    lhs = r1.data.astype(float) - r2.data
    rhs = (x1.astype(float) - x2) * (1.0 - r1.mask[..., None])
    assert np.abs(lhs - rhs).max() <= 2.0 + 1e-6
    assert np.abs(lhs - rhs).mean() < 0.5
    assert N_OCCLUDERS[0] <= len(r1.params["blobs"]) <= N_OCCLUDERS[1]


def test_opaque_core_hides_the_scene():
    blob = {"x": 0.5, "y": 0.5, "a": 0.3, "b": 0.3, "angle": 0.0, "peak": 1.0, "color": [100.0, 80.0, 60.0], "darkening": 0.5}
    p = {"mode": MODE, "blobs": [blob], "scale": 1.0, "noise_seed": 1}
    r_black = ck.replay(np.zeros((120, 120, 3), np.uint8), p)
    r_white = ck.replay(np.full((120, 120, 3), 255, np.uint8), p)
    core = r_black.mask == 1.0
    assert core.sum() > 500
    assert np.array_equal(r_black.data[core], r_white.data[core])  # nothing of the scene left
    # mud colour: red > green > blue in the core
    c = r_black.data[core].mean(axis=0)
    assert c[0] > c[1] > c[2]


def test_rim_is_darker_than_the_core():
    blob = {"x": 0.5, "y": 0.5, "a": 0.3, "b": 0.3, "angle": 0.0, "peak": 1.0, "color": [100.0, 80.0, 60.0], "darkening": 0.5}
    r = ck.replay(np.zeros((240, 240, 3), np.uint8), {"mode": MODE, "blobs": [blob], "scale": 1.0, "noise_seed": 2})
    m = r.mask
    colour = r.data.astype(float).mean(axis=2) / np.maximum(m, 1e-6)  # un-premultiplied debris colour
    core, rim = m > 0.99, (m > 0.35) & (m < 0.65)
    assert rim.sum() > 200
    assert colour[rim].mean() < 0.8 * colour[core].mean()


def test_outside_the_debris_is_untouched_and_local():
    x = camera_frame(6)
    r = ck.corrupt(x, MODE, K=10.0, seed=8)
    assert (r.mask == 0).mean() > 0.6
    assert np.array_equal(r.data[r.mask == 0], x[r.mask == 0])


def test_unreachable_target_on_a_tiny_frame_states_the_range():
    # alphas below 1 can never hide a 4 x 4 frame completely: K = 100 is out of reach for most draws
    raised = 0
    for seed in range(10):
        try:
            r = ck.corrupt(camera_frame(0, 4, 4), MODE, K=100.0, seed=seed)
            assert abs(r.K - 100.0) <= 0.25
        except ck.SeverityError as e:
            raised += 1
            assert e.feasible[1] < 100.0 and "feasible range is 0.00-" in str(e) and "\n" not in str(e)
    assert raised >= 5
