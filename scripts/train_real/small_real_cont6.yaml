name: small_real_cont6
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
  fs_correlation: true
  feature_stride: 4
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
  - 10
  - 11
  test_sequences: []
  cameras:
  - 2
  - 3
  seed: 0
  focal_px: 180.0
  rig_train_frames:
  - kitti_raw_2011_09_26:0-19
  - nuscenes_scene-0523:0-29
stage1_epochs: 2
stage2_epochs: 2
batch_size: 2
steps_per_epoch: 500
stage2_steps_per_epoch: 400
lr: 0.0001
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
fs_level_bias: 1.5
fs_expected_weight: 0.5
fs_train_backbone: false
fs_backbone_lr_scale: 0.3
fs_stage1_weight: 0.1
real_fraction: 0.7
num_workers: 0
cache_frames: true
seed: 7
checkpoint_every: 25
device: auto
