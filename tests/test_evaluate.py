"""The evaluation suite: tables with every mode, plots, the claims' logic, the tertiles, and the
cv2 plot helpers. The model under test is an untrained tiny VG-SAF saved as a fusion run (the suite
only needs a checkpoint); the claims are tested on hand-made measurements where the answer is known.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

import corruptkit as ck  # noqa: E402
from corruptkit.torch.config import ATTENTION_CONFIGS  # noqa: E402
from corruptkit.torch.evaluate.data import EvalScenes, RouteViews, tertile  # noqa: E402
from corruptkit.torch.evaluate.plot import Series, bar_plot, line_plot, nice_ticks  # noqa: E402
from corruptkit.torch.evaluate import TRAIN_K_MAX, EvalSettings, claims, evaluate  # noqa: E402
from corruptkit.torch.model import VGSAF  # noqa: E402
from corruptkit.torch.train.schedule import make_optimizer, make_scheduler  # noqa: E402
from corruptkit.torch.train.state import save_checkpoint, torch_generator  # noqa: E402

MODES = [s.qualified for s in ck.catalog()]


def _fusion_run(path) -> None:
    model = VGSAF("tiny", generator=torch_generator(5))
    model.set_normalisers(0.8, 0.5, 0.8, 0.05)
    opt = make_optimizer(model.fusion.parameters(), "fusion")
    settings = {"stage": "fusion", "config": "tiny", "modality": None, "epochs": 1}
    save_checkpoint(path, model=model, optimizer=opt, scheduler=make_scheduler(opt, 1), generators={}, np_rngs={}, epoch=1, step=1, settings=settings, extra={"normalisers": model.fusion.get_normalisers()})


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    root = tmp_path_factory.mktemp("eval")
    run = root / "fusion"
    run.mkdir()
    _fusion_run(run)
    settings = EvalSettings(routes=1, frames=2, K_grid=(0, 50, 100))
    result = evaluate(run, root / "out", settings, progress=False, keep_frames=True)
    return root / "out", result


def test_per_frame_values_are_returned_not_written_and_agree_with_the_tables(evaluated: tuple) -> None:
    out, result = evaluated
    frames = result["per_frame"]
    assert "per_frame" not in (out / "evaluation.json").read_text() and '"frames": [[' not in (out / "attention.json").read_text()
    for r in result["modes"]:
        f = frames["modes"][r["mode"]]
        assert len(f["Vbar"]) == len(f["Vbar_clean"]) == 2
        assert np.mean(f["Vbar"]) == pytest.approx(r["Vbar"]) and np.mean(f["Vbar_clean"]) == pytest.approx(r["Vbar_clean"])
    for scenario, stats in result["curves"].items():
        for stat, c in stats.items():
            per_k = frames["sweep"][scenario][stat]
            assert len(per_k) == 3 and all(len(v) == 2 * 2 for v in per_k)  # 2 schemes x 2 scenes
            assert [float(np.median(v)) for v in per_k] == pytest.approx(c["median"])
            assert [float(np.mean(v)) for v in per_k] == pytest.approx(c["mean"])


def test_head_ratios_are_mask_weighted_sums(tmp_path) -> None:
    from corruptkit.torch.evaluate.suite import head_ratios
    from corruptkit.torch.train import load_model

    _fusion_run(tmp_path)
    model, _ = load_model(tmp_path)
    scenes = EvalScenes(1, 2, model.config)
    rows = head_ratios(model, scenes, seed=0)
    assert [r["mode"] for r in rows] == MODES
    for r in rows:
        names = ("V", "V_seg", "V_dep") if r["modality"] == "camera" else ("V", "V_bev", "V_det")
        for n in names:
            a = np.asarray(r[n]["sums"]).sum(0)
            assert np.asarray(r[n]["sums"]).shape == (2, 5)
            assert r[n]["in_vs_clean"] == pytest.approx(a[0] / a[4])
            if r[n]["in_vs_out"] is not None:
                assert r[n]["in_vs_out"] == pytest.approx((a[0] / a[1]) / (a[2] / a[3]))
        # the normalised sum's numerator is the heads' numerators added
        assert np.asarray(r["V"]["sums"])[:, 0] == pytest.approx(sum(np.asarray(r[n]["sums"])[:, 0] for n in names[1:]))
    drop = next(r for r in rows if r["mode"] == "camera/signal_drop")
    assert drop["V"]["in_vs_out"] is None  # M = 1 everywhere: no intact cell to compare with


def test_every_table_has_every_mode_and_scenario(evaluated: tuple) -> None:
    out, result = evaluated
    rows = json.loads((out / "modes.json").read_text())
    assert [r["mode"] for r in rows] == MODES
    md = (out / "modes.md").read_text()
    assert all(f"| {m} |" in md for m in MODES)
    for r in rows:
        lo, hi = r["K_range"]
        assert r["frames"] == 2 and r["Vbar"] > 0 and r["Vbar_clean"] > 0
        assert r["v_ratio"] == pytest.approx(r["Vbar"] / r["Vbar_clean"])
        assert -1.0 <= r["delta_t"] <= 1.0
        if not r["K_clipped"]:
            assert lo - 1.0 <= r["K"] <= hi + 1.0, r  # achieved K within the sampled tertile (replays drift a little)
    assert set(result["v_ratio"]) == set(MODES) and len(result["v_ratio"]) == 13
    for name in ("attention", "l1", "vwp"):
        data = json.loads((out / f"{name}.json").read_text())
        assert set(data) == {"camera", "lidar", "both"}
        text = (out / f"{name}.md").read_text()
        assert "camera corrupted" in text and "LiDAR corrupted" in text and "both corrupted" in text
    l1 = json.loads((out / "l1.json").read_text())
    assert set(l1["both"]) == {f"l1_{c}" for c in ATTENTION_CONFIGS}
    assert l1["both"]["l1_full"]["K"] == [0.0, 50.0, 100.0]


def test_plots_are_images_and_evaluation_json_is_complete(evaluated: tuple) -> None:
    out, result = evaluated
    for name in ("modes", "attention", "l1", "vwp"):
        img = cv2.imread(str(out / f"{name}.png"))
        assert img is not None and img.ndim == 3 and img.shape[0] > 200 and img.std() > 10
    saved = json.loads((out / "evaluation.json").read_text())
    assert set(saved["claims"]) >= {"v_ratio_3x_in_10_of_13", "attention_monotone", "l1_ordering", "vwp_rises"}
    assert all(isinstance(saved["claims"][k], bool) for k in ("v_ratio_3x_in_10_of_13", "attention_monotone", "l1_ordering", "vwp_rises"))
    assert "![attention](attention.png)" in (out / "evaluation.md").read_text()
    # K = 0 of every scenario is the same clean pass
    c = saved["curves"]
    assert c["camera"]["V_wp"]["median"][0] == c["lidar"]["V_wp"]["median"][0] == c["both"]["V_wp"]["median"][0]


def _sweep(a_rgb_cam, a_lid_cam, a_rgb_lid, a_lid_lid, l1_both, vwp_both) -> dict:
    K = [0, 30, 60, 90]

    def c(values):
        return {"K": K, "mean": list(values), "median": list(values)}

    flat = c([0.5] * 4)
    base = {"A_rgb": flat, "A_lid": flat, "V_wp": c(vwp_both), **{f"l1_{k}": flat for k in ATTENTION_CONFIGS}}
    both = {**base, **{f"l1_{k}": c([v] * 4) for k, v in l1_both.items()}}
    return {
        "camera": {**base, "A_rgb": c(a_rgb_cam), "A_lid": c(a_lid_cam)},
        "lidar": {**base, "A_rgb": c(a_rgb_lid), "A_lid": c(a_lid_lid)},
        "both": both,
    }


def test_claims_follow_the_measurements() -> None:
    rows = [{"mode": m, "v_ratio": 3.0 if i < 10 else 1.0} for i, m in enumerate(MODES)]
    good = _sweep([0.5, 0.4, 0.3, 0.3], [0.2, 0.3, 0.3, 0.4], [0.5, 0.5, 0.6, 0.7], [0.3, 0.2, 0.1, 0.05], {"none": 1.3, "local": 0.8, "trust": 0.4, "full": 0.3}, [1.0, 1.0, 2.0, 3.0])
    c = claims(rows, good)
    assert (c["v_ratio_3x_in_10_of_13"], c["attention_monotone"], c["l1_ordering"], c["vwp_rises"]) == (True, True, True, True)
    assert c["detail"]["modes_at_least_3x"] == 10
    rows[0]["v_ratio"] = 2.99
    bad = _sweep([0.5, 0.4, 0.45, 0.3], [0.2, 0.3, 0.3, 0.4], [0.5, 0.5, 0.6, 0.7], [0.3, 0.2, 0.1, 0.05], {"none": 1.3, "local": 0.8, "trust": 0.9, "full": 0.3}, [1.0, 2.0, 1.5, 3.0])
    c = claims(rows, bad)
    assert (c["v_ratio_3x_in_10_of_13"], c["attention_monotone"], c["l1_ordering"], c["vwp_rises"]) == (False, False, False, False)
    assert c["detail"]["attention"]["camera"] == {"A_rgb_falls": False, "A_lid_rises": True}
    flat_vwp = _sweep([0.5] * 4, [0.5] * 4, [0.5] * 4, [0.5] * 4, {k: 1.0 for k in ATTENTION_CONFIGS}, [1.0] * 4)
    assert claims(rows, flat_vwp)["vwp_rises"] is False  # never falling is not enough: it must end higher


def test_tertiles_cover_the_table_ii_severities() -> None:
    for spec in ck.catalog():
        lo, hi = tertile(spec)
        assert lo <= spec.eval_K <= hi and hi == max(spec.train_K[1], spec.eval_K)
    assert tertile(ck.catalog("camera")[1]) == pytest.approx((10 + 2 * 35 / 3, 45))  # local_noise 10-40, Table II 45
    assert tertile(ck.catalog("lidar")[0]) == (100.0, 100.0)
    assert TRAIN_K_MAX == 68.0


def test_route_views_are_persistent_and_reach_K() -> None:
    from corruptkit.torch.config import configs

    scenes = EvalScenes(1, 2, configs["tiny"])
    views = RouteViews(scenes, "lidar", "elliptical", 40.0, seed=3)
    a, b = views[0], views[1]
    assert abs(a.K - 40.0) <= 0.25 and a.K_target == b.K_target == 40.0
    # the same ellipses on both frames of the route: the emptied cells coincide
    empty_a, empty_b = (a.data == 0).all(0), (b.data == 0).all(0)
    assert (empty_a & empty_b).sum() >= 0.9 * 0.4 * empty_a.size
    again = RouteViews(scenes, "lidar", "elliptical", 40.0, seed=3)[1]
    assert np.array_equal(again.data, b.data)
    with pytest.raises(ValueError, match="is a camera mode, not lidar"):
        RouteViews(scenes, "lidar", "camera/ghosting")


def test_plot_helpers() -> None:
    img = line_plot([Series("a", [0, 50, 100], [1.0, float("nan"), 3.0]), Series("b", [0, 100], [2.0, 0.5], dashed=True)], title="t", xlabel="K", ylabel="y", size=(400, 300))
    assert img.shape == (300, 400, 3) and img.dtype == np.uint8 and (img != 255).any()
    with pytest.raises(ValueError, match="x has 2 values but y has 1"):
        line_plot([Series("a", [0, 1], [1.0])])
    bars = bar_plot(["m1", "m2"], [3.5, float("nan")], reference=3.0, log_x=True, size=(300, 200))
    assert bars.shape == (200, 300, 3)
    ticks = nice_ticks(0.0, 90.0)
    assert ticks[0] <= 0.0 and ticks[-1] >= 90.0 and all(math.isclose((b - a), ticks[1] - ticks[0]) for a, b in zip(ticks, ticks[1:]))


def test_cli_evaluate_rejects_a_perception_run(tmp_path) -> None:
    from click.testing import CliRunner

    from corruptkit.cli.main import main

    run = tmp_path / "p"
    run.mkdir()
    model = VGSAF("tiny")
    opt = make_optimizer(model.camera.parameters(), "perception")
    save_checkpoint(run, model=model.camera, optimizer=opt, scheduler=make_scheduler(opt, 1), generators={}, np_rngs={}, epoch=1, step=1, settings={"stage": "perception", "modality": "camera", "config": "tiny"})
    r = CliRunner().invoke(main, ["evaluate", str(run), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "not a fusion run" in r.output
