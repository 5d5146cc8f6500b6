"""Inputs of the map optimization: keyframes and the radar map from a recording, or from LLFF/COLMAP photos.

A recording (rosbag2 with radar, camera image + camera_info and, for `poses="ground_truth"`, an Odometry topic)
gives the radar map (scans accumulated in the odom frame) and keyframes (images every `every` frames, posed by the
trajectory interpolated at each image stamp, through T_base_radar and T_radar_camera).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from super4dr_core.errors import BagError, Super4DRError
from super4dr_core.mapping.gaussians import Keyframe
from super4dr_core.mapping.render import Camera
from super4dr_core.types import Trajectory

__all__ = ["MappingInput", "interpolate_trajectory", "load_llff", "load_recording"]


@dataclass
class MappingInput:
    points: np.ndarray  # (N, 3) the sparse (radar) map, world frame
    keyframes: list[Keyframe]
    reference: np.ndarray | None = None  # (M, 3) a reference map for metrics, when the recording has one
    trajectory: Trajectory | None = None
    fscore_threshold_m: float = 0.3
    source: str = ""
    eval_depth_m: float = 40.0  # map metrics compare maps inside the views up to this depth (scene units)


def interpolate_trajectory(traj: Trajectory, stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses (K, 4, 4) at `stamps_ns` (slerp / linear) and a mask of the stamps inside the trajectory's span."""
    from scipy.spatial.transform import Rotation, Slerp

    s = np.asarray(stamps_ns, np.int64)
    t = (traj.stamps_ns - traj.stamps_ns[0]) * 1e-9
    q = (s - traj.stamps_ns[0]) * 1e-9
    inside = (q >= t[0]) & (q <= t[-1])
    qc = np.clip(q, t[0], t[-1])
    R = Slerp(t, Rotation.from_matrix(traj.poses[:, :3, :3]))(qc).as_matrix()
    p = np.stack([np.interp(qc, t, traj.poses[:, k, 3]) for k in range(3)], 1)
    T = np.tile(np.eye(4), (len(s), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, p
    return T, inside


def load_recording(path: str | Path, *, poses: str = "odometry", config=None, radar_topic: str = "/radar/points",
                   image_topic: str = "/camera/image_raw", info_topic: str = "/camera/camera_info",
                   gt_topic: str = "/ground_truth/odom", every: int = 1, max_keyframes: int = 0,
                   progress: bool = False) -> MappingInput:
    """Radar map and keyframes of a recording. `poses`: "odometry" (the geometric odometry run over the radar
    topic: what a robot has) or "ground_truth" (the Odometry topic `gt_topic`: isolates the mapping)."""
    from tqdm import tqdm

    from msg_adapters.header import stamp_to_ns
    from msg_adapters.image import camera_info_to_intrinsics, compressed_to_numpy, image_to_rgb
    from msg_adapters.pointcloud import pointcloud2_to_scan
    from super4dr_core.config import from_dict, load_yaml
    from super4dr_core.geometry import transform_points
    from super4dr_core.io.bags import BagReader
    from super4dr_core.io.ply import read_points_ply
    from super4dr_core.voxel_map import VoxelMap
    from super4dr_core.pipeline import OdometryPipeline, PipelineConfig

    path = Path(path)
    if poses not in ("odometry", "ground_truth"):
        raise Super4DRError(f"poses must be 'odometry' or 'ground_truth', got '{poses}'")
    if config is None:
        ext = path / "extrinsics.yaml"
        config = load_yaml(PipelineConfig, ext) if ext.exists() else from_dict(PipelineConfig, {})
    T_base_cam = config.extrinsics.T_base_radar() @ config.extrinsics.T_radar_camera()
    images: list[tuple[int, np.ndarray]] = []
    intr = None
    with BagReader(path) as bag:
        names = {t.name for t in bag.topics()}
        if image_topic not in names and image_topic + "/compressed" in names:
            image_topic = image_topic + "/compressed"
        for topic in (radar_topic, image_topic, info_topic):
            bag.topic_type(topic)
        pipeline = OdometryPipeline(config)
        vmap = VoxelMap(config.map.voxel_size_m, config.map.max_voxels)
        gt = Trajectory(*bag.odometry(gt_topic)) if poses == "ground_truth" else None
        static: list[tuple[int, np.ndarray]] = []
        total = bag.count(radar_topic) + bag.count(image_topic)
        k_img = 0
        for m in tqdm(bag.messages([radar_topic, image_topic, info_topic]), total=total, unit="msg",
                      desc="read", disable=not progress):
            if m.topic == radar_topic:
                scan = pointcloud2_to_scan(m.msg, config.fields)
                if gt is None:
                    pipeline.process(scan)
                else:  # the odometry's static points (movers, ghosts removed), placed by the ground truth below
                    static.append((scan.stamp_ns, pipeline.register(scan).step.points_radar))
            elif m.topic == info_topic:
                if intr is None:
                    intr = camera_info_to_intrinsics(m.msg)
            else:
                if k_img % max(every, 1) == 0:
                    img = compressed_to_numpy(m.msg) if m.topic.endswith("compressed") else image_to_rgb(m.msg)
                    images.append((stamp_to_ns(m.msg.header.stamp), img))
                k_img += 1
    if gt is not None and static:
        T_scans = interpolate_trajectory(gt, np.array([st for st, _ in static], np.int64))[0]
        for (_, pts), T in zip(static, T_scans, strict=True):
            vmap.add(transform_points(T @ pipeline.T_base_radar, pts), T[:3, 3])
    traj = gt if gt is not None else pipeline.trajectory()
    points = vmap.points() if gt is not None else pipeline.map.points()
    if intr is None:
        raise BagError(f"no {info_topic} message in {path}: the camera intrinsics are unknown")
    if not images:
        raise BagError(f"no images on {image_topic} in {path}")
    stamps = np.array([s for s, _ in images], np.int64)
    T_img, inside = interpolate_trajectory(traj, stamps)
    kfs = []
    for (stamp, img), T, ok in zip(images, T_img, inside, strict=True):
        if not ok:
            continue
        img = img if img.ndim == 3 else img[..., None]
        cam = Camera.from_pose(intr.K, T @ T_base_cam, intr.width, intr.height)
        kfs.append(Keyframe(img, cam, int(stamp), f"{stamp}"))
    if max_keyframes and len(kfs) > max_keyframes:
        pick = np.linspace(0, len(kfs) - 1, max_keyframes).round().astype(int)
        kfs = [kfs[i] for i in pick]
    ref = path / "reference_map.ply"
    reference = read_points_ply(ref) if ref.exists() else None
    return MappingInput(points, kfs, reference, traj, 0.3, str(path))


def load_llff(path: str | Path, *, keep_fraction: float = 0.03, noise_fraction: float = 0.01,
              images: str = "images_8", seed: int = 0) -> MappingInput:
    """An LLFF scene (poses_bounds.npy, COLMAP sparse/0) as a radar-like mapping problem: the SfM cloud thinned
    to `keep_fraction` with noise (`noise_fraction` of the scene extent) is the initial map, the full cloud the
    reference; the F-score threshold is 1% of the scene extent, the evaluated depth the scene's far bound."""
    import cv2

    from super4dr_core.io.colmap import read_points3d_binary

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
    return MappingInput(sparse, kfs, xyz, None, 0.01 * extent, str(root), float(pb[:, 16].max()))
