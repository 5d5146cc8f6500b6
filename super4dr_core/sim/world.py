"""The simulated world: ground, static primitives, moving objects, roads; what sensors see at a time t.

Frame: `world`, z up, ground plane z = 0. Primitives are boxes, vertical cylinders and ellipsoids, each rotated by
a yaw about z, each with a material (radar reflectivity and RCS, colour, temperature) and an object id (the ground
is object 0). Moving objects follow a polyline at constant speed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property

import numpy as np

BOX, CYLINDER, ELLIPSOID = 0, 1, 2  # primitive kinds
SKY, GROUND = -1, -2  # hit codes of rays that meet no primitive

__all__ = ["MATERIALS", "Material", "MaterialId", "Mover", "Polyline", "Primitives", "World", "WorldBuilder"]


class MaterialId(IntEnum):
    GROUND = 0
    BRICK = 1
    CONCRETE = 2
    FOLIAGE = 3
    BARK = 4
    METAL = 5
    CAR = 6
    PERSON = 7


@dataclass(frozen=True)
class Material:
    """Radar reflectivity (relative detection weight), RCS (dBsm), temperature (K, thermal mode), base colour."""

    name: str
    reflectivity: float
    rcs_dbsm: float
    temperature_k: float
    color: tuple[float, float, float]


MATERIALS: dict[MaterialId, Material] = {
    MaterialId.GROUND: Material("ground", 0.6, -12.0, 290.0, (0.32, 0.32, 0.33)),
    MaterialId.BRICK: Material("brick", 1.0, 4.0, 288.0, (0.62, 0.33, 0.24)),
    MaterialId.CONCRETE: Material("concrete", 1.0, 3.0, 289.0, (0.72, 0.71, 0.66)),
    MaterialId.FOLIAGE: Material("foliage", 0.25, -6.0, 283.0, (0.22, 0.42, 0.16)),
    MaterialId.BARK: Material("bark", 0.7, 0.0, 285.0, (0.36, 0.25, 0.16)),
    MaterialId.METAL: Material("metal", 2.5, 6.0, 286.0, (0.55, 0.57, 0.6)),
    MaterialId.CAR: Material("car", 1.5, 10.0, 300.0, (0.6, 0.1, 0.1)),
    MaterialId.PERSON: Material("person", 0.5, -3.0, 306.0, (0.25, 0.3, 0.5)),
}


@dataclass
class Primitives:
    """Structure-of-arrays of P primitives (what the ray caster takes)."""

    kind: np.ndarray  # (P,) int32: BOX, CYLINDER, ELLIPSOID
    center: np.ndarray  # (P, 3)
    yaw: np.ndarray  # (P,)
    half: np.ndarray  # (P, 3) half extents (cylinder: r, r, hz; ellipsoid: a, a, c)
    material: np.ndarray  # (P,) int32 MaterialId
    color: np.ndarray  # (P, 3) float in [0, 1]
    object_id: np.ndarray  # (P,) int32, the ground is 0
    velocity: np.ndarray  # (P, 3) world velocity (0 for static)

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    @staticmethod
    def empty() -> Primitives:
        return Primitives(np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)),
                          np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros(0, np.int32), np.zeros((0, 3)))

    @staticmethod
    def concat(parts: list[Primitives]) -> Primitives:
        parts = [p for p in parts if len(p)] or [Primitives.empty()]
        return Primitives(*(np.concatenate([getattr(p, f) for p in parts]) for f in Primitives.__dataclass_fields__))

    def select(self, mask: np.ndarray) -> Primitives:
        return Primitives(*(getattr(self, f)[mask] for f in Primitives.__dataclass_fields__))

    def corners(self) -> np.ndarray:
        """(P, 8, 3) corners of each primitive's oriented bounding box in world."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        local = signs[None] * self.half[:, None, :]
        c, s = np.cos(self.yaw)[:, None], np.sin(self.yaw)[:, None]
        x = c * local[..., 0] - s * local[..., 1]
        y = s * local[..., 0] + c * local[..., 1]
        return np.stack([x, y, local[..., 2]], -1) + self.center[:, None, :]


@dataclass
class Polyline:
    """A 2D path (ground plane) with arc length; closed paths wrap."""

    xy: np.ndarray  # (K, 2)
    closed: bool = False

    def __post_init__(self) -> None:
        self.xy = np.asarray(self.xy, dtype=np.float64)
        pts = np.vstack([self.xy, self.xy[:1]]) if self.closed else self.xy
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self._pts = pts
        self.s = np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Positions (..., 2) and unit tangents (..., 2) at arc lengths s (wrapped when closed, else clipped)."""
        s = np.asarray(s, dtype=np.float64)
        s = np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 2)
        seg = self._pts[i + 1] - self._pts[i]
        ds = (self.s[i + 1] - self.s[i])[..., None]
        a = (s - self.s[i])[..., None] / np.maximum(ds, 1e-12)
        tangent = seg / np.maximum(ds, 1e-12)
        return self._pts[i] + a * seg, tangent

    def offset(self, d: float) -> Polyline:
        """The path shifted by d to its left (negative: right), same vertices."""
        pts = self.xy
        nxt = np.roll(pts, -1, 0) if self.closed else np.vstack([pts[1:], 2 * pts[-1] - pts[-2]])
        prv = np.roll(pts, 1, 0) if self.closed else np.vstack([2 * pts[0] - pts[1], pts[:-1]])
        t = nxt - prv
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        return Polyline(pts + d * np.stack([-t[:, 1], t[:, 0]], 1), self.closed)

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """(S, 4) segment endpoints x0, y0, x1, y1 and (S,) arc length at each segment start."""
        return np.hstack([self._pts[:-1], self._pts[1:]]), self.s[:-1].copy()


@dataclass
class Mover:
    """A moving object: primitives given relative to its own frame, driven along a path at constant speed."""

    local: Primitives  # centers/yaw in the mover frame (x forward)
    path: Polyline
    speed_mps: float
    s0_m: float

    def primitives(self, t: float) -> Primitives:
        (x, y), tangent = self.path.at(self.s0_m + self.speed_mps * t)
        yaw = float(np.arctan2(tangent[1], tangent[0]))
        c, s = np.cos(yaw), np.sin(yaw)
        out = Primitives(*(getattr(self.local, f).copy() for f in Primitives.__dataclass_fields__))
        lc = self.local.center
        out.center = np.stack([x + c * lc[:, 0] - s * lc[:, 1], y + s * lc[:, 0] + c * lc[:, 1], lc[:, 2]], 1)
        out.yaw = self.local.yaw + yaw
        out.velocity = np.tile([self.speed_mps * tangent[0], self.speed_mps * tangent[1], 0.0], (len(out), 1))
        return out


@dataclass
class Roads:
    """Ground markings: road polylines with half widths and lots (rectangles with parking-slot lines)."""

    roads: list[tuple[Polyline, float]] = field(default_factory=list)
    # x0, y0, x1, y1 of each lot, then its rows of bays: row pitch, y of one row, half depth of a row
    lots: list[tuple[float, float, float, float, float, float, float]] = field(default_factory=list)
    slot_width_m: float = 2.6

    @cached_property
    def segment_table(self) -> np.ndarray:
        """(S, 7): x0, y0, x1, y1, half width, arc length at start, road index (what the shader reads)."""
        rows = []
        for i, (line, half) in enumerate(self.roads):
            seg, s0 = line.segments()
            rows.append(np.hstack([seg, np.full((len(seg), 1), half), s0[:, None], np.full((len(seg), 1), i)]))
        return np.vstack(rows) if rows else np.zeros((0, 7))

    @cached_property
    def lot_table(self) -> np.ndarray:
        return np.asarray(self.lots, dtype=np.float64).reshape(-1, 7)


@dataclass
class World:
    """Static primitives, moving objects and ground markings of one scene."""

    name: str
    static: Primitives
    movers: list[Mover]
    roads: Roads
    route: Polyline  # the path the ego platform follows
    n_objects: int

    def primitives(self, t: float, *, dynamic: bool = True) -> Primitives:
        """Everything at time t (static first, then the movers), or the static part only."""
        if not dynamic or not self.movers:
            return self.static
        return Primitives.concat([self.static] + [m.primitives(t) for m in self.movers])


class WorldBuilder:
    """Collects primitives object by object (each call = one object id)."""

    def __init__(self) -> None:
        self._parts: list[Primitives] = []
        self._movers: list[Mover] = []
        self._next_id = 1  # 0 is the ground

    def _prims(self, specs: list[tuple], oid: int) -> Primitives:
        kind, center, yaw, half, mat, color = zip(*specs)
        n = len(specs)
        return Primitives(np.asarray(kind, np.int32), np.asarray(center, np.float64).reshape(n, 3),
                          np.asarray(yaw, np.float64), np.asarray(half, np.float64).reshape(n, 3),
                          np.asarray(mat, np.int32), np.asarray(color, np.float64).reshape(n, 3),
                          np.full(n, oid, np.int32), np.zeros((n, 3)))

    def add(self, specs: list[tuple]) -> int:
        """One static object from (kind, center, yaw, half, material, colour) tuples; returns its id."""
        oid = self._next_id
        self._next_id += 1
        self._parts.append(self._prims(specs, oid))
        return oid

    def add_mover(self, specs: list[tuple], path: Polyline, speed_mps: float, s0_m: float) -> int:
        oid = self._next_id
        self._next_id += 1
        self._movers.append(Mover(self._prims(specs, oid), path, speed_mps, s0_m))
        return oid

    def build(self, name: str, roads: Roads, route: Polyline) -> World:
        return World(name, Primitives.concat(self._parts), self._movers, roads, route, self._next_id)


def box(center, yaw, size, material, color):
    """A box spec with full `size` (sx, sy, sz); center z is its middle."""
    return (BOX, center, yaw, np.asarray(size, np.float64) / 2, int(material), color)


def cylinder(center, radius, height, material, color):
    return (CYLINDER, center, 0.0, (radius, radius, height / 2), int(material), color)


def ellipsoid(center, radius, half_height, material, color):
    return (ELLIPSOID, center, 0.0, (radius, radius, half_height), int(material), color)
