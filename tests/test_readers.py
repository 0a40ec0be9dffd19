"""Readers to one Frame type: the real KITTI and nuScenes frames in ../shared/data/real, TransFuser
route folders and generic files written here, and one clear error for every kind of broken file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from _frames import REAL

from corruptkit.datasets import DataError, Frame, bev, detect, load, open_source
from corruptkit.datasets.generic import read_points

KITTI = REAL / "kitti"
NUSC = REAL / "nuscenes"
needs_real = pytest.mark.skipif(not (KITTI / "000000" / "velodyne.bin").exists() or not (NUSC / "LIDAR_TOP.pcd.bin").exists(),
                                reason=f"real frames absent: {REAL} (KITTI 000000 and the nuScenes sample)")
X, Y = bev.cell_centres()
FRONT = (X > 4) & (X < 30) & (np.abs(Y) < 1.5)  # the lane straight ahead


def _check_frame(f: Frame) -> None:
    assert f.points.dtype == np.float32 and f.points.ndim == 2 and f.points.shape[1] == 4
    assert f.image.dtype == np.uint8 and f.image.ndim == 3 and f.image.shape[2] == 3
    assert 0.0 <= f.points[:, 3].min() and f.points[:, 3].max() <= 1.0
    b, occ = f.bev()
    assert b.dtype == np.float32 and b.shape == (2, 256, 256) and occ.dtype == bool
    assert f.bev() is f.bev()  # cached


# ---------------------------------------------------------------- real frames


@needs_real
def test_kitti_real_frame():
    src = open_source(f"kitti:{KITTI}")
    assert len(src) == 1 and src.ids == ["000000"]
    f = src[0]
    _check_frame(f)
    assert f.points.shape == (115384, 4) and f.image.shape == (370, 1224, 3)
    assert f.ground_z == -1.73 and f.calib["P2"].shape == (3, 4)
    assert abs(bev.estimate_ground_z(f.points) - f.ground_z) < 0.05  # the metadata matches the scan
    b, occ = f.bev()
    frac = occ.mean()
    assert 0.07 <= frac <= 0.19, frac  # measured 15.4 %
    # the road ahead: most occupied cells in the lane in front are ground-level returns
    assert (b[0][occ & FRONT] < 0.3).mean() > 0.7
    assert f.bev_transfuser().shape == (2, 256, 256)
    # flat single-frame folder and the detected bare path give the same frame
    g = load(KITTI / "000000")[0]
    assert g.frame_id == "000000" and np.array_equal(g.points, f.points)


@needs_real
def test_kitti_label_boxes_land_on_occupied_cells():
    f = open_source(f"kitti:{KITTI}")[0]
    boxes, classes = f.labels["boxes"], f.labels["box_classes"]
    assert boxes.dtype == np.float32 and boxes.shape == (1, 7) and classes == ["Pedestrian"]
    x, y, z, length, width, height, yaw = boxes[0].tolist()
    assert 8 < x < 9.5 and -2.5 < y < -1.0  # 8.4 m ahead (camera z), 1.84 m right (camera x)
    assert z - height / 2 == pytest.approx(-1.73, abs=0.15)  # the box stands on the ground
    b, occ = f.bev()
    # cells whose centre lies inside the rotated footprint
    c, s = math.cos(yaw), math.sin(yaw)
    du, dv = c * (X - x) + s * (Y - y), -s * (X - x) + c * (Y - y)
    inside = (np.abs(du) <= length / 2) & (np.abs(dv) <= width / 2)
    assert inside.sum() >= 20
    assert occ[inside].mean() > 0.6
    assert b[0][inside].max() == pytest.approx(height, abs=0.25)  # the pedestrian's head


@needs_real
def test_nuscenes_real_frame():
    src = open_source(f"nuscenes:{NUSC}")
    f = src[0]
    _check_frame(f)
    assert f.points.shape == (34688, 4) and f.image.shape == (900, 1600, 3)
    assert f.points[:, 3].max() == 1.0  # 0-255 divided by 255
    assert f.ground_z == -1.84
    assert abs(bev.estimate_ground_z(f.points) - f.ground_z) < 0.05
    b, occ = f.bev()
    assert 0.06 <= occ.mean() <= 0.19, occ.mean()  # measured 6.9 % (32 beams)
    assert (b[0][occ & FRONT] < 0.3).mean() > 0.7
    # axes: the truck parked front-left in CAM_FRONT is on the left (y > 0) of the BEV
    tall = occ & (b[0] > 2.0) & (X < 12)
    assert tall.sum() > 50 and (Y[tall] > 0).mean() > 0.9
    raw = np.fromfile(NUSC / "LIDAR_TOP.pcd.bin", np.float32).reshape(-1, 5)
    np.testing.assert_array_equal(f.points[:, 0], raw[:, 1])  # forward = nuScenes y
    np.testing.assert_array_equal(f.points[:, 1], -raw[:, 0])  # left = -(nuScenes x)


@needs_real
def test_generic_reads_real_files():
    nus = open_source(f"nuscenes:{NUSC}")[0]
    assert np.array_equal(read_points(NUSC / "LIDAR_TOP.pcd.bin"), nus.points)
    kitti = read_points(KITTI / "000000" / "velodyne.bin")
    assert kitti.shape == (115384, 4)
    img = open_source(f"generic:{NUSC / 'CAM_FRONT.jpg'}")[0]
    assert img.image.shape == (900, 1600, 3) and img.points is None
    assert detect(KITTI) == "kitti" and detect(NUSC) == "nuscenes" and detect(NUSC / "CAM_FRONT.jpg") == "generic"


# ---------------------------------------------------------------- layouts written here


def _kitti_tree(root: Path, n: int = 3) -> None:
    rng = np.random.default_rng(0)
    for d in ("velodyne", "image_2"):
        (root / d).mkdir(parents=True)
    for i in range(n):
        pts = np.column_stack([rng.uniform(0, 30, (500, 2)), rng.uniform(-1.8, 0, 500), rng.uniform(0, 1, 500)])
        pts.astype(np.float32).tofile(root / "velodyne" / f"{i:06d}.bin")
        cv2.imwrite(str(root / "image_2" / f"{i:06d}.png"), np.full((8, 12, 3), 40 * i, np.uint8))


def test_kitti_object_layout_order_and_random_access(tmp_path):
    _kitti_tree(tmp_path)
    src = open_source(tmp_path)  # detected
    assert len(src) == 3 and src.ids == ["000000", "000001", "000002"]
    assert src[-1].frame_id == "000002" and src[1].image[0, 0, 0] == 40
    assert [f.frame_id for f in src] == src.ids
    with pytest.raises(IndexError, match="out of range"):
        src[3]


def _route(root: Path, n: int = 6, theta: float = 0.3) -> None:
    for d in ("rgb", "lidar", "measurements"):
        (root / d).mkdir(parents=True)
    yaw = math.radians(-90.0)
    for k in range(n):
        # a post 10 m ahead and one 5 m to the right of the vehicle, written in the rotated sensor frame
        veh_ue = np.array([[10.0, 0.0], [0.0, 5.0]])  # Unreal: x forward, y right
        c, s = math.cos(-yaw), math.sin(-yaw)
        sensor = np.column_stack([c * veh_ue[:, 0] - s * veh_ue[:, 1], s * veh_ue[:, 0] + c * veh_ue[:, 1]])
        pts = np.column_stack([sensor, [-1.0, -1.0], [0.5, 0.25]]).astype(np.float32)
        np.save(root / "lidar" / f"{k:04d}.npy", pts)
        cv2.imwrite(str(root / "rgb" / f"{k:04d}.png"), np.zeros((4, 6, 3), np.uint8))
        m = {"x": 100 + 2.0 * k * math.cos(theta), "y": 50 + 2.0 * k * math.sin(theta), "theta": theta,
             "x_command": 130.0, "y_command": 40.0, "speed": 4.0}
        (root / "measurements" / f"{k:04d}.json").write_text(json.dumps(m))


def _transfuser_reference(ego: dict, px: float, py: float) -> tuple[float, float]:
    """TransFuser's data.py target_point (x right, y down), then rotated to SPEC (x forward, y left)."""
    a = math.pi / 2 + ego["theta"]
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    lx, ly = R.T @ np.array([px - ego["x"], py - ego["y"]])
    return -ly, -lx


def test_transfuser_route(tmp_path):
    _route(tmp_path / "route_00")
    src = open_source(f"transfuser:{tmp_path}")
    assert len(src) == 6 and src.ids[0] == "0000"
    f = src[0]
    assert f.source == "transfuser" and f.ground_z == -2.5 and f.sequence == "route_00"
    np.testing.assert_allclose(f.points[:, :2], [[10.0, 0.0], [0.0, -5.0]], atol=1e-5)  # ahead, right
    assert f.points[:, 3].tolist() == [0.5, 0.25]
    wp = f.labels["waypoints"]
    assert wp.shape == (4, 2) and wp.dtype == np.float32
    np.testing.assert_allclose(wp, [[2, 0], [4, 0], [6, 0], [8, 0]], atol=1e-5)  # driving straight ahead
    ego = json.loads((tmp_path / "route_00" / "measurements" / "0000.json").read_text())
    np.testing.assert_allclose(f.labels["goal"], _transfuser_reference(ego, 130.0, 40.0), atol=1e-4)
    assert "waypoints" not in src[5].labels and "goal" in src[5].labels  # no future frames left


def test_nuscenes_samples_tree_pairs_cameras_by_timestamp(tmp_path):
    lid, cam = tmp_path / "samples" / "LIDAR_TOP", tmp_path / "samples" / "CAM_FRONT"
    lid.mkdir(parents=True)
    cam.mkdir()
    log = "n015-2018-07-24-11-22-45+0800"
    for k, ts in enumerate((1532402927647951, 1532402928147951)):
        raw = np.zeros((4, 5), np.float32)
        raw[:, 1] = 5.0 + k  # 5 m forward in nuScenes' y
        raw[:, 3] = 255
        raw.tofile(lid / f"{log}__LIDAR_TOP__{ts}.pcd.bin")
    cv2.imwrite(str(cam / f"{log}__CAM_FRONT__{1532402927662404}.jpg"), np.full((6, 8, 3), 200, np.uint8))
    src = open_source(tmp_path)
    assert len(src) == 2 and src.ids[0].endswith("1532402927647951")
    a, b = src[0], src[1]
    assert a.image is not None and a.image.shape == (6, 8, 3) and b.image is None  # 0.5 s away: no pairing
    assert a.sequence == log and (a.points[:, 0] == 5.0).all() and (a.points[:, 3] == 1.0).all()


def test_generic_formats(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(1)
    xyz = rng.uniform(-10, 10, (200, 3)).astype(np.float32)
    inten = rng.uniform(0, 255, 200).astype(np.float32)
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(xyz)
    pcd.point.intensity = o3d.core.Tensor(inten[:, None])
    o3d.t.io.write_point_cloud(str(tmp_path / "a.pcd"), pcd)
    o3d.t.io.write_point_cloud(str(tmp_path / "b.ply"), pcd)
    np.save(tmp_path / "c.npy", np.column_stack([xyz, inten / 255]))
    np.column_stack([xyz, inten, np.arange(200)]).astype(np.float32).tofile(tmp_path / "d.bin")
    for name in ("a.pcd", "b.ply"):
        p = read_points(tmp_path / name)
        np.testing.assert_allclose(p[:, :3], xyz, atol=1e-5)
        assert p.dtype == np.float32 and p[:, 3].max() <= 1.0
        np.testing.assert_allclose(p[:, 3], inten / 255, atol=1e-5)  # 8-bit intensity normalised
    np.testing.assert_allclose(read_points(tmp_path / "c.npy")[:, 3], inten / 255, atol=1e-6)
    five = read_points(tmp_path / "d.bin", columns=5)
    named = read_points(tmp_path / "d.bin", columns=["x", "y", "z", "intensity", "ring"])
    np.testing.assert_array_equal(five, named)
    np.testing.assert_allclose(five[:, :3], xyz)
    src = open_source(f"generic:{tmp_path}", columns=5)
    assert src.ids == ["a.pcd", "b.ply", "c.npy", "d.bin"]
    assert src[3].points.shape == (200, 4) and src[3].ground_z is None


def test_frame_validation_and_bev_cache():
    pts = np.zeros((10, 4), np.float32)
    pts[:, 0] = np.linspace(1, 20, 10)
    f = Frame("test", "0", points=pts, ground_z=-1.0)
    b, occ = f.bev()
    assert occ.sum() == 10 and f.bev()[0] is b
    with pytest.raises(ValueError, match="Frame.points must be float32"):
        Frame("test", "0", points=pts.astype(np.float64))
    with pytest.raises(ValueError, match="Frame.image must be uint8"):
        Frame("test", "0", image=np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="no point cloud"):
        Frame("test", "0", image=np.zeros((4, 4, 3), np.uint8)).bev()


# ---------------------------------------------------------------- broken files: one clear error each


def _broken_png(path: Path) -> None:
    path.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")


def _expect(exc_match: str, path_part: str, fn, *args, **kwargs) -> None:
    with pytest.raises(DataError) as info:
        fn(*args, **kwargs)
    msg = str(info.value)
    assert exc_match in msg and path_part in msg, msg
    assert "\n" not in msg


def test_bad_kitti(tmp_path):
    _kitti_tree(tmp_path / "k")
    root = tmp_path / "k"
    (root / "velodyne" / "000001.bin").write_bytes(b"\0" * 30)  # truncated
    _broken_png(root / "image_2" / "000002.png")
    src = open_source(f"kitti:{root}")
    assert src[0].points.shape == (500, 4)
    _expect("not a multiple of 16", "000001.bin", src.__getitem__, 1)
    _expect("unreadable image", "000002.png", src.__getitem__, 2)
    _expect("does not exist", "nowhere", open_source, f"kitti:{tmp_path / 'nowhere'}")
    flat = tmp_path / "flat"
    flat.mkdir()
    np.zeros((5, 4), np.float32).tofile(flat / "velodyne.bin")
    (flat / "label_2.txt").write_text("Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 1.5 10 0.1\n")
    _expect("calib.txt", "label_2.txt", open_source(f"kitti:{flat}").__getitem__, 0)
    (flat / "calib.txt").write_text("P2: 1 2 3\n")
    _expect("P2 has 3 values", "calib.txt", open_source(f"kitti:{flat}").__getitem__, 0)
    bad_refl = np.zeros((5, 4), np.float32)
    bad_refl[:, 3] = 7.0
    bad_refl.tofile(flat / "velodyne.bin")
    (flat / "calib.txt").unlink()
    (flat / "label_2.txt").unlink()
    _expect("reflectance", "velodyne.bin", open_source(f"kitti:{flat}").__getitem__, 0)


def test_bad_nuscenes(tmp_path):
    d = tmp_path / "n"
    d.mkdir()
    (d / "LIDAR_TOP.pcd.bin").write_bytes(b"\0" * (20 * 7 + 8))
    _expect("not a multiple of 20", "LIDAR_TOP.pcd.bin", open_source(f"nuscenes:{d}").__getitem__, 0)
    np.zeros((3, 5), np.float32).tofile(d / "LIDAR_TOP.pcd.bin")
    _broken_png(d / "CAM_FRONT.jpg")
    _expect("unreadable image", "CAM_FRONT.jpg", open_source(f"nuscenes:{d}").__getitem__, 0)
    (d / "CAM_FRONT.jpg").unlink()
    raw = np.zeros((3, 5), np.float32)
    raw[:, 3] = 300
    raw.tofile(d / "LIDAR_TOP.pcd.bin")
    _expect("0-255", "LIDAR_TOP.pcd.bin", open_source(f"nuscenes:{d}").__getitem__, 0)
    empty = tmp_path / "e" / "samples" / "LIDAR_TOP"
    empty.mkdir(parents=True)
    _expect("no .pcd.bin scans", "LIDAR_TOP", open_source, f"nuscenes:{tmp_path / 'e'}")
    _expect("does not exist", "missing", open_source, f"nuscenes:{tmp_path / 'missing'}")


def test_bad_transfuser(tmp_path):
    r = tmp_path / "r"
    _route(r, n=3)
    np.save(r / "lidar" / "0001.npy", np.zeros((10, 3), np.float32))
    (r / "measurements" / "0002.json").write_text("{not json")
    src = open_source(f"transfuser:{r}")
    _expect("expected a numeric (N, 4+)", "0001.npy", src.__getitem__, 1)
    _expect("unreadable measurements JSON", "0002.json", src.__getitem__, 2)
    (r / "measurements" / "0000.json").write_text(json.dumps({"x": 1, "y": "north", "theta": 0}))
    _expect("numeric 'y'", "0000.json", src.__getitem__, 0)
    (tmp_path / "plain").mkdir()
    _expect("not a TransFuser route folder", "plain", open_source, f"transfuser:{tmp_path / 'plain'}")
    _expect("does not exist", "gone", open_source, f"transfuser:{tmp_path / 'gone'}")


def test_bad_generic(tmp_path):
    (tmp_path / "t.bin").write_bytes(b"\0" * 18)
    _expect("not a multiple of 16", "t.bin", read_points, tmp_path / "t.bin")
    (tmp_path / "t.pcd.bin").write_bytes(b"\0" * 16)
    _expect("not a multiple of 20", "t.pcd.bin", read_points, tmp_path / "t.pcd.bin")
    np.save(tmp_path / "w.npy", np.zeros((4, 2), np.float32))
    _expect("expected a numeric (N, 3+)", "w.npy", read_points, tmp_path / "w.npy")
    np.save(tmp_path / "obj.npy", np.array(["a", "b"]))
    _expect("expected a numeric", "obj.npy", read_points, tmp_path / "obj.npy")
    (tmp_path / "z.npy").write_bytes(b"garbage")
    _expect("not a readable .npy", "z.npy", read_points, tmp_path / "z.npy")
    (tmp_path / "bad.pcd").write_text("VERSION .7\nFIELDS x y z\nnonsense\n")
    _expect("bad.pcd", "bad.pcd", read_points, tmp_path / "bad.pcd")
    import open3d as o3d

    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(np.ones((100, 3), np.float32))
    for name in ("cut.pcd", "cut.ply"):
        o3d.t.io.write_point_cloud(str(tmp_path / name), pcd)
        data = (tmp_path / name).read_bytes()
        (tmp_path / name).write_bytes(data[: len(data) - 200])
    _expect("truncated binary PCD", "cut.pcd", read_points, tmp_path / "cut.pcd")
    _expect("truncated binary PLY", "cut.ply", read_points, tmp_path / "cut.ply")
    (tmp_path / "empty.ply").write_bytes(b"")
    _expect("empty point cloud file", "empty.ply", read_points, tmp_path / "empty.ply")
    np.zeros((4, 4), np.float32).tofile(tmp_path / "ok.bin")
    _expect("not a multiple of 12", "ok.bin", read_points, tmp_path / "ok.bin", columns=["x", "y", "z"])
    np.save(tmp_path / "ok.npy", np.zeros((4, 4), np.float32))
    _expect("columns= names 3 columns", "ok.npy", read_points, tmp_path / "ok.npy", columns=["x", "y", "z"])
    _expect("lacks z", "ok.bin", read_points, tmp_path / "ok.bin", columns=["x", "y", "i", "t"])
    nan = np.zeros((4, 4), np.float32)
    nan[2, 1] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    _expect("NaN/Inf", "nan.npy", read_points, tmp_path / "nan.npy")
    _broken_png(tmp_path / "x.png")
    _expect("unreadable image", "x.png", open_source(f"generic:{tmp_path / 'x.png'}").__getitem__, 0)
    (tmp_path / "notes.txt").write_text("hi")
    _expect("unsupported file type", "notes.txt", open_source, f"generic:{tmp_path / 'notes.txt'}")
    _expect("does not exist", "nope", open_source, f"generic:{tmp_path / 'nope.bin'}")


def test_spec_errors():
    with pytest.raises(ValueError, match="names no path"):
        open_source("kitti:")
    with pytest.raises(DataError, match="does not exist"):
        load("/definitely/not/here")
