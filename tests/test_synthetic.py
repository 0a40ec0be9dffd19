"""The built-in synthetic scene: determinism, shapes, label consistency (boxes on vehicle cells,
camera depth = LiDAR range along the same rays, waypoints on the road), routes, the source, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from corruptkit.datasets import bev, open_source
from corruptkit.datasets import synthetic as S
from corruptkit.datasets._layout import layout

SMALL = {"camera_size": (48, 160), "beams": 16, "h_res_deg": 0.5}


@pytest.fixture(scope="module")
def frames() -> dict[int, object]:
    return {seed: S.render(seed) for seed in (0, 3, 7)}


def _arrays(f) -> dict[str, np.ndarray]:
    out = {"image": f.image, "points": f.points}
    out.update({k: np.asarray(v) for k, v in f.labels.items() if k != "box_classes"})
    return out


def test_shapes_and_dtypes(frames):
    f = frames[0]
    assert f.source == "synthetic" and f.frame_id == "seed0-f0000" and f.ground_z == -S.LIDAR_HEIGHT_M
    assert f.image.shape == (160, 704, 3) and f.image.dtype == np.uint8
    assert f.points.dtype == np.float32 and f.points.shape[1] == 4 and 60_000 < len(f.points) <= 64 * 1800
    assert 0 <= f.points[:, 3].min() and f.points[:, 3].max() <= 1
    L = f.labels
    assert L["depth"].shape == (160, 704) and L["depth"].dtype == np.float32 and (L["depth"] >= 0).all()
    assert L["semantics"].shape == (160, 704) and L["semantics"].dtype == np.uint8
    assert set(np.unique(L["semantics"])) <= set(range(7)) and len(np.unique(L["semantics"])) >= 6
    assert L["bev_seg"].shape == (256, 256) and L["bev_seg"].dtype == np.uint8
    assert set(np.unique(L["bev_seg"])) == {0, 1, 2}
    assert L["boxes"].dtype == np.float32 and L["boxes"].shape[1] == 7 and len(L["box_classes"]) == len(L["boxes"])
    assert set(L["box_classes"]) == {"vehicle", "pedestrian"}
    assert L["waypoints"].shape == (4, 2) and L["goal"].shape == (2,)
    b, occ = f.bev()
    assert 0.07 <= occ.mean() <= 0.19  # like a real 64-beam scan (KITTI 000000: 15.4 %)
    assert len(S.CAM_CLASSES) == 7 and len(S.BEV_CLASSES) == 3


def test_configurable_sensors():
    f = S.render(1, **SMALL, vfov_deg=(5.0, -20.0), max_range_m=40.0)
    assert f.image.shape == (48, 160, 3) and f.labels["depth"].shape == (48, 160)
    assert len(f.points) <= 16 * 720
    assert np.linalg.norm(f.points[:, :3], axis=1).max() <= 40.1
    elev = np.degrees(np.arctan2(f.points[:, 2], np.hypot(f.points[:, 0], f.points[:, 1])))
    assert elev.max() <= 5.2 and elev.min() >= -20.2


def test_deterministic_by_seed(frames):
    a = _arrays(frames[3])
    layout.cache_clear()  # rebuilding the street from scratch gives the same bytes
    b = _arrays(S.render(3))
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    c = S.render(3, threads=0)  # all cores: the same bytes
    assert np.array_equal(c.image, a["image"]) and np.array_equal(c.points, a["points"])
    other = S.render(4, **SMALL)
    assert not np.array_equal(other.image, S.render(3, **SMALL).image)


def test_vehicle_boxes_sit_on_vehicle_cells(frames):
    checked = 0
    for f in frames.values():
        seg, (_, occ) = f.labels["bev_seg"], f.bev()
        x, y = bev.cell_centres()
        for box, cls in zip(f.labels["boxes"], f.labels["box_classes"]):
            rows, cols, valid = bev.cell_index(box[None, :2])
            if cls != "vehicle" or not valid[0] or box[0] > 30:
                continue
            assert seg[rows[0], cols[0]] == 2
            c, s = np.cos(box[6]), np.sin(box[6])
            du, dv = c * (x - box[0]) + s * (y - box[1]), -s * (x - box[0]) + c * (y - box[1])
            inside = (np.abs(du) <= box[3] / 2) & (np.abs(dv) <= box[4] / 2)
            assert (seg[inside] == 2).mean() > 0.95
            assert occ[inside].any()  # the LiDAR sees it
            assert box[2] - box[5] / 2 == pytest.approx(-S.LIDAR_HEIGHT_M, abs=0.01)  # stands on the road
            checked += 1
    assert checked >= 3


def test_camera_depth_matches_lidar_ranges(frames):
    for f in frames.values():
        K = f.calib["K"]
        p = f.points[:, :3] - np.array(S.CAMERA_OFFSET, np.float32)  # camera-centred, forward = x
        m = p[:, 0] > 1.0
        u = K[0, 2] - K[0, 0] * p[m, 1] / p[m, 0]
        v = K[1, 2] - K[1, 1] * p[m, 2] / p[m, 0]
        ok = (u >= 0) & (u < f.image.shape[1]) & (v >= 0) & (v < f.image.shape[0])
        assert ok.sum() > 10_000
        depth = f.labels["depth"][v[ok].astype(int), u[ok].astype(int)]
        fwd = p[m, 0][ok]
        diff = np.abs(depth - fwd)
        assert np.median(diff) < 0.05  # 1.5 cm range noise; misses only at object edges
        assert (diff < 0.05 + 0.01 * fwd).mean() > 0.85


def test_waypoints_and_goal_lie_on_the_road(frames):
    for seed, f in frames.items():
        lay = layout(seed)
        wp = f.labels["waypoints"]
        assert (np.diff(wp[:, 0]) > 0).all()  # moving forward
        step = np.linalg.norm(np.diff(np.vstack([[0, 0], wp]), axis=0), axis=1)
        np.testing.assert_allclose(step, lay.ego_speed * S.WAYPOINT_DT_S, rtol=0.02)
        rows, cols, valid = bev.cell_index(wp)
        assert valid.all() and np.isin(f.labels["bev_seg"][rows, cols], (1, 2)).all()
        x0, y0, yaw = f.calib["ego_pose_world"]
        c, s = np.cos(yaw), np.sin(yaw)
        pts = np.vstack([wp, f.labels["goal"]])
        _, lat = lay.to_road(x0 + c * pts[:, 0] - s * pts[:, 1], y0 + s * pts[:, 0] + c * pts[:, 1])
        np.testing.assert_allclose(lat, lay.ego_l, atol=0.05)  # on the centre of the ego lane
        assert np.linalg.norm(f.labels["goal"]) == pytest.approx(S.GOAL_AHEAD_M, rel=0.02)


def test_route_advances_the_ego():
    frames = S.route(2, 3, step_m=2.5, **SMALL)
    assert [f.frame_id for f in frames] == ["seed2-f0000", "seed2-f0001", "seed2-f0002"]
    assert len({f.sequence for f in frames}) == 1
    poses = np.array([f.calib["ego_pose_world"] for f in frames])
    np.testing.assert_allclose(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1), 2.5, rtol=0.01)
    assert np.array_equal(frames[1].image, S.render(2, frame=1, step_m=2.5, **SMALL).image)
    assert not np.array_equal(frames[0].points, frames[1].points)


def test_synthetic_source_random_access():
    src = open_source("synthetic:2", routes=2, frames_per_route=2, **SMALL)
    assert len(src) == 4 and src.ids[3] == "seed200001-f0001"
    f = src[3]
    assert f.frame_id == "seed200001-f0001"
    assert np.array_equal(f.points, S.render(200001, frame=1, **SMALL).points)
    assert open_source("synthetic").ids[0] == "seed0-f0000"


def test_bad_arguments():
    with pytest.raises(ValueError, match="beams"):
        S.render(0, beams=0)
    with pytest.raises(ValueError, match="camera_size"):
        S.render(0, camera_size=(0, 10))
    with pytest.raises(ValueError, match="frame"):
        S.render(0, frame=10_000)
    with pytest.raises(ValueError, match="SEED"):
        open_source("synthetic:abc")


def test_scene_cli(tmp_path):
    from corruptkit.cli.main import main

    res = CliRunner().invoke(main, ["scene", "--seed", "3", "--out", str(tmp_path), "--height", "48", "--width", "160",
                                    "--beams", "16"])
    assert res.exit_code == 0, res.output
    for name in ("camera", "semantics", "depth", "bev", "bev_labels", "preview"):
        assert (tmp_path / f"{name}.png").stat().st_size > 500
    assert res.output.count("\n") == 1 and "seed3-f0000" in res.output and "occupied" in res.output
    bad = CliRunner().invoke(main, ["scene", "--seed", "-1"])
    assert bad.exit_code == 2 and "seed" in bad.output.lower()
    far = CliRunner().invoke(main, ["scene", "--frame", "100000", "--out", str(tmp_path)])
    assert far.exit_code == 1 and "Error:" in far.output and "Traceback" not in far.output


def test_one_batched_cast_gives_the_hits_of_separate_casts():
    """The camera and LiDAR rays share one cast_rays call: each ray's hit must not depend on the batch."""
    lay = layout(5)
    R, o = S._ego_pose(lay, 4.0)
    scene = S._build_scene(lay.static)
    cdirs, _, _ = S._camera_dirs(24, 80, 100.0)
    ldirs = S._lidar_dirs(8, 2.0, -24.8, 1.0)
    nc, nl = cdirs.shape[1], ldirs.shape[1]
    both = np.empty((nc + nl, 6), np.float32)
    S._rays_into(both[:nc], o + R @ np.array(S.CAMERA_OFFSET), cdirs, R, "test.cam")
    S._rays_into(both[nc:], o, ldirs, R, "test.lidar")
    joint = S._cast(scene, both.copy(), 1)
    apart = [S._cast(scene, both[sl].copy(), 1) for sl in (slice(0, nc), slice(nc, None))]
    for k in range(3):
        assert np.array_equal(joint[k], np.concatenate([apart[0][k], apart[1][k]]))
    assert np.isfinite(joint[0]).mean() > 0.5


def test_rays_into_matches_the_row_formula():
    rng = np.random.default_rng(0)
    cols = rng.standard_normal((3, 1000)).astype(np.float32)
    yaw = 0.7
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    rays = np.empty((1000, 6), np.float32)
    world = S._rays_into(rays, np.array([1.0, -2.0, 1.73]), cols, R, "test.rot")
    R32, d = R.astype(np.float32), cols.T
    want = d[:, :1] * R32[:, 0] + d[:, 1:2] * R32[:, 1] + d[:, 2:3] * R32[:, 2]  # float32, left to right
    assert np.array_equal(world.T, want) and np.array_equal(rays[:, 3:], want)
    assert np.array_equal(rays[:, :3], np.broadcast_to(np.float32([1.0, -2.0, 1.73]), (1000, 3)))


def test_box_corners_are_built_in_order_with_the_one_box_formula():
    from corruptkit.datasets._layout import M_POLE, M_ROAD
    from corruptkit.datasets._mesh import _BOX_CORNERS, _BOX_TRIS, MeshBuilder

    b = MeshBuilder()
    boxes = [((1.0, 2.0), 0.1, (4.0, 1.8, 1.5), 0.3), ((-5.5, 0.25), 0.0, (0.5, 1.6, 0.12), -2.9)]
    b.box(*boxes[0], M_ROAD)
    b.prism((0.0, 0.0), 0.0, 0.1, 3.0, M_POLE, sides=6)
    b.box(*boxes[1], M_POLE)
    m = b.build()
    assert m.vertices.shape == (8 + 12 + 8, 3) and m.triangles.shape == (12 + 16 + 12, 3)
    for (centre, z0, size, yaw), first in zip(boxes, (0, 20)):
        local = _BOX_CORNERS * np.array(size)
        x = centre[0] + np.cos(yaw) * local[:, 0] - np.sin(yaw) * local[:, 1]
        y = centre[1] + np.sin(yaw) * local[:, 0] + np.cos(yaw) * local[:, 1]
        want = np.column_stack([x, y, z0 + local[:, 2]]).astype(np.float32)
        assert np.array_equal(m.vertices[first:first + 8], want)
    assert np.array_equal(m.triangles[-12:], _BOX_TRIS + 20)
    assert list(m.cam_class[:12]) == [0] * 12 and list(m.cam_class[-12:]) == [6] * 12


def test_label_prefilter_drops_no_agent(monkeypatch):
    """bev_seg and boxes test only agents near the sensor: the same labels as testing every agent."""
    cases = [(seed, frame) for seed in (0, 4, 7) for frame in (0, 40, 90)]
    fast = {c: S.render(c[0], frame=c[1], **SMALL).labels for c in cases}
    monkeypatch.setattr(S, "_near_agents", lambda lay, o, t, radius, kind=None: [a for a in lay.agents if kind in (None, a.kind)])
    for c in cases:
        slow = S.render(c[0], frame=c[1], **SMALL).labels
        assert np.array_equal(fast[c]["bev_seg"], slow["bev_seg"]) and (fast[c]["bev_seg"] == 2).any(), c
        assert np.array_equal(fast[c]["boxes"], slow["boxes"]) and fast[c]["box_classes"] == slow["box_classes"], c


def test_open3d_loads_without_its_visualization_package():
    """A render pulls in open3d's compiled module only (not plotly / dash); a later ``import open3d`` still works."""
    import subprocess
    import sys

    script = """
import sys
from corruptkit.datasets import synthetic as S
S.render(1, camera_size=(16, 32), beams=4, h_res_deg=5.0)
print(sorted(m for m in ("open3d", "open3d.visualization", "dash", "plotly") if m in sys.modules))
import open3d
print(open3d.t.geometry.RaycastingScene is sys.modules["open3d.pybind"].t.geometry.RaycastingScene, hasattr(open3d, "visualization"))
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split("\n")[:2] == ["[]", "True True"]


def test_tiny_sensors_and_no_returns():
    f = S.render(2, camera_size=(1, 1), beams=1, h_res_deg=90.0, max_range_m=0.01)
    assert f.image.shape == (1, 1, 3) and f.labels["depth"].shape == (1, 1) and f.labels["semantics"].shape == (1, 1)
    assert f.points.shape == (0, 4) and f.points.dtype == np.float32
    f.calib["K"][0, 0] = 0.0  # a copy: the next frame's intrinsics are untouched
    assert S.render(2, camera_size=(1, 1), beams=1, h_res_deg=90.0).calib["K"][0, 0] > 0
