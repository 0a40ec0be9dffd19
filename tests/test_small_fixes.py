"""Small defects of issue 13: seed and rng together, the Augmentor's curriculum weights, and a refused
generate leaving nothing in a foreign folder."""

from __future__ import annotations

import numpy as np
import pytest

import corruptkit as ck
from corruptkit.curriculum import PerceptionSchedule
from corruptkit.shards import GenerateConfig, generate

from _frames import camera_frame


def test_seed_and_rng_together_are_refused():
    x = camera_frame(0, 32, 48)
    with pytest.raises(TypeError, match="seed= or rng=, not both"):
        ck.corrupt(x, "camera/ghosting", seed=5, rng=np.random.default_rng(1))
    # each alone still works, and an rng draw records no seed
    assert ck.corrupt(x, "camera/ghosting", seed=5).seed == 5
    assert ck.corrupt(x, "camera/ghosting", rng=np.random.default_rng(1)).seed is None


def test_augmentor_exposes_the_curriculum_weights():
    sched = PerceptionSchedule.from_catalog()
    aug = ck.Augmentor("camera", epoch=55.0, seed=0)
    for e in (10.0, 46.0, 52.0, 60.0, 100.0):
        assert aug.lambda_con(e) == sched.lambda_con(e)
        assert aug.lambda_cal(e) == sched.lambda_cal(e)
    # without an argument: the weights at the augmentor's own epoch
    assert aug.lambda_con() == sched.lambda_con(55.0) > 0
    assert aug.lambda_cal() == sched.lambda_cal(55.0)
    # overrides of the schedule reach the weights
    assert ck.Augmentor("camera", epoch=60.0, seed=0, lambda_con_max=0.25).lambda_con() == 0.25
    with pytest.raises(ValueError, match="epoch"):
        ck.Augmentor("camera", phase=2, seed=0).lambda_con()


def test_a_refused_generate_leaves_no_lock_in_a_foreign_folder(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("not a dataset")
    (foreign / ".draft.tmp").write_text("someone's temporary")
    before = sorted(p.name for p in foreign.iterdir())
    cfg = GenerateConfig(source="synthetic", split="train", n=1, seed=0, phase=1)
    with pytest.raises(ValueError, match="not empty"):
        generate(cfg, foreign, progress=False)
    assert sorted(p.name for p in foreign.iterdir()) == before


def test_temporaries_of_a_run_killed_before_its_first_manifest_do_not_block_the_rerun(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    (out / "_generate.lock").write_text("")
    (out / "._manifest.json.4242.tmp").write_text("half a manifest")
    cfg = GenerateConfig(source="synthetic", split="train", n=1, seed=0, phase=1, modalities=("camera",), recipe_only=True)
    generate(cfg, out, progress=False)
    assert not (out / "._manifest.json.4242.tmp").exists() and (out / "_manifest.json").exists()
