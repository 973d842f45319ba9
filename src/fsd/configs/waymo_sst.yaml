# Waymo FSD_sst (paper Sec. 5, the SST encoder instead of the sparse U-Net), the authors' release settings:
# configs/fsd/fsd_waymoD1_1x_sst_encoder.py. Single-stride sparse attention over 0.32 x 0.32 x 6 m pillars in
# 12 x 12 windows (d_model 128, 8 heads, 4 blocks of 2 shifted layers, FFN 256), VFE 64/64/128, encoder
# output 128, segmentation thresholds 0.5 / 0.25 / 0.25, warm-up 9000 steps then a buffer over 20000, batch 1,
# lr base 1e-5. Group correction as FSD (6 SIR2 blocks).
# The release's SST layer and input layer (SSTInputLayerV2): cosine attention with a learned temperature
# >= 0.01, BatchNorm, the sine position embedding (temperature 1000) and the token drop: windows batched in
# levels of at most 30 / 60 / 100 voxels in training (30 / 60 / 100 / 144 at test), the voxels beyond a
# window's cap dropped at random with their points (the encoder.sst defaults; docs/model.md, "Settings").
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
  copy_paste:
    enabled: true
    sample_counts: {Vehicle: 5, Pedestrian: 5, Cyclist: 3}
    min_points: 5
model:
  class_names: [Vehicle, Pedestrian, Cyclist]
  point_channels: [x, y, z, intensity, elongation]
  tanh_channels: [intensity, elongation]
  point_range: [-74.88, -74.88, -2.0, 74.88, 74.88, 4.0]
  variant: fsd
  encoder:
    kind: sst
    voxel_size: [0.32, 0.32, 6.0]
    vfe: {channels: [64, 64, 128]}
    sst: {d_model: 128, num_heads: 8, num_layers: 8, ffn_channels: 256, window: [12, 12], out_channels: 128}
  grouping:
    score_thresholds: {Vehicle: 0.5, Pedestrian: 0.25, Cyclist: 0.25}
    warmup_topk: {Vehicle: 600, Pedestrian: 200, Cyclist: 200}
    vote_voxel_sizes: {Vehicle: 0.3, Pedestrian: 0.05, Cyclist: 0.2}
    connect_dists: {Vehicle: 0.6, Pedestrian: 0.1, Cyclist: 0.4}
    warmup_iters: 9000
    buffer_decay_iters: 20000
  gc:
    assign_iou: {Vehicle: 0.45, Pedestrian: 0.35, Cyclist: 0.35}
    release_pos_iou: {Vehicle: 0.8, Pedestrian: 0.65, Cyclist: 0.65}
    release_neg_iou: {Vehicle: 0.2, Pedestrian: 0.15, Cyclist: 0.15}
    corner_classes: [Vehicle]
train:
  epochs: 12
  batch_size: 1
  lr: 1.0e-3               # one-cycle peak: the config's base 1e-5 x 100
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
