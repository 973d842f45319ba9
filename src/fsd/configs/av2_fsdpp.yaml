# Argoverse 2 FSD++: the av2 preset's single-stage FSD with the temporal input of the release's Waymo FSD++
# (configs/fsdpp/fsdpp_waymoD1_1x_7f_6base.py: 5 base frames, 6 skeleton frames, max age 1, 128 random
# skeleton points per box enlarged 1 m, 5 % point drop, 0.25 x 0.25 x 0.4 m residual probing cells). The
# release has no AV2 FSD++ config; its Waymo FSD++ changes that carry over are applied here (the "time"
# channel, point drop, multi-sweep copy-paste, and the segmentor's 0.05 m input voxel average of the merged
# frames, model.input_voxel_size). See docs/model.md, "Settings".
# Below: the av2 preset.
# Argoverse 2 FSD, the authors' release settings (single stage: variant nogc).
# 26 competition classes in the authors' 6 groups, in group order:
#   vehicle: REGULAR_VEHICLE
#   pedestrian_like: PEDESTRIAN, BICYCLIST, MOTORCYCLIST, WHEELED_RIDER
#   small_static: BOLLARD, CONSTRUCTION_CONE, SIGN, CONSTRUCTION_BARREL, STOP_SIGN,
#     MOBILE_PEDESTRIAN_CROSSING_SIGN
#   large_vehicle: LARGE_VEHICLE, BUS, BOX_TRUCK, TRUCK, VEHICULAR_TRAILER, TRUCK_CAB, SCHOOL_BUS,
#     ARTICULATED_BUS, MESSAGE_BOARD_TRAILER
#   two_wheeler_device: BICYCLE, MOTORCYCLE, WHEELED_DEVICE, WHEELCHAIR, STROLLER
#   dog: DOG
# Per-class values below repeat their group's value (grouping score thresholds 0.4/0.25/..., vote voxel sizes
# 0.3/0.05/0.08/0.5/0.1/0.08 m, connection distances 0.6/0.1/0.15/1.0/0.2/0.15 m).
# Release: configs/argo2/argo_onestage_12e.py with configs/_base_/datasets/argo2-3d-26class.py.
# The authors' lr is 1e-5 base (x100 peak = 1e-3), batch 1 per GPU on 8 GPUs, 12 epochs, initialised from a
# segmentation-only pretraining (configs/argo2/argo_segmentation_pretrain.py; not reproduced here yet).
# Evaluation: AV2 metrics at max range 200 m.
# Not expressible in FSDConfig yet (docs/model.md, "Settings"): the release's softmax segmentation over 26
# classes + background (cross entropy, background weight 0.1, loss weight 3), the grouping of the six tasks
# and one head per task; here each class has its own sigmoid channel, grouping and head.
data:
  root: data/av2
  train_split: train
  val_split: val
  point_range: [-204.8, -204.8, -3.2, 204.8, 204.8, 3.2]
  augment:
    flip_x: 0.5
    flip_y: 0.5
    rotation: [-0.78539816, 0.78539816]
    scaling: [0.95, 1.05]
    translation_std: [0.0, 0.0, 0.0]   # the release's GlobalRotScaleTrans has no translation here
    point_dropout: 0.05
  # The release's weak copy-paste (argo2-3d-26class.py sample_groups): 1 per class of the vehicle and
  # large-vehicle groups, 2 per class of the others, none of Wheelchair, Dog, Message_board_trailer.
  copy_paste:
    enabled: true
    min_points: 5
    multi_sweep: true
    sample_counts: {REGULAR_VEHICLE: 1, PEDESTRIAN: 2, BICYCLIST: 2, MOTORCYCLIST: 2, WHEELED_RIDER: 2,
      BOLLARD: 2, CONSTRUCTION_CONE: 2, SIGN: 2, CONSTRUCTION_BARREL: 2, STOP_SIGN: 2,
      MOBILE_PEDESTRIAN_CROSSING_SIGN: 2, LARGE_VEHICLE: 1, BUS: 1, BOX_TRUCK: 1, TRUCK: 1, VEHICULAR_TRAILER: 1,
      TRUCK_CAB: 1, SCHOOL_BUS: 1, ARTICULATED_BUS: 1, MESSAGE_BOARD_TRAILER: 0, BICYCLE: 2, MOTORCYCLE: 2,
      WHEELED_DEVICE: 2, WHEELCHAIR: 0, STROLLER: 2, DOG: 0}
model:
  class_names: [REGULAR_VEHICLE, PEDESTRIAN, BICYCLIST, MOTORCYCLIST, WHEELED_RIDER, BOLLARD, CONSTRUCTION_CONE,
    SIGN, CONSTRUCTION_BARREL, STOP_SIGN, MOBILE_PEDESTRIAN_CROSSING_SIGN, LARGE_VEHICLE, BUS, BOX_TRUCK, TRUCK,
    VEHICULAR_TRAILER, TRUCK_CAB, SCHOOL_BUS, ARTICULATED_BUS, MESSAGE_BOARD_TRAILER, BICYCLE, MOTORCYCLE, WHEELED_DEVICE,
    WHEELCHAIR, STROLLER, DOG]
  point_channels: [x, y, z, intensity, time]
  tanh_channels: []
  point_range: [-204.8, -204.8, -3.2, 204.8, 204.8, 3.2]
  variant: nogc
  input_voxel_size: [0.05, 0.05, 0.05]   # FSD++'s (the release's Waymo FSD++ segmentor); the av2 FSD has none
  encoder:
    kind: unet
    voxel_size: [0.2, 0.2, 0.2]
    unet:
      stage_channels: [64, 64, 64, 128]   # the release's encoder_channels (64,), (64,)x3, (64,)x3, (128,)x3
      stage_blocks: [1, 3, 3, 3]
      out_channels: 64
      grid_z: 32                          # sparse_shape [32, 2048, 2048]
  grouping:
    score_thresholds: [0.4, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25,
      0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25]
    warmup_topk: [600, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200, 200,
      200, 200, 200, 200, 200, 200, 200]
    vote_voxel_sizes: [0.3, 0.05, 0.05, 0.05, 0.05, 0.08, 0.08, 0.08, 0.08, 0.08, 0.08, 0.5, 0.5, 0.5, 0.5, 0.5,
      0.5, 0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.08]
    connect_dists: [0.6, 0.1, 0.1, 0.1, 0.1, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0,
      1.0, 1.0, 1.0, 0.2, 0.2, 0.2, 0.2, 0.2, 0.15]
  head:
    focal_gamma: 1.0
    focal_alpha: 0.25
    cls_weight: 4.0
    center_weight: 0.25
    size_weight: 0.25
    rot_weight: 0.1
    reg_loss: smooth_l1
    smooth_l1_beta: 0.1
  gc:
    assign_iou: [0.45, 0.35, 0.35, 0.35, 0.35, 0.35, 0.35, 0.35, 0.35, 0.35, 0.35, 0.45, 0.45, 0.45, 0.45, 0.45,
      0.45, 0.45, 0.45, 0.45, 0.35, 0.35, 0.35, 0.35, 0.35, 0.35]
    release_pos_iou: [0.8, 0.65, 0.65, 0.65, 0.65, 0.65, 0.65, 0.65, 0.65, 0.65, 0.65, 0.8, 0.8, 0.8, 0.8, 0.8,
      0.8, 0.8, 0.8, 0.8, 0.65, 0.65, 0.65, 0.65, 0.65, 0.65]
    release_neg_iou: [0.2, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15, 0.2, 0.2, 0.2, 0.2, 0.2,
      0.2, 0.2, 0.2, 0.2, 0.15, 0.15, 0.15, 0.15, 0.15, 0.15]
temporal:
  input: fsdpp
  stream:
    base_frames: 5
    skeleton_frames: 6
    max_age: 1
    cell_size: [0.25, 0.25, 0.4]
    point_channels: [x, y, z, intensity]
    skeleton: {mode: random, max_points_per_box: 128, enlarge: 1.0}
train:
  epochs: 12
  batch_size: 1
  lr: 0.001
  div_factor: 100.0
  final_div_factor: 1000.0
  weight_decay: 0.05
  no_decay: norm          # paramwise_cfg {'norm': decay_mult 0}
  betas: [0.9, 0.999]
  amp: false
  grad_clip: 10.0
eval:
  split: val
  max_range: 200.0
