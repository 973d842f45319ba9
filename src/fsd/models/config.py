"""Typed, frozen configs of the FSD model.

Defaults are the authors' Waymo settings (see ``/work/shared/reference/authors_settings.md``);
:func:`small_config`
is a CPU preset for tests and the demo. Per-class tuples follow ``FSDConfig.class_names`` order.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

from fsd.structures.task import Task

Variant = Literal["plain", "agg", "nogc", "fsd"]


@dataclass(frozen=True)
class VFEConfig:
    """Dynamic voxel feature encoder: per point [raw channels, offset to voxel mean, offset to voxel
    centre]."""

    channels: tuple[int, ...] = (64, 64)
    # BatchNorm momentum (PyTorch's convention: the weight of the new batch in the running statistics). The
    # release's naiveSyncBN1d(eps 1e-3, momentum 0.01); 0.1 settles the statistics within a short run.
    norm_momentum: float = 0.01


@dataclass(frozen=True)
class UNetConfig:
    """Part-A2-style sparse U-Net. ``stage_channels[i]`` / ``stage_blocks[i]``: width and number of
    submanifold convs of stage i; every stage after the first opens with a stride-2 sparse conv (that conv
    counts as a block)."""

    stage_channels: tuple[int, ...] = (64, 64, 64, 128, 256)
    stage_blocks: tuple[int, ...] = (1, 3, 3, 3, 3)
    out_channels: int = 64
    # The release's (mmdet3d SparseUNet) extra submanifold conv from the VFE width to stage_channels[0]
    # before the first stage.
    input_conv: bool = True
    # Lateral layer of the decoder: "basic_block" (two submanifold convs with a residual, the release's
    # SparseBasicBlock) or "subm" (one submanifold conv).
    lateral: Literal["basic_block", "subm"] = "basic_block"
    # Stages (indices into stage_channels) whose opening stride-2 conv has no z padding: the release pads
    # (0, 1, 1) at its 4th stage, so a 32-cell z grid shrinks 32 -> 16 -> 8 -> 3 -> 2.
    no_z_pad_stages: tuple[int, ...] = (3,)
    # z cells of the sparse grid (None: from the range and voxel size). The release's grid has 32 (its
    # 6 m / 0.2 m = 30 cells padded to 32).
    grid_z: int | None = 32
    # BatchNorm momentum of every conv's norm (the release: naiveSyncBN1d, eps 1e-3, momentum 0.01).
    norm_momentum: float = 0.01


@dataclass(frozen=True)
class SSTConfig:
    """SST-style single-stride sparse regional attention in BEV windows (shifted every second layer)."""

    d_model: int = 128
    num_heads: int = 8
    num_layers: int = 8
    ffn_channels: int = 256
    window: tuple[int, int] = (12, 12)
    out_channels: int = 64
    dropout: float = 0.0
    # The release's SST layer (configs/fsd/fsd_waymoD1_1x_sst_encoder.py layer_cfg): cosine attention, the
    # cosine similarity divided by a learned per-head temperature clamped at tau_min, and BatchNorm.
    # "dot" / "layer": scaled dot-product attention with LayerNorm.
    attention: Literal["dot", "cosine"] = "cosine"
    tau_min: float = 0.01
    norm: Literal["layer", "batch"] = "batch"
    # Position of a voxel in its window, added to the queries and keys: "sine" (the release's SSTInputLayerV2:
    # sin / cos of the voxel's in-window x and y offsets from the window centre, in voxels, at frequencies
    # pos_temperature ** (-2j / (d / 2)), the first half of the channels for x, the second for y) or
    # "learned" (an MLP of the normalised in-window x, y and z).
    position: Literal["sine", "learned"] = "sine"
    pos_temperature: float = 1000.0
    # Token drop and window batching (the release's drop_info): level i holds the windows with
    # caps[i - 1] <= voxels < caps[i] (level 0 from 0, the last level without an upper bound) and keeps at
    # most caps[i] voxels per window, a random subset (the release shuffles the voxels and keeps the first
    # ones); the voxels dropped in either shift, and their points, leave the model. Training and test caps
    # differ. None: nothing dropped, windows padded in power-of-two size buckets.
    token_caps_train: tuple[int, ...] | None = (30, 60, 100)
    token_caps_test: tuple[int, ...] | None = (30, 60, 100, 144)
    # False (the release's SSTv2, whose VFE ends at d_model and whose output is the last layer's): no layer
    # around the attention layers, so the VFE's last width and out_channels must equal d_model. True: a Linear
    # from the VFE width to d_model before them and Linear -> LayerNorm -> GELU to out_channels after.
    projections: bool = False

    def __post_init__(self) -> None:
        for name in ("token_caps_train", "token_caps_test"):
            caps = getattr(self, name)
            if caps is not None and (not caps or caps[0] < 1 or any(a >= b for a, b in zip(caps, caps[1:]))):
                raise ValueError(f"SSTConfig.{name}: {caps} must be increasing positive voxel counts")
        if self.position == "sine" and self.d_model % 4:
            raise ValueError(f"SSTConfig.d_model {self.d_model}: the sine position needs a multiple of 4")


@dataclass(frozen=True)
class EncoderConfig:
    kind: Literal["unet", "sst"] = "unet"
    voxel_size: tuple[float, float, float] = (0.25, 0.25, 0.2)
    vfe: VFEConfig = field(default_factory=VFEConfig)
    unet: UNetConfig = field(default_factory=UNetConfig)
    sst: SSTConfig = field(default_factory=SSTConfig)

    def __post_init__(self) -> None:
        if self.kind == "sst" and not self.sst.projections:
            d, vfe_out, out = self.sst.d_model, self.vfe.channels[-1], self.sst.out_channels
            if vfe_out != d or out != d:
                raise ValueError(
                    f"EncoderConfig: sst.projections false needs vfe.channels[-1] ({vfe_out}) and "
                    f"sst.out_channels ({out}) equal to sst.d_model ({d})"
                )


@dataclass(frozen=True)
class SegVoteConfig:
    """Point segmentation (sigmoid focal or softmax cross entropy) and centre voting (L1 on sign*sqrt-encoded
    offsets) heads."""

    hidden: tuple[int, ...] = (128, 128)
    # "sigmoid_focal": K sigmoid logits (background: all of them low), the focal loss below (the release's
    # Waymo). "softmax_ce": K + 1 logits, background last, under a softmax; cross entropy with class weight 1
    # for the K classes and ``background_weight`` for background, averaged over all points (the release's AV2
    # VoteSegHead with mmseg's CrossEntropyLoss). The vote head has 3 outputs per logit either way.
    loss: Literal["sigmoid_focal", "softmax_ce"] = "sigmoid_focal"
    background_weight: float = 0.1
    focal_gamma: float = 3.0
    focal_alpha: float = 0.8
    seg_weight: float = 1.0
    vote_weight: float = 1.0
    sqrt_vote_encoding: bool = True
    # Normaliser of the segmentation focal loss: "elements" (the release: mean over all N x K logits) or
    # "foreground" (sum / number of foreground points).
    seg_norm: Literal["elements", "foreground"] = "elements"
    # Points inside GT boxes labelled -1 (a category the model does not detect, kept in the frame):
    # "background" (the release: VoteSegHead.get_targets drops those boxes first, so their points are
    # background) or "ignore" (they count in neither the segmentation nor the vote loss).
    ignored_boxes: Literal["background", "ignore"] = "background"
    # Output layers at initialisation: "release" (VoteSegHead.init_weights: segmentation logits N(0, 0.01),
    # bias 0; the vote layer PyTorch's default) or "prior" (segmentation bias -2.19, RetinaNet's focal-loss
    # prior of 0.1; vote weights N(0, 1e-3), bias 0). The softmax head always starts as the release's.
    output_init: Literal["release", "prior"] = "release"
    # eps of the hidden layers' BatchNorm (the release's naiveSyncBN1d without arguments: 1e-5).
    norm_eps: float = 1e-5
    # What the later stages get from this head: "detached_codes" (the release's dict_to_sample: logits and
    # votes detached, so the head learns from its own losses only, and SIR reads the vote layer's sign-sqrt
    # codes where grouping uses the metric offsets) or "attached_votes" (both with their gradients, SIR
    # reading the metric offsets).
    handoff: Literal["detached_codes", "attached_votes"] = "detached_codes"


@dataclass(frozen=True)
class GroupingConfig:
    """Foreground selection and CCL on voted centres (all lengths in metres)."""

    pre_voxel_size: float | None = 0.1
    score_thresholds: tuple[float, ...] = (0.3, 0.25, 0.25)
    warmup_iters: int = 4000
    warmup_topk: tuple[int, ...] = (600, 200, 200)
    # The warm-up's k best points per class of the whole "batch" (the release's get_fg_mask with
    # disable_pretrain) or of each "sample".
    warmup_scope: Literal["batch", "sample"] = "batch"
    buffer_start: float = 0.3
    buffer_decay_iters: int = 8000
    vote_voxel_sizes: tuple[float, ...] = (0.3, 0.05, 0.2)
    connect_dists: tuple[float, ...] = (0.6, 0.1, 0.4)
    min_votes: int = 2
    # FSD_plain (variant "plain", paper Sec. 5.2: "after the sparse voxel encoder, FSD_plain directly predicts
    # the box from each voxel. The voxels inside ground-truth boxes are assigned as positive"; the release
    # has no FSD_plain): "encoder_voxels" = every field averaged per encoder voxel, each foreground voxel a
    # group; "pre_voxels" = each foreground pre-voxel (``pre_voxel_size``) a group centred on itself (fsd's
    # FSD_plain before #17).
    plain_units: Literal["encoder_voxels", "pre_voxels"] = "encoder_voxels"
    # Centre of an encoder-voxel group, which its box is coded from and which must lie in a GT box for it to
    # be positive: "voxel" (the paper's: the voxel's point mean) or "vote" (the voxel's voted centre, mean +
    # its class's vote: a box regressed from where the voxel votes, not from the voxel).
    plain_centre: Literal["voxel", "vote"] = "voxel"


@dataclass(frozen=True)
class SIRConfig:
    """Sparse instance recognition: ``num_blocks`` blocks of Eq. 1-2, each with two LinNormAct of
    ``hidden``."""

    num_blocks: int = 3
    hidden: int = 128
    rel_mlp: bool = True
    coord_scale: tuple[float, float, float] = (20.0, 20.0, 4.0)
    norm_eps: float = 1e-3
    # The release re-feeds the raw point channels (xyz / coord_scale, intensity, ...) to every block: block
    # i > 0 sees [raw channels, block i-1's point features].  False: only the first block sees them.
    refeed_raw: bool = True
    # Eq. 1 of the paper concatenates the relative coordinates to the block input, CAT(F, X - c). The release
    # does not: they enter only through the relative-position MLP that multiplies the input.
    concat_rel: bool = False
    # Relative-position MLP as the release: bias-free Linear -> LayerNorm -> GELU on every layer
    # (3 -> 16 -> 32 -> C). False: Linear / ReLU with a plain last layer.
    rel_mlp_norm: bool = True
    # Bias of the blocks' Linear layers (each followed by LayerNorm). The release's DynamicVFELayerV2 has
    # none. A Linear without bias followed by LayerNorm cannot tell an input from a multiple of it, which in
    # the small preset's group correction hid the metric size of the relative coordinates.
    linear_bias: bool = False


@dataclass(frozen=True)
class HeadConfig:
    """Stage-1 sparse prediction head (one prediction per group)."""

    shared: tuple[int, ...] = (1024, 1024)
    # Per class, every attribute (score, centre, size, rotation[, direction]) has its own MLP of these hidden
    # widths after the shared MLP (the release: 2 x 128, LayerNorm, ReLU). (): one linear layer per class.
    class_hidden: tuple[int, ...] = (128, 128)
    # eps of the LayerNorms of the shared and per-class MLPs (the release's LN without arguments: 1e-5).
    norm_eps: float = 1e-5
    # The release scores and regresses every group with every class's head (a group of the Vehicle
    # grouping also gets a Pedestrian score and box); positives of class k are the groups whose centre lies in
    # a GT box of class k. False: a group only gets the outputs of the class it was grouped under.
    score_all_classes: bool = True
    # Focal-loss normaliser: "clusters" (the release: number of groups) or "positives".
    cls_norm: Literal["clusters", "positives"] = "clusters"
    # Several GT boxes containing a group centre: "first" box (the release's points_in_boxes) or "nearest".
    assign_rule: Literal["first", "nearest"] = "first"
    # Regression loss: "l1" (release Waymo) or "smooth_l1" with beta ``smooth_l1_beta`` (release AV2: 0.1).
    reg_loss: Literal["l1", "smooth_l1"] = "l1"
    smooth_l1_beta: float = 0.1
    focal_gamma: float = 2.0
    focal_alpha: float = 0.25
    cls_weight: float = 2.0
    center_weight: float = 0.5
    size_weight: float = 0.5
    rot_weight: float = 0.2
    # "l1": L1 on (sin, cos) of yaw, as the release. "flip_min": L1 to the nearer of yaw and yaw + pi, so that
    # a front/back-symmetric object still gets a sharp axis; the sign then comes from the direction logit.
    yaw_loss: Literal["l1", "flip_min"] = "l1"
    # Direction logit (weight > 0 turns it on; the release has none). Its target: "bin" (SECOND / mmdet3d's
    # direction classifier), the half-turn [offset, offset + pi) or [offset + pi, offset + 2 pi) that the GT
    # heading lies in, decoded as the regressed axis put into that half-turn (box_coding.heading_from_bin);
    # "regressed": whether the (detached) regressed heading points away from the GT, flipped by pi at decode.
    # Under yaw_loss flip_min the regression picks either mode of the axis, row by row, so the "regressed"
    # target is the XOR of that pick and the true front: in make demo it stayed at chance (0.2 ln 2).
    direction_weight: float = 0.0
    direction_target: Literal["bin", "regressed"] = "bin"
    # Start of the "bin" half-turns (radians). pi/4 puts their boundaries on the diagonals, away from the
    # headings along and across a street (0, pi, +-pi/2), where a small axis error would flip the bin.
    direction_offset: float = math.pi / 4
    # Hidden activation of the MLPs (the release: ReLU). GELU cannot die: at the small preset's high learning
    # rate most ReLU units of the regression branches went silent and the box outputs became constants.
    activation: Literal["relu", "gelu"] = "relu"
    nms_iou: float = 0.25
    score_threshold: float = 0.1
    max_proposals: int = 500
    # max_proposals per sample and class, per sample and task head ("task": per class group, ``class_groups``;
    # the release caps each task head, and a Waymo task is one class) or per sample.
    max_proposals_per: Literal["class", "task", "sample"] = "class"
    # Highest-scoring stage-1 boxes per sample that enter NMS (None: all). The release's FSD has no such cap;
    # a per-voxel head (variant "plain") needs one, since its NMS is quadratic in the foreground voxels.
    pre_nms_top_k: int | None = None
    # Score and box output layers at initialisation: "release" (PyTorch's default: SparseClusterHeadV2 and
    # its FSDSeparateHead initialise nothing themselves) or "prior" (score bias -2.19, RetinaNet's focal-loss
    # prior of 0.1; box weights N(0, 1e-3), bias 0).
    output_init: Literal["release", "prior"] = "release"


@dataclass(frozen=True)
class GroupCorrectionConfig:
    """Group correction (SIR2) on stage-1 proposals."""

    enlarge: float = 0.5
    max_points_per_roi: int = 256
    sir: SIRConfig = field(default_factory=lambda: SIRConfig(num_blocks=6))
    mlp: tuple[int, ...] = (512, 512)
    dropout: float = 0.1
    assign_iou: tuple[float, ...] = (0.45, 0.35, 0.35)
    # Target of the IoU score: "release" = clip((IoU - neg) / (pos - neg)) with the class's release_pos_iou
    # / release_neg_iou on the positive RoIs and 0 on the negatives (FullySparseBboxHead's
    # get_multi_class_soft_label), "paper" = min(1, max(0, 2 IoU - 0.5)) on every RoI (Sec. 3.4; the
    # release has it commented out).
    soft_label: Literal["paper", "release"] = "release"
    release_pos_iou: tuple[float, ...] = (0.8, 0.65, 0.65)
    release_neg_iou: tuple[float, ...] = (0.2, 0.15, 0.15)
    # The release's sampler draws 256 RoIs per sample (mmdet samplers run per sample).
    rois_per_sample: int = 256
    # Training RoIs: stage-1 boxes with score > train_score_threshold, the train_max_proposals best per
    # sample (the release's rpn train_cfg: score_thr 0.1, max_num 500, no NMS). None: every group's box.
    train_score_threshold: float | None = 0.1
    train_max_proposals: int | None = 500
    # train_max_proposals per sample and "head" (the unit of head.max_proposals_per, as the release's rpn
    # cfg caps each task head's boxes per sample) or per "sample".
    train_max_proposals_per: Literal["head", "sample"] = "head"
    # Frame of the last three geometry features, the point minus the RoI's bottom centre: "ego" (the
    # release's FullySparseBboxHead rel_xyz, not rotated) or "roi" (in the RoI's frame, like the first three).
    bottom_frame: Literal["ego", "roi"] = "ego"
    # Rows group correction pools: "all" = the points in no group (zero SIR feature) and every grouped
    # (point, class) copy with its own SIR feature (the release's prepare_multi_class_roi_input), "last" =
    # one row per pre-voxel, a point in two groups with its last copy's SIR feature.
    point_copies: Literal["all", "last"] = "all"
    # RoIs that received no points are left out of the losses (the release); False: kept (zero feature).
    drop_empty_rois: bool = True
    # Residual code: "release" = [dx / d, dy / d, dz / h, log ratios, dyaw] in the RoI frame with d the
    # RoI's BEV diagonal and the GT heading always flipped to within pi/2 of the RoI (7 numbers); "metric" =
    # [R(-yaw) dxyz (metres), log ratios, sin dyaw, cos dyaw] (8 numbers; flip only with flip_residual).
    residual_code: Literal["release", "metric"] = "release"
    # SIR2's blocks see the raw point channels too (the release); False: SIR and segmentation features only.
    raw_channels: bool = True
    pos_fraction: float = 0.55
    hard_neg_fraction: float = 0.8
    hard_neg_iou: float = 0.1
    reg_weight: float = 2.0
    iou_weight: float = 1.0
    # Residual yaw target: the GT heading or its flip, whichever is nearer the RoI (|dyaw| <= pi/2), so that
    # the correction refines the axis and keeps the proposal's direction (as PV-RCNN / Part-A2 RoI heads).
    flip_residual: bool = False
    # Direction logit of the refined box (weight > 0 turns it on; the release has none): does the GT heading
    # point against the RoI's (|dyaw| > pi/2)? It is learned in the RoI's frame, where a car's front lies
    # at +x or at -x whatever its heading (a stage-1 logit must tell it from ego-frame offsets); a positive
    # logit turns the refined box by pi. The regression's last output column; the jittered GT RoIs
    # (add_gt_rois) are turned by pi with probability 1/2 so that both answers are seen.
    direction_weight: float = 0.0
    # The release's corner loss (Huber, delta 1 m, min over the GT and its heading-flipped copy) on the
    # positives of these classes (release: Car only).
    corner_weight: float = 1.0
    corner_classes: tuple[int, ...] = (0,)
    # "release": the nearer of the GT and its flip corner by corner, averaged over the corner classes'
    # positives (FullySparseBboxHead.get_corner_loss_lidar); "box_min": the nearer for the whole box, summed
    # and divided by every class's positives.
    corner_loss: Literal["release", "box_min"] = "release"
    activation: Literal["relu", "gelu"] = "relu"  # of the classification / regression MLPs (see HeadConfig)
    # Residual output layer at initialisation: "release" (PyTorch's default: FullySparseBboxHead.init_weights
    # adds nothing) or "prior" (weights N(0, 1e-3), bias 0, the metric code's cos(dyaw) bias 1: each box
    # starts at its RoI).
    output_init: Literal["release", "prior"] = "release"
    add_gt_rois: bool = False
    gt_roi_copies: int = 2  # jittered copies of each GT box added as RoIs when add_gt_rois
    # The release's second class-wise rotated NMS, on the refined boxes (test time). None: off.
    final_nms_iou: float | None = 0.25
    # Ranking of that NMS: "stage1" (the release: the proposals' stage-1 score, which must also exceed
    # final_score_threshold) or "final" (the reported score).
    final_nms_rank: Literal["stage1", "final"] = "stage1"
    final_score_threshold: float = 0.1
    # Test time: run group correction this many times, each round re-gathering the points inside the previous
    # round's boxes (iterative refinement; paper and release: 1). A refined box sits nearer its object, so the
    # second round starts from points the first round's RoI cut off or wrongly included.
    refine_rounds: int = 1
    # The classes (indices into class_names) that get the rounds after the first; None: all. In the small
    # preset a second round helps vehicles and cyclists and hurts pedestrians (docs/training.md).
    refine_classes: tuple[int, ...] | None = None
    # Test time: the reported score is s2^(1 - w) * s1^w with s1 the stage-1 and s2 the group-correction score
    # (paper and release: w = 0, the group-correction score alone).
    stage1_score_weight: float = 0.0


@dataclass(frozen=True)
class ClassGroup:
    """Classes that share foreground selection, one CCL run and one stage-1 task head (the release's AV2
    ``group_names`` / bbox-head ``tasks``): the group's segmentation score is the sum of its classes'
    probabilities, its points vote with the arg-max class's offsets, and its head scores each of its classes
    with one box for all of them."""

    name: str
    classes: tuple[str, ...]


@dataclass(frozen=True)
class FSDConfig:
    """The whole detector. ``variant`` switches the paper's ablations:

    plain: predict from each foreground voxel; agg: pool groups without SIR; nogc: no group correction; fsd:
    full.
    """

    class_names: tuple[str, ...] = ("Vehicle", "Pedestrian", "Cyclist")
    point_channels: tuple[str, ...] = ("x", "y", "z", "intensity", "elongation")
    tanh_channels: tuple[str, ...] = ("intensity", "elongation")
    point_range: tuple[float, float, float, float, float, float] = (-80.0, -80.0, -2.0, 80.0, 80.0, 4.0)
    variant: Variant = "fsd"
    # Every input point channel averaged per voxel of this size (metres) before voxelization, in training and
    # test (the release's FSD++ segmentor ``voxel_downsampling_size`` 0.05 m: after the tanh of the channels
    # and after the temporal input is built). None: off.
    input_voxel_size: tuple[float, float, float] | None = None
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    seg: SegVoteConfig = field(default_factory=SegVoteConfig)
    grouping: GroupingConfig = field(default_factory=GroupingConfig)
    sir: SIRConfig = field(default_factory=SIRConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    gc: GroupCorrectionConfig = field(default_factory=GroupCorrectionConfig)
    # () : every class is its own group (the release's Waymo: a task head per class). The grouping settings
    # stay per class (by class name in YAML) and must agree within a group.
    class_groups: tuple[ClassGroup, ...] = ()

    def __post_init__(self) -> None:
        k = len(self.class_names)
        if k == 0:
            raise ValueError("FSDConfig.class_names: at least one class is required")
        if tuple(self.point_channels[:3]) != ("x", "y", "z"):
            raise ValueError(f"FSDConfig.point_channels must start with x, y, z, got {self.point_channels}")
        per_class = {
            "grouping.score_thresholds": self.grouping.score_thresholds,
            "grouping.warmup_topk": self.grouping.warmup_topk,
            "grouping.vote_voxel_sizes": self.grouping.vote_voxel_sizes,
            "grouping.connect_dists": self.grouping.connect_dists,
            "gc.assign_iou": self.gc.assign_iou,
            "gc.release_pos_iou": self.gc.release_pos_iou,
            "gc.release_neg_iou": self.gc.release_neg_iou,
        }
        for name, values in per_class.items():
            if len(values) != k:
                raise ValueError(f"FSDConfig.{name} has {len(values)} entries, expected one per class ({k})")
        if self.variant not in ("plain", "agg", "nogc", "fsd"):
            raise ValueError(f"FSDConfig.variant: {self.variant!r} is not one of plain/agg/nogc/fsd")
        r = self.point_range
        if not (r[0] < r[3] and r[1] < r[4] and r[2] < r[5]):
            raise ValueError(f"FSDConfig.point_range {r} must be (xmin, ymin, zmin, xmax, ymax, zmax)")
        u = self.encoder.unet
        if len(u.stage_channels) != len(u.stage_blocks) or not u.stage_channels:
            raise ValueError(
                "FSDConfig.encoder.unet: stage_channels and stage_blocks must have the same length"
            )
        if self.input_voxel_size is not None and (
            len(self.input_voxel_size) != 3 or min(self.input_voxel_size) <= 0
        ):
            raise ValueError(
                f"FSDConfig.input_voxel_size {self.input_voxel_size} must be 3 sizes > 0 (metres)"
            )
        if self.gc.refine_rounds < 1:
            raise ValueError(f"FSDConfig.gc.refine_rounds must be >= 1, got {self.gc.refine_rounds}")
        if self.gc.refine_classes is not None and any(not 0 <= c < k for c in self.gc.refine_classes):
            raise ValueError(f"FSDConfig.gc.refine_classes {self.gc.refine_classes} must index class_names")
        if not 0.0 <= self.gc.stage1_score_weight <= 1.0:
            w = self.gc.stage1_score_weight
            raise ValueError(f"FSDConfig.gc.stage1_score_weight must lie in [0, 1], got {w}")
        self._check_class_groups()

    def _check_class_groups(self) -> None:
        if not self.class_groups:
            return
        listed = [c for g in self.class_groups for c in g.classes]
        unknown = sorted(set(listed) - set(self.class_names))
        if unknown:
            raise ValueError(f"FSDConfig.class_groups: unknown class(es) {unknown}")
        twice = sorted({c for c in listed if listed.count(c) > 1})
        missing = [c for c in self.class_names if c not in listed]
        if twice or missing:
            raise ValueError(
                f"FSDConfig.class_groups: every class in exactly one group (twice: {twice}, "
                f"missing: {missing})"
            )
        if not self.head.score_all_classes:
            raise ValueError(
                "FSDConfig.class_groups: task heads score every group (head.score_all_classes true)"
            )
        g = self.grouping
        per_group = {
            "score_thresholds": g.score_thresholds,
            "warmup_topk": g.warmup_topk,
            "vote_voxel_sizes": g.vote_voxel_sizes,
            "connect_dists": g.connect_dists,
        }
        for group, members in zip(self.class_groups, self.group_members()):
            for name, values in per_group.items():
                if len({values[i] for i in members}) > 1:
                    got = {self.class_names[i]: values[i] for i in members}
                    raise ValueError(
                        f"FSDConfig.grouping.{name}: the classes of group {group.name!r} share one "
                        f"foreground selection and CCL run, so one value, got {got}"
                    )

    def group_members(self) -> tuple[tuple[int, ...], ...]:
        """Class indices of each class group, in group order (one group per class, in class order, where
        ``class_groups`` is empty)."""
        if not self.class_groups:
            return tuple((i,) for i in range(len(self.class_names)))
        return tuple(tuple(self.class_names.index(c) for c in g.classes) for g in self.class_groups)

    @property
    def task(self) -> Task:
        """The task description (class names, point channels, point range) the data pipeline reads too."""
        return Task(tuple(self.class_names), tuple(self.point_channels), self.point_range)


def waymo_config() -> FSDConfig:
    """The authors' Waymo FSD settings (the dataclass defaults)."""
    return FSDConfig()


# The small preset's SIR / SIR2: the paper's Eq. 1 input (relative coordinates concatenated), raw channels
# only in the first block, a plain ReLU relative-position MLP: what the CPU demo was tuned with.
_SMALL_SIR = SIRConfig(
    num_blocks=3, hidden=64, refeed_raw=False, concat_rel=True, rel_mlp_norm=False, linear_bias=True
)


def small_config(**overrides: object) -> FSDConfig:
    """CPU preset for tests and the demo (the model section of ``configs/small.yaml``; a test keeps the two
    equal): Vehicle/Pedestrian/Cyclist, x/y/z/intensity, SIR hidden 64, short warm-up, flip-aware yaw, GELU
    heads, group correction trained on many small RoIs. The encoder is the SST-style one over 0.4 m BEV
    pillars (2 layers, 32-d, 8x8 windows): on the 2-core CPU a training step costs about half of the 3-stage
    16/32/64 U-Net's (``encoder.unet``, kept for ``encoder.kind=unet`` together with
    ``encoder.voxel_size=(0.3, 0.3, 0.3)``). Keyword overrides replace top-level fields."""
    cfg = FSDConfig(
        class_names=("Vehicle", "Pedestrian", "Cyclist"),
        point_channels=("x", "y", "z", "intensity"),
        tanh_channels=(),
        point_range=(-51.2, -51.2, -3.0, 51.2, 51.2, 3.0),
        variant="fsd",
        encoder=EncoderConfig(
            kind="sst",
            voxel_size=(0.4, 0.4, 6.0),
            vfe=VFEConfig(channels=(16, 32), norm_momentum=0.1),
            unet=UNetConfig(
                stage_channels=(16, 32, 64),
                stage_blocks=(1, 2, 2),
                out_channels=32,
                input_conv=False,
                lateral="subm",
                no_z_pad_stages=(),
                grid_z=None,
                norm_momentum=0.1,
            ),
            sst=SSTConfig(
                d_model=32,
                num_heads=4,
                num_layers=2,
                ffn_channels=64,
                window=(8, 8),
                out_channels=32,
                attention="dot",
                norm="layer",
                position="learned",
                token_caps_train=None,
                token_caps_test=None,
                projections=True,
            ),
        ),
        seg=SegVoteConfig(
            hidden=(64,), seg_norm="foreground", output_init="prior", norm_eps=1e-3, handoff="attached_votes"
        ),
        grouping=GroupingConfig(
            pre_voxel_size=0.2,
            score_thresholds=(0.3, 0.25, 0.25),
            warmup_iters=100,
            warmup_scope="sample",
            warmup_topk=(300, 100, 100),
            buffer_start=0.2,
            buffer_decay_iters=200,
            vote_voxel_sizes=(0.3, 0.05, 0.2),
            connect_dists=(0.6, 0.1, 0.4),
        ),
        sir=_SMALL_SIR,
        head=HeadConfig(
            shared=(128, 128),
            class_hidden=(),
            score_all_classes=False,
            cls_norm="positives",
            assign_rule="nearest",
            max_proposals_per="sample",
            yaw_loss="flip_min",
            direction_weight=0.2,
            direction_target="bin",
            activation="gelu",
            nms_iou=0.7,
            output_init="prior",
            norm_eps=1e-3,
        ),
        gc=GroupCorrectionConfig(
            max_points_per_roi=64,
            sir=_SMALL_SIR,
            mlp=(128, 128),
            dropout=0.0,
            rois_per_sample=256,
            train_score_threshold=None,
            train_max_proposals=None,
            drop_empty_rois=False,
            residual_code="metric",
            raw_channels=False,
            final_nms_iou=0.25,
            final_nms_rank="final",
            final_score_threshold=0.0,
            gt_roi_copies=8,
            reg_weight=4.0,
            iou_weight=2.0,
            add_gt_rois=True,
            flip_residual=True,
            direction_weight=1.0,
            activation="gelu",
            output_init="prior",
            soft_label="paper",
            corner_loss="box_min",
            bottom_frame="roi",
            point_copies="last",
            refine_rounds=2,
            refine_classes=(0, 2),
            stage1_score_weight=0.3,
        ),
    )
    return dataclasses.replace(cfg, **overrides)  # type: ignore[arg-type]
