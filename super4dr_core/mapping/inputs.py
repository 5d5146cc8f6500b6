"""Inputs of the map optimization: keyframes and the radar map from a recording, or from LLFF/COLMAP photos.

A recording (rosbag2 with radar, camera image + camera_info and, for `poses="ground_truth"`, an Odometry topic)
goes through what the nodes run: the odometry pipeline (poses, static points) and the keyframe gatherer (each scan
and image posed by the two poses around its stamp, through T_base_radar and T_radar_camera, into a spool), so that
offline and online keyframes are the same (a test). A spool (map_optimizer_node's) loads with `KeyframeSpool.load`.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from msg_adapters.builders import odometry_to_pose
from msg_adapters.header import stamp_to_ns
from msg_adapters.image import camera_info_to_intrinsics, compressed_to_numpy, image_to_rgb
from msg_adapters.pointcloud import pointcloud2_to_scan
from super4dr_core.config import from_dict, load_yaml
from super4dr_core.errors import BagError, Super4DRError
from super4dr_core.eval.trajectory import poses_at
from super4dr_core.io.bags import BagReader
from super4dr_core.io.colmap import read_points3d_binary
from super4dr_core.io.ply import read_reference_map
from super4dr_core.mapping.config import GatherConfig
from super4dr_core.mapping.gather import KeyframeGatherer
from super4dr_core.mapping.gaussians import Keyframe, MappingInput
from super4dr_core.mapping.render import Camera
from super4dr_core.mapping.spool import KeyframeSpool
from super4dr_core.pipeline import OdometryPipeline, PipelineConfig
from super4dr_core.types import Trajectory

__all__ = ["MappingInput", "load_llff", "load_recording", "recording_config"]


def recording_config(path: str | Path, *, planar: bool | None = None) -> PipelineConfig:
    """The pipeline config of a recording folder: its extrinsics.yaml where it has one, else the defaults;
    `planar` (when given) sets `registration.planar` (the planar registration, as `make demo` on its street)."""
    ext = Path(path) / "extrinsics.yaml"
    config = load_yaml(PipelineConfig, ext) if ext.exists() else from_dict(PipelineConfig, {})
    if planar is not None:
        config.registration.planar = planar
    return config


def load_recording(path: str | Path, *, poses: str = "odometry", config=None, radar_topic: str = "/radar/points",
                   image_topic: str = "/camera/image_raw", info_topic: str = "/camera/camera_info",
                   gt_topic: str = "/ground_truth/odom", every: int = 1, max_keyframes: int = 0,
                   keyframes: GatherConfig | None = None, progress: bool = False) -> MappingInput:
    """Radar map and keyframes of a recording, gathered as the nodes gather them: the bag's messages in log-time
    order through the same `OdometryPipeline` as odom_node (its poses and static points) and the same
    `KeyframeGatherer` as map_optimizer_node (a spool in a temporary folder), then read like the node's spool.

    `poses`: "odometry" (the geometric odometry over the radar topic: what a robot has) or "ground_truth" (the
    Odometry topic `gt_topic`: isolates the mapping; not smoothed, `smooth_window_s` is 0 for it). Where the bag
    has `gt_topic`, the keyframes' true camera poses are `reference_poses` (for the pose-refinement metrics; with
    odometry poses they are read, never used).
    `keyframes`: the gatherer's keyframe selection and map range (map_optimizer_node's `keyframes.*`); default every
    `every`-th image and every point the odometry kept."""
    path = Path(path)
    if poses not in ("odometry", "ground_truth"):
        raise Super4DRError(f"poses must be 'odometry' or 'ground_truth', got '{poses}'")
    if config is None:
        config = recording_config(path)
    if keyframes is None:  # every image (all criteria 0) and the odometry's static points at any range
        keyframes = GatherConfig(min_distance_m=0.0, min_angle_deg=0.0, max_interval_s=0.0, min_range_m=0.0,
                                 max_range_m=1e9)
    if poses == "ground_truth":  # true poses are not smoothed
        keyframes = replace(keyframes, smooth_window_s=0.0)
    pipeline = OdometryPipeline(config)
    intr = None
    k_img = 0
    gt_stamps: list[int] = []
    gt_poses: list[np.ndarray] = []
    with BagReader(path) as bag, tempfile.TemporaryDirectory(prefix="super4dr_spool_") as tmp:
        names = {t.name for t in bag.topics()}
        if image_topic not in names and image_topic + "/compressed" in names:
            image_topic = image_topic + "/compressed"
        has_gt = gt_topic in names
        topics = [radar_topic, image_topic, info_topic] + ([gt_topic] if poses == "ground_truth" or has_gt else [])
        for topic in topics:
            bag.topic_type(topic)
        spool = KeyframeSpool(Path(tmp) / "spool", frame_id=config.frames.odom)
        gatherer = KeyframeGatherer(spool, keyframes, pipeline.T_base_radar, config.extrinsics.T_radar_camera())
        total = sum(bag.count(t) for t in topics if t != info_topic)
        for m in tqdm(bag.messages(topics), total=total, unit="msg", desc="read", disable=not progress):
            if m.topic == radar_topic:
                estimate = pipeline.process(pointcloud2_to_scan(m.msg, config.fields))
                if poses == "odometry":
                    gatherer.add_pose(estimate.stamp_ns, estimate.T_odom_base)
                # the odometry's static points (movers and ghosts removed), in the radar frame
                gatherer.add_scan(estimate.stamp_ns, estimate.step.points_radar)
            elif m.topic == gt_topic:
                stamp, T = odometry_to_pose(m.msg)
                gt_stamps.append(stamp)
                gt_poses.append(T)
                if poses == "ground_truth":
                    gatherer.add_pose(stamp, T)
            elif m.topic == info_topic:
                if intr is None:
                    intr = camera_info_to_intrinsics(m.msg)
                    if not gatherer.set_camera(intr.K, intr.width, intr.height):  # adds the image that waited
                        raise BagError(f"{image_topic}: the image before the first camera_info is not "
                                       f"{intr.width}x{intr.height} pixels")
            else:
                if k_img % max(every, 1) == 0:
                    img = compressed_to_numpy(m.msg) if m.topic.endswith("compressed") else image_to_rgb(m.msg)
                    if not gatherer.add_camera_image(stamp_to_ns(m.msg.header.stamp), img):
                        raise BagError(f"{m.topic}: an image of {img.shape[1]}x{img.shape[0]} pixels, camera_info "
                                       f"says {intr.width}x{intr.height}")
                k_img += 1
        if intr is None:
            raise BagError(f"no {info_topic} message in {path}: the camera intrinsics are unknown")
        gatherer.finish()  # the images in the odometry's last half smoothing window
        if not len(spool):
            raise BagError(f"no images on {image_topic} in {path} within the trajectory")
        loaded = spool.load(voxel_size_m=config.map.voxel_size_m, max_keyframes=max_keyframes)
    traj = Trajectory(gt_stamps, gt_poses) if poses == "ground_truth" else pipeline.trajectory()
    ref_poses = poses_at(Trajectory(gt_stamps, gt_poses), [kf.stamp_ns for kf in loaded.keyframes])
    if ref_poses is not None:
        ref_poses = ref_poses @ gatherer.T_base_camera
    return replace(loaded, trajectory=traj, reference=read_reference_map(path), reference_poses=ref_poses,
                   source=str(path))


def load_llff(path: str | Path, *, keep_fraction: float = 0.03, noise_fraction: float = 0.01,
              images: str = "images_8", seed: int = 0) -> MappingInput:
    """An LLFF scene (poses_bounds.npy, COLMAP sparse/0) as a radar-like mapping problem: the SfM cloud thinned
    to `keep_fraction` with noise (`noise_fraction` of the scene extent) is the initial map, the full cloud the
    reference; the F-score threshold is 1% of the scene extent, the evaluated depth the scene's far bound."""
    import cv2  # deferred: OpenCV

    root = Path(path)
    pb = np.load(root / "poses_bounds.npy")
    files = sorted((root / images).glob("*.png")) + sorted((root / images).glob("*.jpg"))
    if len(files) != len(pb):
        raise Super4DRError(f"{root}: {len(files)} images for {len(pb)} poses")
    kfs = []
    for row, f in zip(pb, files, strict=True):
        m = row[:15].reshape(3, 5)
        _, w, focal = m[:, 4]
        img = cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        s = img.shape[1] / w
        K = np.array([[focal * s, 0, img.shape[1] / 2], [0, focal * s, img.shape[0] / 2], [0, 0, 1]])
        down, right, back = m[:, 0], m[:, 1], m[:, 2]  # LLFF columns
        T = np.eye(4)
        T[:3, :3] = np.stack([right, down, -back], 1)  # optical frame: x right, y down, z forward
        T[:3, 3] = m[:, 3]
        kfs.append(Keyframe(img, Camera.from_pose(K, T, img.shape[1], img.shape[0]), len(kfs), f.stem))
    xyz, _ = read_points3d_binary(root / "sparse" / "0" / "points3D.bin")
    lo, hi = np.percentile(xyz, [2, 98], axis=0)
    extent = float(np.linalg.norm(hi - lo))
    rng = np.random.default_rng(seed)
    sparse = xyz[rng.random(len(xyz)) < keep_fraction]
    sparse = sparse + rng.normal(0.0, noise_fraction * extent, sparse.shape)
    return MappingInput(points=sparse, keyframes=kfs, reference=xyz, fscore_threshold_m=0.01 * extent,
                        source=str(root), eval_depth_m=float(pb[:, 16].max()))
