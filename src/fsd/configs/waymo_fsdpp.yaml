# Waymo FSD++ (paper Sec. 4), the authors' release settings: configs/fsdpp/fsdpp_waymoD1_1x_7f_6base.py.
# Seven frames: residual points of the current sweep against 5 base frames, skeleton points cropped from the
# previous 6 steps' predictions (enlarged 1 m, at most 128 random points per box), residual points re-used up
# to age 1. The model is the waymo preset's FSD with: 0.2 m voxels (grid 32 x 800 x 800), a sixth input
# channel "time" (0 for current residual points, -k/10 for points of frame -k), segmentation thresholds
# 0.5 / 0.25 / 0.15, warm-up top-k 1200 / 400 / 400, 3 SIR2 blocks without dropout, 512 sampled RoIs per
# sample. Training: 5 % of the input points dropped at random, copy-paste, lr base 3e-5.
# Needs offline predictions of a trained FSD on the training split (temporal.offline_predictions, written by
# `fsd predict waymo --ckpt ...`) and, for `fsd stream`, the seeding FSD (temporal.seed_checkpoint).
# Every input channel is averaged per 0.05 m voxel before voxelization, in training and test, after the
# temporal input is built (the release's segmentor voxel_downsampling_size; model.input_voxel_size).
data:
  root: data/waymo
  train_split: training
  val_split: validation
  point_range: [-74.88, -74.88, -2.0, 74.88, 74.88, 4.0]
  augment:
    flip_x: 0.5
    flip_y: 0.5
    rotation: [-0.78539816, 0.78539816]
    scaling: [0.95, 1.05]
    translation_std: [0.0, 0.0, 0.2]
    point_dropout: 0.05
  copy_paste:
    enabled: true
    sample_counts: {Vehicle: 5, Pedestrian: 5, Cyclist: 1}  # P's sample_groups (W: Cyclist 3)
    min_points: 5
    multi_sweep: true
model:
  class_names: [Vehicle, Pedestrian, Cyclist]
  point_channels: [x, y, z, intensity, elongation, time]
  tanh_channels: [intensity, elongation]
  point_range: [-80.0, -80.0, -2.0, 80.0, 80.0, 4.0]
  variant: fsd
  input_voxel_size: [0.05, 0.05, 0.05]
  encoder:
    kind: unet
    voxel_size: [0.2, 0.2, 0.2]
  grouping:
    score_thresholds: {Vehicle: 0.5, Pedestrian: 0.25, Cyclist: 0.15}
    warmup_topk: {Vehicle: 1200, Pedestrian: 400, Cyclist: 400}
    vote_voxel_sizes: {Vehicle: 0.3, Pedestrian: 0.05, Cyclist: 0.2}
    connect_dists: {Vehicle: 0.6, Pedestrian: 0.1, Cyclist: 0.4}
  gc:
    assign_iou: {Vehicle: 0.45, Pedestrian: 0.35, Cyclist: 0.35}
    release_pos_iou: {Vehicle: 0.8, Pedestrian: 0.65, Cyclist: 0.65}
    release_neg_iou: {Vehicle: 0.2, Pedestrian: 0.15, Cyclist: 0.15}
    corner_classes: [Vehicle]
    sir: {num_blocks: 3}
    dropout: 0.0
    rois_per_sample: 512
temporal:
  input: fsdpp
  stream:
    base_frames: 5
    skeleton_frames: 6
    max_age: 1
    cell_size: [0.25, 0.25, 0.4]
    point_channels: [x, y, z, intensity, elongation]
    skeleton: {mode: random, max_points_per_box: 128, enlarge: 1.0}
train:
  epochs: 12
  batch_size: 2
  lr: 3.0e-3               # one-cycle peak: the config's base 3e-5 x 100
  div_factor: 100.0
  final_div_factor: 1000.0
  pct_start: 0.1
  weight_decay: 0.05
  no_decay: norm
  betas: [0.9, 0.999]
  grad_clip: 10.0
  amp: false
  # the release's DisableAugmentationHook: ObjectSample, RandomFlip3D, GlobalRotScaleTrans off in the last epoch
  copy_paste_off_epochs: 1
  augment_off_epochs: 1
eval:
  split: validation
