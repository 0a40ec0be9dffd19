"""The built-in synthetic driving scene: procedural urban streets, ray-cast with open3d (no downloads).

``render(seed)`` draws one street from the seed (:mod:`._layout`: road with lane markings, parking
strips, kerbs and sidewalks, buildings, parked and moving vehicles, pedestrians, lamp posts, traffic
lights, trees and hedges), places the ego in the inner right lane and casts the rays of a pinhole
camera and a spinning LiDAR together in one ``RaycastingScene.cast_rays`` call (Embree's hit of a
ray does not depend on the rays cast with it), then the camera's shadow rays in one
``test_occlusions`` call; shading and the LiDAR returns are whole-column numpy arithmetic on those
hits. Consistent outputs of one frame (a :class:`Frame`, source "synthetic"):

- ``image`` uint8 (H, W, 3): per-material albedo, Lambertian sun + sky light with cast shadows,
  procedural surface texture (asphalt grain, facade windows), sky gradient, 8-bit sensor noise;
- ``labels["depth"]`` float32 (H, W): z-depth in metres along the optical axis, 0 where the ray
  sees sky; ``labels["semantics"]`` uint8 (H, W) with the 7 classes of :data:`CAM_CLASSES`
  (0 road, 1 lane marking, 2 sidewalk and kerb, 3 building, 4 vehicle, 5 pedestrian, 6 other:
  vegetation, poles, traffic lights, terrain and sky);
- ``points`` float32 (N, 4): the LiDAR sweep in the sensor frame (x forward, y left, z up; sensor
  ``lidar_height`` above the road, so ``ground_z = -lidar_height``), intensity = reflectivity of the
  material x (0.3 + 0.7 |cos incidence|) x exp(-range / 200 m) with a little noise, ranges with
  1.5 cm noise, 1 % of the returns dropped;
- ``labels["bev_seg"]`` uint8 (256, 256) on the SPEC BEV grid, classes :data:`BEV_CLASSES`
  (0 other, 1 road surface, 2 vehicle footprint); ``labels["boxes"]`` (M, 7) of the vehicles and
  pedestrians within 60 m in the sensor frame (layout in :mod:`.frame`), ``box_classes``;
- ``labels["waypoints"]`` float32 (4, 2): the ego's positions 0.5, 1.0, 1.5 and 2.0 s ahead along
  its lane at its speed, and ``labels["goal"]`` (2,): the lane centre 40 m ahead, both in the ego
  (= sensor) frame x, y.

``route(seed, n)`` gives consecutive frames of one street: the ego advances ``step_m`` per frame and
every other agent moves on for the same time. Deterministic by seed: the street comes from
``sample_rng(seed, 0, "scene")`` and each frame's noise from ``sample_rng(seed, 1 + frame, "scene")``.
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from corruptkit._kernels import normal_field8, scratch
from corruptkit.datasets import bev as _bev
from corruptkit.datasets._layout import BEV_CLASSES, CAM_CLASSES, ROAD_S, Layout, agent_mesh, layout
from corruptkit.datasets._mesh import Mesh
from corruptkit.datasets.frame import Frame, Source
from corruptkit.rng import SCENE_FRAME_OFFSET, sample_rng

__all__ = ["render", "route", "default_frame", "SyntheticSource", "CAM_CLASSES", "BEV_CLASSES", "LIDAR_HEIGHT_M",
           "CAMERA_OFFSET", "WAYPOINT_DT_S", "GOAL_AHEAD_M"]

#: LiDAR mounting height above the road (as KITTI's HDL-64E), metres.
LIDAR_HEIGHT_M = 1.73
#: Camera position in the LiDAR frame (x forward, y left, z up), metres.
CAMERA_OFFSET = (0.3, 0.0, -0.2)
#: Time between future waypoints, seconds (T = 4 waypoints cover 2 s).
WAYPOINT_DT_S = 0.5
#: How far ahead along the lane the navigation goal lies, metres.
GOAL_AHEAD_M = 40.0
_AGENT_RANGE_M = 140.0  # agents farther than this (along the road) are not meshed
_BOX_RANGE_M = 60.0


@functools.lru_cache(maxsize=16)
def _camera_dirs(h: int, w: int, hfov_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel ray directions in the sensor frame with unit forward component (so t_hit = z-depth),
    as float32 columns (3, H*W) (forward, left, up); the intrinsic matrix K; and each ray's sky blend
    weight (H*W,) float32 (0 at the horizon, 1 from 23.6 degrees of elevation up). Cached: read-only."""
    fx = (w / 2) / np.tan(np.radians(hfov_deg) / 2)
    K = np.array([[fx, 0, w / 2], [0, fx, h / 2], [0, 0, 1]])
    v, u = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
    d = np.stack([np.ones_like(u), -(u - w / 2) / fx, -(v - h / 2) / fx], -1).reshape(-1, 3).astype(np.float32)
    up = d[:, 2] / np.sqrt(1.0 + d[:, 1] ** 2 + d[:, 2] ** 2)  # sin(elevation), forward = 1
    sky_k = np.clip(up * 2.5, 0, 1).astype(np.float32)
    cols = np.ascontiguousarray(d.T)
    for a in (cols, K, sky_k):
        a.flags.writeable = False
    return cols, K, sky_k


@functools.lru_cache(maxsize=16)
def _lidar_dirs(beams: int, fov_up: float, fov_down: float, h_res_deg: float) -> np.ndarray:
    """Unit ray directions of the sweep (beam-major, azimuth from -180 degrees) as float32 columns
    (3, beams * n_azimuth) (x, y, z of the sensor frame). Cached: read-only."""
    elev = np.radians(np.linspace(fov_up, fov_down, beams))
    az = np.radians(np.arange(0.0, 360.0, h_res_deg)) - np.pi
    e, a = np.meshgrid(elev, az, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3).astype(np.float32)
    cols = np.ascontiguousarray(d.T)
    cols.flags.writeable = False
    return cols


def _transpose(a: np.ndarray, dst: np.ndarray | None = None) -> np.ndarray:
    """``a.T`` (2-D) as a C-contiguous array (``dst`` if given): cv2.transpose, which interleaves
    rows into columns several times faster than numpy's strided copy; numpy for an empty array."""
    if not a.size:
        out = np.empty(a.shape[::-1], a.dtype) if dst is None else dst
        return out
    return cv2.transpose(a, dst) if dst is not None else cv2.transpose(a)


def _rays_into(rays: np.ndarray, origin: np.ndarray, cols: np.ndarray, R: np.ndarray, slot: str) -> np.ndarray:
    """Fill ``rays`` (N, 6) float32 with ``origin`` and the directions ``cols`` (3, N) rotated by R
    (sensor -> world); returns the world directions as float32 columns (3, N), in the scratch array
    ``slot`` (valid until the next call with that slot).

    Row j of the result is ``d_x R[j, 0] + d_y R[j, 1] + d_z R[j, 2]``, each product rounded to
    float32 and summed left to right (on whole columns: (N, 3) x (3,) broadcasting runs numpy's
    inner loops 3 elements long, and a BLAS matmul would spawn threads). The six columns are built
    as rows of a (6, N) array and interleaved by one ``cv2.transpose``."""
    R = R.astype(np.float32)
    planar = scratch(slot, (6, cols.shape[1]), np.float32)
    tmp = scratch("synthetic.tmp", (cols.shape[1],), np.float32)
    planar[:3] = origin[:, None]
    for j in range(3):
        wj = np.multiply(cols[0], R[j, 0], out=planar[3 + j])
        wj += np.multiply(cols[1], R[j, 1], out=tmp)
        wj += np.multiply(cols[2], R[j, 2], out=tmp)
    _transpose(planar, rays)
    return planar[3:]


def _hash(x: np.ndarray, y: np.ndarray, z: np.ndarray, scale: float) -> np.ndarray:
    """Value noise in [0, 1) on a lattice of ``scale`` metres, a pure function of world position (x, y, z)."""
    inv = np.float32(1.0 / scale)
    h = np.floor(x * inv)
    h *= np.float32(12.9898)
    h += np.floor(y * inv) * np.float32(78.233)
    h += np.floor(z * inv) * np.float32(37.719)
    np.sin(h, out=h)
    h *= np.float32(437.585453)  # float32-safe: keep the product small enough to retain fractional bits
    h -= np.floor(h)
    return h


def _frac(v: np.ndarray) -> np.ndarray:
    """``v % 1.0`` as ``v - floor(v)``: the same values (both the exact fraction, or for -1 < v < 0 the
    same rounding of v + 1) at SIMD speed (numpy's float remainder goes element by element)."""
    f = np.floor(v)
    np.subtract(v, f, out=f)
    return f


def _shade(mesh: Mesh, prim: np.ndarray, p: np.ndarray, n: np.ndarray, cos_sun: np.ndarray) -> np.ndarray:
    """Linear RGB radiance (3, N) float32 of the hit points ``p`` (3, N) with normals ``n`` (3, N) facing
    the camera, on triangles ``prim`` (N,): albedo x (sky + sun) x texture + emission.

    ``cos_sun`` (N,) is max(n . sun, 0), 0 where shadowed. Texture: asphalt grain on the road (one
    hash lattice of 4 cm), a two-scale grain (60 cm x 7 cm) on every other surface, dark windows on
    facades (normals within 30 degrees of horizontal) above 1.5 m."""
    cls = mesh.cam_class[prim]
    road = cls == 0
    x, y, z = p
    tex = np.empty(prim.shape[0], np.float32)
    tex[road] = 0.82 + 0.3 * _hash(x[road], y[road], z[road], 0.04)
    rest = ~road
    xr, yr, zr = x[rest], y[rest], z[rest]
    tex[rest] = 0.8 + 0.2 * _hash(xr, yr, zr, 0.6) * (0.6 + 0.4 * _hash(xr, yr, zr, 0.07))
    facade = np.flatnonzero((cls == 3) & (np.abs(n[2]) < 0.5))
    if facade.size:
        zf = z[facade]
        u = x[facade] * n[1, facade] - y[facade] * n[0, facade]  # along the facade
        fu, fz = _frac(u / 2.8), _frac(zf / 3.1)
        win = (fu > 0.25) & (fu < 0.75) & (fz > 0.35) & (zf > 1.5)
        tex[facade[win]] = np.float32(0.3)
    light = 0.35 + 0.25 * np.clip(n[2], 0, 1) + 0.9 * cos_sun
    light *= tex
    albedo = np.ascontiguousarray(mesh.albedo.T)
    rgb = np.empty((3, prim.shape[0]), np.float32)
    glow = mesh.emissive[prim]
    lamps = np.flatnonzero(glow)  # only lit lamps emit (adding 0 elsewhere changes no value)
    glow = glow[lamps]
    for j in range(3):
        a = albedo[j].take(prim)
        np.multiply(a, light, out=rgb[j])
        rgb[j, lamps] += glow * a[lamps]
    return rgb


_GAMMA = (255.0 * (np.arange(1024, dtype=np.float32) / 1023.0) ** (1 / 2.2)).astype(np.float32)


def _ego_pose(lay: Layout, s_ego: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (sensor -> world) and origin of the LiDAR at arc length s_ego in the ego lane."""
    x, y, th = lay.to_world(s_ego, lay.ego_l)
    c, s = np.cos(float(th)), np.sin(float(th))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return R, np.array([float(x), float(y), LIDAR_HEIGHT_M])


_OPEN3D_LOCK = threading.Lock()


@functools.cache
def _open3d() -> Any:
    """open3d's compiled module (it has ``core`` and ``t.geometry``), loaded when a scene is first rendered.

    ``import open3d`` runs the package's ``__init__``, which also imports ``open3d.visualization`` and
    with it plotly and dash: about half of its 0.6 s, paid by every generate worker before its first
    sample. Where open3d is not imported yet, its extension ``open3d/pybind*.so`` is loaded alone and
    registered as ``open3d.pybind``, so a later ``import open3d`` in the process builds the package
    around that same module. Falls back to ``import open3d`` where it is already imported, on Windows
    (the package sets up DLL directories first) and where no ``pybind`` extension lies in the package.
    """
    with _OPEN3D_LOCK:
        mod = sys.modules.get("open3d.pybind")
        if mod is None and "open3d" not in sys.modules and sys.platform != "win32":
            spec = importlib.util.find_spec("open3d")  # finds the package without running its __init__
            pkg = Path(spec.origin).parent if spec is not None and spec.origin else None
            paths = [pkg / f"pybind{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES] if pkg else []
            path = next((p for p in paths if p.is_file()), None)
            if path is not None:
                os.environ.setdefault("TCM_ENABLE", "1")  # as open3d's __init__ sets before loading it
                loader = importlib.machinery.ExtensionFileLoader("open3d.pybind", str(path))
                mod = importlib.util.module_from_spec(importlib.util.spec_from_file_location("open3d.pybind", path, loader=loader))
                sys.modules["open3d.pybind"] = mod
                try:
                    loader.exec_module(mod)
                except BaseException:
                    del sys.modules["open3d.pybind"]
                    raise
        if mod is None:
            import open3d as o3d  # the package (its __init__ imports open3d.visualization)

            mod = o3d
        return mod


def _build_scene(mesh: Mesh) -> Any:
    o3d = _open3d()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices), o3d.core.Tensor(mesh.triangles))
    return scene


def _cast(scene: Any, rays: np.ndarray, threads: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hits of ``rays`` (N, 6): t_hit (N,) float32 (inf: miss), triangle id (N,) uint32 and unit
    geometric normal (N, 3) float32 (Embree's per-ray result: the same whichever rays share the call)."""
    out = scene.cast_rays(_open3d().core.Tensor.from_numpy(rays), nthreads=threads)
    return out["t_hit"].numpy(), out["primitive_ids"].numpy(), out["primitive_normals"].numpy()


def _occluded(scene: Any, origins: np.ndarray, direction: np.ndarray, threads: int) -> np.ndarray:
    """Whether each ray from ``origins`` (3, N) along ``direction`` hits anything (any hit, not the
    nearest: Embree stops at the first triangle, so shadow rays cost about half a nearest-hit cast)."""
    planar = scratch("synthetic.shadow_rays", (6, origins.shape[1]), np.float32)
    planar[:3] = origins
    planar[3:] = direction[:, None]
    rays = _transpose(planar, scratch("synthetic.rays", (origins.shape[1], 6), np.float32))
    return scene.test_occlusions(_open3d().core.Tensor.from_numpy(rays), nthreads=threads).numpy().astype(bool)


def _near_agents(lay: Layout, o: np.ndarray, t: float, radius: float, kind: str | None = None) -> list[Any]:
    """The agents (of ``kind``, or all) whose centre at time t may lie within ``radius`` metres of the
    sensor origin ``o``, in layout order: a conservative pre-filter (1 m of slack) on positions computed
    for all agents at once, so the exact per-agent tests below run only on the few near ones."""
    agents = [a for a in lay.agents if kind is None or a.kind == kind]
    if not agents:
        return []
    s, l, heading, speed = (np.array([getattr(a, k) for a in agents]) for k in ("s", "l", "heading", "speed"))
    x, y, _ = lay.to_world(s + np.cos(heading) * speed * t, l)
    keep = np.hypot(x - o[0], y - o[1]) <= radius + 1.0
    return [a for a, k in zip(agents, keep) if k]


def _lateral(lay: Layout, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The lateral road coordinate l of world points (x, y): ``lay.to_road(x, y)[1]`` without the arc length."""
    if abs(lay.kappa) < 1e-9:
        return np.asarray(y, np.float64)
    inv = 1.0 / lay.kappa
    return inv - np.sign(lay.kappa) * np.hypot(np.asarray(x) - 0.0, np.asarray(y) - inv)


@functools.cache
def _cell_centres() -> tuple[np.ndarray, np.ndarray]:
    x, y = _bev.cell_centres()
    x.flags.writeable = y.flags.writeable = False
    return x, y


def _bev_seg(lay: Layout, R: np.ndarray, o: np.ndarray, t: float) -> np.ndarray:
    x, y = _cell_centres()
    wx, wy = o[0] + R[0, 0] * x + R[0, 1] * y, o[1] + R[1, 0] * x + R[1, 1] * y
    l = _lateral(lay, wx, wy)
    seg = np.where(np.abs(l) < lay.road_half, 1, 0).astype(np.uint8)
    ego_yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    reach = _bev.MAX_RANGE_M + 0.5 * max((np.hypot(a.length, a.width) for a in lay.agents), default=0.0)
    for a in _near_agents(lay, o, t, reach, "vehicle"):  # a vehicle farther away covers no cell centre
        ax, ay, yaw = lay.agent_state(a, t)
        ex, ey = R[:2, :2].T @ np.array([ax - o[0], ay - o[1]])
        rad = 0.5 * np.hypot(a.length, a.width)
        r0, r1 = int(_bev.GRID_SIZE - 1 - (ex + rad) * _bev.PX_PER_M), int(_bev.GRID_SIZE - (ex - rad) * _bev.PX_PER_M) + 1
        c0, c1 = int(128 - (ey + rad) * _bev.PX_PER_M), int(128 - (ey - rad) * _bev.PX_PER_M) + 1
        r0, c0, r1, c1 = max(r0, 0), max(c0, 0), min(r1, _bev.GRID_SIZE), min(c1, _bev.GRID_SIZE)
        if r0 >= r1 or c0 >= c1:
            continue
        dx, dy = x[r0:r1, c0:c1] - ex, y[r0:r1, c0:c1] - ey
        rel = yaw - ego_yaw
        c, s = np.cos(rel), np.sin(rel)
        inside = (np.abs(c * dx + s * dy) <= a.length / 2) & (np.abs(-s * dx + c * dy) <= a.width / 2)
        seg[r0:r1, c0:c1][inside] = 2
    return seg


def _boxes(lay: Layout, R: np.ndarray, o: np.ndarray, t: float) -> tuple[np.ndarray, list[str]]:
    rows, names = [], []
    for a in _near_agents(lay, o, t, _BOX_RANGE_M):
        ax, ay, yaw = lay.agent_state(a, t)
        d = np.array([ax - o[0], ay - o[1]])
        if np.hypot(*d) > _BOX_RANGE_M:
            continue
        ex, ey = R[:2, :2].T @ d
        z0 = lay.kerb_h if abs(a.l) > lay.road_half else 0.0
        ego_yaw = np.arctan2(R[1, 0], R[0, 0])
        rel = (yaw - ego_yaw + np.pi) % (2 * np.pi) - np.pi
        rows.append([ex, ey, z0 + a.height / 2 - LIDAR_HEIGHT_M, a.length, a.width, a.height, rel])
        names.append(a.kind)
    return np.array(rows, np.float32).reshape(-1, 7), names


def render(seed: int, *, frame: int = 0, step_m: float = 2.0, camera_size: tuple[int, int] = (160, 704),
           hfov_deg: float = 100.0, beams: int = 64, vfov_deg: tuple[float, float] = (2.0, -24.8),
           h_res_deg: float = 0.2, max_range_m: float = 100.0, shadows: bool = True, with_labels: bool = True,
           threads: int = 1) -> Frame:
    """Render frame ``frame`` of the street of ``seed`` (see the module docstring).

    Args:
        seed: the street (any int >= 0).
        frame: position along the route; the ego is ``frame * step_m`` metres down the lane.
        step_m: metres the ego advances per frame.
        camera_size: (H, W) of the camera image.
        hfov_deg: horizontal field of view of the pinhole camera.
        beams: LiDAR channels; ``vfov_deg`` (top, bottom) elevation of the first and last beam;
        h_res_deg: azimuth step of the 360-degree sweep; max_range_m: farthest return.
        shadows: cast shadow rays towards the sun for the camera (a second ray cast).
        with_labels: also compute bev_seg, boxes, waypoints and goal (depth and semantics are free).
        threads: ray-casting threads (1 = one core; 0 = all).

    Returns:
        A :class:`Frame` with image, points, ground_z, calib and labels.

    Raises:
        ValueError: an argument out of range (named in the message).
    """
    h, w = (int(v) for v in camera_size)
    if h < 1 or w < 1:
        raise ValueError(f"camera_size must be (H, W) with H, W >= 1; got {camera_size!r}")
    if not 1 <= int(beams) <= 512:
        raise ValueError(f"beams must be in 1..512; got {beams!r}")
    if not 0 < max_range_m <= 300:
        raise ValueError(f"max_range_m must be in (0, 300]; got {max_range_m!r}")
    s_ego = int(frame) * float(step_m)
    if int(frame) < 0 or s_ego > ROAD_S[1] - 170:
        raise ValueError(f"frame * step_m must lie in [0, {ROAD_S[1] - 170:g}] m of the street; got frame={frame}, step_m={step_m}")
    lay = layout(int(seed))
    t = s_ego / lay.ego_speed
    R, o = _ego_pose(lay, s_ego)
    near = [a for a in lay.agents if abs(a.s - s_ego) < _AGENT_RANGE_M]
    mesh = Mesh.concat([lay.static, _agents_near(lay, near, t)])
    scene = _build_scene(mesh)
    rng = sample_rng(int(seed), SCENE_FRAME_OFFSET + int(frame), "scene")

    # one cast for the camera and the LiDAR together (each ray's hit is independent of the others)
    cdirs, K, sky_k = _camera_dirs(h, w, float(hfov_deg))
    ldirs = _lidar_dirs(int(beams), float(vfov_deg[0]), float(vfov_deg[1]), float(h_res_deg))
    nc = h * w
    rays = scratch("synthetic.rays", (nc + ldirs.shape[1], 6), np.float32)  # page faults of fresh buffers cost more than the fill
    cam_o = o + R @ np.array(CAMERA_OFFSET)
    wd = _rays_into(rays[:nc], cam_o, cdirs, R, "synthetic.camera_dirs")
    wl = _rays_into(rays[nc:], o, ldirs, R, "synthetic.lidar_dirs")
    t_hit, prims, normals = _cast(scene, rays, threads)

    # camera: shading on every ray (sky rays are overwritten below), shadow rays towards the sun
    depth = t_hit[:nc]
    sky = np.isinf(depth)
    prim = prims[:nc].astype(np.intp)
    prim[sky] = 0
    normals = _transpose(normals)  # (3, N) columns of the camera rays, then of the LiDAR rays
    n = normals[:, :nc]
    n[:, sky] = 0.0
    n *= -np.sign(n[0] * wd[0] + n[1] * wd[1] + n[2] * wd[2])  # face the camera
    dist = np.where(sky, np.float32(0.0), depth)
    pts = wd * dist  # (3, N) world positions of the hits
    pts += cam_o.astype(np.float32)[:, None]
    sun = lay.sun.astype(np.float32)
    cos_sun = n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2]
    lit = np.ones(nc, np.float32)
    if shadows:  # only surfaces facing the sun can be shadowed
        front = np.flatnonzero(cos_sun > 0)
        start = np.empty((3, front.shape[0]), np.float32)  # 2 cm off the surface, along its normal
        for j in range(3):
            start[j] = np.take(n[j], front)
            start[j] *= np.float32(0.02)
            start[j] += np.take(pts[j], front)
        lit[front[_occluded(scene, start, sun, threads)]] = 0.0
    cos_sun = np.clip(cos_sun, 0.0, None) * lit
    rgb = _shade(mesh, prim, pts, n, cos_sun)
    horizon = lay.sky_horizon.astype(np.float32)
    zenith = (lay.sky_top - lay.sky_horizon).astype(np.float32)
    k_sky = sky_k[sky]
    level = scratch("synthetic.level", (3, nc), np.int16)
    for j in range(3):
        c = rgb[j]
        c[sky] = horizon[j] + zenith[j] * k_sky
        c *= np.float32(1023.0)
        np.clip(c, 0, 1023, out=c)
        level[j] = c  # truncated, as astype(np.int16)
    pix = _transpose(_GAMMA.take(level)).reshape(h, w, 3)
    noise = normal_field8((h, w, 3), int(rng.integers(2**62)))
    noise *= np.float32(2.0)
    pix += noise
    pix += np.float32(0.5)
    image = np.clip(pix, 0, 255, out=pix).astype(np.uint8)
    sem = mesh.cam_class[prim]
    sem[sky] = 6
    depth_map = dist.reshape(h, w)

    # LiDAR: one 360-degree sweep
    rng_l, lprim, lnrm = t_hit[nc:], prims[nc:], normals[:, nc:]
    ok = np.isfinite(rng_l) & (rng_l <= max_range_m) & (rng.random(rng_l.shape[0], np.float32) >= 0.01)
    ok = np.flatnonzero(ok)
    r = rng_l[ok] + rng.normal(0.0, 0.015, ok.shape[0]).astype(np.float32)
    cos_inc = np.abs((lnrm[0] * wl[0] + lnrm[1] * wl[1] + lnrm[2] * wl[2])[ok])
    refl = mesh.reflectivity[lprim[ok]]
    inten = refl * (0.3 + 0.7 * cos_inc) * np.exp(-r / np.float32(200.0))
    inten += rng.normal(0.0, 0.01, r.shape[0]).astype(np.float32)
    planar = np.empty((4, ok.shape[0]), np.float32)
    for j in range(3):
        np.multiply(ldirs[j].take(ok), r, out=planar[j])
    np.clip(inten, 0.0, 1.0, out=planar[3])
    points = _transpose(planar)

    T_cam = np.eye(4)
    T_cam[:3, 3] = CAMERA_OFFSET
    calib = {"K": K.copy(), "T_lidar_from_camera": T_cam, "camera_axes": "x forward, y left, z up (rays of the sensor frame)",
             "lidar_height_m": LIDAR_HEIGHT_M, "beams": int(beams), "vfov_deg": tuple(vfov_deg), "h_res_deg": h_res_deg,
             "hfov_deg": float(hfov_deg),
             "ego_pose_world": (float(o[0]), float(o[1]), float(np.arctan2(R[1, 0], R[0, 0]))),
             "time_s": t}
    labels: dict[str, Any] = {"depth": depth_map, "semantics": sem.reshape(h, w), "speed": lay.ego_speed}
    if with_labels:
        labels["bev_seg"] = _bev_seg(lay, R, o, t)
        labels["boxes"], labels["box_classes"] = _boxes(lay, R, o, t)
        labels["waypoints"], labels["goal"] = _future(lay, R, o, s_ego)
    return Frame(source="synthetic", frame_id=f"seed{int(seed)}-f{int(frame):04d}", image=image, points=points,
                 ground_z=-LIDAR_HEIGHT_M, calib=calib, labels=labels, sequence=f"synthetic-seed{int(seed)}")


def _agents_near(lay: Layout, agents: Sequence[Any], t: float) -> Mesh:
    sub = Layout(**{**lay.__dict__, "agents": list(agents)})
    return agent_mesh(sub, t)


def _future(lay: Layout, R: np.ndarray, o: np.ndarray, s_ego: float) -> tuple[np.ndarray, np.ndarray]:
    ahead = s_ego + lay.ego_speed * WAYPOINT_DT_S * np.arange(1, 5)
    ss = np.append(ahead, s_ego + GOAL_AHEAD_M)
    x, y, _ = lay.to_world(ss, lay.ego_l)
    local = (np.column_stack([x - o[0], y - o[1]]) @ R[:2, :2]).astype(np.float32)
    return local[:4], local[4]


def route(seed: int, n_frames: int, *, step_m: float = 2.0, **kwargs: Any) -> list[Frame]:
    """``n_frames`` consecutive frames of the street of ``seed``; the ego advances ``step_m`` per frame."""
    if int(n_frames) < 1:
        raise ValueError(f"n_frames must be >= 1; got {n_frames!r}")
    return [render(seed, frame=k, step_m=step_m, **kwargs) for k in range(int(n_frames))]


def default_frame() -> Frame:
    """The frame used when no input is given (CLI ``render`` without ``--input``): seed 0, frame 0."""
    return render(0)


class _RouteIds(Sequence[str]):
    """The frame ids ``"seed{scene seed}-f{frame:04d}"`` of a :class:`SyntheticSource`, computed per index."""

    def __init__(self, src: SyntheticSource) -> None:
        self.src = src

    def __len__(self) -> int:
        return self.src.routes * self.src.frames_per_route

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        n = len(self)
        if not -n <= int(i) < n:
            raise IndexError(f"frame index {i} out of range for {n} frames")
        r, k = divmod(int(i) % n, self.src.frames_per_route)
        return f"seed{self.src.scene_seed(r)}-f{k:04d}"


class SyntheticSource(Source):
    """``routes`` streets x ``frames_per_route`` consecutive frames, in route-major order.

    Route r renders the street of seed ``seed * 100_000 + r``, so sources with different ``seed``
    share no street (for ``routes`` < 100,000); frame i is frame ``i % frames_per_route`` of route
    ``i // frames_per_route``.
    """

    name = "synthetic"

    def __init__(self, seed: int = 0, routes: int = 64, frames_per_route: int = 8, step_m: float = 2.0,
                 **render_kwargs: Any) -> None:
        if int(routes) < 1 or int(frames_per_route) < 1:
            raise ValueError(f"routes and frames_per_route must be >= 1; got {routes!r}, {frames_per_route!r}")
        if int(frames_per_route) * float(step_m) > ROAD_S[1] - 170:
            raise ValueError(f"frames_per_route * step_m must be <= {ROAD_S[1] - 170:g} m; got {frames_per_route} x {step_m}")
        self.seed, self.routes, self.frames_per_route, self.step_m = int(seed), int(routes), int(frames_per_route), float(step_m)
        self.render_kwargs = render_kwargs
        super().__init__(_RouteIds(self))  # computed per index: a dataset plan may name 800,000 frames

    def scene_seed(self, r: int) -> int:
        return self.seed * 100_000 + r

    def _load(self, i: int) -> Frame:
        r, k = divmod(i, self.frames_per_route)
        return render(self.scene_seed(r), frame=k, step_m=self.step_m, **self.render_kwargs)
