# Distillation from a non-causal teacher (issue 18; not the shipped checkpoint's recipe, see MODEL_CARD.md):
# L_tg alone on every step, toward the geometric odometry run forward and backward over each training bag with
# planar (yaw, x, y) steps (no labels). Leave-one-out on the five VoD bags:
#   python bench/bench_odometry_loo.py --config super4dr_core/odometry/models/train_vod_xyz_distill.yaml --seeds 0 1 2
epochs: 1
batch_size: 8
segment_length: 5
segment_stride: 2
lr: 0.0003
lr_decay: 0.9
translation_aug_m: 1.0
reverse_prob: 0.5
seed: 0
threads: 2
network:
  n_points: 256
  use_features: false
  use_clusters: true
  width: 24
  target_scans: 10
  target_points: 1024
teacher:
  smoothing: forward_backward   # non-causal: each step the mean of the forward and the backward run's
  planar: true                  # the planar student's motion: yaw and x, y of each teacher step
losses:
  teacher: odometry
  tg_selection: always          # the teacher on every step (it is better per step than the student: bench_teacher)
  tg_rotation_weight: 10.0      # the rotation's L1 x 10 (a 10 m lever arm: rotation and translation in metres)
  cd: false
  co: false
  ga: false
  fc: false
  cm: false
