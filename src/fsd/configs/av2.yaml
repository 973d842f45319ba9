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
# The groups are `model.class_groups` (the release's group_names / bbox-head tasks): a group's points are
# selected by their summed softmax probability of its classes, vote with their arg-max class's offsets, are
# grouped by one CCL run and scored by one task head (a score per class, one box for the group's classes).
# The per-class grouping values below repeat their group's value (FSDConfig checks that a group's agree):
# score thresholds 0.4/0.25/..., vote voxel sizes 0.3/0.05/0.08/0.5/0.1/0.08 m, distances
# 0.6/0.1/0.15/1.0/0.2/0.15 m.
# Segmentation: softmax over the 26 classes + background, cross entropy with background weight 0.1, loss
# weight 3 (`seg.loss: softmax_ce`). No foreground warm-up (top-k) and no threshold buffer: the release's AV2
# run starts from the segmentation pretraining and sets neither (no train_cfg disable_pretrain, no
# EnableFSDDetectionHookIter).
# Release: configs/argo2/argo_onestage_12e.py with configs/_base_/datasets/argo2-3d-26class.py.
# The authors' lr is 1e-5 base (x100 peak = 1e-3), batch 1 per GPU on 8 GPUs, 12 epochs, initialised from a
# segmentation-only pretraining (configs/argo2/argo_segmentation_pretrain.py: the av2_seg_pretrain preset,
# then `fsd train av2 --set train.init_from=RUN/last.pt`).
# Evaluation: AV2 metrics at max range 200 m.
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
  # The release's weak copy-paste (argo2-3d-26class.py sample_groups): 1 per class of the vehicle and
  # large-vehicle groups, 2 per class of the others, none of Wheelchair, Dog, Message_board_trailer.
  copy_paste:
    enabled: true
    min_points: 5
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
  point_channels: [x, y, z, intensity]
  # the release's VoteSegmentor: tanh of the channels after x, y, z for 4- or 5-column points (AV2's uint8
  # intensity 0..255 included; the FSD++ time channel excluded, as P's tanh_dims do)
  tanh_channels: [intensity]
  point_range: [-204.8, -204.8, -3.2, 204.8, 204.8, 3.2]
  variant: nogc
  encoder:
    kind: unet
    voxel_size: [0.2, 0.2, 0.2]
    unet:
      stage_channels: [64, 64, 64, 128]   # the release's encoder_channels (64,), (64,)x3, (64,)x3, (128,)x3
      stage_blocks: [1, 3, 3, 3]
      out_channels: 64
      grid_z: 32                          # sparse_shape [32, 2048, 2048]
  class_groups:
    - {name: vehicle, classes: [REGULAR_VEHICLE]}
    - {name: pedestrian_like, classes: [PEDESTRIAN, BICYCLIST, MOTORCYCLIST, WHEELED_RIDER]}
    - {name: small_static, classes: [BOLLARD, CONSTRUCTION_CONE, SIGN, CONSTRUCTION_BARREL, STOP_SIGN,
        MOBILE_PEDESTRIAN_CROSSING_SIGN]}
    - {name: large_vehicle, classes: [LARGE_VEHICLE, BUS, BOX_TRUCK, TRUCK, VEHICULAR_TRAILER, TRUCK_CAB,
        SCHOOL_BUS, ARTICULATED_BUS, MESSAGE_BOARD_TRAILER]}
    - {name: two_wheeler_device, classes: [BICYCLE, MOTORCYCLE, WHEELED_DEVICE, WHEELCHAIR, STROLLER]}
    - {name: dog, classes: [DOG]}
  seg: {loss: softmax_ce, background_weight: 0.1, seg_weight: 3.0}
  grouping:
    warmup_iters: 0
    buffer_start: 0.0
    score_thresholds: {REGULAR_VEHICLE: 0.4, PEDESTRIAN: 0.25, BICYCLIST: 0.25, MOTORCYCLIST: 0.25,
      WHEELED_RIDER: 0.25, BOLLARD: 0.25, CONSTRUCTION_CONE: 0.25, SIGN: 0.25, CONSTRUCTION_BARREL: 0.25,
      STOP_SIGN: 0.25, MOBILE_PEDESTRIAN_CROSSING_SIGN: 0.25, LARGE_VEHICLE: 0.25, BUS: 0.25, BOX_TRUCK: 0.25,
      TRUCK: 0.25, VEHICULAR_TRAILER: 0.25, TRUCK_CAB: 0.25, SCHOOL_BUS: 0.25, ARTICULATED_BUS: 0.25,
      MESSAGE_BOARD_TRAILER: 0.25, BICYCLE: 0.25, MOTORCYCLE: 0.25, WHEELED_DEVICE: 0.25, WHEELCHAIR: 0.25,
      STROLLER: 0.25, DOG: 0.25}
    warmup_topk: {REGULAR_VEHICLE: 600, PEDESTRIAN: 200, BICYCLIST: 200, MOTORCYCLIST: 200, WHEELED_RIDER: 200,
      BOLLARD: 200, CONSTRUCTION_CONE: 200, SIGN: 200, CONSTRUCTION_BARREL: 200, STOP_SIGN: 200,
      MOBILE_PEDESTRIAN_CROSSING_SIGN: 200, LARGE_VEHICLE: 200, BUS: 200, BOX_TRUCK: 200, TRUCK: 200,
      VEHICULAR_TRAILER: 200, TRUCK_CAB: 200, SCHOOL_BUS: 200, ARTICULATED_BUS: 200, MESSAGE_BOARD_TRAILER: 200,
      BICYCLE: 200, MOTORCYCLE: 200, WHEELED_DEVICE: 200, WHEELCHAIR: 200, STROLLER: 200, DOG: 200}
    vote_voxel_sizes: {REGULAR_VEHICLE: 0.3, PEDESTRIAN: 0.05, BICYCLIST: 0.05, MOTORCYCLIST: 0.05,
      WHEELED_RIDER: 0.05, BOLLARD: 0.08, CONSTRUCTION_CONE: 0.08, SIGN: 0.08, CONSTRUCTION_BARREL: 0.08,
      STOP_SIGN: 0.08, MOBILE_PEDESTRIAN_CROSSING_SIGN: 0.08, LARGE_VEHICLE: 0.5, BUS: 0.5, BOX_TRUCK: 0.5,
      TRUCK: 0.5, VEHICULAR_TRAILER: 0.5, TRUCK_CAB: 0.5, SCHOOL_BUS: 0.5, ARTICULATED_BUS: 0.5,
      MESSAGE_BOARD_TRAILER: 0.5, BICYCLE: 0.1, MOTORCYCLE: 0.1, WHEELED_DEVICE: 0.1, WHEELCHAIR: 0.1,
      STROLLER: 0.1, DOG: 0.08}
    connect_dists: {REGULAR_VEHICLE: 0.6, PEDESTRIAN: 0.1, BICYCLIST: 0.1, MOTORCYCLIST: 0.1,
      WHEELED_RIDER: 0.1, BOLLARD: 0.15, CONSTRUCTION_CONE: 0.15, SIGN: 0.15, CONSTRUCTION_BARREL: 0.15,
      STOP_SIGN: 0.15, MOBILE_PEDESTRIAN_CROSSING_SIGN: 0.15, LARGE_VEHICLE: 1.0, BUS: 1.0, BOX_TRUCK: 1.0,
      TRUCK: 1.0, VEHICULAR_TRAILER: 1.0, TRUCK_CAB: 1.0, SCHOOL_BUS: 1.0, ARTICULATED_BUS: 1.0,
      MESSAGE_BOARD_TRAILER: 1.0, BICYCLE: 0.2, MOTORCYCLE: 0.2, WHEELED_DEVICE: 0.2, WHEELCHAIR: 0.2,
      STROLLER: 0.2, DOG: 0.15}
  head:
    max_proposals_per: task   # 500 per task head and sample
    focal_gamma: 1.0
    focal_alpha: 0.25
    cls_weight: 4.0
    center_weight: 0.25
    size_weight: 0.25
    rot_weight: 0.1
    reg_loss: smooth_l1
    smooth_l1_beta: 0.1
  gc:
    corner_classes: [REGULAR_VEHICLE]
    assign_iou: {REGULAR_VEHICLE: 0.45, PEDESTRIAN: 0.35, BICYCLIST: 0.35, MOTORCYCLIST: 0.35,
      WHEELED_RIDER: 0.35, BOLLARD: 0.35, CONSTRUCTION_CONE: 0.35, SIGN: 0.35, CONSTRUCTION_BARREL: 0.35,
      STOP_SIGN: 0.35, MOBILE_PEDESTRIAN_CROSSING_SIGN: 0.35, LARGE_VEHICLE: 0.45, BUS: 0.45, BOX_TRUCK: 0.45,
      TRUCK: 0.45, VEHICULAR_TRAILER: 0.45, TRUCK_CAB: 0.45, SCHOOL_BUS: 0.45, ARTICULATED_BUS: 0.45,
      MESSAGE_BOARD_TRAILER: 0.45, BICYCLE: 0.35, MOTORCYCLE: 0.35, WHEELED_DEVICE: 0.35, WHEELCHAIR: 0.35,
      STROLLER: 0.35, DOG: 0.35}
    release_pos_iou: {REGULAR_VEHICLE: 0.8, PEDESTRIAN: 0.65, BICYCLIST: 0.65, MOTORCYCLIST: 0.65,
      WHEELED_RIDER: 0.65, BOLLARD: 0.65, CONSTRUCTION_CONE: 0.65, SIGN: 0.65, CONSTRUCTION_BARREL: 0.65,
      STOP_SIGN: 0.65, MOBILE_PEDESTRIAN_CROSSING_SIGN: 0.65, LARGE_VEHICLE: 0.8, BUS: 0.8, BOX_TRUCK: 0.8,
      TRUCK: 0.8, VEHICULAR_TRAILER: 0.8, TRUCK_CAB: 0.8, SCHOOL_BUS: 0.8, ARTICULATED_BUS: 0.8,
      MESSAGE_BOARD_TRAILER: 0.8, BICYCLE: 0.65, MOTORCYCLE: 0.65, WHEELED_DEVICE: 0.65, WHEELCHAIR: 0.65,
      STROLLER: 0.65, DOG: 0.65}
    release_neg_iou: {REGULAR_VEHICLE: 0.2, PEDESTRIAN: 0.15, BICYCLIST: 0.15, MOTORCYCLIST: 0.15,
      WHEELED_RIDER: 0.15, BOLLARD: 0.15, CONSTRUCTION_CONE: 0.15, SIGN: 0.15, CONSTRUCTION_BARREL: 0.15,
      STOP_SIGN: 0.15, MOBILE_PEDESTRIAN_CROSSING_SIGN: 0.15, LARGE_VEHICLE: 0.2, BUS: 0.2, BOX_TRUCK: 0.2,
      TRUCK: 0.2, VEHICULAR_TRAILER: 0.2, TRUCK_CAB: 0.2, SCHOOL_BUS: 0.2, ARTICULATED_BUS: 0.2,
      MESSAGE_BOARD_TRAILER: 0.2, BICYCLE: 0.15, MOTORCYCLE: 0.15, WHEELED_DEVICE: 0.15, WHEELCHAIR: 0.15,
      STROLLER: 0.15, DOG: 0.15}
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
  copy_paste_off_epochs: 0  # the release's AV2 configs have no DisableAugmentationHook
  augment_off_epochs: 0
eval:
  split: val
  max_range: 200.0
