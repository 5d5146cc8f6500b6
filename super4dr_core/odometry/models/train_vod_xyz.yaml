# Training config for a VoD checkpoint (super4dr train --config this file --bag ...); none is shipped yet.
epochs: 20
batch_size: 8
segment_length: 5
segment_stride: 2
lr: 0.001
lr_decay: 0.9
translation_aug_m: 1.0
reverse_prob: 0.5
seed: 0
threads: 2
network:
  n_points: 256
  use_features: false   # the shared VoD bags carry xyz only
  use_clusters: true
  width: 32
losses:
  teacher: odometry     # L_tg from the geometric scan-to-map odometry of each training bag (no labels)
