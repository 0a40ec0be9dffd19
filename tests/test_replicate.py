"""benchmarks/replicate.py: the bootstrap statistics by hand, the verdict and tolerance logic, and one
tiny end-to-end run (every task kind, in-process) that a report-only rerun reproduces."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import replicate  # noqa: E402
import replication_stats as S  # noqa: E402


def test_weighted_median_matches_numpy_on_repeated_values() -> None:
    rng = np.random.default_rng(0)
    for n in (5, 6):
        v = rng.normal(size=(2, n))
        w = rng.integers(0, 4, size=(3, 2, n)).astype(float)
        w[0] = 1.0
        got = S.weighted_median(v, w)
        for b in range(3):
            assert got[b] == pytest.approx(np.median(np.repeat(v.reshape(-1), w[b].reshape(-1).astype(int))))
    assert S.weighted_mean(np.array([[1.0, 3.0]]), np.array([[[1.0, 1.0]], [[3.0, 1.0]]])).tolist() == [2.0, 1.5]


def test_bootstrap_weights_resample_whole_routes_of_each_seed() -> None:
    boot = S.Bootstrap(3, 4, 2, n=200, seed=1)
    w = boot.entry_weights(2 * 8)  # two schemes x 8 scenes
    assert w.shape == (201, 3, 16) and np.all(w[0] == 1)
    # frames of one route (and its copy in the second scheme block) always share a weight
    assert np.array_equal(w[:, :, 0], w[:, :, 1]) and np.array_equal(w[:, :, 0], w[:, :, 8])
    # each replicate draws 3 seeds x 4 routes
    assert np.all(boot.weights.sum((1, 2)) == 12)
    with pytest.raises(ValueError, match="multiple of the 8 held-out scenes"):
        boot.entry_weights(7)


def test_verdicts_and_the_monotone_tolerance() -> None:
    assert S.verdict(np.array([True] + [True] * 96 + [False] * 4))["verdict"] == "holds"
    assert S.verdict(np.array([False] + [False] * 97 + [True] * 3))["verdict"] == "fails"
    assert S.verdict(np.array([True] + [True] * 50 + [False] * 50))["verdict"] == "unresolved"
    # the tick that failed the strict check in the v1 run: +0.0004 on a LiDAR attention of 0.038
    curve = np.array([[0.038, 0.030, 0.020, 0.0138, 0.0142]])
    assert not S.monotone(curve, -1, 0.0)[0] and S.monotone(curve, -1, S.MONOTONE_TOL)[0]
    assert not S.monotone(np.array([[0.038, 0.030, 0.034]]), -1, S.MONOTONE_TOL)[0]  # +0.004 > 2 % of 0.038


def test_presets_and_device_errors(tmp_path: Path) -> None:
    args = replicate.parse_args(["--out", str(tmp_path), "--preset", "smoke", "--seeds", "3"])
    assert args.seeds == 3 and args.samples == replicate.PRESETS["smoke"]["samples"]
    assert replicate.parse_args(["--out", str(tmp_path)]).perception_epochs == replicate.PRESETS["default"]["perception_epochs"]
    with pytest.raises(SystemExit):
        replicate.parse_args(["--out", str(tmp_path), "--device", "tpu"])
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit, match="sees no CUDA device"):
            replicate.main(["--out", str(tmp_path), "--preset", "smoke", "--device", "cuda"])
    from corruptkit.torch.train import TrainSettings

    with pytest.raises(ValueError, match="device must be"):
        TrainSettings(stage="perception", modality="lidar", out="x", device="gpu")


def test_tiny_end_to_end_run_and_report_only_rerun(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    argv = ["--out", str(out), "--preset", "smoke", "--seeds", "1", "--workers", "1", "--quiet"]
    assert replicate.main(argv) == 0
    rep = json.loads((out / "replication.json").read_text())
    assert set(rep["claims"]) == {"v_ratio_3x_in_10_of_13", "attention_monotone", "l1_ordering", "vwp_rises"}
    for c in rep["claims"].values():
        assert c["verdict"] in ("holds", "fails", "unresolved") and "paper" in c
    assert len(rep["modes"]) == 13 and all("in_vs_clean" in m["head"] for m in rep["modes"])
    assert rep["l1_shared_protocol"]["protocol"].startswith("the paper's protocol")
    assert {k for k in rep["side_runs"]} >= {"camera-diag", "table-literal-supervision", "table-literal-all", "calib-anchored-x10"}
    anchored = rep["side_runs"]["calib-anchored-x10"]
    assert set(anchored["cal_anchor"]) == {"seg_lid", "det"} and anchored["lambda_cal_scale"] == 10.0
    text = (out / "report.md").read_text()
    assert "## Departures from the paper's letter" in text and "supervision_variance='none'" in text and "Partial run" not in text
    # a rerun reuses every stored task and reports the same claims
    assert replicate.main([*argv, "--report-only"]) == 0
    again = json.loads((out / "replication.json").read_text())
    assert again["claims"] == rep["claims"] and again["modes"] == rep["modes"]
    # planned with a second seed that never ran: a partial report of the seed that finished
    assert replicate.main(["--out", str(out), "--preset", "smoke", "--seeds", "2", "--report-only"]) == 0
    partial = json.loads((out / "replication.json").read_text())
    assert partial["seeds_finished"] == [0] and partial["seeds_planned"] == 2
    assert "**Partial run:** 1 of 2 seeds" in (out / "report.md").read_text()
