# Parameters of map_optimizer_node (node super4dr_map_optimizer). Names mirror super4dr_ros.config.MapNodeConfig.
# Use: map_optimizer_node --ros-args --params-file config/map_optimizer.yaml
# Extrinsics (extrinsics.base_radar, extrinsics.radar_camera: x y z qx qy qz qw) come from the platform's file,
# e.g. a recording's extrinsics.yaml, given as a second --params-file.
super4dr_map_optimizer:
  ros__parameters:
    frames:
      odom: odom                    # the frame of the odometry, the spool and the published map
    input:
      qos: sensor_data              # sensor_data (best effort) or reliable (lossless bag replay)
      image_transport: both         # raw (camera/image_raw), compressed (camera/image_raw/compressed) or both
    keyframes:
      min_distance_m: 1.0           # an image becomes a keyframe after this much motion,
      min_angle_deg: 10.0           # or this much rotation,
      max_interval_s: 2.0           # or this long (0 disables a criterion)
      max_pose_gap_s: 0.5           # images and scans in longer odometry gaps are dropped
      min_range_m: 1.0              # radar points kept for the map
      max_range_m: 80.0
      smooth_window_s: 1.0          # an image's pose: the odometry's yaw and x y z fitted by a quadratic over this window (0: off)
    spool_dir: $ROS_HOME/super4dr/map_optimizer/spool  # keyframes + scans land here as they arrive; a restart resumes it
    spool_max_bytes: 2000000000          # the spool's bound: past it the oldest scans go, then the oldest keyframes
    output_dir: $ROS_HOME/super4dr/map_optimizer  # each ~/optimize call writes job_<n>/ here
    map_voxel_m: 0.3
    max_keyframes: 0                # keyframes handed to a job, evenly picked (0: all)
    status_period_s: 1.0            # ~/status (diagnostic_msgs/DiagnosticArray) period
    optimizer:
      iterations: 1500
      strategy: radar               # radar (the paper's modules) or vanilla (3DGS)
      backend: numba                # numba (CPU), torch (reference), gsplat (CUDA, when installed)
      width: 320                    # render width; images are downscaled to it
      coarse_to_fine:               # the first iterations at a coarser width (cheaper; the map's layout needs no detail)
        width: 160                  # 0, or not below the render width: off
        fraction: 0.8               # of the iterations
      max_gaussians: 300000
      modules:
        ground_completion: true
        nb_pruning: true
        ga_densification: true
        sky_decoupling: true
        depth_normal_loss: true
        multiview: true
      poses:                        # keyframe pose refinement: a per-keyframe SE(3) correction learned with the map
        enabled: true               # refined poses land beside the map (keyframe_poses_refined.tum)
        start_iter: 100             # frozen before: the gaussians settle on the odometry's poses first
        lr_rotation: 0.001          # rad per Adam step
        lr_translation: 0.0         # scene scale per Adam step (0: the odometry's translation kept)
        final_lr_fraction: 1.0      # the rates decay to this fraction by the end of the run (1: constant)
        reg_weight: 0.01            # pull toward the odometry's pose
      heldout_align:                # held-out views' poses aligned to their images (map frozen) for the *_aligned metrics
        iterations: 30              # Adam steps per held-out view (0: off; metrics at the given poses are always there)
        lr_rotation: 0.001
        lr_translation: 0.001
        width: 160                  # coarse to fine: the first steps at this width (0: the render width throughout),
        fine_iterations: 10         # the last ones at the render width
      priors:
        depth_model: ""             # local Depth Anything V2 folder ("" = radar-geometry fallback)
        sky_model: ""               # local segmentation folder ("" = heuristic)
        normal_model: ""            # TorchScript file ("" = normals from the depth prior)
