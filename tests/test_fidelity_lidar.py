"""The LiDAR fidelity measurements (corruptkit.fidelity_lidar, benchmarks/fidelity_lidar.py): the
metric functions by hand, and what the benchmark reports, on small inputs."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import corruptkit as ck
from corruptkit import fidelity_lidar as fl
from corruptkit.datasets.bev import encode_bev

from _frames import REAL, lidar_bev, point_cloud

LIDAR = [s.qualified for s in ck.catalog("lidar")]


def test_metrics_by_hand():
    clean = np.zeros((2, 256, 256), np.float32)
    clean[:, 10, 10] = 1.0
    out = clean.copy()
    out[1, 10, 10] = 0.5  # one channel of one cell changed
    out[0, 255, 128] = 0.3  # a new return at the sensor
    mask = np.zeros((256, 256), np.float32)
    mask[10, 10] = 0.5
    mask[255, 128] = 0.5
    assert fl.changed_per_mass(clean, out, mask) == 2.0
    assert fl.m0_violations(clean, out, mask) == 0
    mask[255, 128] = 0.0
    assert fl.m0_violations(clean, out, mask) == 1
    assert np.isnan(fl.changed_per_mass(clean, out, np.zeros_like(mask)))
    neg = clean.copy()
    neg[0, 0, 0] = -0.0  # -0.0 == 0.0 but is not the same bits
    assert fl.m0_violations(clean, neg, np.zeros_like(mask)) == 1
    assert fl.share_within(np.array([1.0, 2.0, 4.0, 10.0]), 3.0) == 0.5
    assert np.isnan(fl.share_within(np.zeros(0), 3.0))

    class R:  # a BEV-form result
        data = out

    ranges = fl.false_return_ranges(clean, R)
    assert ranges.shape == (1,) and ranges[0] < 0.1  # the cell at the sensor


def test_false_return_ranges_of_a_point_result():
    pts = point_cloud(0, 5000)
    r = ck.corrupt(pts, "lidar/range_dropout", K=55.0, seed=1, ground_z=-1.73)
    k = int(r.extras["kept"].sum())
    ranges = fl.false_return_ranges(pts, r)
    assert ranges.shape == (r.data.shape[0] - k,)
    assert np.allclose(ranges, np.hypot(r.data[k:, 0], r.data[k:, 1]))


@functools.cache
def _real(kind: str) -> tuple[np.ndarray, float]:
    from corruptkit.datasets import open_source

    f = open_source(f"{kind}:{REAL / kind}")[0]
    return f.points, float(f.ground_z)


@pytest.mark.parametrize("kind", ["kitti", "nuscenes"])
def test_range_dropout_forms_agree_on_real_scans(kind):
    if not (REAL / kind).exists():
        pytest.skip(f"real data folder {REAL / kind} is absent")
    pts, g = _real(kind)
    lost_p, lost_b = [], []
    for K in (38.0, 52.0):
        for seed in (0, 1):
            a = fl.bev_point_agreement(pts, ck.corrupt(pts, "lidar/range_dropout", K=K, seed=seed, ground_z=g), g)
            assert a["iou"] >= 0.85, (K, seed, a)
            lost_p.append(a["lost_points"])
            lost_b.append(a["lost_bev"])
    rel = abs(np.mean(lost_b) - np.mean(lost_p)) / np.mean(lost_p)
    assert rel <= 0.15, (lost_p, lost_b)


def test_frustum_forms_agree_and_point_form_has_no_M0_violation():
    pts = point_cloud(1, 30_000)
    clean = encode_bev(pts, ground_z=-1.73)[0]
    for seed in range(4):
        r = ck.corrupt(pts, "lidar/frustum_occlusion", K=64.0, seed=seed, ground_z=-1.73)
        assert fl.m0_violations(clean, r.extras["bev"], r.mask) == 0
        assert fl.bev_point_agreement(pts, r, -1.73)["iou"] > 0.99


@pytest.mark.parametrize("mode", LIDAR)
def test_no_M0_violations_in_either_form(mode):
    x = lidar_bev(4)
    pts = point_cloud(4, 20_000)
    clean = encode_bev(pts, ground_z=-1.73)[0]
    spec = ck.get_mode(mode).spec
    for seed, K in enumerate(spec.levels[::2]):
        r = ck.corrupt(x, mode, K=K, seed=seed)
        assert fl.m0_violations(x, r.data, r.mask) == 0
        if "points" in ck.get_mode(mode).inputs:
            rp = ck.corrupt(pts, mode, K=K, seed=seed, ground_z=-1.73)
            assert fl.m0_violations(clean, rp.extras["bev"], rp.mask) == 0


def test_near_sensor_false_returns():
    pts = point_cloud(2, 60_000)
    for mode in ("lidar/range_dropout", "lidar/frustum_occlusion"):
        ranges = np.concatenate([fl.false_return_ranges(pts, ck.corrupt(pts, mode, K=ck.get_mode(mode).spec.eval_K, seed=s, ground_z=-1.73)) for s in range(8)])
        assert ranges.size > 0 and fl.share_within(ranges, 3.0) >= 0.9, mode


def test_damage_per_unit_of_mask_mass():
    pts = point_cloud(3, 40_000)
    clean = encode_bev(pts, ground_z=-1.73)[0]
    for mode in ("lidar/range_dropout", "lidar/frustum_occlusion", "lidar/signal_drop"):
        spec = ck.get_mode(mode).spec
        r = ck.corrupt(clean, mode, K=spec.eval_K, seed=0)
        rp = ck.corrupt(pts, mode, K=spec.eval_K, seed=0, ground_z=-1.73)
        occupied = (clean != 0).any(axis=0).mean()
        for out in (r.data, rp.extras["bev"]):
            # a global mask spans empty cells too: per unit of M it changes at most the occupied share
            per_mass = fl.changed_per_mass(clean, out, r.mask)
            assert 0.02 < per_mass <= 1.0, (mode, per_mass)
        if mode == "lidar/frustum_occlusion":  # a local wedge empties what it covers
            covered = r.mask > 0.5
            assert fl.changed_per_mass(clean, r.data, r.mask) > 0.5 * occupied * covered.sum() / r.mask.sum()


def test_benchmark_summary_and_table():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "fidelity_lidar.py"
    spec = importlib.util.spec_from_file_location("_fidelity_lidar_bench", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    pts = point_cloud(5, 20_000)
    rows = bench.measure("test", pts, -1.73, "lidar/range_dropout", 52.0, 0) + bench.measure("test", pts, -1.73, "lidar/range_dropout", 52.0, 1)
    assert [r["form"] for r in rows] == ["bev", "points", "bev", "points"]
    summary = bench.summarise(rows)
    assert {s["form"] for s in summary} == {"bev", "points"}
    pts_row = next(s for s in summary if s["form"] == "points")
    assert pts_row["runs"] == 2 and pts_row["m0_violations"] == 0 and 0 < pts_row["iou"] <= 1
    text = bench.table(summary)
    assert "lidar/range_dropout" in text and text.count("\n") == 2
