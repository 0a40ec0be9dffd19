"""The two-stage trainer: epoch mapping, smoke runs of both stages, the BatchNorm freeze, resuming
after a kill with the same next-step loss, and the CLI's usage errors.

Runs use the tiny config at the real input sizes (160 x 704 camera, 256 x 256 BEV) on 4 synthetic
scenes, so every test exercises the real data path: synthetic render -> OnlineCorruption with the
curriculum's Augmentor -> collate -> expert -> losses.
"""

from __future__ import annotations

import json
import math

import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from click.testing import CliRunner  # noqa: E402

from corruptkit.torch.config import configs  # noqa: E402
from corruptkit.torch.model import VGSAF  # noqa: E402
from corruptkit.torch.train import TrainSettings, scene_seeds, train  # noqa: E402
from corruptkit.torch.train.data import SceneSet  # noqa: E402
from corruptkit.torch.train.schedule import batchnorm_layers, paper_epoch, phase_epochs  # noqa: E402
from corruptkit.torch.train.state import load_checkpoint  # noqa: E402

CFG = configs["tiny"]


@pytest.fixture(scope="module")
def scenes() -> SceneSet:
    s = SceneSet(scene_seeds("train", 4), CFG)
    s.warm()
    return s


@pytest.fixture(scope="module")
def val_scenes() -> SceneSet:
    return SceneSet(scene_seeds("val", 2), CFG)


@pytest.fixture(scope="module")
def experts(tmp_path_factory: pytest.TempPathFactory, scenes: SceneSet, val_scenes: SceneSet) -> dict:
    """2-epoch perception smoke runs of both experts (shared by the fusion tests)."""
    root = tmp_path_factory.mktemp("experts")
    out = {}
    for modality in ("camera", "lidar"):
        s = TrainSettings(stage="perception", modality=modality, out=str(root / modality), epochs=2, samples=4, batch_size=2)
        out[modality] = train(s, scenes=scenes, val_scenes=val_scenes, progress=False)
    return {"root": root, **out}


# --------------------------------------------------------------------------- epoch mapping


def test_paper_epoch_mapping_is_proportional() -> None:
    assert [paper_epoch(e, 140, "perception") for e in (1, 45, 46, 140)] == [1, 45, 46, 140]
    assert paper_epoch(7, 14, "perception") == 70.0
    assert paper_epoch(1, 10, "fusion") == 10.0
    assert paper_epoch(1, 200, "perception") == 1.0  # never before the schedule's first epoch
    with pytest.raises(ValueError, match="epoch must be an int in"):
        paper_epoch(0, 14, "perception")
    with pytest.raises(ValueError, match="stage must be one of"):
        paper_epoch(1, 14, "planning")


def test_phases_land_on_the_mapped_epochs() -> None:
    # paper phases end at 45 / 65 / 90 of 140 and 20 / 40 / 60 of 100
    assert phase_epochs(14, "perception") == {1: [1, 2, 3, 4], 2: [5, 6], 3: [7, 8, 9], 4: [10, 11, 12, 13, 14]}
    assert phase_epochs(10, "fusion") == {1: [1, 2], 2: [3, 4], 3: [5, 6], 4: [7, 8, 9, 10]}
    full = phase_epochs(140, "perception")
    assert (full[1][-1], full[2][0], full[2][-1], full[3][0], full[3][-1], full[4][0]) == (45, 46, 65, 66, 90, 91)


# --------------------------------------------------------------------------- smoke runs


@pytest.mark.parametrize("modality", ["camera", "lidar"])
def test_perception_smoke_run(experts: dict, modality: str) -> None:
    run = experts["root"] / modality
    result = experts[modality]
    assert (result["epoch"], result["step"]) == (2, 4)
    assert all(math.isfinite(x) for x in result["losses"])
    state = load_checkpoint(run)
    assert state["epoch"] == 2 and state["settings"]["modality"] == modality
    norms = json.loads((run / "normalisers.json").read_text())
    assert set(norms) == ({"seg_rgb", "dep"} if modality == "camera" else {"seg_lid", "det"})
    assert all(v > 0 and math.isfinite(v) for v in norms.values())
    assert state["extra"]["normalisers"] == norms
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["kind"] for r in records].count("step") == 4 and [r["kind"] for r in records].count("epoch") == 2
    # 2 epochs of 140 map to paper epochs 70 and 140: Phases 3 and 4, dual batches, full weights
    epochs = [r for r in records if r["kind"] == "epoch"]
    assert [r["phase"] for r in epochs] == [3, 4] and all(r["dual"] and r["bn_frozen"] for r in epochs)
    assert [r["lambda_con"] for r in epochs] == [0.5, 0.5] and [r["lambda_cal"] for r in epochs] == [1.0, 1.0]


def test_fusion_smoke_run_trains_only_the_fusion_stage(experts: dict, scenes: SceneSet, tmp_path) -> None:
    settings = TrainSettings(stage="fusion", experts=(str(experts["root"]),), out=str(tmp_path / "fusion"), epochs=2, samples=4, batch_size=2)
    result = train(settings, scenes=scenes, progress=False)
    assert (result["epoch"], result["step"]) == (2, 4)
    state = load_checkpoint(tmp_path / "fusion")
    model = VGSAF("tiny")
    model.load_state_dict(state["model"])
    # the normalisers measured by the two perception runs are frozen into the model
    expected = {**experts["camera"]["normalisers"], **experts["lidar"]["normalisers"]}
    assert model.fusion.get_normalisers() == pytest.approx(expected, rel=1e-6)
    # the experts are exactly the perception runs' weights; the fusion stage moved
    for modality in ("camera", "lidar"):
        trained = load_checkpoint(experts["root"] / modality)["model"]
        for k, v in getattr(model, modality).state_dict().items():
            assert torch.equal(v, trained[k]), f"{modality}.{k} changed during fusion training"
    fresh = VGSAF("tiny").fusion.state_dict()
    moved = [k for k, v in model.fusion.state_dict().items() if k != "normalisers" and not torch.equal(v, fresh[k])]
    assert "gamma_loc" in moved and "gamma_tru" in moved and any(k.startswith("waypoint_head") for k in moved)
    records = [json.loads(x) for x in (tmp_path / "fusion" / "metrics.jsonl").read_text().splitlines()]
    assert [r["phase"] for r in records if r["kind"] == "epoch"] == [3, 4]  # fusion paper epochs 50 and 100


def test_fusion_trained_per_attention_setting_is_evaluated_under_it(experts: dict, scenes: SceneSet, tmp_path) -> None:
    from corruptkit.torch.train import load_model

    losses = {}
    for setting in ("full", "none"):
        s = TrainSettings(stage="fusion", experts=(str(experts["root"]),), out=str(tmp_path / setting), epochs=1, samples=4, batch_size=2, attention=setting)
        losses[setting] = train(s, scenes=scenes, progress=False)["losses"]
        model, run = load_model(tmp_path / setting)
        assert model.fusion.attention == setting and run["attention"] == setting
    # the same init and batches; only the attention differs, so the very first loss already does
    assert losses["none"][0] != losses["full"][0]


# --------------------------------------------------------------------------- BN freeze and resume


def _bn_stats(state: dict) -> dict:
    return {k: v.clone() for k, v in state.items() if k.endswith(("running_mean", "running_var", "num_batches_tracked"))}


def test_bn_freeze_from_phase2_keeps_running_stats_and_trains_affine(scenes: SceneSet, val_scenes: SceneSet, tmp_path) -> None:
    # 4 epochs map to paper epochs 35 (Phase 1), 70, 105, 140: the freeze starts with epoch 2
    s = TrainSettings(stage="perception", modality="lidar", out=str(tmp_path / "lidar"), epochs=4, samples=4, batch_size=2)
    init = VGSAF("tiny").lidar.state_dict()
    train(s, scenes=scenes, val_scenes=val_scenes, progress=False, stop_after_steps=3)  # killed in epoch 2
    s1 = load_checkpoint(tmp_path / "lidar")
    assert s1["epoch"] == 1
    stats0, stats1 = _bn_stats(init), _bn_stats(s1["model"])
    assert any(not torch.equal(stats0[k], stats1[k]) for k in stats0), "Phase 1 must update the running statistics"
    train(s, scenes=scenes, val_scenes=val_scenes, progress=False, resume=True, stop_after_steps=3)  # epoch 2 done
    s2 = load_checkpoint(tmp_path / "lidar")
    assert s2["epoch"] == 2
    stats2 = _bn_stats(s2["model"])
    for k in stats1:
        assert torch.equal(stats1[k], stats2[k]), f"{k} moved after the Phase 2 freeze"
    n_bn = len(batchnorm_layers(VGSAF("tiny").lidar))
    affine = [k for k in s1["model"] if k.endswith((".weight", ".bias")) and k.rsplit(".", 1)[0] + ".running_mean" in s1["model"]]
    assert len(affine) == 2 * n_bn
    assert sum(not torch.equal(s1["model"][k], s2["model"][k]) for k in affine) >= n_bn, "BatchNorm affine weights must keep training"
    final = train(s, scenes=scenes, val_scenes=val_scenes, progress=False, resume=True)
    assert final["epoch"] == 4
    records = [json.loads(x) for x in (tmp_path / "lidar" / "metrics.jsonl").read_text().splitlines()]
    epochs = [r for r in records if r["kind"] == "epoch"]
    assert [r["epoch"] for r in epochs] == [1, 2, 3, 4]  # each epoch logged once despite the kills
    assert [r["phase"] for r in epochs] == [1, 3, 4, 4]
    assert [r["dual"] for r in epochs] == [False, True, True, True]
    assert [r["p_aug"] for r in epochs] == [0.2, 1.0, 1.0, 1.0]
    assert [r["bn_frozen"] for r in epochs] == [0, 1, 1, 1]
    assert _bn_stats(load_checkpoint(tmp_path / "lidar")["model"]).keys() == stats1.keys()
    for k, v in _bn_stats(load_checkpoint(tmp_path / "lidar")["model"]).items():
        assert torch.equal(v, stats1[k])


def test_resume_after_a_kill_gives_the_same_next_step_loss(scenes: SceneSet, val_scenes: SceneSet, tmp_path) -> None:
    kw = {"stage": "perception", "modality": "lidar", "epochs": 3, "samples": 4, "batch_size": 2}
    straight = train(TrainSettings(out=str(tmp_path / "a"), **kw), scenes=scenes, val_scenes=val_scenes, progress=False)
    b = TrainSettings(out=str(tmp_path / "b"), **kw)
    killed = train(b, scenes=scenes, val_scenes=val_scenes, progress=False, stop_after_steps=3)  # mid epoch 2
    assert killed["losses"] == straight["losses"][:3]
    resumed = train(b, scenes=scenes, val_scenes=val_scenes, progress=False, resume=True)
    # the checkpoint of epoch 1 replays epoch 2 exactly: same next-step loss, to the bit
    assert resumed["losses"][0] == straight["losses"][2]
    assert resumed["losses"] == straight["losses"][2:]
    assert resumed["normalisers"] == straight["normalisers"]
    with pytest.raises(ValueError, match="cannot resume: the checkpoint has epochs=3"):
        train(TrainSettings(out=str(tmp_path / "b"), **{**kw, "epochs": 5}), scenes=scenes, val_scenes=val_scenes, progress=False, resume=True)


def test_heatmap_het_reduction_reaches_the_loss_and_is_part_of_the_run(scenes: SceneSet, val_scenes: SceneSet, tmp_path) -> None:
    kw = {"stage": "perception", "modality": "lidar", "epochs": 2, "samples": 2, "batch_size": 2}
    assert TrainSettings(out="x", **kw).heatmap_het_reduction == "mean"
    with pytest.raises(ValueError, match="heatmap_het_reduction must be one of"):
        TrainSettings(out="x", heatmap_het_reduction="sum", **kw)
    losses = {}
    for red in ("num_pos", "mean"):
        s = TrainSettings(out=str(tmp_path / red), heatmap_het_reduction=red, **kw)
        losses[red] = train(s, scenes=scenes, val_scenes=val_scenes, progress=False)["losses"]
    # same weights, same batch: only the heatmap term's reduction differs (sum of log V over 4096
    # cells / num_pos against a mean), so the literal reading's first loss is far more negative
    assert losses["num_pos"][0] < losses["mean"][0] - 10
    with pytest.raises(ValueError, match="cannot resume: the checkpoint has heatmap_het_reduction='mean'"):
        train(TrainSettings(out=str(tmp_path / "mean"), heatmap_het_reduction="num_pos", **kw), scenes=scenes, val_scenes=val_scenes, progress=False, resume=True)


def test_progress_bar_on_stderr_and_no_global_rng(scenes: SceneSet, val_scenes: SceneSet, tmp_path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    import pathlib

    import numpy as np

    import corruptkit.fileio

    # settings.json and normalisers.json go through fileio.atomic_write, never a bare write_text
    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"a bare Path.write_text in a training run: {args[0]}")

    written: list[str] = []
    real_atomic = corruptkit.fileio.atomic_write

    def spy(final, payload) -> None:  # type: ignore[no-untyped-def]
        written.append(pathlib.Path(final).name)
        real_atomic(final, payload)

    monkeypatch.setattr(pathlib.Path, "write_text", refuse)
    monkeypatch.setattr("corruptkit.torch.train.run.atomic_write", spy)
    monkeypatch.setattr("corruptkit.torch.train.perception.atomic_write", spy)
    torch_state, np_state = torch.random.get_rng_state(), np.random.get_state()[1].copy()
    s = TrainSettings(stage="perception", modality="lidar", out=str(tmp_path / "p"), epochs=1, samples=2, batch_size=2)
    train(s, scenes=SceneSet(scenes.seeds[:2], CFG, frame_fn=scenes.frame_fn), val_scenes=val_scenes, progress=True)
    assert {"settings.json", "normalisers.json"} <= set(written)
    assert json.loads((tmp_path / "p" / "settings.json").read_text())["modality"] == "lidar"
    # every draw came from explicit generators: the global streams never moved
    assert torch.equal(torch.random.get_rng_state(), torch_state)
    assert np.array_equal(np.random.get_state()[1], np_state)
    captured = capsys.readouterr()
    assert "perception lidar epoch 1/1" in captured.err and "it/s" in captured.err
    assert captured.out == ""


# --------------------------------------------------------------------------- settings and CLI


def test_settings_reject_bad_combinations() -> None:
    with pytest.raises(ValueError, match="modality must be 'camera' or 'lidar'"):
        TrainSettings(stage="perception", out="x")
    with pytest.raises(ValueError, match="needs experts"):
        TrainSettings(stage="fusion", out="x")
    with pytest.raises(ValueError, match="config must be one of"):
        TrainSettings(stage="perception", modality="camera", out="x", config="huge")


def test_scene_pools_are_disjoint() -> None:
    train_s, val_s, eval_s = scene_seeds("train", 64), scene_seeds("val", 64), scene_seeds("eval", 64)
    assert len(set(train_s) | set(val_s) | set(eval_s)) == 192


def test_cli_usage_errors(tmp_path) -> None:
    from corruptkit.cli.main import main

    runner = CliRunner()
    r = runner.invoke(main, ["train", "--stage", "perception", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "needs --modality" in r.output
    r = runner.invoke(main, ["train", "--stage", "fusion", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "needs --experts" in r.output
    r = runner.invoke(main, ["train", "--stage", "fusion", "--experts", str(tmp_path / "none"), "--out", str(tmp_path / "x")])
    assert r.exit_code == 1 and "no checkpoint here" in r.output
    r = runner.invoke(main, ["train", "--stage", "perception", "--modality", "lidar", "--out", str(tmp_path / "y"), "--resume"])
    assert r.exit_code == 1 and "no checkpoint here" in r.output


def test_training_from_shards(tmp_path) -> None:
    from corruptkit.shards.generate import generate
    from corruptkit.shards.plan import GenerateConfig
    from corruptkit.torch.train.shards import ShardViews

    generate(GenerateConfig(source="synthetic", split="train", n=3, seed=1, phase=2, with_clean=True), tmp_path / "shards", progress=False)
    views = ShardViews(tmp_path / "shards", "lidar", CFG, limit=2)
    assert len(views) == 2 and views[0]["data"].shape == (2, 256, 256) and views[0]["heatmap"].shape == (1, 64, 64)
    assert views[0]["K"] == pytest.approx(100.0 * float(views[0]["mask"].double().mean()), abs=1e-6)
    s = TrainSettings(stage="perception", modality="lidar", out=str(tmp_path / "lidar"), epochs=2, samples=2, val_samples=1, batch_size=2, shards=str(tmp_path / "shards"))
    result = train(s, progress=False)
    assert (result["epoch"], result["step"]) == (2, 2) and all(math.isfinite(x) for x in result["losses"])
    records = [json.loads(x) for x in (tmp_path / "lidar" / "metrics.jsonl").read_text().splitlines() if '"step"' in x]
    # the stored corruptions are the noisy views: their K is what the shard rows recorded
    assert {round(r["K_mean"], 4) for r in records if r["kind"] == "step"} == {round((views[0]["K"] + views[1]["K"]) / 2, 4)}


def test_cli_heatmap_reduction_choices_match_the_losses():
    from corruptkit.cli.train import train as train_cmd
    from corruptkit.torch.losses import DEFAULT_HEATMAP_HET_REDUCTION, HEATMAP_HET_REDUCTIONS

    opt = next(p for p in train_cmd.params if p.name == "heatmap_het_reduction")
    assert set(opt.type.choices) == set(HEATMAP_HET_REDUCTIONS) and opt.default == DEFAULT_HEATMAP_HET_REDUCTION


def test_cli_supervision_variance_and_cal_target_choices_match_the_losses():
    from corruptkit.cli.train import train as train_cmd
    from corruptkit.torch import losses as L

    opts = {p.name: p for p in train_cmd.params}
    assert set(opts["supervision_variance"].type.choices) == {*L.SUPERVISION_VARIANCES, "unweighted"}
    assert opts["supervision_variance"].default == L.DEFAULT_SUPERVISION_VARIANCE
    assert set(opts["cal_target"].type.choices) == set(L.CAL_TARGETS) and opts["cal_target"].default == L.DEFAULT_CAL_TARGET
    from corruptkit.torch.config import ATTENTION_CONFIGS

    assert set(opts["attention"].type.choices) == set(ATTENTION_CONFIGS) and opts["attention"].default == "full"


def test_supervision_variance_cal_target_and_lambda_scale_reach_the_loss_and_the_resume_check(scenes: SceneSet, val_scenes: SceneSet, tmp_path) -> None:
    kw = {"stage": "perception", "modality": "lidar", "epochs": 2, "samples": 2, "batch_size": 2}
    assert TrainSettings(out="x", supervision_variance="unweighted", **kw).supervision_variance == "none"
    for bad, match in (({"supervision_variance": "half"}, "supervision_variance must be one of"), ({"cal_target": "floor"}, "cal_target must be one of"),
                       ({"lambda_cal_scale": -1.0}, "lambda_cal_scale must be"), ({"attention": "gate"}, "attention must be one of")):
        with pytest.raises(ValueError, match=match):
            TrainSettings(out="x", **{**kw, **bad})
    runs = {}
    for name, extra in (("literal", {}), ("none", {"supervision_variance": "none"}), ("anchored", {"cal_target": "anchored", "lambda_cal_scale": 10.0})):
        s = TrainSettings(out=str(tmp_path / name), **kw, **extra)
        runs[name] = train(s, scenes=scenes, val_scenes=val_scenes, progress=False)
    # same init and batches: dropping 1 / V_det from the logits' supervision changes the first loss
    assert runs["none"]["losses"][0] != runs["literal"]["losses"][0]
    state = load_checkpoint(tmp_path / "anchored")
    anchor = state["extra"]["cal_anchor"]
    assert set(anchor) == {"seg_lid", "det"} and all(v > 0 for v in anchor.values())
    epochs = [json.loads(x) for x in (tmp_path / "anchored" / "metrics.jsonl").read_text().splitlines() if '"kind": "epoch"' in x]
    assert [r["lambda_cal"] for r in epochs] == [10.0, 10.0]  # 10 x the curriculum's 1.0 from Phase 3 on
    with pytest.raises(ValueError, match="cannot resume: the checkpoint has supervision_variance='none'"):
        train(TrainSettings(out=str(tmp_path / "none"), **kw), scenes=scenes, val_scenes=val_scenes, progress=False, resume=True)
    # a checkpoint from before a setting existed reads as the paper's default
    from corruptkit.torch.train.loop import _check_same_run

    old = {k: v for k, v in TrainSettings(out="x", **kw).record().items() if k not in ("supervision_variance", "cal_target", "lambda_cal_scale", "attention")}
    _check_same_run(old, TrainSettings(out="x", **kw).record())
