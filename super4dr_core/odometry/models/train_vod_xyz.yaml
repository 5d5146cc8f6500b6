# Training config of the shipped checkpoint vod_xyz.pt (see MODEL_CARD.md for the command and its numbers).
epochs: 1
batch_size: 8
segment_length: 5
segment_stride: 2
lr: 0.0001              # 1e-3 (the paper) pulled the soft-ICP start off in every run here; see MODEL_CARD.md
lr_decay: 0.9
translation_aug_m: 1.0
reverse_prob: 0.5
seed: 0
threads: 2
network:
  n_points: 256
  use_features: false   # the shared VoD bags carry xyz only
  use_clusters: true
  width: 24
  target_scans: 10      # scan-to-submap: the last 10 scans, posed by the geometric odometry (training) or by
                        # the network's own steps (inference)
  target_points: 1024
losses:
  teacher: odometry     # L_tg from the geometric scan-to-map odometry of each training bag (no labels)
