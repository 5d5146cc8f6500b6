"""Record a simulated sequence as a rosbag2 (MCAP) with its ground truth beside the bag's files.

Layout of `out/` (a rosbag2 directory: `ros2 bag play out/`, `super4dr odometry out/` read it as it is):
  metadata.yaml, out_0.mcap   /radar/points (PointCloud2 x y z v_r rcs), /camera/image_raw (Image rgb8, mono8
                              when thermal), /camera/camera_info, /ground_truth/odom (odom -> base_link at every
                              radar and camera stamp), /tf_static (base_link -> radar, base_link -> camera)
  reference_map.ply           the static world as a survey LiDAR maps it (odom frame)
  ground_truth.tum            the ground-truth trajectory (odom -> base_link)
  extrinsics.yaml             a ROS params file: extrinsics.base_radar, extrinsics.radar_camera
  simulation.yaml             the simulator config and version that made it (written last: the recording is
                              complete when it exists)
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from msg_adapters import (
    RosbagsFactory,
    build_odometry,
    build_tf_message,
    intrinsics_to_camera_info,
    numpy_to_image,
    scan_to_pointcloud2,
)
from msg_adapters.image import CameraIntrinsics
from super4dr_core import __version__
from super4dr_core.config import to_dict
from super4dr_core.errors import BagError
from super4dr_core.io.bags import BagWriter
from super4dr_core.io.ply import write_points_ply
from super4dr_core.io.trajectory_files import write_tum
from super4dr_core.sim.config import SimConfig
from super4dr_core.sim.simulator import Simulator

__all__ = ["RADAR_TOPIC", "Recording", "cached_recording", "extrinsics_params", "record", "simulation_digest"]

RADAR_TOPIC = "/radar/points"
IMAGE_TOPIC = "/camera/image_raw"
INFO_TOPIC = "/camera/camera_info"
GT_TOPIC = "/ground_truth/odom"
SIM_VERSION = 2  # bump when the simulator's output changes (invalidates cached recordings)


@dataclass
class Recording:
    path: Path
    scans: int
    images: int
    reference_points: int
    seconds: float  # simulated duration
    elapsed_s: float  # wall time to generate


def extrinsics_params(sim: Simulator) -> str:
    """The extrinsics as a ROS 2 params file for every node (`--params-file`; `super4dr odometry --config`)."""
    return (
        "# Extrinsics of the simulated platform, x y z qx qy qz qw.\n"
        "# base_radar: T_base_link_radar; radar_camera: T_radar_camera (camera = optical frame).\n"
        "/**:\n  ros__parameters:\n    extrinsics:\n"
        + "".join(f"      {name}: {json.dumps(values)}\n" for name, values in sim.extrinsics().items())
    )


def record(config: SimConfig, out: str | Path, *, progress: bool = False) -> Recording:
    """Simulate `config` and write the recording folder `out` (which must not exist)."""
    start = time.perf_counter()
    out = Path(out)
    if out.exists():
        raise BagError(f"output recording already exists: {out}")
    sim = Simulator(config)
    gt = sim.ground_truth()
    events = sorted([(int(s), 0, k) for k, s in enumerate(sim.radar_stamps_ns)]
                    + [(int(s), 1, k) for k, s in enumerate(sim.camera_stamps_ns)])
    K = sim.camera.K
    intr = CameraIntrinsics(width=config.camera.width, height=config.camera.height, K=K, D=np.zeros(5),
                            distortion_model="plumb_bob", P=np.hstack([K, np.zeros((3, 1))]), frame_id="camera")
    gt_index = {int(s): i for i, s in enumerate(gt.stamps_ns)}
    with BagWriter(out) as writer:
        f = RosbagsFactory(writer.typestore)
        writer.write("/tf_static", build_tf_message([(sim.T_base_radar, "base_link", "radar"),
                                                      (sim.T_base_camera, "base_link", "camera")],
                                                     sim.start_ns, f), sim.start_ns)
        last_gt = None
        for stamp, kind, k in tqdm(events, desc="simulate", unit="msg", disable=not progress):
            if stamp != last_gt:
                t = (stamp - sim.start_ns) * 1e-9
                v, w = sim.body_twist(t)
                writer.write(GT_TOPIC, build_odometry(gt.poses[gt_index[stamp]], stamp, "odom", "base_link", f,
                                                      linear_velocity=v, angular_velocity=w), stamp)
                last_gt = stamp
            if kind == 0:
                writer.write(RADAR_TOPIC, scan_to_pointcloud2(sim.radar_scan(k).scan, f), stamp)
            else:
                frame = sim.camera_frame(k)
                writer.write(IMAGE_TOPIC, numpy_to_image(frame.image, sim.camera.encoding, stamp, "camera", f), stamp)
                writer.write(INFO_TOPIC, intrinsics_to_camera_info(intr, stamp, f), stamp)
    reference = sim.reference_map()
    write_points_ply(out / "reference_map.ply", reference)
    write_tum(gt, out / "ground_truth.tum")
    (out / "extrinsics.yaml").write_text(extrinsics_params(sim))

    meta = {"super4dr_version": __version__, "sim_version": SIM_VERSION, "config": to_dict(config)}
    (out / "simulation.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
    return Recording(out, len(sim.radar_times), len(sim.camera_times), len(reference), config.seconds,
                     time.perf_counter() - start)


def simulation_digest(config: SimConfig, **extra) -> str:
    """A short hash of `config`, the package and simulator versions and `extra` (JSON values): the key of a cached
    simulation, which changes whenever what it would simulate does."""
    key = json.dumps({"v": __version__, "sim": SIM_VERSION, "config": to_dict(config), **extra}, sort_keys=True)
    return hashlib.sha1(key.encode()).hexdigest()[:10]


def cached_recording(cache_dir: str | Path, config: SimConfig, *, progress: bool = False) -> tuple[Path, bool]:
    """The recording of `config` under cache_dir, generated on first use: (path, True when it was reused).

    Keyed by scene, seed and a hash of the config and versions; written inside a temporary folder and moved out
    when complete, so an interrupted run never leaves a half recording behind (and the bag inside is named after
    the recording, `<name>.mcap`: the writer names it after its folder).
    """
    path = Path(cache_dir) / f"sim_{config.scene}_seed{config.seed}_{simulation_digest(config)}"
    if (path / "simulation.yaml").exists():
        return path, True
    tmp = path.with_name(path.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.rmtree(path, ignore_errors=True)
    tmp.mkdir(parents=True)
    record(config, tmp / path.name, progress=progress)
    (tmp / path.name).rename(path)
    tmp.rmdir()
    return path, False
