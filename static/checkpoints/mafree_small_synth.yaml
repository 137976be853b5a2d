name: small_synth
model:
  feat_dim: 32
  image_channels:
  - 16
  - 32
  - 64
  - 96
  point_channels:
  - 32
  - 64
  - 96
  point_ratios:
  - 4
  - 4
  - 4
  knn: 16
  attn_dim: 64
  attn_heads: 4
  attn_layers: 2
  height_scale: 2.0
  fs_channels:
  - 8
  - 16
  - 16
  - 32
  - 32
  - 64
  - 64
  - 64
  - 64
  fs_strides:
  - 2
  - 1
  - 2
  - 1
  - 2
  - 1
  - 1
  - 1
data:
  protocol: paper
  num_points: 8192
  voxel_size: 0.1
  resize: 0.25
  crop:
  - 80
  - 256
  feature_stride: 4
  max_rotation_deg: 180.0
  max_translation_m: 10.0
  calib_rotation_deg: 10.0
  calib_translation_m: 0.5
  min_depth_m: 0.1
  train_sequences:
  - 0
  - 1
  - 2
  - 3
  - 4
  - 5
  - 6
  - 7
  - 8
  - 9
  - 12
  - 13
  - 14
  - 15
  - 16
  - 17
  - 18
  - 19
  - 20
  - 21
  - 22
  - 23
  - 24
  - 25
  - 26
  - 27
  - 28
  - 29
  - 30
  - 31
  - 32
  - 33
  - 34
  - 35
  test_sequences:
  - 10
  - 11
  cameras:
  - 2
  - 3
  seed: 0
stage1_epochs: 2
stage2_epochs: 4
batch_size: 2
steps_per_epoch: 0
stage2_steps_per_epoch: 500
lr: 0.0006
lr_decay: 0.8
lr_step_epochs: 3
weight_decay: 0.0
circle_samples: 256
circle_radius_px: 1.0
circle_gamma: 10.0
circle_delta_p: 0.1
circle_delta_n: 1.4
focal_alpha: 0.25
focal_gamma: 2.0
circle_weight: 1.0
focal_weight: 1.0
fs_schedules:
- paper
- fine
fs_max_candidates: 243
fs_range_jitter: 0.3
num_workers: 0
cache_frames: true
seed: 0
checkpoint_every: 50
device: auto
