"""The Fully Sparse Detector (paper Sec. 3): voxelize -> sparse encoder -> point features -> segmentation and
voting -> pre-voxelization -> foreground selection -> CCL grouping -> SIR -> stage-1 boxes -> group correction
(SIR2) -> NMS -> Detections. ``config.variant`` switches the paper's ablations (plain / agg / nogc / fsd).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from torch import nn

from fsd.models.config import FSDConfig
from fsd.models.encoders.sst import SSTEncoder
from fsd.models.encoders.voxel_feature import DynamicVFE, grid_shape, make_grid
from fsd.models.group_correction import GroupCorrection, sample_rois
from fsd.models.grouping import Grouping, make_groups, pre_voxelize, select_foreground, singleton_groups
from fsd.models.heads import SparseHead, assign_groups_to_gt
from fsd.models.inputs import prepare_points
from fsd.models.postprocess import select_boxes, to_detections
from fsd.models.segmentation import SegVoteHead, point_targets
from fsd.models.sir import SIR
from fsd.ops.scatter import scatter_amax
from fsd.structures.batch import Detections, PointBatch

LOSS_KEYS_STAGE1 = ("loss_seg", "loss_vote", "loss_cls", "loss_center", "loss_size", "loss_rot")
LOSS_KEYS_GC = ("loss_iou", "loss_res")


@dataclass
class Intermediate:
    """What :meth:`FSD.predict` saw on the way (for FSD++, visualisation and benchmarks).

    xyz (N, 3) / batch_idx (N,): the points kept by the range crop; seg_scores (N, K) probabilities;
    votes (N, 3K) metric offsets; grouping: the groups (indices into the pre-voxelized points ``pre_xyz``);
    proposals: stage-1 boxes (R, 7) after NMS with ``proposal_scores`` / ``proposal_labels`` /
    ``proposal_batch``;
    timings: seconds per stage.
    """

    xyz: torch.Tensor
    batch_idx: torch.Tensor
    seg_scores: torch.Tensor
    votes: torch.Tensor
    pre_xyz: torch.Tensor
    grouping: Grouping | None = None
    proposals: torch.Tensor | None = None
    proposal_scores: torch.Tensor | None = None
    proposal_labels: torch.Tensor | None = None
    proposal_batch: torch.Tensor | None = None
    timings: dict[str, float] = field(default_factory=dict)


class _Timer:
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
    ``model.predict(batch)`` returns one :class:`Detections` per sample."""

    def __init__(self, config: FSDConfig) -> None:
        super().__init__()
        self.config = cfg = config
        k = len(cfg.class_names)
        c_in = len(cfg.point_channels)
        enc = cfg.encoder
        self.spatial_shape = grid_shape(enc.voxel_size, cfg.point_range)
        self.vfe = DynamicVFE(c_in, enc.vfe.channels)
        self.encoder: nn.Module
        if enc.kind == "unet":
            # Imported here so that the SST variant works without the sparse-conv package.
            from fsd.models.encoders.sparse_unet import SparseUNet

            self.encoder = SparseUNet(self.vfe.out_channels, enc.unet, self.spatial_shape)
        else:
            self.encoder = SSTEncoder(self.vfe.out_channels, enc.sst, self.spatial_shape[0])
        self.point_feat_channels = int(self.encoder.out_channels) + 3
        self.seg_head = SegVoteHead(self.point_feat_channels, k, cfg.seg)
        # Pre-voxelized point fields: [xyz / scale, other channels, seg logits, votes, point features].
        self.field_channels = c_in + 4 * k + self.point_feat_channels
        self.sir: SIR | None = None
        self.gc: GroupCorrection | None = None
        if cfg.variant == "plain":
            head_in = self.field_channels
        elif cfg.variant == "agg":
            head_in = self.field_channels + 3
        else:
            self.sir = SIR(self.field_channels, 3, cfg.sir)
            head_in = self.sir.out_channels
        self.head = SparseHead(head_in, k, cfg.head)
        if cfg.variant == "fsd":
            assert self.sir is not None
            self.gc = GroupCorrection(self.sir.point_channels + self.point_feat_channels, cfg.gc)
        keys = LOSS_KEYS_STAGE1 + (("loss_dir",) if cfg.head.direction_weight > 0 else ())
        if self.gc is not None:
            keys += LOSS_KEYS_GC + (("loss_corner",) if cfg.gc.corner_weight > 0 else ())
        self.loss_keys: tuple[str, ...] = keys
        self._coord_scale: torch.Tensor
        self.register_buffer("_coord_scale", torch.tensor(cfg.sir.coord_scale), persistent=False)

    # ------------------------------------------------------------------ input
    def _prepare(self, batch: PointBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Configured channels, range crop, tanh -> points (N, C) float32, batch_idx (N,) int64."""
        cfg = self.config
        return prepare_points(batch, cfg.point_channels, cfg.point_range, cfg.tanh_channels)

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

    # ------------------------------------------------------------------ forward
    def forward(self, batch: PointBatch, step: int = 0) -> dict[str, torch.Tensor]:
        """Training losses; ``step`` drives the foreground-selection warm-up and buffer decay."""
        if not self.training:
            raise RuntimeError(
                "FSD.forward computes training losses; call model.train() or use model.predict()"
            )
        out = self._run(batch, step, training=True, timer=_Timer(batch.device, False))
        assert isinstance(out, dict)
        return out

    @torch.no_grad()
    def predict(
        self, batch: PointBatch, return_intermediate: bool = False
    ) -> list[Detections] | tuple[list[Detections], Intermediate]:
        """One Detections per sample, computed in eval mode (the previous train/eval mode is restored)."""
        was_training = self.training
        self.eval()
        timer = _Timer(batch.device, return_intermediate)
        try:
            res = self._run(batch, 0, training=False, timer=timer)
        finally:
            self.train(was_training)
        assert isinstance(res, tuple)
        dets, inter = res
        if return_intermediate:
            inter.timings = timer.times
            return dets, inter
        return dets

    def _run(
        self, batch: PointBatch, step: int, training: bool, timer: _Timer
    ) -> dict[str, torch.Tensor] | tuple[list[Detections], Intermediate]:
        cfg = self.config
        k = len(cfg.class_names)
        bsz = batch.batch_size
        pts, bidx = self._prepare(batch)
        xyz = pts[:, :3]
        dev = pts.device
        if xyz.shape[0] < (2 if training else 1):
            if training:
                return self._empty_losses()
            empty_inter = Intermediate(
                xyz, bidx, pts.new_zeros(xyz.shape[0], k), pts.new_zeros(xyz.shape[0], 3 * k), xyz
            )
            return [Detections.empty(cfg.class_names, dev) for _ in range(bsz)], empty_inter

        # 1. voxels, encoder, point features
        grid = make_grid(xyz, bidx, bsz, cfg.encoder.voxel_size, cfg.point_range)
        if training and grid.coords.shape[0] < 2:
            return self._empty_losses()
        vfeat = self.vfe(pts, grid)
        if isinstance(self.encoder, SSTEncoder):
            vfeat = self.encoder(vfeat, grid.coords)
        else:
            vfeat = self.encoder(vfeat, grid.coords, bsz)
        p2v = grid.point2voxel
        # index_select: 3-4x faster than advanced indexing forward + backward on CPU (docs/ops.md)
        pfeat = torch.cat([vfeat.index_select(0, p2v), xyz - grid.centres[p2v]], dim=1)
        timer.mark("voxelize+encoder")

        # 2. segmentation and voting
        logits, vcodes = self.seg_head(pfeat)
        votes = self.seg_head.decoded_votes(vcodes)
        losses: dict[str, torch.Tensor] = {}
        if training:
            labels, offsets = point_targets(xyz, bidx, batch.gt_boxes, batch.gt_labels)
            losses.update(self.seg_head.loss(logits, vcodes, labels, offsets))
        timer.mark("seg+vote")

        # 3. pre-voxelization, foreground selection, grouping
        scale = self._coord_scale.to(pts.dtype)
        # Pooled piece by piece: the (N, F) concatenation of all point fields is never built.
        fields = [xyz / scale, pts[:, 3:], logits, votes, pfeat]
        pre = pre_voxelize(xyz, bidx, fields, cfg.grouping.pre_voxel_size, cfg.point_range)
        # The per-point tensors are pooled now: drop them (about 30 MB on an 80k-point sweep) before SIR and
        # group correction, whose temporaries would otherwise stack on top of them.
        del fields, pfeat, vfeat, vcodes
        c_in = pts.shape[1]
        p_logits = pre.fields[:, c_in : c_in + k]
        p_votes = pre.fields[:, c_in + k : c_in + 4 * k].detach()
        pi, ci = select_foreground(
            torch.sigmoid(p_logits.detach()), pre.batch_idx, bsz, cfg.grouping, step, training
        )
        chan = 3 * ci[:, None] + torch.arange(3, device=dev)[None]
        centres = pre.xyz[pi].detach() + p_votes[pi[:, None], chan]
        if cfg.variant == "plain":
            grouping = singleton_groups(pi, ci, pre.xyz[pi].detach(), pre.batch_idx[pi])
        else:
            grouping = make_groups(pi, ci, centres, pre.batch_idx[pi], k, cfg.grouping)
        timer.mark("grouping")

        # 4. group features (SIR / pooling / per voxel) and stage-1 boxes
        g = grouping
        gfields = pre.fields.index_select(0, g.point_idx)
        sir_points: torch.Tensor | None = None
        if cfg.variant == "plain":
            gfeat = gfields
        else:
            rel = pre.xyz[g.point_idx] - g.group_centre[g.group_ids]
            if cfg.variant == "agg":
                gfeat = scatter_amax(torch.cat([gfields, rel], dim=1), g.groups)
            else:
                assert self.sir is not None
                sir_points, gfeat = self.sir(gfields, rel, g.group_ids, g.groups)
        s1_logits, s1_codes, s1_direction = self.head(gfeat, g.group_class)
        s1_boxes = self.head.decode(s1_codes, g.group_centre, s1_direction)
        if training:
            pos, target = assign_groups_to_gt(
                g.group_centre, g.group_class, g.group_batch, batch.gt_boxes, batch.gt_labels
            )
            losses.update(self.head.loss(s1_logits, s1_codes, g.group_centre, pos, target, s1_direction))
        timer.mark("sir")

        # 5. group correction
        if self.gc is not None:
            assert sir_points is not None
            # [SIR point features (zero for points in no group), point features], written in place: no
            # (P, C) intermediate beside it.
            c_sir = sir_points.shape[1]
            gc_feats = pre.fields.new_zeros(pre.xyz.shape[0], c_sir + self.point_feat_channels)
            gc_feats[:, c_sir:] = pre.fields[:, -self.point_feat_channels :]
            if g.point_idx.numel():
                gc_feats[g.point_idx, :c_sir] = sir_points
            del sir_points, gfields  # only gc_feats is needed from here on
            if training:
                losses.update(self._gc_losses(s1_boxes, g, gc_feats, pre.xyz, pre.batch_idx, batch))
            else:
                return self._predict_gc(
                    s1_boxes,
                    s1_logits,
                    g,
                    gc_feats,
                    pre.xyz,
                    pre.batch_idx,
                    bsz,
                    timer,
                    Intermediate(xyz, bidx, torch.sigmoid(logits), votes, pre.xyz, g),
                )
        if training:
            return self._total(losses)
        scores = torch.sigmoid(s1_logits)
        keep = select_boxes(
            s1_boxes,
            scores,
            g.group_class,
            g.group_batch,
            cfg.head.nms_iou,
            cfg.head.score_threshold,
            cfg.head.max_proposals,
            cfg.head.pre_nms_top_k,
        )
        dets = to_detections(
            s1_boxes[keep], scores[keep], g.group_class[keep], g.group_batch[keep], bsz, cfg.class_names
        )
        timer.mark("nms")
        inter = Intermediate(
            xyz,
            bidx,
            torch.sigmoid(logits),
            votes,
            pre.xyz,
            g,
            s1_boxes[keep],
            scores[keep],
            g.group_class[keep],
            g.group_batch[keep],
        )
        return dets, inter

    def _total(self, losses: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        zero = self._zero()
        keys = self.loss_keys
        out = {key: losses[key] + zero if key in losses else zero.clone() for key in keys}
        out["loss"] = sum((out[key] for key in keys), zero)
        return out

    def _gc_losses(
        self,
        s1_boxes: torch.Tensor,
        g: Grouping,
        gc_feats: torch.Tensor,
        pxyz: torch.Tensor,
        pbatch: torch.Tensor,
        batch: PointBatch,
    ) -> dict[str, torch.Tensor]:
        cfg = self.config.gc
        assert self.gc is not None
        rois = [s1_boxes.detach()]
        roi_batch = [g.group_batch]
        roi_class = [g.group_class]
        if cfg.add_gt_rois:
            for b, (boxes, lab) in enumerate(zip(batch.gt_boxes, batch.gt_labels)):
                ok = lab >= 0
                jit = jitter_boxes(boxes[ok].to(s1_boxes.dtype), cfg.gt_roi_copies)
                rois.append(jit)
                roi_batch.append(torch.full((jit.shape[0],), b, dtype=torch.long, device=jit.device))
                roi_class.append(lab[ok].repeat(cfg.gt_roi_copies))
        all_rois, all_batch, all_class = torch.cat(rois), torch.cat(roi_batch), torch.cat(roi_class)
        targets = sample_rois(all_rois, all_batch, all_class, batch.gt_boxes, batch.gt_labels, cfg)
        idx = targets.index
        if idx.numel() == 0:
            return {}
        r, rb, rc = all_rois[idx], all_batch[idx], all_class[idx]
        logits, codes, _ = self.gc(r, rb, pxyz, pbatch, gc_feats)
        return self.gc.loss(logits, codes, r, rc, targets)

    def _predict_gc(
        self,
        s1_boxes: torch.Tensor,
        s1_logits: torch.Tensor,
        g: Grouping,
        gc_feats: torch.Tensor,
        pxyz: torch.Tensor,
        pbatch: torch.Tensor,
        bsz: int,
        timer: _Timer,
        inter: Intermediate,
    ) -> tuple[list[Detections], Intermediate]:
        cfg = self.config
        assert self.gc is not None
        s1_scores = torch.sigmoid(s1_logits)
        keep = select_boxes(
            s1_boxes,
            s1_scores,
            g.group_class,
            g.group_batch,
            cfg.head.nms_iou,
            cfg.head.score_threshold,
            cfg.head.max_proposals,
            cfg.head.pre_nms_top_k,
        )
        rois, rb, rc = s1_boxes[keep], g.group_batch[keep], g.group_class[keep]
        inter.proposals, inter.proposal_scores = rois, s1_scores[keep]
        inter.proposal_labels, inter.proposal_batch = rc, rb
        timer.mark("nms")
        logits, codes, has_points = self.gc(rois, rb, pxyz, pbatch, gc_feats)
        boxes = self.gc.decode(codes, rois)  # RoIs without points are dropped below
        if cfg.gc.refine_rounds > 1:
            again = has_points.clone()
            if cfg.gc.refine_classes is not None:
                again &= torch.isin(rc, torch.tensor(cfg.gc.refine_classes, device=rc.device))
            idx = again.nonzero().squeeze(1)
            for _ in range(cfg.gc.refine_rounds - 1):
                r_logits, r_codes, r_has = self.gc(boxes[idx], rb[idx], pxyz, pbatch, gc_feats)
                # A box that lost its points in a later round keeps its earlier refinement and score.
                idx = idx[r_has]
                boxes[idx] = self.gc.decode(r_codes[r_has], boxes[idx])
                logits[idx] = r_logits[r_has]
        scores = torch.sigmoid(logits)
        w = cfg.gc.stage1_score_weight
        if w > 0.0:
            scores = scores ** (1.0 - w) * inter.proposal_scores**w
        boxes, scores, rc, rb = boxes[has_points], scores[has_points], rc[has_points], rb[has_points]
        timer.mark("group_correction")
        if cfg.gc.final_nms_iou is not None:
            k2 = select_boxes(boxes, scores, rc, rb, cfg.gc.final_nms_iou, 0.0, cfg.head.max_proposals)
            boxes, scores, rc, rb = boxes[k2], scores[k2], rc[k2], rb[k2]
            timer.mark("nms")
        return to_detections(boxes, scores, rc, rb, bsz, cfg.class_names), inter
