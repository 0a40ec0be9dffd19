"""Benchmark levels (corruptkit.levels, ``corrupt(level=)``, ``render --level``): the catalog table,
the argument checks, and level stability for every registered mode: with one frame and seed, the
damage at level l+1 contains the damage at level l (M_l <= M_(l+1) element-wise, so local supports
are nested and global strengths rise)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

import corruptkit as ck
from corruptkit.cli.main import main
from corruptkit.levels import LEVELS, check_level, level_K, parse_levels

from _frames import camera_frame, lidar_bev, point_cloud

MODES = list(ck.modes())


def _inputs(mode: str) -> list[tuple[str, np.ndarray]]:
    if mode.startswith("camera/"):
        return [("image", camera_frame(3, 96, 320))]
    xs = [("bev", lidar_bev(3))]
    if "points" in ck.get_mode(mode).spec.inputs:
        xs.append(("points", point_cloud(3, 6000)))
    return xs


@pytest.mark.parametrize("mode", MODES)
def test_catalog_levels_are_five_rising_targets_spanning_training_range(mode):
    s = ck.get_mode(mode).spec
    assert len(s.levels) == 5 and list(s.levels) == sorted(s.levels)
    assert all(0.0 < k <= 100.0 for k in s.levels)
    assert s.levels[-1] >= s.train_K[1] - 1e-9, "level 5 reaches the top of the training range"
    assert s.levels[0] <= max(s.train_K[0], 20.0), "level 1 starts low"


@pytest.mark.parametrize("mode", MODES)
def test_rising_level_grows_the_same_damage(mode):
    for form, x in _inputs(mode):
        for seed in (0, 7):
            masks = [ck.corrupt(x, mode, level=lv, seed=seed).mask for lv in LEVELS]
            for lv, (m0, m1) in enumerate(zip(masks, masks[1:]), start=1):
                worst = float((m0.astype(np.float64) - m1).max())
                assert worst <= 1e-6, f"{mode} ({form}, seed {seed}): level {lv + 1} undoes damage of level {lv} (max drop {worst:.3g})"
                assert not np.any((m0 > 0) & (m1 == 0)), f"{mode} ({form}): level {lv} support not nested in level {lv + 1}"


@pytest.mark.parametrize("mode", ["camera/local_occlusion", "lidar/range_dropout", "camera/night_lowlight"])
def test_level_is_the_catalog_target(mode):
    x = _inputs(mode)[0][1]
    for lv in LEVELS:
        r = ck.corrupt(x, mode, level=lv, seed=1)
        assert r.K_target == level_K(mode, lv) == ck.get_mode(mode).spec.levels[lv - 1]
        assert abs(r.K - r.K_target) <= 0.25
        again = ck.corrupt(x, mode, K=r.K_target, seed=1)
        assert np.array_equal(again.mask, r.mask) and again.params == r.params


def test_level_argument_errors():
    x = camera_frame(0, 48, 64)
    with pytest.raises(ValueError, match="level"):
        ck.corrupt(x, "camera/local_noise", level=6, seed=0)
    with pytest.raises(ValueError, match="level"):
        ck.corrupt(x, "camera/local_noise", level=0, seed=0)
    with pytest.raises(TypeError, match="level"):
        ck.corrupt(x, "camera/local_noise", level=2.0, seed=0)
    with pytest.raises(ValueError, match="K or level"):
        ck.corrupt(x, "camera/local_noise", K=20.0, level=2, seed=0)
    assert check_level(np.int64(4)) == 4


def test_unreachable_level_names_mode_level_and_frame(monkeypatch):
    # feature_noise's mask is the range-noise level relative to the far corner's, so K tops out near
    # 70 %; a level table reaching 80 % puts level 5 out of reach on every frame
    import dataclasses

    import corruptkit.levels as levels_mod

    real = levels_mod.spec
    steep = dataclasses.replace(real("lidar/feature_noise"), levels=(20.0, 30.0, 40.0, 50.0, 80.0))
    monkeypatch.setattr(levels_mod, "spec", lambda mode: steep if mode == "lidar/feature_noise" else real(mode))
    bev = lidar_bev(0)
    ck.corrupt(bev, "lidar/feature_noise", level=1, seed=0)
    with pytest.raises(ck.SeverityError) as info:
        ck.corrupt(bev, "lidar/feature_noise", level=5, seed=0)
    err = info.value
    assert err.level == 5 and err.mode == "lidar/feature_noise" and err.frame is None
    assert "level 5" in str(err) and "lidar/feature_noise" in str(err)
    named = err.with_context(frame="000042")
    assert "frame 000042" in str(named) and named.level == 5 and named.feasible == err.feasible
    import pickle

    back = pickle.loads(pickle.dumps(named))
    assert str(back) == str(named) and back.frame == "000042"


def test_K_percent_string():
    x = camera_frame(1, 64, 96)
    a = ck.corrupt(x, "camera/local_occlusion", K="25%", seed=2)
    b = ck.corrupt(x, "camera/local_occlusion", K=25.0, seed=2)
    assert a.K_target == 25.0 and np.array_equal(a.mask, b.mask)
    with pytest.raises(TypeError, match="60%"):
        ck.corrupt(x, "camera/local_occlusion", K="25", seed=2)
    with pytest.raises(ValueError, match="percentage"):
        ck.corrupt(x, "camera/local_occlusion", K="abc%", seed=2)
    with pytest.raises(ValueError):
        ck.corrupt(x, "camera/local_occlusion", K="120%", seed=2)


def test_parse_levels():
    assert parse_levels("1-5") == (1, 2, 3, 4, 5)
    assert parse_levels("3") == (3,)
    assert parse_levels("5,1,3-4") == (1, 3, 4, 5)
    for bad in ("0-2", "x", "4-2", "1-6"):
        with pytest.raises(ValueError):
            parse_levels(bad)


def test_render_level(tmp_path):
    res = CliRunner().invoke(main, ["render", "--mode", "camera/ghosting", "--level", "2", "--seed", "4", "--out", str(tmp_path), "--json"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output)
    assert rec["level"] == 2 and rec["K_target"] == ck.get_mode("camera/ghosting").spec.levels[1]
    res = CliRunner().invoke(main, ["render", "--mode", "camera/ghosting", "--level", "2", "--K", "0.3", "--out", str(tmp_path)])
    assert res.exit_code == 2 and "not both" in res.output


def test_readme_levels_table_matches_the_catalog():
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("### Benchmark levels", 1)[1].split("**Level-stable draws.**", 1)[0]
    rows = {line.split("|")[1].strip().strip("`"): line for line in section.splitlines() if line.startswith("| `")}
    assert set(rows) == set(MODES)
    for mode, line in rows.items():
        cells = [c.strip() for c in line.split("|")[2:7]]
        assert [float(c) for c in cells] == list(ck.get_mode(mode).spec.levels), mode


def test_render_names_the_frame_of_an_unreachable_level(tmp_path, monkeypatch):
    import cv2

    from corruptkit.camera import local_noise

    def ceiling(image, *, rng, K_target):
        raise ck.SeverityError("camera/local_noise", K_target, (0.0, 12.0))

    monkeypatch.setattr(local_noise.LocalNoise, "sample", staticmethod(ceiling))
    png = tmp_path / "street_07.png"
    cv2.imwrite(str(png), camera_frame(1, 48, 64))
    res = CliRunner().invoke(main, ["render", "--mode", "camera/local_noise", "--level", "4", "--input", str(png), "--out", str(tmp_path / "o")])
    assert res.exit_code == 1
    assert "level 4" in res.output and "frame street_07" in res.output and "0.00-12.00%" in res.output
