"""The CLI: render, catalog, the --K syntax, exit codes and one-line errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from corruptkit.cli.main import main

from _frames import camera_frame


@pytest.fixture()
def runner():
    return CliRunner()


@pytest.fixture()
def image_path(tmp_path):
    path = tmp_path / "frame.png"
    cv2.imwrite(str(path), cv2.cvtColor(camera_frame(0), cv2.COLOR_RGB2BGR))
    return str(path)


def test_help_lists_commands(runner):
    r = runner.invoke(main, ["--help"])
    assert r.exit_code == 0
    for cmd in ("render", "catalog"):
        assert cmd in r.output


def test_catalog_table_and_json(runner):
    r = runner.invoke(main, ["catalog"])
    assert r.exit_code == 0 and "lidar/frustum_occlusion" in r.output and "23-68" in r.output
    r = runner.invoke(main, ["catalog", "--json"])
    rows = json.loads(r.output)
    assert len(rows) == 13 and rows[0]["qualified"] == "camera/signal_drop"


@pytest.mark.parametrize("K,expected", [("0.6", 60.0), ("60%", 60.0), ("0.305", 30.5), ("1", 100.0)])
def test_render_K_syntax(runner, image_path, tmp_path, K, expected):
    out = tmp_path / "out"
    r = runner.invoke(main, ["render", "--mode", "camera/signal_drop", "--K", K, "--input", image_path, "--seed", "1", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    rec = json.loads(r.output)
    assert rec["K_target"] == pytest.approx(expected) and abs(rec["K"] - expected) <= 0.25
    for key in ("corrupted", "mask", "panel", "record"):
        assert (out / rec["files"][key].split("/")[-1]).exists() if key != "record" else True
    assert (out / "camera_signal_drop.json").exists()


def test_render_summary_line(runner, image_path, tmp_path):
    r = runner.invoke(main, ["render", "--mode", "motion_blur", "--K", "40%", "--input", image_path, "--seed", "2", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert r.output.count("\n") == 1 and "camera/motion_blur: K=40." in r.output
    panel = cv2.imread(str(tmp_path / "camera_motion_blur_panel.png"))
    assert panel.shape[1] > 3 * 704


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--K", "60"], "ambiguous"),
        (["--K", "abc"], "not a severity"),
        (["--K", "150%"], "outside 0-100%"),
        (["--mode", "motion_blurr"], "did you mean"),
        (["--mode", "signal_drop"], "ambiguous"),
    ],
)
def test_usage_errors_exit_2(runner, image_path, tmp_path, args, needle):
    base = ["render", "--input", image_path, "--out", str(tmp_path)]
    if "--mode" not in args:
        base += ["--mode", "camera/color_shift"]
    r = runner.invoke(main, base + args)
    assert r.exit_code == 2, r.output
    assert needle in r.output and "Traceback" not in r.output


def test_runtime_errors_exit_1(runner, image_path, tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png")
    r = runner.invoke(main, ["render", "--mode", "camera/ghosting", "--input", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "broken.png" in r.output and "Traceback" not in r.output
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = runner.invoke(main, ["render", "--mode", "camera/ghosting", "--input", image_path, "--out", str(blocker / "sub")])
    assert r.exit_code == 1 and len(r.output.strip().splitlines()) == 1
    # an unreachable target is a runtime error with the feasible range
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((4, 4, 3), np.uint8))
    r = runner.invoke(main, ["render", "--mode", "camera/ghosting", "--K", "0.99", "--input", str(tiny), "--out", str(tmp_path / "t")])
    assert r.exit_code == 1 and "feasible range" in r.output


def test_render_default_scene_and_lidar(runner, tmp_path):
    r = runner.invoke(main, ["render", "--mode", "frustum_occlusion", "--K", "0.6", "--seed", "0", "--out", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    rec = json.loads(r.output)
    assert rec["mode"] == "lidar/frustum_occlusion" and abs(rec["K"] - 60.0) <= 0.25
    assert (tmp_path / "lidar_frustum_occlusion_panel.png").exists()


def test_render_catalog(runner, tmp_path):
    r = runner.invoke(main, ["render", "--catalog", "--seed", "0", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    for name in ("catalog_camera.png", "catalog_lidar.png", "catalog_camera_masks.png", "catalog.json"):
        assert (tmp_path / name).exists()
    assert len(json.loads((tmp_path / "catalog.json").read_text())) == 13


@pytest.fixture()
def cloud_path(tmp_path):
    from _frames import point_cloud

    path = tmp_path / "scan.bin"
    point_cloud(3, 30000).tofile(path)  # KITTI layout: 4 float32 per point
    return str(path)


def test_render_point_cloud_writes_the_corrupted_cloud(runner, cloud_path, tmp_path):
    import open3d as o3d

    out = tmp_path / "pc"
    r = runner.invoke(main, ["render", "--mode", "range_dropout", "--K", "0.4", "--input", cloud_path, "--seed", "2", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    rec = json.loads(r.output)
    cloud = o3d.io.read_point_cloud(rec["files"]["cloud"])
    n_in = np.fromfile(cloud_path, np.float32).size // 4
    assert 0 < len(cloud.points) < n_in  # points were dropped (and a few false returns added)
    assert abs(rec["K"] - 40.0) <= 0.25 and (out / "lidar_range_dropout_panel.png").exists()


def test_render_point_cloud_feature_noise_moves_points(runner, cloud_path, tmp_path):
    import open3d as o3d

    r = runner.invoke(main, ["render", "--mode", "feature_noise", "--input", cloud_path, "--seed", "2", "--out", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    rec = json.loads(r.output)
    cloud = o3d.io.read_point_cloud(rec["files"]["cloud"])  # the jittered cloud: every return kept, moved
    assert len(cloud.points) == np.fromfile(cloud_path, np.float32).size // 4
    import corruptkit as ck

    lo, hi = ck.get_mode("lidar/feature_noise").spec.train_K
    assert lo - 0.25 <= rec["K"] <= hi + 0.25


def test_camera_mode_on_a_point_cloud_is_a_runtime_error(runner, cloud_path, tmp_path):
    r = runner.invoke(main, ["render", "--mode", "camera/ghosting", "--input", cloud_path, "--out", str(tmp_path)])
    assert r.exit_code == 1 and "no camera image" in r.output and "Traceback" not in r.output
