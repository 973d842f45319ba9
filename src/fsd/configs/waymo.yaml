# Waymo Open Dataset FSD, the authors' release settings (two stages, sparse U-Net encoder).
# The model section is FSDConfig's defaults (fsd.models.config): voxels 0.25 x 0.25 x 0.2 m, U-Net stages
# 64/64/64/128/256, x/y/z/intensity/elongation with tanh on intensity and elongation, model range +-80 m,
# grouping distances 0.6 / 0.1 / 0.4 m, 3 SIR blocks, group correction with 6 SIR2 blocks.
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
train:
  epochs: 12
  batch_size: 2            # per GPU; the authors train on 8 GPUs (global batch 16)
  lr: 3.0e-3               # one-cycle peak: base 3e-5 x 100
  div_factor: 100.0
  final_div_factor: 1000.0
  pct_start: 0.1
  weight_decay: 0.05
  grad_clip: 10.0
  amp: true
  copy_paste_off_epochs: 1
eval:
  split: validation
