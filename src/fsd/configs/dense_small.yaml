# Small CenterPoint-Voxel baseline for CPU (fsd.models.dense.small_dense_config("centerpoint")): the widths of
# small.yaml's FSD (VFE 16/32, sparse stages 16/32/64 at 0.3 m voxels), BEV stride 4 (1.2 m cells), a 64/128
# SECOND neck and 32-channel centre heads. `fsd train dense_small`; SST_center:
# `--set architecture=sst_center --set dense.variant=sst_center --set dense.voxel_size=[0.3,0.3,6.0]
#  --set dense.bev_stride=1`.
architecture: centerpoint
data:
  root: ""
  train_split: train
  val_split: val
  # as small.yaml
  drop_nlz_points: false
  drop_empty_boxes: false
  skip_empty_samples: false
  point_range: [-51.2, -51.2, -3.0, 51.2, 51.2, 3.0]
  augment:
    flip_x: 0.5
    flip_y: 0.5
    rotation: [-0.78539816, 0.78539816]
    scaling: [0.95, 1.05]
    translation_std: [0.0, 0.0, 0.1]
  copy_paste:
    enabled: true
    sample_counts: {Vehicle: 3, Pedestrian: 3, Cyclist: 2}
    min_points: 5
    count_rule: add  # as small.yaml
model:  # the data pipeline reads the class list and point channels from here
  class_names: [Vehicle, Pedestrian, Cyclist]
  point_channels: [x, y, z, intensity]
  tanh_channels: []
dense:
  class_names: [Vehicle, Pedestrian, Cyclist]
  point_channels: [x, y, z, intensity]
  tanh_channels: []
  point_range: [-51.2, -51.2, -3.0, 51.2, 51.2, 3.0]
  variant: centerpoint
  voxel_size: [0.3, 0.3, 0.3]
  bev_stride: 4
  vfe: {channels: [16, 32], norm_momentum: 0.1}
  encoder: {stage_channels: [16, 32, 64], stage_blocks: [1, 2, 2]}
  sst: {d_model: 32, num_heads: 4, num_layers: 2, ffn_channels: 64, out_channels: 32, projections: true}
  neck: {channels: [64, 128], layers: [2, 2], up_channels: [64, 64]}
  head: {shared_channels: 32, head_channels: 32}
train:
  epochs: 4
  batch_size: 2
  lr: 3.0e-3
  div_factor: 10.0
  final_div_factor: 100.0
  pct_start: 0.15
  weight_decay: 0.01
  grad_clip: 10.0
  log_every: 10
  ckpt_every: 100
  device: auto
  augment_off_epochs: 0  # as small.yaml
eval:
  split: val
