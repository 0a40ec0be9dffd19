"""Robo3D robustness scores (corruptkit.metrics, ``corruptkit score``) on hand-computed tables."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from corruptkit.cli.main import main
from corruptkit.metrics import ScoreTable, corruption_error, parse_scores, resilience_rate, robustness

MODEL = {"camera/motion_blur": {1: 0.8, 2: 0.6, 3: 0.4}, "lidar/range_dropout": {1: 0.9, 2: 0.9, 3: 0.6}}
BASE = {"camera/motion_blur": {1: 0.7, 2: 0.5, 3: 0.3}, "lidar/range_dropout": {1: 0.8, 2: 0.8, 3: 0.8}}


def test_corruption_error_by_hand():
    # errors: model 0.2 + 0.4 + 0.6 = 1.2, baseline 0.3 + 0.5 + 0.7 = 1.5 -> CE = 0.8
    assert corruption_error(MODEL["camera/motion_blur"], BASE["camera/motion_blur"]) == pytest.approx(0.8)
    # model 0.1 + 0.1 + 0.4 = 0.6, baseline 0.2 * 3 = 0.6 -> CE = 1.0
    assert corruption_error(MODEL["lidar/range_dropout"], BASE["lidar/range_dropout"]) == pytest.approx(1.0)
    # percent scale gives the same ratio
    pct = {k: 100 * v for k, v in MODEL["camera/motion_blur"].items()}
    bpct = {k: 100 * v for k, v in BASE["camera/motion_blur"].items()}
    assert corruption_error(pct, bpct, full=100.0) == pytest.approx(0.8)


def test_resilience_rate_by_hand():
    # (0.8 + 0.6 + 0.4) / (3 * 0.9) = 1.8 / 2.7
    assert resilience_rate(MODEL["camera/motion_blur"], 0.9) == pytest.approx(1.8 / 2.7)
    assert resilience_rate({1: 0.5}, 0.5) == pytest.approx(1.0)


def test_means_and_baseline_is_100_percent():
    r = robustness(ScoreTable(MODEL, clean=0.9), ScoreTable(BASE))
    assert r.mCE == pytest.approx((0.8 + 1.0) / 2)
    assert r.mRR == pytest.approx((1.8 / 2.7 + 2.4 / 2.7) / 2)
    self_ce = robustness(ScoreTable(BASE), ScoreTable(BASE))
    assert self_ce.mCE == pytest.approx(1.0) and self_ce.mRR is None


def test_only_common_levels_count():
    # the baseline lacks level 3: CE over levels 1-2 only = (0.2 + 0.4) / (0.3 + 0.5)
    assert corruption_error({1: 0.8, 2: 0.6, 3: 0.0}, {1: 0.7, 2: 0.5}) == pytest.approx(0.75)


def test_errors():
    with pytest.raises(ValueError, match="percent"):
        robustness(ScoreTable({"m": {1: 55.0}}, clean=0.9))
    with pytest.raises(ValueError, match="baseline has no scores"):
        robustness(ScoreTable({"m": {1: 0.5}}), ScoreTable({"n": {1: 0.5}}))
    with pytest.raises(ValueError, match="or the clean score"):
        robustness(ScoreTable({"m": {1: 0.5}}))
    with pytest.raises(ValueError, match="undefined"):
        corruption_error({1: 0.5}, {1: 1.0})
    with pytest.raises(ValueError, match="twice"):
        parse_scores("mode,level,score\nm,1,0.5\nm,1,0.6\n", "csv")
    with pytest.raises(ValueError, match="columns"):
        parse_scores("mode,score\nm,0.5\n", "csv")


def test_parse_layouts_agree():
    csv_text = "mode,level,score\nclean,,0.9\n" + "".join(f"{m},{lv},{v}\n" for m, s in MODEL.items() for lv, v in s.items())
    a = parse_scores(csv_text, "csv")
    b = parse_scores(json.dumps({"clean": 0.9, **{m: {str(k): v for k, v in s.items()} for m, s in MODEL.items()}}), "json")
    c = parse_scores(json.dumps([{"mode": "clean", "score": 0.9}] + [{"mode": m, "level": lv, "score": v} for m, s in MODEL.items() for lv, v in s.items()]), "json")
    assert a.scores == b.scores == c.scores == MODEL
    assert a.clean == b.clean == c.clean == 0.9


def test_score_cli(tmp_path):
    res_f = tmp_path / "model.csv"
    res_f.write_text("mode,level,score\n" + "".join(f"{m},{lv},{100 * v}\n" for m, s in MODEL.items() for lv, v in s.items()))
    base_f = tmp_path / "base.json"
    base_f.write_text(json.dumps({m: {str(k): 100 * v for k, v in s.items()} for m, s in BASE.items()}))
    run = CliRunner().invoke
    out = run(main, ["score", "--results", str(res_f), "--baseline", str(base_f), "--clean", "90", "--percent", "--format", "json"])
    assert out.exit_code == 0, out.output
    d = json.loads(out.output)
    assert d["mCE"] == pytest.approx(0.9) and d["modes"]["camera/motion_blur"]["CE"] == pytest.approx(0.8)
    assert d["mRR"] == pytest.approx((1.8 / 2.7 + 2.4 / 2.7) / 2)
    md = run(main, ["score", "--results", str(res_f), "--baseline", str(base_f), "--percent"])
    assert md.exit_code == 0 and "| camera/motion_blur | 80 | 60 | 40 | 80.00 |" in md.output and "**90.00**" in md.output
    bad = run(main, ["score", "--results", str(res_f), "--baseline", str(base_f)])
    assert bad.exit_code == 1 and "percent" in bad.output
    none = run(main, ["score", "--results", str(res_f)])
    assert none.exit_code == 2 and "--baseline" in none.output


_score = st.floats(0.0, 0.99, allow_nan=False)
_table = st.dictionaries(st.sampled_from(["camera/motion_blur", "lidar/range_dropout", "camera/ghosting"]),
                         st.dictionaries(st.integers(1, 5), _score, min_size=1), min_size=1)


@settings(max_examples=60, deadline=None)
@given(_table, st.floats(0.05, 1.0))
def test_properties(table, clean):
    base = robustness(ScoreTable(table), ScoreTable(table))
    assert all(abs(v - 1.0) < 1e-12 for v in base.CE.values())  # a model against itself: CE = 1
    pct = {m: {lv: 100 * v for lv, v in s.items()} for m, s in table.items()}
    a = robustness(ScoreTable(table, clean=clean), ScoreTable(table))
    b = robustness(ScoreTable(pct, clean=100 * clean), ScoreTable(pct), full=100.0)
    assert a.mCE == pytest.approx(b.mCE) and a.mRR == pytest.approx(b.mRR)  # scale-free
    for m, s in table.items():
        assert a.RR[m] == pytest.approx(sum(s.values()) / (len(s) * clean))
        better = {lv: min(1.0, v + 0.005) for lv, v in s.items()}  # a uniformly better model
        assert corruption_error(better, s) <= 1.0 + 1e-12
