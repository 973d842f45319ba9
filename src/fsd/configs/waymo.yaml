# Waymo Open Dataset FSD, the authors' release settings (configs/fsd/fsd_waymoD1_1x.py; two stages, sparse
# U-Net encoder). The model section is FSDConfig's defaults (fsd.models.config): voxels 0.25 x 0.25 x 0.2 m,
# U-Net 64/64/64/128/256 with the extra input conv and a 32-cell z grid, x/y/z/intensity/elongation with tanh
# on intensity and elongation, model range +-80 m, grouping distances 0.6 / 0.1 / 0.4 m, 3 SIR blocks with
# the raw channels re-fed, per-class heads scoring every group, group correction with 6 SIR2 blocks, the
# release's residual code and a second NMS (0.25) on the refined boxes. Every setting, its release source and
# where fsd differs: docs/model.md ("Settings"); `fsd config show waymo` prints them all.
# Evaluate with `fsd eval waymo --ckpt ...` (Waymo AP/APH at LEVEL_1/2 from the boxes' difficulty) or write
# predictions with `fsd predict waymo --ckpt ... --out preds.parquet` for `fsd metrics waymo`.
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
  point_range: [-80.0, -80.0, -2.0, 80.0, 80.0, 4.0]
  variant: fsd
  # Per-class settings by class name (reordering class_names keeps each class's value).
  grouping:
    score_thresholds: {Vehicle: 0.3, Pedestrian: 0.25, Cyclist: 0.25}
    warmup_topk: {Vehicle: 600, Pedestrian: 200, Cyclist: 200}
    vote_voxel_sizes: {Vehicle: 0.3, Pedestrian: 0.05, Cyclist: 0.2}
    connect_dists: {Vehicle: 0.6, Pedestrian: 0.1, Cyclist: 0.4}
  gc:
    assign_iou: {Vehicle: 0.45, Pedestrian: 0.35, Cyclist: 0.35}
    release_pos_iou: {Vehicle: 0.8, Pedestrian: 0.65, Cyclist: 0.65}
    release_neg_iou: {Vehicle: 0.2, Pedestrian: 0.15, Cyclist: 0.15}
    corner_classes: [Vehicle]
train:
  epochs: 12
  batch_size: 2            # per GPU; the authors train on 8 GPUs (global batch 16)
  lr: 2.0e-3               # one-cycle peak: the config's base 2e-5 (optimizer lr override) x 100
  div_factor: 100.0
  final_div_factor: 1000.0
  pct_start: 0.1
  weight_decay: 0.05
  no_decay: norm           # the release: no weight decay on norm layers only (biases are decayed)
  betas: [0.9, 0.999]
  grad_clip: 10.0
  amp: false               # the release trains in fp32 (its fp16 line is commented out); bf16: amp=true
  # the release's DisableAugmentationHook: ObjectSample, RandomFlip3D, GlobalRotScaleTrans off in the last epoch
  copy_paste_off_epochs: 1
  augment_off_epochs: 1
eval:
  split: validation
