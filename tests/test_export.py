"""``corruptkit export`` (corruptkit.export): layout, round trip with plain numpy / OpenCV, bit-exact
replay of every params line, determinism across workers, resume after a kill, verify, unreachable
targets listed. Small: the synthetic source, two frames, a few modes."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

import corruptkit as ck
import corruptkit.export as ckexport
from corruptkit.cli.main import main
from corruptkit.export import ExportConfig, clean_input, export, frame_seed, resolve_modes, verify_export

from _frames import REAL

MODES = ("camera/local_occlusion", "camera/night_lowlight", "lidar/range_dropout", "lidar/local_speckle")
CONFIG = ExportConfig(source="synthetic", modes=MODES, levels=(1, 4), n=2, seed=11)


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "ck-c"
    export(CONFIG, out, progress=False)
    return out


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_and_manifest(exported):
    m = json.loads((exported / "manifest.json").read_text())
    assert m["frames"] == ["seed0-f0000", "seed0-f0001"]
    for mode in MODES:
        modality, name = mode.split("/")
        for lv in (1, 4):
            folder = exported / modality / name / str(lv)
            data = sorted((folder / ("image_2" if modality == "camera" else "velodyne")).iterdir())
            assert [p.name for p in data] == [f"{f}.{'png' if modality == 'camera' else 'bin'}" for f in m["frames"]]
            assert sorted(p.name for p in (folder / "mask").iterdir()) == [f"{f}.png" for f in m["frames"]]
            assert len((folder / "params.jsonl").read_text().splitlines()) == 2
    assert not (exported / ".export-work").exists()
    assert verify_export(exported)["ok"]


def test_round_trip_plain_numpy_opencv_and_replay(exported):
    for mode in MODES:
        modality, name = mode.split("/")
        for lv in (1, 4):
            folder = exported / modality / name / str(lv)
            for line in (folder / "params.jsonl").read_text().splitlines():
                rec = json.loads(line)
                fid = rec["frame_id"]
                q = cv2.imread(str(folder / "mask" / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
                assert q.dtype == np.uint16
                K = 100.0 * float(np.mean(q / 65535.0))
                assert abs(K - rec["K"]) <= 0.01, (mode, lv, fid, K, rec["K"])
                assert rec["K_target"] == ck.get_mode(mode).spec.levels[lv - 1] and rec["level"] == lv
                assert rec["seed"] == frame_seed(CONFIG.seed, rec["frame_index"], mode)
                x = clean_input("synthetic", rec["frame_index"], modality)
                r = ck.replay(x, rec["params"])
                assert np.array_equal(np.rint(r.mask.astype(np.float64) * 65535).astype(np.uint16), q)
                if modality == "camera":
                    img = cv2.cvtColor(cv2.imread(str(folder / "image_2" / f"{fid}.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
                    assert img.shape == x.shape and np.array_equal(img, r.data)
                else:
                    pts = np.fromfile(folder / "velodyne" / f"{fid}.bin", np.float32).reshape(-1, 4)
                    assert np.array_equal(pts, r.data[:, :4])
                gz = ckexport._source("synthetic")[rec["frame_index"]].ground_z
                ground = {"ground_z": gz} if modality == "lidar" and gz is not None else {}
                again = ck.corrupt(x, mode, level=lv, seed=rec["seed"], **ground)
                assert again.params == rec["params"]


def test_levels_are_level_stable_in_the_export(exported):
    for mode in ("camera/local_occlusion", "lidar/local_speckle"):
        modality, name = mode.split("/")
        lo = cv2.imread(str(exported / modality / name / "1" / "mask" / "seed0-f0000.png"), cv2.IMREAD_UNCHANGED)
        hi = cv2.imread(str(exported / modality / name / "4" / "mask" / "seed0-f0000.png"), cv2.IMREAD_UNCHANGED)
        assert np.all(lo <= hi) and hi.sum() > lo.sum()


def test_same_bytes_for_any_workers_and_after_a_kill(exported, tmp_path, monkeypatch):
    reference = _tree(exported)
    out2 = tmp_path / "w2"
    export(CONFIG, out2, workers=2, progress=False)
    assert _tree(out2) == reference
    # a kill after the first frame: the rerun keeps frame 0 and yields the same bytes
    killed = tmp_path / "killed"
    real = ckexport.export_frame

    def dies_on_frame_1(config, index, out):
        if index == 1:
            raise KeyboardInterrupt
        return real(config, index, out)

    monkeypatch.setattr(ckexport, "export_frame", dies_on_frame_1)
    with pytest.raises(KeyboardInterrupt):
        export(CONFIG, killed, progress=False)
    assert not (killed / "manifest.json").exists()
    (killed / "camera" / "local_occlusion" / "1" / "image_2" / ".seed0-f0001.png.123.tmp").write_bytes(b"half")
    monkeypatch.setattr(ckexport, "export_frame", real)
    s = export(CONFIG, killed, progress=False)
    assert s["resumed"] == 1 and s["written_now"] == 1
    assert _tree(killed) == reference
    assert export(CONFIG, killed, progress=False)["written_now"] == 0  # finished: nothing to do
    assert not (killed / ".export.lock").exists()
    with pytest.raises(ValueError, match="another config"):
        export(ExportConfig(**{**CONFIG.to_dict(), "seed": 12, "modes": MODES, "levels": (1, 4)}), killed, progress=False)


def test_two_exports_never_share_a_folder(tmp_path):
    import fcntl

    out = tmp_path / "busy"
    out.mkdir()
    with open(out / ".export.lock", "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)  # a running export holds it
        with pytest.raises(ValueError, match="another corruptkit export"):
            export(CONFIG, out, progress=False)


def test_verify_finds_damage(exported, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(exported, copy)
    victim = copy / "lidar" / "range_dropout" / "4" / "velodyne" / "seed0-f0001.bin"
    victim.write_bytes(victim.read_bytes()[:-16])
    (copy / "camera" / "night_lowlight" / "1" / "mask" / "seed0-f0000.png").unlink()
    report = verify_export(copy)
    assert not report["ok"]
    text = "\n".join(report["problems"])
    assert "seed0-f0001.bin: SHA-256" in text and "seed0-f0000.png: missing" in text
    res = CliRunner().invoke(main, ["export", "--verify", str(copy)])
    assert res.exit_code == 1


def test_unreachable_targets_are_counted_and_listed(tmp_path, monkeypatch):
    from corruptkit.camera import local_occlusion

    real = local_occlusion.LocalOcclusion.sample

    def ceiling(image, *, rng, K_target):  # a mode whose reach on these frames stops at 30 %
        if K_target is not None and K_target > 30.0:
            raise ck.SeverityError("camera/local_occlusion", K_target, (0.0, 30.0))
        return real(image, rng=rng, K_target=K_target)

    monkeypatch.setattr(local_occlusion.LocalOcclusion, "sample", staticmethod(ceiling))
    out = tmp_path / "u"
    s = export(ExportConfig(source="synthetic", modes=("camera/local_occlusion",), levels=(1, 5), n=2, seed=0), out, progress=False)
    assert [(u["frame_id"], u["level"]) for u in s["unreachable"]] == [("seed0-f0000", 5), ("seed0-f0001", 5)]
    assert "level 5" in s["unreachable"][0]["error"] and "frame seed0-f0000" in s["unreachable"][0]["error"]
    assert not (out / "camera" / "local_occlusion" / "5").exists()
    assert len((out / "camera" / "local_occlusion" / "1" / "params.jsonl").read_text().splitlines()) == 2
    assert verify_export(out)["ok"]
    res = CliRunner().invoke(main, ["export", "--source", "synthetic", "--out", str(tmp_path / "u2"), "--n", "2", "--levels", "1,5",
                                    "--modes", "camera/local_occlusion", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "2 unreachable targets" in res.stderr and "camera/local_occlusion level 5: 2 frames: seed0-f0000, seed0-f0001" in res.stderr


def _without_point_form(monkeypatch, mode):
    import dataclasses

    cls = ck.get_mode(mode)
    monkeypatch.setattr(cls, "spec", dataclasses.replace(cls.spec, inputs=("bev",)))


def test_cli_export_and_errors(tmp_path, monkeypatch):
    run = CliRunner().invoke
    out = tmp_path / "cli"
    res = run(main, ["export", "--source", "synthetic", "--out", str(out), "--n", "1", "--level", "2",
                     "--modes", "camera/color_shift", "--seed", "3", "--json", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output[res.output.index("{"):])["files"] == 3
    assert run(main, ["export", "--verify", str(out)]).exit_code == 0
    bad = run(main, ["export", "--source", "synthetic", "--out", str(tmp_path / "x"), "--levels", "0-6"])
    assert bad.exit_code == 2 and "--levels" in bad.output
    _without_point_form(monkeypatch, "lidar/feature_noise")
    bad = run(main, ["export", "--source", "synthetic", "--out", str(tmp_path / "x"), "--n", "1", "--modes", "lidar/feature_noise"])
    assert bad.exit_code == 2 and "point form" in bad.output
    assert run(main, ["export", "--out", str(tmp_path / "x")]).exit_code == 2


def test_resolve_modes_and_seeds(monkeypatch):
    # a LiDAR mode without a point form is left out of a whole-modality request, and listed
    _without_point_form(monkeypatch, "lidar/feature_noise")
    chosen, left = resolve_modes(["lidar", "motion_blur"])
    assert chosen[0] == "camera/motion_blur" and "lidar/feature_noise" not in chosen
    assert left == [{"mode": "lidar/feature_noise", "why": left[0]["why"]}]
    # seeds: level-free, distinct per frame and mode, and fixed numbers (stable across runs and platforms)
    assert frame_seed(0, 0, "camera/motion_blur") != frame_seed(0, 1, "camera/motion_blur") != frame_seed(0, 0, "camera/ghosting")
    assert frame_seed(5, 3, "lidar/range_dropout") == frame_seed(5, 3, "lidar/range_dropout") < 2**63
    # frozen: a changed derivation changes every exported byte, so it must show up here
    assert frame_seed(0, 0, "camera/motion_blur") == 3147354149698591439
    assert frame_seed(5, 3, "lidar/range_dropout") == 1634940635926354871


@pytest.mark.skipif(not (REAL / "nuscenes" / "LIDAR_TOP.pcd.bin").exists(), reason="real nuScenes sample absent")
def test_nuscenes_points_in_nuscenes_axes(tmp_path):
    from corruptkit.datasets.nuscenes import to_spec_frame

    out = tmp_path / "nus"
    export(ExportConfig(source=f"nuscenes:{REAL / 'nuscenes'}", modes=("lidar/range_dropout",), levels=(1,), seed=0), out, progress=False)
    raw = np.fromfile(REAL / "nuscenes" / "LIDAR_TOP.pcd.bin", np.float32).reshape(-1, 5)
    (path,) = (out / "lidar" / "range_dropout" / "1" / "velodyne").glob("*.pcd.bin")
    got = np.fromfile(path, np.float32).reshape(-1, 5)
    rec = json.loads((out / "lidar" / "range_dropout" / "1" / "params.jsonl").read_text())
    r = ck.replay(clean_input(f"nuscenes:{REAL / 'nuscenes'}", 0, "lidar"), rec["params"])
    assert np.allclose(to_spec_frame(got), r.data[:, :4], atol=1e-5)
    # surviving returns are the scan's own rows, ring index included
    raw_rows = {tuple(row) for row in raw[:, [0, 1, 2, 4]].round(4).tolist()}
    kept = got[: min(200, len(got))]
    assert all(tuple(row) in raw_rows for row in kept[:, [0, 1, 2, 4]].round(4).tolist())
