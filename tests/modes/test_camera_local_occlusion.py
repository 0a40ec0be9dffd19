"""camera/local_occlusion: irregular mud splashes, opaque cores, scattering thin films, in linear light."""

import cv2
import numpy as np
import pytest

import corruptkit as ck
from corruptkit.camera._ops import decode_lut
from corruptkit.camera.local_occlusion import N_OCCLUDERS

from _frames import camera_frame

MODE = "camera/local_occlusion"
DEC = decode_lut().ravel().astype(np.float64)


def _params(roughness=0.0, scatter=0.0, peak=1.0, scale=1.0, a=0.3, darkening=0.5, seed=1):
    blob = {"x": 0.5, "y": 0.5, "a": a, "b": a, "angle": 0.0, "peak": peak, "roughness": roughness}
    return {
        "mode": MODE,
        "blobs": [blob],
        "scale": scale,
        "color": [100.0, 80.0, 60.0],
        "darkening": darkening,
        "scatter": scatter,
        "scatter_sigma": 0.01,
        "noise_seed": seed,
    }


def test_opaque_core_hides_the_scene():
    p = _params()
    r_black = ck.replay(np.zeros((120, 120, 3), np.uint8), p)
    r_white = ck.replay(np.full((120, 120, 3), 255, np.uint8), p)
    assert np.array_equal(r_black.mask, r_white.mask)
    lost = r_black.mask >= 0.995
    assert lost.sum() > 500
    assert np.array_equal(r_black.data[lost], r_white.data[lost])  # nothing of the scene left
    c = r_black.data[lost].astype(float).mean(axis=0)
    assert c[0] > c[1] > c[2]  # mud colour
    assert np.all(r_black.data[lost] == r_black.data[lost][0])  # a defocused thick blot is flat


def test_thin_film_is_an_alpha_blend_in_linear_light():
    # without scattering, M = alpha and out = (1 - M) I + shade C in linear light: two scenes under the
    # same film differ by (1 - M) (I1 - I2) in linear light
    p = _params(peak=0.6)
    x1, x2 = np.full((120, 120, 3), 200, np.uint8), np.full((120, 120, 3), 40, np.uint8)
    r1, r2 = ck.replay(x1, p), ck.replay(x2, p)
    sel = (r1.mask > 0.05) & (r1.mask < 0.55)
    lhs = DEC[r1.data[sel]] - DEC[r2.data[sel]]
    rhs = (1.0 - r1.mask[sel][:, None]) * (DEC[200] - DEC[40])
    assert np.abs(lhs - rhs).max() < 0.01


def test_scattering_blurs_and_veils_the_scene_behind_a_thin_film():
    x = ((np.indices((160, 160)).sum(axis=0) // 2) % 2 * 200 + 20).astype(np.uint8)[..., None].repeat(3, axis=2)
    sharp = ck.replay(x, _params(peak=0.6, scatter=0.0))
    soiled = ck.replay(x, _params(peak=0.6, scatter=0.9))
    film = (sharp.mask > 0.3) & (sharp.mask < 0.6)
    assert film.sum() > 800

    def contrast(img):
        return np.abs(cv2.Laplacian(img[..., 1].astype(np.float64), cv2.CV_64F))[film].mean()

    assert contrast(soiled.data) < 0.8 * contrast(sharp.data)
    # the scattered light is the scene's own: the mean brightness of the film stays close
    assert abs(DEC[soiled.data[film]].mean() - DEC[sharp.data[film]].mean()) < 0.03
    # and M counts the scattered share as lost: more mask for the same film
    assert soiled.mask[film].mean() > sharp.mask[film].mean()


def test_rim_is_darker_than_the_core():
    r = ck.replay(np.zeros((240, 240, 3), np.uint8), _params(darkening=0.5))
    m = r.mask
    colour = DEC[r.data].mean(axis=2) / np.maximum(m, 1e-6)  # un-premultiplied debris colour
    core, rim = m >= 0.995, (m > 0.35) & (m < 0.65)
    assert rim.sum() > 200
    assert colour[rim].mean() < 0.8 * colour[core].mean()


def test_outlines_are_irregular_and_the_grain_is_resolution_independent():
    def outline(h, w, roughness):
        m = ck.replay(np.zeros((h, w, 3), np.uint8), _params(roughness=roughness, a=0.15, seed=4)).mask
        return (m > 0.5).astype(np.uint8)

    smooth, rough = outline(200, 400, 0.0), outline(200, 400, 0.5)

    def roundness(b):
        contours, _ = cv2.findContours(b, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        c = max(contours, key=cv2.contourArea)
        return 4 * np.pi * cv2.contourArea(c) / cv2.arcLength(c, True) ** 2

    assert roundness(smooth) > 0.85 and roundness(rough) < 0.85 * roundness(smooth)  # 0.89 and 0.30 measured
    # the same splash at twice the resolution: the same outline (noise grain is a fraction of the axis)
    big = cv2.resize(outline(400, 800, 0.5), (400, 200), interpolation=cv2.INTER_AREA)
    assert (big != rough).mean() < 0.01


def test_same_seed_higher_K_grows_the_same_splashes():
    x = camera_frame(6)
    lo, hi = ck.corrupt(x, MODE, K=10.0, seed=8), ck.corrupt(x, MODE, K=30.0, seed=8)
    assert [b["x"] for b in lo.params["blobs"]] == [b["x"] for b in hi.params["blobs"]]
    assert np.all(hi.mask >= lo.mask - 1e-6)
    assert (lo.mask == 0).mean() > 0.6
    assert np.array_equal(lo.data[lo.mask == 0], x[lo.mask == 0])
    assert N_OCCLUDERS[0] <= len(lo.params["blobs"]) <= N_OCCLUDERS[1]


def test_unreachable_target_states_the_range():
    # a film of peak alpha 0.8 can never hide the whole frame
    p = _params(peak=0.8, scale=6.0, a=1.0)
    assert ck.replay(np.zeros((8, 8, 3), np.uint8), p).mask.max() < 0.99
    for seed in range(10):
        try:
            r = ck.corrupt(camera_frame(0, 4, 4), MODE, K=100.0, seed=seed)
            assert abs(r.K - 100.0) <= 0.25
        except ck.SeverityError as e:
            assert e.feasible[1] < 100.0 and "feasible range is 0.00-" in str(e) and "\n" not in str(e)


def test_bad_params_name_the_key():
    with pytest.raises(ValueError, match=r"params\['scatter'\]"):
        ck.replay(camera_frame(0, 20, 20), dict(_params(), scatter=2.0))
    with pytest.raises(ValueError, match=r"params\['color'\]"):
        ck.replay(camera_frame(0, 20, 20), dict(_params(), color=[1.0, 2.0]))


def test_nothing_of_the_scene_within_the_margin_of_a_lost_pixel():
    # every pixel within 3 px (the 7 x 7 neighbourhood the leakage measure reads) of one at M >= 0.995
    # is the flat mud, whatever the scene behind; and the mask includes the opaque ramp (M = 1 there)
    p = _params(roughness=0.4, scatter=0.6)
    r_black = ck.replay(np.zeros((150, 150, 3), np.uint8), p)
    r_white = ck.replay(np.full((150, 150, 3), 255, np.uint8), p)
    near = cv2.dilate((r_black.mask >= 0.995).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    assert near.sum() > (r_black.mask >= 0.995).sum() > 500
    assert np.array_equal(r_black.data[near], r_white.data[near])
    assert np.all(r_black.data[near] == r_black.data[near][0])
    assert (r_black.mask == 1.0).sum() > 300


def test_scattered_light_is_conserved_and_the_mask_counts_it():
    # behind a scattering film a flat scene keeps weight T (sharp share T (1 - beta) = 1 - M plus the
    # scattered share T beta, the blur of a flat scene being itself): two flat scenes differ by
    # T (I1 - I2) in linear light, T the root of M = 1 - T (1 - g (1 - T))
    g = 0.6
    p = _params(peak=0.7, scatter=g, roughness=0.3)
    x1, x2 = np.full((120, 120, 3), 200, np.uint8), np.full((120, 120, 3), 40, np.uint8)
    r1, r2 = ck.replay(x1, p), ck.replay(x2, p)
    m = r1.mask.astype(np.float64)
    sel = (m > 0.05) & (m < 0.6)
    assert sel.sum() > 500
    T = (-(1.0 - g) + np.sqrt((1.0 - g) ** 2 + 4.0 * g * (1.0 - m[sel]))) / (2.0 * g)
    lhs = DEC[r1.data[sel]] - DEC[r2.data[sel]]
    err = np.abs(lhs - T[:, None] * (DEC[200] - DEC[40]))  # (8-bit steps and the lattice's bilinear weights)
    assert np.percentile(err, 90) < 0.015 and err.max() < 0.04  # 0.012 and 0.033 measured
    assert np.all(T > 1.0 - m[sel])  # the scattered share is counted as lost, yet is scene light


@pytest.mark.parametrize("h, w, frame_seed, seed, K", [(107, 9, 517, 359, 58.25), (24, 40, 3, 1, 40.0), (60, 90, 5, 2, 59.0)])
def test_margin_holds_across_boxes_on_small_frames(h, w, frame_seed, seed, K):
    # where a lattice cell is narrower than the 3 px margin, a lost pixel of one group of splashes can
    # lie within the margin of another group's box: that box must still show the flat mud there
    x = camera_frame(frame_seed, h, w)
    r = ck.corrupt(x, MODE, K=K, seed=seed)
    lost = r.mask >= 0.995
    near = (cv2.dilate(lost.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0) & (r.mask > 0)
    assert lost.any()
    assert np.all(r.data[near] == r.data[near][0])
    assert np.array_equal(r.data[r.mask == 0], x[r.mask == 0])
