"""Procedural layout of one synthetic urban street, drawn from a seed.

World frame: ground at z = 0, z up. The road follows a centreline of constant curvature ``kappa``
(straight when 0) parametrised by arc length s; a point is placed in road coordinates (s, l) with l
the lateral offset, positive to the left. Traffic drives on the right: the ego's lanes are at l < 0.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from corruptkit.datasets._mesh import Material, Mesh, MeshBuilder
from corruptkit.rng import SCENE_LAYOUT_INDEX, sample_rng

__all__ = ["Layout", "Agent", "layout", "CAM_CLASSES", "BEV_CLASSES", "ROAD_S"]

#: Camera semantic classes (index -> name).
CAM_CLASSES = ("road", "lane_marking", "sidewalk", "building", "vehicle", "pedestrian", "other")
#: BEV segmentation classes (index -> name).
BEV_CLASSES = ("other", "road", "vehicle")
#: Arc-length span of every generated street, metres.
ROAD_S = (-60.0, 380.0)
ROAD, MARK, WALK, BUILDING, VEHICLE, PED, OTHER = range(7)

M_ROAD = Material(ROAD, 1, (0.20, 0.20, 0.22), 0.12)
M_MARK = Material(MARK, 1, (0.85, 0.85, 0.80), 0.75)
M_WALK = Material(WALK, 0, (0.55, 0.53, 0.50), 0.25)
M_KERB = Material(WALK, 0, (0.62, 0.62, 0.60), 0.30)
M_TERRAIN = Material(OTHER, 0, (0.30, 0.42, 0.20), 0.30)
M_TRUNK = Material(OTHER, 0, (0.30, 0.22, 0.15), 0.25)
M_LEAVES = Material(OTHER, 0, (0.18, 0.42, 0.14), 0.45)
M_POLE = Material(OTHER, 0, (0.45, 0.46, 0.48), 0.55)
M_LIGHT_HOUSING = Material(OTHER, 0, (0.08, 0.08, 0.08), 0.20)
M_GLASS = Material(VEHICLE, 2, (0.08, 0.10, 0.12), 0.08)
FACADES = ((0.70, 0.62, 0.50), (0.55, 0.30, 0.22), (0.62, 0.62, 0.64), (0.80, 0.78, 0.70), (0.42, 0.40, 0.38))
PAINTS = ((0.75, 0.05, 0.05), (0.85, 0.85, 0.85), (0.08, 0.08, 0.09), (0.10, 0.20, 0.55), (0.55, 0.55, 0.58),
          (0.80, 0.65, 0.10), (0.20, 0.35, 0.25))
CLOTHES = ((0.15, 0.15, 0.35), (0.45, 0.10, 0.10), (0.25, 0.25, 0.25), (0.65, 0.55, 0.35), (0.10, 0.35, 0.30))


@dataclasses.dataclass(frozen=True)
class Agent:
    """A vehicle or pedestrian in road coordinates at t = 0, moving along s at ``speed`` m/s."""

    kind: str  # "vehicle" | "pedestrian"
    s: float
    l: float
    length: float
    width: float
    height: float
    heading: float  # 0 = along +s, pi = against
    speed: float  # m/s along the heading
    colour: tuple[float, float, float]
    big: bool = False  # van / truck


@dataclasses.dataclass
class Layout:
    """Everything the renderer needs about one street."""

    seed: int
    kappa: float
    lane_w: float
    lanes: int  # per direction
    park_w: float  # parking strip between the outer lane and the kerb (0: none)
    walk_w: float
    kerb_h: float
    ego_l: float
    ego_speed: float
    sun: np.ndarray  # unit vector towards the sun (world)
    sky_top: np.ndarray
    sky_horizon: np.ndarray
    static: Mesh
    agents: list[Agent]

    @property
    def road_half(self) -> float:
        return self.lanes * self.lane_w + self.park_w

    # ---- the centreline
    def pose(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World (x, y) and heading of the centreline at arc length s."""
        s = np.asarray(s, np.float64)
        th = self.kappa * s
        if abs(self.kappa) < 1e-9:
            return s.copy(), np.zeros_like(s), np.zeros_like(s)
        return np.sin(th) / self.kappa, (1 - np.cos(th)) / self.kappa, th

    def to_world(self, s: np.ndarray | float, l: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Road (s, l) -> world x, y and the road heading there."""
        x, y, th = self.pose(s)
        return x - np.sin(th) * l, y + np.cos(th) * l, th

    def to_road(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) -> road (s, l)."""
        if abs(self.kappa) < 1e-9:
            return np.asarray(x, np.float64), np.asarray(y, np.float64)
        inv = 1.0 / self.kappa
        dx, dy = np.asarray(x) - 0.0, np.asarray(y) - inv
        r = np.sign(self.kappa) * np.hypot(dx, dy)
        th = np.arctan2(dx / r, -dy / r)
        return th / self.kappa, inv - r

    def agent_state(self, a: Agent, t: float) -> tuple[float, float, float]:
        """World centre (x, y) and yaw of an agent at time t (seconds)."""
        s = a.s + np.cos(a.heading) * a.speed * t
        x, y, th = self.to_world(s, a.l)
        return float(x), float(y), float(th + a.heading)


def _ribbon(lay: Layout, b: MeshBuilder, s0: float, s1: float, l0: float, l1: float, z: float, mat: Material, ds: float = 2.0) -> None:
    s = np.linspace(s0, s1, max(2, int(np.ceil((s1 - s0) / ds)) + 1))
    xl, yl, _ = lay.to_world(s, l1)
    xr, yr, _ = lay.to_world(s, l0)
    b.strip(np.column_stack([xl, yl, np.full_like(s, z)]), np.column_stack([xr, yr, np.full_like(s, z)]), mat)


def _box_at(lay: Layout, b: MeshBuilder, s: float, l: float, z0: float, size: tuple[float, float, float], yaw_rel: float, mat: Material) -> None:
    x, y, th = lay.to_world(s, l)
    b.box((float(x), float(y)), z0, size, float(th) + yaw_rel, mat)


def _static_mesh(lay: Layout, rng: np.random.Generator) -> Mesh:
    b = MeshBuilder()
    s0, s1 = ROAD_S
    half, walk, kerb = lay.road_half, lay.walk_w, lay.kerb_h
    _ribbon(lay, b, s0, s1, -half, half, 0.0, M_ROAD)
    mark_z, mw = 0.004, 0.14
    edge = lay.lanes * lay.lane_w - 0.15 if lay.park_w else half - 0.3
    for side in (-1, 1):  # solid edge lines (between the lanes and the parking strip, if any)
        _ribbon(lay, b, s0, s1, side * edge - mw / 2, side * edge + mw / 2, mark_z, M_MARK)
    dash, gap = 3.0, float(rng.uniform(5.0, 9.0))
    phase = float(rng.uniform(0, dash + gap))
    lines = [0.0] + [k * lay.lane_w * side for k in range(1, lay.lanes) for side in (-1, 1)]
    for li, l in enumerate(lines):
        if li == 0 and lay.lanes > 1:  # a double solid centre line on wide roads
            for off in (-0.12, 0.12):
                _ribbon(lay, b, s0, s1, l + off - mw / 2, l + off + mw / 2, mark_z, M_MARK)
            continue
        for a in np.arange(s0 + phase, s1 - dash, dash + gap):
            _ribbon(lay, b, a, a + dash, l - mw / 2, l + mw / 2, mark_z, M_MARK, ds=dash)
    for side in (-1, 1):
        inner, outer = side * half, side * (half + walk)
        lo, hi = min(inner, outer), max(inner, outer)
        _ribbon(lay, b, s0, s1, lo, hi, kerb, M_WALK)  # sidewalk top
        x, y, _ = lay.to_world(np.linspace(s0, s1, int((s1 - s0) / 2) + 1), inner)  # kerb face
        pts = np.column_stack([x, y])
        b.strip(np.column_stack([pts, np.full(len(x), kerb)]), np.column_stack([pts, np.zeros(len(x))]), M_KERB)
        far = side * (half + walk + 40.0)
        _ribbon(lay, b, s0, s1, min(outer, far), max(outer, far), kerb, M_TERRAIN, ds=4.0)
        # buildings with gaps, some lots left to trees and hedges
        s = s0
        while s < s1:
            width = float(rng.uniform(8, 22))
            if rng.uniform() < 0.8:
                depth, height = float(rng.uniform(8, 16)), float(rng.uniform(5, 24))
                setback = float(rng.uniform(0.0, 4.0))
                col = np.array(FACADES[int(rng.integers(len(FACADES)))]) * rng.uniform(0.85, 1.1)
                mat = Material(BUILDING, 0, tuple(np.clip(col, 0, 1)), float(rng.uniform(0.25, 0.4)))
                l = side * (half + walk + setback + depth / 2)
                _box_at(lay, b, s + width / 2, l, kerb, (width, depth, height), 0.0, mat)
            else:
                for _ in range(int(rng.integers(1, 3))):
                    st = s + float(rng.uniform(1, width - 1))
                    l = side * (half + walk + float(rng.uniform(1.5, 5)))
                    _tree(lay, b, rng, st, l, kerb)
                if rng.uniform() < 0.5:
                    _box_at(lay, b, s + width / 2, side * (half + walk + 0.8), kerb, (width - 1, 0.8, 1.1), 0.0,
                            Material(OTHER, 0, (0.16, 0.36, 0.12), 0.45))
            s += width + float(rng.uniform(0.5, 6.0))
        # street furniture on the sidewalk: lamp posts, trees, traffic lights
        for st in np.arange(s0 + rng.uniform(0, 20), s1, float(rng.uniform(22, 35))):
            l = side * (half + walk - 0.5)
            x, y, th = lay.to_world(st, l)
            b.prism((float(x), float(y)), kerb, 0.09, 7.0, M_POLE)
            _box_at(lay, b, st, side * (half + walk - 1.3), kerb + 6.9, (0.5, 1.6, 0.12), 0.0, M_POLE)
        for st in np.arange(s0 + rng.uniform(0, 15), s1, float(rng.uniform(12, 30))):
            _tree(lay, b, rng, float(st), side * (half + walk - 1.0 - 0.3 * rng.uniform()), kerb)
    for st in np.arange(s0 + rng.uniform(30, 60), s1, float(rng.uniform(70, 120))):  # traffic lights
        for side in (-1, 1):
            l = side * (half + 0.6)
            x, y, _ = lay.to_world(st, l)
            b.prism((float(x), float(y)), kerb, 0.1, 3.2, M_POLE)
            _box_at(lay, b, st, l, kerb + 3.2, (0.3, 0.35, 1.0), 0.0, M_LIGHT_HOUSING)
            lamp = ((0.9, 0.1, 0.05), (0.1, 0.9, 0.3), (0.95, 0.7, 0.1))[int(rng.integers(3))]
            _box_at(lay, b, st - side * 0.0, l, kerb + 3.5, (0.34, 0.2, 0.2), 0.0, Material(OTHER, 0, lamp, 0.6, emissive=0.8))
    return b.build()


def _tree(lay: Layout, b: MeshBuilder, rng: np.random.Generator, s: float, l: float, z0: float) -> None:
    x, y, _ = lay.to_world(s, l)
    trunk = float(rng.uniform(2.0, 3.5))
    r = float(rng.uniform(1.2, 2.6))
    b.prism((float(x), float(y)), z0, 0.15, trunk + r * 0.5, M_TRUNK, sides=6)
    b.sphere((float(x), float(y), z0 + trunk + r * 0.8), (r, r, r * 0.9), M_LEAVES)


def _agents(lay: Layout, rng: np.random.Generator) -> list[Agent]:
    out: list[Agent] = []
    s0, s1 = ROAD_S
    half = lay.road_half

    def car(s: float, l: float, heading: float, speed: float) -> Agent:
        big = bool(rng.uniform() < 0.12)
        length = float(rng.uniform(6.0, 8.5) if big else rng.uniform(3.9, 4.9))
        width = float(rng.uniform(2.1, 2.4) if big else rng.uniform(1.7, 1.9))
        height = float(rng.uniform(2.4, 3.2) if big else rng.uniform(1.4, 1.65))
        col = PAINTS[int(rng.integers(len(PAINTS)))]
        return Agent("vehicle", s, l, length, width, height, heading, speed, col, big)

    for side in (-1, 1) if lay.park_w else ():  # parked in the parking strips
        s = s0 + float(rng.uniform(0, 10))
        while s < s1 - 10:
            if rng.uniform() < 0.55:
                a = car(s, side * (lay.lanes * lay.lane_w + lay.park_w / 2), 0.0 if side < 0 else np.pi, 0.0)
                out.append(a)
                s += a.length + float(rng.uniform(0.8, 3.0))
            else:
                s += float(rng.uniform(4, 12))
    for k in range(lay.lanes):  # moving traffic
        for side in (-1, 1):
            l = side * (k + 0.5) * lay.lane_w
            s = s0 + float(rng.uniform(0, 25))
            ego_lane = abs(l - lay.ego_l) < 0.1
            while s < s1:
                heading = 0.0 if side < 0 else np.pi
                if ego_lane:  # faster ahead of the ego, slower behind: the gap never closes
                    speed = lay.ego_speed + float(np.sign(s)) * float(rng.uniform(0.5, 3.0))
                else:
                    speed = float(rng.uniform(3.0, 12.0))
                a = car(s, l, heading, speed)
                if not (ego_lane and -12.0 < s < 14.0):
                    out.append(a)
                s += a.length + float(rng.uniform(10.0, 45.0))
    for side in (-1, 1):  # pedestrians on the sidewalks
        for s in np.arange(s0 + rng.uniform(0, 8), s1, float(rng.uniform(6, 14))):
            if rng.uniform() < 0.6:
                l = side * (half + float(rng.uniform(0.6, lay.walk_w - 0.5)))
                heading = 0.0 if rng.uniform() < 0.5 else np.pi
                out.append(Agent("pedestrian", float(s), l, 0.35, 0.55, float(rng.uniform(1.55, 1.9)), heading,
                                 float(rng.uniform(0.0, 1.6)), CLOTHES[int(rng.integers(len(CLOTHES)))]))
    return out


def agent_mesh(lay: Layout, t: float) -> Mesh:
    """The agents' triangles at time t (seconds)."""
    b = MeshBuilder()
    for a in lay.agents:
        x, y, yaw = lay.agent_state(a, t)
        c, s = np.cos(yaw), np.sin(yaw)
        z0 = lay.kerb_h if abs(a.l) > lay.road_half else 0.0
        if a.kind == "vehicle":
            body = Material(VEHICLE, 2, a.colour, 0.45)
            clear = 0.25
            if a.big:
                b.box((x, y), z0 + clear, (a.length, a.width, a.height - clear), yaw, body)
                continue
            lower = a.height * 0.55
            b.box((x, y), z0 + clear, (a.length, a.width, lower - clear), yaw, body)
            off = -0.08 * a.length
            b.box((x + c * off, y + s * off), z0 + lower, (a.length * 0.55, a.width * 0.88, a.height - lower), yaw, M_GLASS)
        else:
            cloth = Material(PED, 0, a.colour, 0.25)
            skin = Material(PED, 0, (0.75, 0.58, 0.45), 0.3)
            legs = a.height * 0.47
            b.box((x, y), z0, (a.length * 0.7, a.width * 0.7, legs), yaw, Material(PED, 0, (0.12, 0.12, 0.16), 0.2))
            b.box((x, y), z0 + legs, (a.length, a.width, a.height * 0.4), yaw, cloth)
            hr = a.height * 0.065
            b.sphere((x, y, z0 + a.height - hr), (hr, hr, hr), skin)
    return b.build()


@functools.lru_cache(maxsize=8)
def layout(seed: int) -> Layout:
    """The street of ``seed`` (cached: the static mesh is built once per seed)."""
    rng = sample_rng(int(seed), SCENE_LAYOUT_INDEX, "scene")
    kappa = 0.0 if rng.uniform() < 0.4 else float(rng.uniform(-1 / 220, 1 / 220))
    lanes = int(rng.integers(1, 3))
    lane_w = float(rng.uniform(3.1, 3.6))
    park_w = 2.3 if rng.uniform() < 0.7 else 0.0
    elev, azim = np.radians(rng.uniform(25, 65)), rng.uniform(-np.pi, np.pi)
    sun = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    haze = rng.uniform(0.0, 0.25)
    lay = Layout(
        seed=int(seed), kappa=kappa, lane_w=lane_w, lanes=lanes, park_w=park_w, walk_w=float(rng.uniform(2.2, 4.0)),
        kerb_h=float(rng.uniform(0.12, 0.18)), ego_l=-0.5 * lane_w,  # the inner lane on the right
        ego_speed=float(rng.uniform(4.0, 9.0)), sun=sun,
        sky_top=np.array([0.25, 0.45, 0.85]) * (1 - haze) + haze * 0.7,
        sky_horizon=np.array([0.75, 0.82, 0.92]) * (1 - haze) + haze * 0.8,
        static=Mesh(*(np.zeros(0),) * 7), agents=[],
    )
    lay.static = _static_mesh(lay, rng)
    lay.agents = _agents(lay, rng)
    return lay
