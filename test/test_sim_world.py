"""The simulated world: ray casting (against brute force and analytic hits), roads, motion, scenes."""

from __future__ import annotations

import numpy as np
import pytest

from super4dr_core.errors import ConfigError
from super4dr_core.sim import _raycast
from super4dr_core.sim.config import SimConfig
from super4dr_core.sim.motion import MotionConfig
from super4dr_core.sim.rays import PinholeGrid, SphericalGrid, cast
from super4dr_core.sim.scenes import SCENES, make_scene
from super4dr_core.sim.simulator import R_BODY_OPTICAL, Simulator
from super4dr_core.sim.world import GROUND, SKY, MaterialId, Polyline, WorldBuilder, box, cylinder, ellipsoid


def _toy_world():
    b = WorldBuilder()
    b.add([box((10.0, 0.0, 1.0), 0.3, (2.0, 2.0, 2.0), MaterialId.BRICK, (1, 0, 0))])
    b.add([cylinder((8.0, 3.0, 1.5), 0.5, 3.0, MaterialId.METAL, (1, 1, 1))])
    b.add([ellipsoid((12.0, -3.0, 4.0), 2.0, 1.5, MaterialId.FOLIAGE, (0, 1, 0))])
    from super4dr_core.sim.world import Roads

    return b.build("toy", Roads(), Polyline([[0.0, 0.0], [1.0, 0.0]]))


def _camera_pose(x, y, z):
    T = np.eye(4)
    T[:3, :3] = R_BODY_OPTICAL
    T[:3, 3] = [x, y, z]
    return T


def test_analytic_hits_of_box_cylinder_ellipsoid():
    world = _toy_world()
    grid = SphericalGrid(np.radians([0.0, np.degrees(np.arctan2(3.0, 8.0)), np.degrees(np.arctan2(-3.0, 12.0))]),
                         np.radians([-10.0, 0.0, 10.0]))
    T = np.eye(4)
    T[2, 3] = 1.0
    hits = cast(T, grid, world.static, 100.0)
    # centre row (elevation 0): the box face along x, the cylinder side, the ellipsoid (at z=1 it misses: sky)
    box_t = hits.t[1, 0]
    # the rotated box's face: distance to the slab along x through the centre line of a yawed square
    assert hits.index[1, 0] == 0 and 8.9 < box_t < 9.0
    assert np.allclose(hits.normal[1, 0], [-np.cos(0.3), -np.sin(0.3), 0.0], atol=1e-9)
    assert hits.index[1, 1] == 1 and np.isclose(hits.t[1, 1], np.hypot(8.0, 3.0) - 0.5, atol=1e-9)
    assert hits.index[0, 0] == GROUND and np.isclose(hits.point[0, 0, 2], 0.0, atol=1e-9)
    assert hits.index[1, 2] == SKY and hits.t[1, 2] == 100.0


def test_culled_cast_equals_brute_force():
    """Screen rectangles only skip work: the same hits as casting every ray against every primitive."""
    sim = Simulator(SimConfig(scene="street", seconds=3.0, seed=4))
    prims = sim.world.primitives(1.0)
    K = np.array([[80.0, 0, 80], [0, 80, 60], [0, 0, 1]])
    for grid, T in ((PinholeGrid(K, 160, 120), sim.T_world_base(1.0) @ sim.T_base_camera),
                    (SphericalGrid.from_fov(120, 1.0, -12, 12, 2.0), sim.T_world_base(1.0) @ sim.T_base_radar),
                    (SphericalGrid.from_fov(360, 2.0, -25, 20, 3.0), sim.T_world_base(1.0))):
        fast = cast(T, grid, prims, 80.0)
        dirs = np.ascontiguousarray(grid.directions() @ T[:3, :3].T)
        full = np.tile([0, dirs.shape[0], 0, dirs.shape[1]], (len(prims), 1)).astype(np.int64)
        t, hit, _ = _raycast.cast(T[:3, 3].copy(), dirs, full, prims.kind, prims.center, np.cos(prims.yaw),
                                  np.sin(prims.yaw), prims.half, 80.0, True)
        assert np.array_equal(fast.index, hit)
        assert np.allclose(fast.t, t)


def test_polyline_arc_length_offset_and_wrap():
    line = Polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]))
    assert line.length == 20.0
    p, t = line.at(15.0)
    assert np.allclose(p, [10.0, 5.0]) and np.allclose(t, [0.0, 1.0])
    left = line.offset(1.0)
    assert np.allclose(left.xy[0], [0.0, 1.0])
    loop = Polyline(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]), closed=True)
    assert loop.length == 40.0 and np.allclose(loop.at(41.0)[0], [1.0, 0.0])


def test_motion_is_smooth_varies_speed_and_stops():
    sim = Simulator(SimConfig(scene="street", seconds=30.0))
    t = np.arange(0.0, 30.0, 0.01)
    v = sim.motion.speed(t)
    assert v.max() == pytest.approx(12.0, abs=0.3) and v.min() < 0.05  # up to 12 m/s, one full stop
    assert np.abs(np.diff(v) / 0.01).max() <= 3.0 + 1e-6  # bounded acceleration
    T = sim.T_world_base(t)
    step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    assert np.allclose(step, 0.5 * (v[1:] + v[:-1]) * 0.01, atol=2e-3)  # positions integrate the speed
    from scipy.spatial.transform import Rotation

    ypr = Rotation.from_matrix(T[:, :3, :3]).as_euler("ZYX", degrees=True)
    assert np.ptp(ypr[:, 0]) > 5.0  # turns
    assert 0.05 < np.abs(ypr[:, 1]).max() < 3.0 and 0.05 < np.abs(ypr[:, 2]).max() < 3.0  # pitch, roll
    # the twist in base_link agrees with finite differences of the poses
    v_body, _ = sim.body_twist(10.0)
    assert v_body[0] == pytest.approx(sim.motion.speed(10.0), abs=0.02) and abs(v_body[1]) < 0.05
    # also at the first instant (a central difference across t = 0 read half the speed there)
    v_start, _ = sim.body_twist(0.0)
    assert v_start[0] == pytest.approx(sim.motion.speed(0.0), abs=0.02) and sim.motion.speed(0.0) > 1.0


def test_handheld_walks_slowly_with_sway():
    sim = Simulator(SimConfig(scene="campus", seconds=10.0, trajectory=MotionConfig(platform="handheld")))
    v = sim.motion.speed(np.arange(0.0, 10.0, 0.1))
    assert 0.9 < v.min() and v.max() < 1.8
    assert sim.T_base_radar[2, 3] > 1.0  # carried at chest height


@pytest.mark.parametrize("name", sorted(SCENES))
def test_every_scene_has_structure_movers_and_a_route(name):
    world, info = make_scene(name, seed=3, needed_route_m=400.0)
    assert len(world.static) > 100 and len(world.movers) >= 3
    kinds = set(world.static.material.tolist())
    assert {int(MaterialId.CONCRETE), int(MaterialId.FOLIAGE), int(MaterialId.METAL), int(MaterialId.CAR)} <= kinds
    assert world.route.length > 300.0 and 0 < info.speed_limit_mps <= 13.0
    a, b = make_scene(name, 3, 400.0)[0], make_scene(name, 4, 400.0)[0]
    assert np.array_equal(a.static.center, world.static.center) and not np.array_equal(a.static.center[:20],
                                                                                        b.static.center[:20])


def test_unknown_scene_and_bad_config_are_config_errors():
    with pytest.raises(ConfigError, match="known scenes"):
        Simulator(SimConfig(scene="moon"))
    with pytest.raises(ConfigError, match="platform"):
        Simulator(SimConfig(trajectory=MotionConfig(platform="boat")))
