"""The Fully Sparse Detector (paper Sec. 3) as stages with typed hand-offs (``fsd.models.stages``)::

    PointBatch -> prepare (channels, range crop,            points (N, C), batch_idx (N,)
                  input voxel average where configured)
      -> voxelize -> drop voxels (SST's token drop)         VoxelGrid (and the points of the kept voxels)
      -> VFE -> encoder -> point features                   (N, F)
      -> segment and vote                                   PointFields (N points)
      -> group units: pre-voxels (FSD_plain: encoder voxels) PointFields (P units)
      -> select foreground, group                           Grouping (M groups)
      -> recognise (group features + stage-1 head)          GroupPredictions
      -> propose (class-wise NMS)                           Proposals
      -> correct (group correction, optional)               Proposals
      -> list[Detections]

``FSD.forward`` (training) runs the stages up to the losses; ``FSD.predict`` (inference) up to the
detections. The paper's ablations (``config.variant``: plain / agg / nogc / fsd) are chosen once in the
constructor: the units grouping selects from, a grouping rule, a group-feature extractor
(``fsd.models.group_features``) and whether a group-correction module exists.
"""

from __future__ import annotations

import time

import torch
from torch import nn

from fsd.determinism import deterministic_on_cpu
from fsd.models.box_coding import wrap_angle
from fsd.models.config import FSDConfig
from fsd.models.encoders import build_encoder
from fsd.models.encoders.voxel_feature import DynamicVFE, VoxelGrid, grid_shape, make_grid
from fsd.models.group_correction import GroupCorrection, sample_rois, training_rois
from fsd.models.group_features import (
    GroupFeatures,
    GroupRule,
    GroupUnits,
    MaxPooledFields,
    PointFieldsPerGroup,
    PreVoxels,
    SIRFeatures,
    ccl_groups,
    encoder_voxel_fields,
    point_groups,
    voted_point_groups,
)
from fsd.models.grouping import ClassGroups, Grouping, select_foreground
from fsd.models.heads import SparseHead, all_class_rows
from fsd.models.inputs import prepare_points
from fsd.models.postprocess import refined_nms, select_boxes, to_detections
from fsd.models.segmentation import build_seg_head, point_targets
from fsd.models.sir import SIR
from fsd.models.stages import CorrectionPoints, GroupPredictions, Intermediates, PointFields, Proposals
from fsd.ops.voxelize import voxel_downsample
from fsd.structures.batch import Detections, PointBatch

LOSS_KEYS_STAGE1 = ("loss_seg", "loss_vote", "loss_cls", "loss_center", "loss_size", "loss_rot")
LOSS_KEYS_GC = ("loss_iou", "loss_res")


class _Timer:
    """Seconds per stage name, summed (CUDA synchronised at every mark); a disabled timer does nothing."""

    def __init__(self, device: torch.device, enabled: bool) -> None:
        self.device, self.enabled = device, enabled
        self.times: dict[str, float] = {}
        self._t = time.perf_counter()

    def mark(self, name: str) -> None:
        if not self.enabled:
            return
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        now = time.perf_counter()
        self.times[name] = self.times.get(name, 0.0) + now - self._t
        self._t = now


def turn_half(boxes: torch.Tensor) -> torch.Tensor:
    """(M, 7) boxes, each turned by pi with probability 1/2 (RoIs for group correction's direction logit,
    which then sees both answers)."""
    turn = torch.rand(boxes.shape[0], device=boxes.device) < 0.5
    out = boxes.clone()
    out[:, 6] = wrap_angle(torch.where(turn, boxes[:, 6] + torch.pi, boxes[:, 6]))
    return out


def jitter_boxes(boxes: torch.Tensor, copies: int) -> torch.Tensor:
    """(M, 7) GT boxes -> (M * copies, 7) randomly perturbed copies (extra RoIs for stage-2 training)."""
    if boxes.shape[0] == 0 or copies <= 0:
        return boxes.new_zeros(0, 7)
    b = boxes[:, :7].repeat(copies, 1)
    noise = torch.randn_like(b)
    out = b.clone()
    out[:, :3] = b[:, :3] + noise[:, :3] * 0.1 * b[:, 3:6]
    out[:, 3:6] = b[:, 3:6] * (noise[:, 3:6] * 0.08).exp()
    out[:, 6] = b[:, 6] + noise[:, 6] * 0.15
    return out


class FSD(nn.Module):
    """FSD detector. ``model(batch, step)`` in training returns a dict of losses with ``loss`` the total;
    ``model.predict(batch)`` returns one :class:`Detections` per sample; ``model.predict_with_intermediates``
    adds what the stages saw (:class:`Intermediates`).

    Parameters keep the names of the single-function model (``vfe``, ``encoder``, ``seg_head``, ``sir``,
    ``head``, ``gc``), so checkpoints written before the stages load unchanged.
    """

    def __init__(self, config: FSDConfig) -> None:
        super().__init__()
        self.config = cfg = config
        k = len(cfg.class_names)
        c_in = len(cfg.point_channels)
        enc = cfg.encoder
        self.spatial_shape = grid_shape(enc.voxel_size, cfg.point_range)
        self.vfe = DynamicVFE(c_in, enc.vfe.channels, enc.vfe.norm_momentum)
        self.encoder = build_encoder(self.vfe.out_channels, enc, self.spatial_shape)
        self.point_feat_channels = int(self.encoder.out_channels) + 3
        self.seg_head = build_seg_head(self.point_feat_channels, k, cfg.seg)
        # Channels of PointFields.stacked(): scaled xyz, other channels, seg logits, votes, point features.
        self.field_channels = c_in + 4 * self.seg_head.num_logits + self.point_feat_channels
        # Classes that select foreground, vote, run CCL and share a head together (every class its own group
        # unless ``class_groups``).
        self.class_groups = ClassGroups(cfg.group_members())
        # The variant, chosen once here: the units it groups, grouping rule, group-feature extractor, group
        # correction or not. FSD_plain per encoder voxel (the paper's) groups the encoder voxels.
        per_voxel = cfg.variant == "plain" and cfg.grouping.plain_units == "encoder_voxels"
        self.group_units: GroupUnits = (
            encoder_voxel_fields if per_voxel else PreVoxels(cfg.grouping.pre_voxel_size, cfg.point_range)
        )
        self.group_rule: GroupRule = ccl_groups
        if cfg.variant == "plain":
            voted = per_voxel and cfg.grouping.plain_centre == "vote"
            self.group_rule = voted_point_groups if voted else point_groups
        self.sir: SIR | None = None
        self.group_features: GroupFeatures
        if cfg.variant == "plain":
            self.group_features = PointFieldsPerGroup(self.field_channels)
        elif cfg.variant == "agg":
            self.group_features = MaxPooledFields(self.field_channels)
        else:
            # the release re-feeds the raw channels (scaled xyz + input channels) to every SIR block
            self.sir = SIR(self.field_channels, 3, cfg.sir, refeed_channels=c_in)
            self.group_features = SIRFeatures(self.sir)
        tasks = None if self.class_groups.identity else self.class_groups.members
        self.head = SparseHead(self.group_features.out_channels, k, cfg.head, tasks)
        self.gc: GroupCorrection | None = None
        if cfg.variant == "fsd":
            assert self.sir is not None
            self.gc = GroupCorrection(
                self.sir.point_channels + self.point_feat_channels, cfg.gc, raw_channels=c_in
            )
        keys = LOSS_KEYS_STAGE1 + (("loss_dir",) if cfg.head.direction_weight > 0 else ())
        if self.gc is not None:
            keys += LOSS_KEYS_GC + (("loss_corner",) if cfg.gc.corner_weight > 0 else ())
            keys += ("loss_gc_dir",) if cfg.gc.direction_weight > 0 else ()
        self.loss_keys: tuple[str, ...] = keys
        self._coord_scale: torch.Tensor
        self.register_buffer("_coord_scale", torch.tensor(cfg.sir.coord_scale), persistent=False)
        self._class_group: torch.Tensor  # (K,) the class group of each class
        self.register_buffer("_class_group", self.class_groups.group_of(), persistent=False)

    # ------------------------------------------------------------------ training
    def forward(self, batch: PointBatch, step: int = 0) -> dict[str, torch.Tensor]:
        """Training losses (every key of ``loss_keys`` and ``loss`` their sum); ``step`` drives the
        foreground-selection warm-up and buffer decay."""
        if not self.training:
            raise RuntimeError(
                "FSD.forward computes training losses; call model.train() or use model.predict()"
            )
        pts, bidx = self.prepare(batch)
        if pts.shape[0] < 2:
            return self._empty_losses()
        grid = self.voxelize(pts, bidx, batch.batch_size)
        pts, bidx, grid = self.drop_voxels(pts, bidx, grid)
        if grid.coords.shape[0] < 2:
            return self._empty_losses()
        points, seg_logits, vote_codes = self.segment(pts, bidx, self.encode(pts, grid))
        labels, offsets = point_targets(
            points.xyz, bidx, batch.gt_boxes, batch.gt_labels, self.config.seg.ignored_boxes
        )
        losses = dict(self.seg_head.loss(seg_logits, vote_codes, labels, offsets))
        fields = self.group_units(points, grid)
        del points, seg_logits, vote_codes, grid  # pooled now (see predict)
        grouping = self.group(fields, batch.batch_size, step, training=True)
        preds = self.recognise(fields, grouping)
        p = preds
        pos, target = self.head.targets(p.centres, p.labels, p.batch_idx, batch.gt_boxes, batch.gt_labels)
        losses.update(
            self.head.loss(p.logits, p.codes, p.centres, pos, target, p.direction, p.labels, p.num_groups)
        )
        if self.gc is not None:
            # Stage-1 boxes are the candidate RoIs (no NMS in training): those scoring above
            # gc.train_score_threshold, at most gc.train_max_proposals per sample (None: every one).
            every = Proposals(p.boxes.detach(), torch.sigmoid(p.logits.detach()), p.labels, p.batch_idx)
            gcc = self.config.gc
            cap = self._proposal_cap_labels(every.labels) if gcc.train_max_proposals_per == "head" else None
            rois = every[
                training_rois(
                    every.scores, every.batch_idx, gcc.train_score_threshold, gcc.train_max_proposals, cap
                )
            ]
            gc_points = self.correction_points(fields, grouping, preds)
            del preds
            losses.update(self.correction_losses(rois, gc_points, batch))
        return self._total(losses)

    def correction_losses(
        self, rois: Proposals, gc_points: CorrectionPoints, batch: PointBatch
    ) -> dict[str, torch.Tensor]:
        """Group-correction losses on RoIs sampled from ``rois`` (plus jittered GT copies where
        ``gc.add_gt_rois``); ``gc_points``: the rows the RoIs gather (:meth:`correction_points`)."""
        cfg = self.config.gc
        assert self.gc is not None
        parts = [rois]
        if cfg.add_gt_rois:
            for b, (boxes, lab) in enumerate(zip(batch.gt_boxes, batch.gt_labels)):
                ok = lab >= 0
                jit = jitter_boxes(boxes[ok].to(rois.boxes.dtype), cfg.gt_roi_copies)
                if cfg.direction_weight > 0:
                    jit = turn_half(jit)
                n = jit.shape[0]
                sample = torch.full((n,), b, dtype=torch.long, device=jit.device)
                parts.append(Proposals(jit, jit.new_ones(n), lab[ok].repeat(cfg.gt_roi_copies), sample))
        candidates = Proposals.cat(parts)
        targets = sample_rois(
            candidates.boxes, candidates.batch_idx, candidates.labels, batch.gt_boxes, batch.gt_labels, cfg
        )
        if targets.index.numel() == 0:
            return {}
        r = candidates[targets.index]
        g = gc_points
        logits, codes, has_points = self.gc(r.boxes, r.batch_idx, g.xyz, g.batch_idx, g.features, g.raw)
        return self.gc.loss(logits, codes, r.boxes, r.labels, targets, has_points)

    def _zero(self) -> torch.Tensor:
        # Touch every parameter so that each loss term has a gradient path (and DDP sees all parameters used).
        return sum(
            (p.view(-1)[0] * 0.0 for p in self.parameters()), torch.zeros((), device=self._coord_scale.device)
        )

    def _empty_losses(self) -> dict[str, torch.Tensor]:
        zero = self._zero()
        out = {k: zero.clone() for k in self.loss_keys}
        out["loss"] = zero
        return out

    def _total(self, losses: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        zero = self._zero()
        keys = self.loss_keys
        out = {key: losses[key] + zero if key in losses else zero.clone() for key in keys}
        out["loss"] = sum((out[key] for key in keys), zero)
        return out

    # ------------------------------------------------------------------ inference
    @torch.no_grad()
    def predict(self, batch: PointBatch) -> list[Detections]:
        """One Detections per sample, computed in eval mode (the previous train/eval mode is restored)."""
        return self._infer(batch, keep=False)[0]

    @torch.no_grad()
    def predict_with_intermediates(self, batch: PointBatch) -> tuple[list[Detections], Intermediates]:
        """As :meth:`predict`, with the points, groups, stage-1 proposals and per-stage seconds on the way."""
        dets, inter = self._infer(batch, keep=True)
        assert inter is not None
        return dets, inter

    def _infer(self, batch: PointBatch, keep: bool) -> tuple[list[Detections], Intermediates | None]:
        was_training = self.training
        self.eval()
        try:
            # on CPU, deterministic kernels: with two or more threads a prediction otherwise varies
            with deterministic_on_cpu(batch.device):
                return self._detect(batch, _Timer(batch.device, keep), keep)
        finally:
            self.train(was_training)

    def _detect(
        self, batch: PointBatch, timer: _Timer, keep: bool
    ) -> tuple[list[Detections], Intermediates | None]:
        cfg = self.config
        bsz = batch.batch_size
        pts, bidx = self.prepare(batch)
        if pts.shape[0] == 0:
            k = len(cfg.class_names)
            xyz = pts[:, :3]
            empty = Intermediates(xyz, bidx, pts.new_zeros(0, k), pts.new_zeros(0, 3 * k), xyz)
            return [
                Detections.empty(cfg.class_names, pts.device) for _ in range(bsz)
            ], empty if keep else None
        grid = self.voxelize(pts, bidx, bsz)
        pts, bidx, grid = self.drop_voxels(pts, bidx, grid)
        feats = self.encode(pts, grid)
        timer.mark("voxelize+encoder")
        points, _, _ = self.segment(pts, bidx, feats)
        del feats
        timer.mark("seg+vote")
        k = len(cfg.class_names)
        seen = (
            (
                points.xyz,
                points.batch_idx,
                self.seg_head.class_scores(points.seg_logits),
                points.votes[:, : 3 * k],
            )
            if keep
            else None
        )
        fields = self.group_units(points, grid)
        del grid
        # The per-point fields are pooled now: drop them (about 30 MB on an 80k-point sweep) before SIR and
        # group correction, whose temporaries would otherwise stack on top of them.
        del points
        grouping = self.group(fields, bsz, 0, training=False)
        timer.mark("grouping")
        preds = self.recognise(fields, grouping)
        timer.mark("sir")
        proposals = self.propose(preds, grouping)
        timer.mark("nms")
        final = proposals
        if self.gc is not None:
            gc_points = self.correction_points(fields, grouping, preds)
            del preds  # only gc_points is needed from here on
            final = self.correct(proposals, gc_points, timer)
        dets = to_detections(final.boxes, final.scores, final.labels, final.batch_idx, bsz, cfg.class_names)
        if seen is None:
            return dets, None
        return dets, Intermediates(*seen, fields.xyz, grouping, proposals, timer.times)

    # ------------------------------------------------------------------ the stages
    def prepare(self, batch: PointBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """The configured channels, cropped to the range, tanh where configured, then (``input_voxel_size``,
        the release's FSD++) every channel averaged per input voxel: points (N, C) float32 (x, y, z in metres
        first), batch_idx (N,) int64."""
        cfg = self.config
        pts, bidx = prepare_points(batch, cfg.point_channels, cfg.point_range, cfg.tanh_channels)
        if cfg.input_voxel_size is not None:
            pts, bidx = voxel_downsample(pts, bidx, cfg.input_voxel_size, cfg.point_range)
        return pts, bidx

    def voxelize(self, points: torch.Tensor, batch_idx: torch.Tensor, batch_size: int) -> VoxelGrid:
        """The encoder's voxels (``encoder.voxel_size`` metres) of points (N, C) inside the range."""
        cfg = self.config
        return make_grid(points[:, :3], batch_idx, batch_size, cfg.encoder.voxel_size, cfg.point_range)

    def drop_voxels(
        self, points: torch.Tensor, batch_idx: torch.Tensor, grid: VoxelGrid
    ) -> tuple[torch.Tensor, torch.Tensor, VoxelGrid]:
        """The encoder's token drop (SST: at most the cap of voxels per window, ``encoder.sst.token_caps_*``):
        the points of the dropped voxels leave the model, as in the release (its Voxel2PointScatterNeck masks
        them out of the segmentation, its targets and everything after), and the grid is rebuilt over the
        rest. Unchanged where the encoder keeps every voxel."""
        keep = self.encoder.keep_voxels(grid.coords)
        if keep is None or bool(keep.all()):
            return points, batch_idx, grid
        on = keep[grid.point2voxel]
        points, batch_idx = points[on], batch_idx[on]
        return points, batch_idx, self.voxelize(points, batch_idx, grid.batch_size)

    def encode(self, points: torch.Tensor, grid: VoxelGrid) -> torch.Tensor:
        """VFE, voxel encoder, then per point (N, point_feat_channels): its voxel's feature and its offset
        (metres) to the voxel centre."""
        vfeat = self.vfe(points, grid)
        vfeat = self.encoder(vfeat, grid.coords, grid.batch_size)
        p2v = grid.point2voxel
        # index_select: 3-4x faster than advanced indexing forward + backward on CPU (docs/ops.md)
        return torch.cat([vfeat.index_select(0, p2v), points[:, :3] - grid.centres[p2v]], dim=1)

    def segment(
        self, points: torch.Tensor, batch_idx: torch.Tensor, features: torch.Tensor
    ) -> tuple[PointFields, torch.Tensor, torch.Tensor]:
        """Segmentation logits and centre votes from the point features (N, F) -> the points' fields (what
        the later stages read, per ``seg.handoff``), the (N, L) logits and the (N, 3L) encoded vote codes
        (what the segmentation losses read)."""
        logits, vote_codes = self.seg_head(features)
        votes = self.seg_head.decoded_votes(vote_codes)
        xyz = points[:, :3]
        scaled = xyz / self._coord_scale.to(points.dtype)
        channels = points[:, 3:]
        if self.config.seg.handoff == "detached_codes":
            fields = PointFields(
                xyz,
                batch_idx,
                scaled,
                channels,
                logits.detach(),
                votes.detach(),
                features,
                sir_votes=vote_codes.detach(),
            )
        else:
            fields = PointFields(xyz, batch_idx, scaled, channels, logits, votes, features)
        return fields, logits, vote_codes

    def pre_voxelize(self, points: PointFields) -> PointFields:
        """Every field averaged per ``grouping.pre_voxel_size`` pre-voxel (N points -> P pre-voxels)."""
        cfg = self.config
        return points.pool(cfg.grouping.pre_voxel_size, cfg.point_range)

    def group(self, fields: PointFields, batch_size: int, step: int, training: bool) -> Grouping:
        """Foreground (point, class group) copies by score (top-k warm-up and buffer in training), then the
        variant's grouping rule (CCL on voted centres; FSD_plain: one group per copy). Every class is its own
        group unless ``class_groups``: then a group's score is its classes' summed softmax probability and its
        points vote with their arg-max member's offsets (``ClassGroups``)."""
        cg = self.class_groups
        group_cfg = cg.grouping_config(self.config.grouping)  # the per-class values per group
        logits = fields.seg_logits.detach()
        scores = cg.scores(self.seg_head.class_scores(logits), self.seg_head.exclusive_scores)
        pi, gi = select_foreground(scores, fields.batch_idx, batch_size, group_cfg, step, training)
        voting = fields if cg.identity else fields.with_votes(cg.votes(logits, fields.votes.detach()))
        return self.group_rule(voting, pi, gi, cg.num_groups, group_cfg)

    def recognise(self, fields: PointFields, grouping: Grouping) -> GroupPredictions:
        """Group features (the variant's extractor) and the stage-1 head: one box per group of its class, or
        (``head.score_all_classes``, the release) one per group and class."""
        g = grouping
        point_features, feats = self.group_features(fields, g)
        m = int(g.group_centre.shape[0])
        if self.config.head.score_all_classes:
            rows = all_class_rows(*self.head.forward_all(feats), g.group_centre, g.group_batch)
            boxes = self.head.decode(rows.codes, rows.centre, rows.direction)
            return GroupPredictions(
                rows.logits, rows.codes, rows.direction, boxes, rows.label, rows.batch, rows.centre, m,
                point_features,
            )  # fmt: skip
        logits, codes, direction = self.head(feats, g.group_class)
        boxes = self.head.decode(codes, g.group_centre, direction)
        return GroupPredictions(
            logits, codes, direction, boxes, g.group_class, g.group_batch, g.group_centre, m, point_features
        )

    def raw_fields(self, fields: PointFields) -> torch.Tensor | None:
        """(P, C) the raw channels (scaled xyz, input channels) group correction's SIR2 re-reads, or None
        where it does not (``gc.raw_channels``)."""
        assert self.gc is not None
        if not self.gc.raw_channels:
            return None
        return torch.cat([fields.scaled_xyz, fields.channels], dim=1)

    def propose(self, preds: GroupPredictions, grouping: Grouping) -> Proposals:
        """Stage-1 boxes above ``head.score_threshold`` after per-sample class-wise NMS (``head.nms_iou``),
        at most ``head.max_proposals`` per sample (and class or task head, ``head.max_proposals_per``),
        grouped by sample and sorted by score."""
        cfg = self.config.head
        every = Proposals(preds.boxes, torch.sigmoid(preds.logits), preds.labels, preds.batch_idx)
        cap = self._proposal_cap_labels(every.labels)
        keep = select_boxes(
            every.boxes,
            every.scores,
            every.labels,
            every.batch_idx,
            cfg.nms_iou,
            cfg.score_threshold,
            cfg.max_proposals,
            cfg.pre_nms_top_k,
            cap_per_label=cap is not None,
            cap_labels=cap,
        )
        return every[keep]

    def _proposal_cap_labels(self, labels: torch.Tensor) -> torch.Tensor | None:
        """What the proposal cap counts by (``head.max_proposals_per``): the class, its task head (class
        group) or nothing (None: per sample)."""
        per = self.config.head.max_proposals_per
        return None if per == "sample" else labels if per == "class" else self._class_group[labels]

    def correction_points(
        self, fields: PointFields, grouping: Grouping, preds: GroupPredictions
    ) -> CorrectionPoints:
        """What group correction pools, row by row: the SIR feature (zero for points in no group) and the
        point features of each pre-voxel (``gc.point_copies: last``: a point in two groups keeps its last
        copy's SIR feature), or of each point in no group and then every grouped copy with its own SIR
        feature (``all``, the release)."""
        assert self.gc is not None
        sir_points = preds.point_features
        if sir_points is None:
            raise ValueError("FSD.correction_points: group correction needs the SIR point features")
        c_sir = sir_points.shape[1]
        raw = self.raw_fields(fields)
        idx = grouping.point_idx
        if self.config.gc.point_copies == "last":
            # Written in place: no (P, C) intermediate beside it.
            out = fields.features.new_zeros(len(fields), c_sir + self.point_feat_channels)
            out[:, c_sir:] = fields.features
            if idx.numel():
                out[idx, :c_sir] = sir_points
            return CorrectionPoints(fields.xyz, fields.batch_idx, out, raw)
        grouped = torch.zeros(len(fields), dtype=torch.bool, device=fields.xyz.device)
        grouped[idx] = True
        rows = torch.cat([(~grouped).nonzero().squeeze(1), idx])
        n_free = len(rows) - len(idx)
        out = fields.features.new_zeros(len(rows), c_sir + self.point_feat_channels)
        out[:, c_sir:] = fields.features[rows]
        out[n_free:, :c_sir] = sir_points
        return CorrectionPoints(
            fields.xyz[rows], fields.batch_idx[rows], out, None if raw is None else raw[rows]
        )

    def correct(
        self, proposals: Proposals, gc_points: CorrectionPoints, timer: _Timer | None = None
    ) -> Proposals:
        """Group correction of the stage-1 proposals (RoIs): refined boxes and their scores; RoIs with no
        point are dropped. Test-time options: ``gc.refine_rounds`` (rounds after the first re-gather the
        points inside the previous round's boxes, for ``gc.refine_classes``), ``gc.stage1_score_weight``
        (score s2^(1 - w) * s1^w) and ``gc.final_nms_iou`` (a second class-wise NMS)."""
        cfg = self.config
        assert self.gc is not None
        timer = timer or _Timer(proposals.boxes.device, False)
        rois, rb, rc = proposals.boxes, proposals.batch_idx, proposals.labels
        g = gc_points
        logits, codes, has_points = self.gc(rois, rb, g.xyz, g.batch_idx, g.features, g.raw)
        boxes = self.gc.decode(codes, rois)  # RoIs without points are dropped below
        if cfg.gc.refine_rounds > 1:
            again = has_points.clone()
            if cfg.gc.refine_classes is not None:
                again &= torch.isin(rc, torch.tensor(cfg.gc.refine_classes, device=rc.device))
            idx = again.nonzero().squeeze(1)
            for _ in range(cfg.gc.refine_rounds - 1):
                r_logits, r_codes, r_has = self.gc(boxes[idx], rb[idx], g.xyz, g.batch_idx, g.features, g.raw)
                # A box that lost its points in a later round keeps its earlier refinement and score.
                idx = idx[r_has]
                boxes[idx] = self.gc.decode(r_codes[r_has], boxes[idx])
                logits[idx] = r_logits[r_has]
        scores = torch.sigmoid(logits)
        w = cfg.gc.stage1_score_weight
        if w > 0.0:
            scores = scores ** (1.0 - w) * proposals.scores**w
        refined = Proposals(boxes, scores, rc, rb)[has_points]
        timer.mark("group_correction")
        if cfg.gc.final_nms_iou is not None:
            # The release's second class-wise NMS on the refined boxes, ranked on the stage-1 score.
            r = refined
            keep = refined_nms(
                r.boxes,
                r.scores,
                proposals.scores[has_points],
                r.labels,
                r.batch_idx,
                cfg.gc.final_nms_iou,
                cfg.gc.final_nms_rank,
                cfg.gc.final_score_threshold,
                cfg.head.max_proposals,
            )
            refined = r[keep]
            timer.mark("nms")
        return refined
