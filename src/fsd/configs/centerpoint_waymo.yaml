# CenterPoint-Voxel on Waymo (the dense baseline of the paper's comparisons), CenterPoint's published Waymo
# settings: voxels 0.1 x 0.1 x 0.15 m over +-75.2 m, sparse encoder 16/32/64/128 (stride 8 -> 0.8 m BEV cells),
# SECOND neck 5 + 5 convs of 128 / 256 upsampled to 256 + 256, 64-channel centre heads, one-cycle AdamW.
# `fsd train centerpoint_waymo --data data/waymo`.
architecture: centerpoint
data:
  root: data/waymo
  train_split: training
  val_split: validation
  point_range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0]
  augment:
    flip_x: 0.5
    flip_y: 0.5
    rotation: [-0.78539816, 0.78539816]
    scaling: [0.95, 1.05]
    translation_std: [0.0, 0.0, 0.2]
  copy_paste:
    enabled: true
    sample_counts: {Vehicle: 5, Pedestrian: 5, Cyclist: 3}
    min_points: 5
model:  # the data pipeline reads the class list and point channels from here
  class_names: [Vehicle, Pedestrian, Cyclist]
  point_channels: [x, y, z, intensity, elongation]
  tanh_channels: [intensity, elongation]
dense:
  class_names: [Vehicle, Pedestrian, Cyclist]
  point_channels: [x, y, z, intensity, elongation]
  tanh_channels: [intensity, elongation]
  point_range: [-75.2, -75.2, -2.0, 75.2, 75.2, 4.0]
  variant: centerpoint
  voxel_size: [0.1, 0.1, 0.15]
  bev_stride: 8
  vfe: {channels: [64, 64]}
  encoder: {stage_channels: [16, 32, 64, 128], stage_blocks: [2, 3, 3, 3]}
  neck: {channels: [128, 256], layers: [5, 5], up_channels: [256, 256]}
  head: {shared_channels: 64, head_channels: 64, nms_iou: 0.2, max_per_sample: 500}
train:
  epochs: 36
  batch_size: 2
  lr: 3.0e-3
  div_factor: 10.0
  final_div_factor: 10000.0
  pct_start: 0.4
  weight_decay: 0.01
  grad_clip: 10.0
  amp: true
eval:
  split: validation
