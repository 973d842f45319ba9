# Small FSD for CPU: tests and `fsd demo` (synthetic street scenes in AV2 layout, x/y/z/intensity).
# The model section mirrors fsd.models.config.small_config() (written by the model engineer), with the settings
# docs/model.md recommends for learning in a few hundred CPU steps: SST over 0.4 m pillars, peak lr 1e-2,
# little rotation augmentation.
data:
  root: ""
  train_split: train
  val_split: val
  # The release's converters drop no-label-zone points and boxes without points, and mmdet3d redraws samples
  # left without GT; off here, as the small preset's checkpoints and benchmark figures were trained.
  drop_nlz_points: false
  drop_empty_boxes: false
  skip_empty_samples: false
  augment:
    flip_x: 0.5
    flip_y: 0.5
    rotation: [-0.1, 0.1]
    scaling: [0.95, 1.05]
    translation_std: [0.0, 0.0, 0.1]
  copy_paste:
    enabled: true
    sample_counts: {Vehicle: 3, Pedestrian: 3, Cyclist: 2}
    min_points: 5
    count_rule: add  # the release draws the counts minus the sweep's own objects (fill)
model:
  class_names: [Vehicle, Pedestrian, Cyclist]
  point_channels: [x, y, z, intensity]
  tanh_channels: []
  point_range: [-51.2, -51.2, -3.0, 51.2, 51.2, 3.0]
  variant: fsd
  encoder:
    kind: sst
    voxel_size: [0.4, 0.4, 6.0]
    # BatchNorm momentum 0.1 (the release: 0.01), with which the running statistics settle in a short run.
    vfe: {channels: [16, 32], norm_momentum: 0.1}
    unet: {stage_channels: [16, 32, 64], stage_blocks: [1, 2, 2], out_channels: 32, input_conv: false,
      lateral: subm, no_z_pad_stages: [], grid_z: null, norm_momentum: 0.1}
    sst: {d_model: 32, num_heads: 4, num_layers: 2, ffn_channels: 64, window: [8, 8], out_channels: 32,
      attention: dot, norm: layer, position: learned, token_caps_train: null, token_caps_test: null,
      projections: true}
  # The small preset keeps its own choices where the release differs (docs/model.md, "Settings"): these
  # are the settings the CPU demo was tuned and measured with.
  # The output layers start from the focal-loss prior (the release: PyTorch's defaults), as the demo's
  # figures were measured (docs/model.md); likewise head.output_init and gc.output_init.
  # norm_eps 1e-3 in the seg and stage-1 head norms (the release: 1e-5), as the demo was measured.
  # handoff attached_votes: stage 1's losses reach the seg head and SIR reads metric votes (the release detaches).
  seg: {hidden: [64], seg_norm: foreground, output_init: prior, norm_eps: 1.0e-3, handoff: attached_votes}
  grouping:
    pre_voxel_size: 0.2
    score_thresholds: {Vehicle: 0.3, Pedestrian: 0.25, Cyclist: 0.25}
    vote_voxel_sizes: {Vehicle: 0.3, Pedestrian: 0.05, Cyclist: 0.2}
    connect_dists: {Vehicle: 0.6, Pedestrian: 0.1, Cyclist: 0.4}
    warmup_iters: 100
    warmup_topk: {Vehicle: 300, Pedestrian: 100, Cyclist: 100}  # per-class settings by class name
    warmup_scope: sample  # the k best of each sample (the release: of the batch)
    buffer_start: 0.2
    buffer_decay_iters: 200
  sir: {hidden: 64, refeed_raw: false, concat_rel: true, rel_mlp_norm: false, linear_bias: true}
  # Flip-aware yaw (the axis, either mode) plus a direction logit whose target is the half-turn of the GT
  # heading alone (direction_target bin, as SECOND / mmdet3d; see box_coding and docs/model.md).
  head: {shared: [128, 128], class_hidden: [], score_all_classes: false, cls_norm: positives,
    assign_rule: nearest, max_proposals_per: sample, yaw_loss: flip_min, direction_weight: 0.2,
    direction_target: bin, activation: gelu, nms_iou: 0.7, output_init: prior, norm_eps: 1.0e-3}
  # nms_iou 0.7 (authors 0.25): overlapping stage-1 proposals all reach group correction, which picks the
  # best; on held-out logs of another seed Vehicle AP@0.7 0.249 -> 0.298 with the same weights (docs/training.md).
  gc:
    # Group correction is what makes boxes tight enough for IoU 0.7, and it learns from its RoI samples: many
    # RoIs (jittered GT copies) of few points each learned fastest per CPU second (docs/training.md).
    max_points_per_roi: 64
    assign_iou: {Vehicle: 0.45, Pedestrian: 0.35, Cyclist: 0.35}
    release_pos_iou: {Vehicle: 0.8, Pedestrian: 0.65, Cyclist: 0.65}
    release_neg_iou: {Vehicle: 0.2, Pedestrian: 0.15, Cyclist: 0.15}
    corner_classes: [Vehicle]
    sir: {num_blocks: 3, hidden: 64, refeed_raw: false, concat_rel: true, rel_mlp_norm: false,
      linear_bias: true}
    mlp: [128, 128]
    dropout: 0.0
    rois_per_sample: 256
    train_score_threshold: null
    train_max_proposals: null
    drop_empty_rois: false
    residual_code: metric
    raw_channels: false
    # The release's second NMS on the refined boxes, ranked on the reported score, no threshold. Same demo
    # checkpoint: held-out synthetic Vehicle L1 AP 0.687 -> 0.697, real AV2 sweeps 84.5 -> 60 false
    # positives per sweep (docs/benchmarks.md, sim_to_real).
    final_nms_iou: 0.25
    final_nms_rank: final
    final_score_threshold: 0.0
    gt_roi_copies: 8
    # Twice the release's weights (2, 1) on the residual L1 and the IoU-score BCE: group correction makes the
    # final boxes and scores, and in a few hundred steps it is what lags. Train seed 1, 400 steps: Vehicle
    # AP@0.7 0.402 -> 0.509 on the demo's held-out logs; 0.375 -> 0.533 on 40 sweeps of another seed.
    reg_weight: 4.0
    iou_weight: 2.0
    add_gt_rois: true
    flip_residual: true
    # A direction logit in the RoI's frame (turns the refined box by pi; release: none): docs/model.md.
    direction_weight: 1.0
    activation: gelu
    output_init: prior
    soft_label: paper  # the paper's IoU label min(1, max(0, 2 IoU - 0.5)) (release: its clipped ramp)
    corner_loss: box_min  # the nearer flip per box, over all positives (release: per corner, Car mean)
    bottom_frame: roi  # the geometry's offset from the RoI bottom in the RoI frame (release: ego frame)
    point_copies: last  # a point in two groups enters once, with its last copy's SIR feature (release: all)
    # Test time: two rounds of group correction (the second re-gathers the points inside the first round's
    # boxes) and a score that keeps some of stage 1's ranking. Same weights, held-out logs of another seed:
    # Vehicle AP@0.7 0.373 -> 0.557 (docs/training.md). Paper and release: 1 round, weight 0.
    refine_rounds: 2
    refine_classes: [Vehicle, Cyclist]  # a second round cost pedestrians AP (0.41 -> 0.22)
    stage1_score_weight: 0.3
train:
  epochs: 4
  batch_size: 2
  lr: 1.0e-2
  div_factor: 10.0
  final_div_factor: 100.0
  pct_start: 0.15
  weight_decay: 0.01
  grad_clip: 10.0
  log_every: 10
  ckpt_every: 100
  device: auto
  augment_off_epochs: 0  # the release switches flips / rotation / scaling off in the last epoch
eval:
  split: val
