"""Named scenes of the simulated world (`street`, `campus`, `parking`, `random`), each generated from a seed.

A scene is roads, an ego route, static objects placed along the roads (buildings, trees, poles, parked cars,
walls) and moving objects (cars in their lanes, pedestrians on the sidewalks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from super4dr_core.errors import ConfigError
from super4dr_core.sim.world import MaterialId as M
from super4dr_core.sim.world import Polyline, Roads, World, WorldBuilder, box, cylinder, ellipsoid

__all__ = ["SCENES", "SceneInfo", "make_scene"]

LANE_M = 3.5
SIDEWALK_M = 4.5

CAR_COLORS = [(0.7, 0.08, 0.08), (0.1, 0.2, 0.55), (0.85, 0.85, 0.85), (0.1, 0.1, 0.1), (0.5, 0.52, 0.55),
              (0.12, 0.35, 0.18), (0.8, 0.65, 0.1), (0.45, 0.3, 0.2)]
BRICK_TINTS = [(0.62, 0.33, 0.24), (0.55, 0.28, 0.2), (0.7, 0.45, 0.32), (0.5, 0.36, 0.3)]
CONCRETE_TINTS = [(0.75, 0.74, 0.7), (0.66, 0.66, 0.68), (0.8, 0.76, 0.66), (0.6, 0.62, 0.6)]
CLOTHES = [(0.2, 0.25, 0.5), (0.5, 0.15, 0.15), (0.15, 0.15, 0.15), (0.6, 0.55, 0.4), (0.25, 0.45, 0.3)]


@dataclass(frozen=True)
class SceneInfo:
    """What a scene builder returns besides the world: its speed limit for the ego platform."""

    speed_limit_mps: float


def _frame_at(road: Polyline, s: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Point, left normal and heading of the road at arc length s."""
    p, t = road.at(s)
    return p, np.array([-t[1], t[0]]), float(np.arctan2(t[1], t[0]))


def _car(b: WorldBuilder, rng, center_xy, yaw, *, mover: tuple[Polyline, float, float] | None = None) -> int:
    """A car: body + cabin; static at center_xy/yaw, or a mover on (path, speed, s0) (then local coordinates)."""
    length, width = rng.uniform(4.0, 4.9), rng.uniform(1.7, 1.9)
    color = CAR_COLORS[rng.integers(len(CAR_COLORS))]
    if mover is None:
        c, s = np.cos(yaw), np.sin(yaw)
        def at(dx):
            return center_xy[0] + c * dx, center_xy[1] + s * dx
        base_yaw = yaw
    else:
        def at(dx):
            return dx, 0.0
        base_yaw = 0.0
    x0, y0 = at(0.0)
    x1, y1 = at(-0.3)
    specs = [box((x0, y0, 0.55), base_yaw, (length, width, 0.8), M.CAR, color),
             box((x1, y1, 1.2), base_yaw, (length * 0.55, width * 0.92, 0.55), M.CAR, color)]
    if mover is None:
        return b.add(specs)
    return b.add_mover(specs, *mover)


def _person(b: WorldBuilder, rng, path: Polyline, speed: float, s0: float) -> int:
    color = CLOTHES[rng.integers(len(CLOTHES))]
    return b.add_mover([box((0.0, 0.0, 0.85), 0.0, (0.35, 0.5, 1.7), M.PERSON, color)], path, speed, s0)


def _tree(b: WorldBuilder, rng, xy) -> int:
    h_trunk = rng.uniform(2.0, 3.5)
    r_canopy = rng.uniform(1.5, 3.0)
    return b.add([cylinder((xy[0], xy[1], h_trunk / 2), rng.uniform(0.15, 0.3), h_trunk, M.BARK,
                           (0.36, 0.25, 0.16)),
                  ellipsoid((xy[0], xy[1], h_trunk + r_canopy * 0.8), r_canopy, r_canopy * rng.uniform(0.9, 1.4),
                            M.FOLIAGE, (0.2 + 0.1 * rng.random(), 0.38 + 0.12 * rng.random(), 0.14))])


def _pole(b: WorldBuilder, rng, xy) -> int:
    h = rng.uniform(4.0, 7.0)
    return b.add([cylinder((xy[0], xy[1], h / 2), 0.12, h, M.METAL, (0.5, 0.52, 0.55))])


def _building(b: WorldBuilder, rng, xy, yaw, width, depth, height) -> int:
    if rng.random() < 0.5:
        mat, tint = M.BRICK, BRICK_TINTS[rng.integers(len(BRICK_TINTS))]
    else:
        mat, tint = M.CONCRETE, CONCRETE_TINTS[rng.integers(len(CONCRETE_TINTS))]
    return b.add([box((xy[0], xy[1], height / 2), yaw, (width, depth, height), mat, tint)])


def _along(road: Polyline, rng, s_lo: float, s_hi: float, gap: tuple[float, float]) -> list[float]:
    out, s = [], s_lo + rng.uniform(0, gap[1])
    while s < s_hi:
        out.append(s)
        s += rng.uniform(*gap)
    return out


def _roadside(b: WorldBuilder, rng, road: Polyline, half: float, *, s_lo: float, s_hi: float, buildings: float,
              trees: float, poles: float, parked: float, walls: float, max_height: float) -> None:
    """Populate both sides of a road: buildings behind the sidewalk, trees and poles on it, parked cars at the
    curb; densities in [0, 1]."""
    curb = half + SIDEWALK_M
    for side in (-1.0, 1.0):
        s = s_lo + rng.uniform(0, 5)
        while s < s_hi:  # buildings (or walls, or gaps) one after another
            width = rng.uniform(8.0, 22.0)
            p, n, yaw = _frame_at(road, s + width / 2)
            r = rng.random()
            if r < buildings:
                depth = rng.uniform(8.0, 16.0)
                setback = curb + rng.uniform(0.5, 3.0)
                _building(b, rng, p + side * n * (setback + depth / 2), yaw, width, depth,
                          rng.uniform(5.0, max_height))
            elif r < buildings + walls:
                b.add([box((*(p + side * n * (curb + 0.8)), 0.9), yaw, (width, 0.3, rng.uniform(1.2, 2.5)),
                           M.CONCRETE, CONCRETE_TINTS[rng.integers(len(CONCRETE_TINTS))])])
            s += width + rng.uniform(1.0, 8.0)
        for s in _along(road, rng, s_lo, s_hi, (8.0, 14.0)):
            if rng.random() < trees:
                p, n, _ = _frame_at(road, s)
                _tree(b, rng, p + side * n * (half + rng.uniform(2.2, 3.2)))
        for s in _along(road, rng, s_lo, s_hi, (22.0, 32.0)):
            if rng.random() < poles:
                p, n, _ = _frame_at(road, s)
                _pole(b, rng, p + side * n * (half + 0.6))
        if side < 0 and half >= 2 * LANE_M:  # the outer right lane is a parking lane
            for s in _along(road, rng, s_lo, s_hi, (6.0, 9.0)):
                if rng.random() < parked:
                    p, n, yaw = _frame_at(road, s)
                    _car(b, rng, p + side * n * (half - 1.1), yaw + rng.normal(0, 0.03))


def _traffic(b: WorldBuilder, rng, road: Polyline, half: float, n_cars: int, n_people: int) -> None:
    """Oncoming cars, evenly spaced in each lane left of the centre line (one speed per lane, so they never
    overlap), and pedestrians on both sidewalks."""
    n_lanes = int(round(half / LANE_M))
    reversed_road = Polyline(road.xy[::-1].copy(), road.closed)
    per_lane = int(np.ceil(n_cars / n_lanes)) if n_cars else 0
    for k in range(n_lanes):
        lane = reversed_road.offset(-(k + 0.5) * LANE_M)  # left of the road = right of the reversed road
        speed = rng.uniform(5.0, 12.0)
        for i in range(min(per_lane, n_cars - k * per_lane)):
            s0 = (i + rng.uniform(0.0, 0.5)) * lane.length / per_lane
            _car(b, rng, None, 0.0, mover=(lane, speed, s0))
    for i in range(n_people):
        side = 1.0 if i % 2 else -1.0
        path = road.offset(side * (half + rng.uniform(1.0, 1.8)))
        if rng.random() < 0.5:
            path = Polyline(path.xy[::-1].copy(), path.closed)
        _person(b, rng, path, rng.uniform(0.9, 1.8), rng.uniform(0, path.length))


def _wandering_road(rng, length: float, max_turn_deg: float, step: float = 40.0) -> Polyline:
    pts, heading = [np.zeros(2)], 0.0
    for _ in range(int(length / step) + 2):
        heading = np.clip(heading + np.radians(rng.uniform(-max_turn_deg, max_turn_deg)), -0.6, 0.6)
        pts.append(pts[-1] + step * np.array([np.cos(heading), np.sin(heading)]))
    return Polyline(np.array(pts))


def _street(rng, needed_m: float, *, curviness=12.0, buildings=0.75, trees=0.6, poles=0.8, parked=0.5,
            walls=0.1, max_height=24.0, cars=10, people=10) -> tuple[World, SceneInfo]:
    b = WorldBuilder()
    half = 2 * LANE_M
    road = _wandering_road(rng, needed_m + 140.0, curviness)
    ego = -0.5 * LANE_M
    _roadside(b, rng, road, half, s_lo=0.0, s_hi=road.length, buildings=buildings, trees=trees, poles=poles,
              parked=parked, walls=walls, max_height=max_height)
    _traffic(b, rng, road, half, cars, people)
    return b.build("street", Roads([(road, half)]), road.offset(ego)), SceneInfo(13.0)


def _rounded_rect(w: float, h: float, r: float, step: float = 5.0) -> Polyline:
    """Counter-clockwise closed loop centred at the origin, corners of radius r."""
    corners = ((w / 2 - r, -h / 2 + r, -np.pi / 2), (w / 2 - r, h / 2 - r, 0.0), (-w / 2 + r, h / 2 - r, np.pi / 2),
               (-w / 2 + r, -h / 2 + r, np.pi))
    pts = [(cx + r * np.cos(a), cy + r * np.sin(a)) for cx, cy, a0 in corners
           for a in np.linspace(a0, a0 + np.pi / 2, 7)]
    return _densify(np.array(pts), step, closed=True)


def _campus(rng, needed_m: float) -> tuple[World, SceneInfo]:
    b = WorldBuilder()
    half = LANE_M
    road = _rounded_rect(300.0, 180.0, 35.0)
    ego = -0.5 * LANE_M  # counter-clockwise loop, right lane: the outer side
    _roadside(b, rng, road, half, s_lo=0.0, s_hi=road.length - 25.0, buildings=0.45, trees=0.9, poles=0.7,
              parked=0.0, walls=0.25, max_height=18.0)
    for _ in range(6):  # a few large halls on the inner lawn
        x, y = rng.uniform(-90, 90), rng.uniform(-40, 40)
        _building(b, rng, (x, y), rng.uniform(-0.3, 0.3), rng.uniform(15, 30), rng.uniform(10, 20),
                  rng.uniform(8, 16))
    slot = 2.6
    for x in np.arange(-60.0, -20.0, slot):  # a small car park on the inner lawn
        if rng.random() < 0.7:
            _car(b, rng, (x + slot / 2, -70.0), np.pi / 2 + rng.normal(0, 0.05))
    _traffic(b, rng, road, half, 5, 14)
    lot = (-60.0, -74.0, -20.0, -66.0, 26.5, -70.0, 3.0)
    return b.build("campus", Roads([(road, half)], lots=[lot], slot_width_m=slot), road.offset(ego)), SceneInfo(10.0)


def _parking(rng, needed_m: float) -> tuple[World, SceneInfo]:
    b = WorldBuilder()
    lot = (-10.0, -60.0, 130.0, 60.0)
    aisles_y = [-40.0, -13.0, 13.0, 40.0]
    slot = 2.6
    for row_y in (-53.0, -26.5, 0.0, 26.5, 53.0):  # rows of parked cars between the aisles
        for x in np.arange(lot[0] + 5 * slot, lot[2] - 12.0, slot):  # bays start on a slot line
            for dy in (-2.6, 2.6):
                if rng.random() < 0.65:
                    _car(b, rng, (x + slot / 2, row_y + dy), np.pi / 2 + (np.pi if dy < 0 else 0)
                         + rng.normal(0, 0.05))
        for x in np.arange(lot[0] + 20.0, lot[2] - 12.0, 30.0):
            _pole(b, rng, (x, row_y))
    # a mall along one side, walls and trees around the others
    b.add([box((60.0, 85.0, 7.0), 0.0, (150.0, 30.0, 14.0), M.CONCRETE, CONCRETE_TINTS[0])])
    for (x0, y0, x1, y1), out in (((-20.0, -70.0, 140.0, -70.0), (0.0, -1.0)),
                                  ((-20.0, -70.0, -20.0, 68.0), (-1.0, 0.0)),
                                  ((140.0, -70.0, 140.0, 68.0), (1.0, 0.0))):
        length = float(np.hypot(x1 - x0, y1 - y0))
        b.add([box(((x0 + x1) / 2, (y0 + y1) / 2, 1.1), np.arctan2(y1 - y0, x1 - x0), (length, 0.3, 2.2),
                   M.CONCRETE, CONCRETE_TINTS[1])])
        for a in np.arange(0.05, 0.96, 0.08):
            _tree(b, rng, (x0 + a * (x1 - x0) + 3.5 * out[0], y0 + a * (y1 - y0) + 3.5 * out[1]))
    # ego route: a serpentine loop through the aisles
    x_lo, x_hi = lot[0] + 6.0, lot[2] - 6.0
    pts = []
    for i, y in enumerate(aisles_y):
        xs = (x_lo, x_hi) if i % 2 == 0 else (x_hi, x_lo)
        pts += [(xs[0], y), (xs[1], y)]
    pts += [(x_lo - 2.0, aisles_y[-1] - 6.0), (x_lo - 2.0, aisles_y[0] + 6.0)]  # back along the west side
    route = _densify(np.array(pts), 6.0, closed=True)
    perimeter = _densify(np.array([(lot[0] + 2, lot[1] + 2), (lot[2] - 2, lot[1] + 2), (lot[2] - 2, lot[3] - 2),
                                   (lot[0] + 2, lot[3] - 2)]), 6.0, closed=True)
    for _ in range(3):
        _car(b, rng, None, 0.0, mover=(perimeter, rng.uniform(3.0, 7.0), rng.uniform(0, perimeter.length)))
    for _ in range(8):
        y = aisles_y[rng.integers(len(aisles_y))] + rng.choice([-3.0, 3.0])
        path = Polyline(np.array([(lot[0] + 8, y), (lot[2] - 8, y)]))
        _person(b, rng, path, rng.uniform(0.8, 1.5), rng.uniform(0, path.length))
    roads = Roads([(perimeter, 3.0)], lots=[(*lot, 26.5, 0.0, 4.9)], slot_width_m=slot)
    return b.build("parking", roads, route), SceneInfo(7.0)


def _densify(pts: np.ndarray, step: float, *, closed: bool) -> Polyline:
    ring = np.vstack([pts, pts[:1]]) if closed else pts
    out = [ring[0]]
    for p in ring[1:]:
        k = max(int(np.linalg.norm(p - out[-1]) / step), 1)
        start = out[-1]
        out.extend(start + (p - start) * (i / k) for i in range(1, k + 1))
    return Polyline(np.array(out[:-1] if closed else out), closed=closed)


def _random(rng, needed_m: float) -> tuple[World, SceneInfo]:
    world, info = _street(rng, needed_m, curviness=rng.uniform(4, 20), buildings=rng.uniform(0.3, 0.9),
                          trees=rng.uniform(0.2, 1.0), poles=rng.uniform(0.3, 1.0), parked=rng.uniform(0.0, 0.8),
                          walls=rng.uniform(0.0, 0.3), max_height=rng.uniform(8, 30), cars=int(rng.integers(0, 20)),
                          people=int(rng.integers(0, 16)))
    world.name = "random"
    return world, info


SCENES: dict[str, Callable[..., tuple[World, SceneInfo]]] = {
    "street": _street, "campus": _campus, "parking": _parking, "random": _random,
}


def make_scene(name: str, seed: int, needed_route_m: float) -> tuple[World, SceneInfo]:
    """Build scene `name` from `seed`, with an ego route of at least `needed_route_m` (open routes)."""
    if name not in SCENES:
        raise ConfigError(f"unknown scene '{name}'; known scenes: {sorted(SCENES)}")
    return SCENES[name](np.random.default_rng(seed), needed_route_m)
