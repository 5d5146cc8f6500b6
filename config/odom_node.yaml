# Parameters of odom_node (node name super4dr_odometry). Names mirror the core config (super4dr_core.pipeline).
# Use: odom_node --ros-args --params-file config/odom_node.yaml
super4dr_odometry:
  ros__parameters:
    estimator: geometric          # the paper's teacher; a model.path selects 'learned'
    preprocess:
      min_range_m: 1.0
      max_range_m: 100.0
      min_height_m: -3.0          # paper Sec. V: keep points within [-3, 3] m
      max_height_m: 3.0
      min_points: 10              # sparser scans are skipped; the motion model carries the pose
      max_points: 1000            # dense radars: voxel-subsampled to this many for registration and map (0: off)
    registration:
      max_iterations: 10          # accuracy is flat beyond ~6 on VoD; each costs a NN search
      convergence_m: 0.01
      initial_threshold_m: 2.0    # correspondence threshold before the adaptive estimate exists
      min_threshold_m: 0.3
      min_threshold_planar_m: 1.0 # floor for 2-D radars (every z = 0): below it, Doppler-guided scans lose their matches
      max_threshold_m: 3.0
      min_motion_m: 0.1
      threshold_sigmas: 2.0       # threshold = this x RMS motion-model deviation (leave-one-out choice on VoD)
      local_map_scans: 150        # the local map: the last N registered scans
      local_map_points: 80000     # ... and at most this many points, the oldest scans leaving first (0: no bound)
      min_correspondences: 8
      max_rotation_deviation_deg: 10.0  # a result rotated further from the guess is rejected (a flip)
      motion_prior_std: [1.0, 1.0, 0.03, 0.3, 0.3, 3.0]  # x y z m, roll pitch yaw deg per scan; [] = off
      motion_model_std: [1.0, 1.0, 0.3, 2.0, 2.0, 5.0]   # skipped scans: velocity std x y z m/s, roll pitch yaw deg/s
      level_guess: true           # the step's guess turns about z only (roll/pitch rates not extrapolated; geometric mode)
      planar: false               # true: each step's yaw and x, y only (ground vehicles on level ground; VoD:
                                  # r_rel 0.065 -> 0.033 deg/m, t_rel 0.031 -> 0.026 m/m); slopes are then not tracked
    doppler:                      # used only when clouds carry radial velocity
      enabled: true
      inlier_threshold_mps: 0.25
      ransac_iterations: 300      # hypotheses per scan (drawn at once: 300 cost 0.3 ms more than 60 on 5,000 points)
      min_inliers: 8
      min_inlier_ratio: 0.3
      max_residual_rms_mps: 0.2
      dynamic_threshold_mps: 0.5  # points disagreeing more with the ego-motion are movers and dropped
      max_prior_deviation_m: 0.5
      max_acceleration_mps2: 15.0  # Doppler velocities jumping faster than this are rejected (movers)
      max_rejections: 3
      rest_speed_mps: 0.05        # slower (radar frame): at rest, the step's rotation guess is none (0: off)
      seed: 0
    model:                        # the learned estimator (super4dr train); empty path: geometric only
      path: ""
      refine: true                # the network's step guides the scan-to-map registration; false: network alone
      rotation: network           # refined: keep the network's rotation (x, y from the registration) or the registration's
      tilt: network               # rotation network: roll/pitch/height from the network (planar: level) or registration
      yaw: registration           # with rotation network: the step's yaw from the registration (its heading) or the network
      step_std: [0.05, 0.05, 0.05, 0.1, 0.1, 0.2]   # network alone: per-step std x y z (m) roll pitch yaw (deg)
      threads: 1                  # torch threads; one is fastest for a 256-point pair
    fields:
      x: x
      y: y
      z: z
      velocity: ""                # empty: first match of velocity_aliases
      rcs: ""
      velocity_aliases: [v_r, doppler, velocity, vel, radial_velocity, vr, v_radial, rrv, range_rate]
      rcs_aliases: [rcs, RCS, power, intensity, snr, SNR, amplitude]
    frames:
      odom: odom
      base: base_link
    extrinsics:
      base_radar: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]   # T_base_radar: x y z qx qy qz qw
      radar_camera: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0] # T_radar_camera (optical frame), for the map optimizer
      # several radars (input.topics): base_radar_1 .. base_radar_8, each x y z qx qy qz qw (a recording's
      # extrinsics.yaml, e.g. RadarScenes', can be given as a second --params-file)
    map:
      voxel_size_m: 0.3
      max_voxels: 200000          # bounded memory: farthest voxels go first
      publish_period_s: 1.0        # map and path, to subscribers only
      path_max_poses: 2000        # the published path, evenly thinned over the whole run (0: every pose)
    output:
      dir: $ROS_HOME/super4dr/odometry  # ~/save_map writes map.ply, trajectory.tum, config.yaml here
    input:
      qos: sensor_data            # best effort (matches any driver); 'reliable' for lossless bag replay
      topics: []                  # several radars: one topic each, e.g. [/radar_2/points, /radar_3/points]
      extrinsics: []              # their extrinsics by name, e.g. [base_radar_2, base_radar_3] (default _1 .. _K)
    heap_trim_period_s: 1.0       # free heap pages back to the system this often (glibc malloc_trim; 0: off)
    heap_trim_growth_mb: 16.0     # trim only when the RSS grew this much since the last trim (0: every period)
