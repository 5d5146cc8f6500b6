"""Simulated worlds.

`Simulator` (simulator.py): named scenes (street, campus, parking, random) of buildings, trees, poles, parked and
moving cars, pedestrians; a vehicle or handheld platform; a 4D radar (sparse, noisy, few ground returns, narrow
vertical field of view, ghosts, clutter, Doppler and RCS) and a ray-cast camera (RGB or thermal, depth, normals,
sky mask); a LiDAR-like reference map; all deterministic from a seed. `record` (record.py) writes it as a rosbag2
with ground truth (`super4dr simulate`).

`simple_world`: a small point-sampled street with a known trajectory, for fast unit tests.
"""
