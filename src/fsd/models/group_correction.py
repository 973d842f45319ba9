"""Group correction (paper Sec. 3.4): the points inside each (enlarged) proposal form its group regardless of
the earlier grouping, with a copy for every proposal a point lies in; SIR2 with the point-to-boundary geometry
as extra features predicts a residual to the box (L1, plus the release's corner loss) and an IoU score trained
with BCE on a soft label.

Per point and RoI the 13-d geometry vector of the release: local xyz in the RoI frame (3), distances to the 6
faces (6), an "in the margin" flag (inside the enlarged box, outside the proposal) (1), xyz minus the RoI
bottom centre in the RoI frame (3). It enters as a point feature (/10) and as SIR2's relative coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from fsd.models.box_coding import (
    CODE_SIZE,
    RELEASE_RESIDUAL_SIZE,
    decode_residual,
    decode_residual_release,
    encode_residual,
    encode_residual_release,
    flip_min_corner_loss,
    flip_to_nearest,
    rotate_z,
    wrap_angle,
)
from fsd.models.config import GroupCorrectionConfig
from fsd.models.losses import l1_sum, paper_iou_label, release_iou_label, soft_bce_excess_sum
from fsd.models.segmentation import mlp
from fsd.models.sir import SIR
from fsd.ops.iou3d import iou_3d
from fsd.ops.points_in_boxes import points_in_boxes_pairs
from fsd.ops.scatter import Groups

GEOMETRY_CHANNELS = 13


def enlarge_boxes(boxes: torch.Tensor, extra: float) -> torch.Tensor:
    """Grow l, w, h of (R, 7) boxes by ``extra`` metres in total (extra / 2 per side)."""
    out = boxes.clone()
    out[:, 3:6] = out[:, 3:6] + extra
    return out


def roi_geometry(xyz: torch.Tensor, rois: torch.Tensor, bottom_frame: str = "roi") -> torch.Tensor:
    """(P, 3) points paired with (P, 7) RoIs -> (P, 13) geometry vector (metres; flag 0/1): the point in the
    RoI frame (from its centre), its distances to the 6 faces, whether it lies outside the RoI, and the point
    minus the RoI's bottom centre, in the RoI frame (``bottom_frame`` "roi") or the ego frame ("ego", the
    release's ``rel_xyz``: mmdet3d boxes are bottom-centred and it does not rotate)."""
    offset = xyz - rois[:, :3]
    local = rotate_z(offset, -rois[:, 6])
    half = rois[:, 3:6] / 2
    faces = torch.cat([half - local, half + local], dim=1)
    margin = (faces.min(dim=1).values < 0).to(xyz.dtype)[:, None]
    bottom = (local if bottom_frame == "roi" else offset).clone()
    bottom[:, 2] = bottom[:, 2] + half[:, 2]
    return torch.cat([local, faces, margin, bottom], dim=1)


def points_in_rois(
    xyz: torch.Tensor,
    batch_idx: torch.Tensor,
    rois: torch.Tensor,
    roi_batch: torch.Tensor,
    max_per_roi: int,
    training: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Every (point, RoI) pair of the same sample with the point inside the RoI, at most ``max_per_roi`` per
    RoI (random subset in training, a fixed pseudo-random subset in eval). Returns (point_idx (P,), roi_idx
    (P,))."""
    dev = xyz.device
    pts_all, roi_all = [], []
    for b in torch.unique(roi_batch).tolist():
        ps = (batch_idx == b).nonzero().flatten()
        rs = (roi_batch == b).nonzero().flatten()
        if ps.numel() == 0 or rs.numel() == 0:
            continue
        pi, ri = points_in_boxes_pairs(xyz[ps], rois[rs])
        pts_all.append(ps[pi])
        roi_all.append(rs[ri])
    if not pts_all:
        empty = torch.zeros(0, dtype=torch.long, device=dev)
        return empty, empty.clone()
    pts, roi = torch.cat(pts_all), torch.cat(roi_all)
    if pts.numel() == 0:
        return pts, roi
    if training:
        key = torch.rand(pts.shape[0], device=dev)
    else:
        key = ((pts * 2654435761) % 1000003).to(torch.float32)
    # stable: the hash has ties, which an unstable multi-threaded sort orders differently from call to call
    order = torch.argsort(key, stable=True)
    order = order[torch.argsort(roi[order], stable=True)]
    pts, roi = pts[order], roi[order]
    counts = torch.bincount(roi, minlength=rois.shape[0])
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(roi.shape[0], device=dev) - starts[roi]
    keep = rank < max_per_roi
    return pts[keep], roi[keep]


@dataclass
class RoiTargets:
    """Sampled RoIs: index (R',) into the RoIs, their max IoU (R',) with a GT of their class and sample, the
    matched GT box (R', 7) and whether the IoU reaches the class's assignment threshold (R',) bool."""

    index: torch.Tensor
    iou: torch.Tensor
    gt: torch.Tensor
    positive: torch.Tensor


def sample_rois(
    rois: torch.Tensor,
    roi_batch: torch.Tensor,
    roi_class: torch.Tensor,
    gt_boxes: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    cfg: GroupCorrectionConfig,
) -> RoiTargets:
    """Per sample: 3D IoU against GT of the same class, then at most ``rois_per_sample`` RoIs with
    ``pos_fraction`` positives; negatives ``hard_neg_fraction`` from IoU in [hard_neg_iou, thr), the rest
    below."""
    dev = rois.device
    r = rois.shape[0]
    max_iou = rois.new_zeros(r)
    gt = rois.new_zeros(r, 7)
    for b, (boxes, lab) in enumerate(zip(gt_boxes, gt_labels)):
        sel = (roi_batch == b).nonzero().flatten()
        if sel.numel() == 0 or boxes.shape[0] == 0:
            continue
        boxes = boxes[:, :7].to(rois.dtype)
        iou = iou_3d(rois[sel].detach(), boxes)
        iou = torch.where(roi_class[sel][:, None] == lab[None, :], iou, torch.zeros_like(iou))
        best, arg = iou.max(dim=1)
        max_iou[sel] = best
        gt[sel] = boxes[arg]
    thr = torch.tensor(cfg.assign_iou, dtype=rois.dtype, device=dev)[roi_class]
    positive = max_iou >= thr
    chosen = []
    for b in torch.unique(roi_batch).tolist():
        sel = (roi_batch == b).nonzero().flatten()
        pos = sel[positive[sel]]
        neg = sel[~positive[sel]]
        n_pos = min(pos.numel(), int(round(cfg.rois_per_sample * cfg.pos_fraction)))
        n_neg = min(neg.numel(), cfg.rois_per_sample - n_pos)
        pos = pos[torch.randperm(pos.numel(), device=dev)[:n_pos]]
        hard = neg[max_iou[neg] >= cfg.hard_neg_iou]
        easy = neg[max_iou[neg] < cfg.hard_neg_iou]
        n_hard = min(hard.numel(), int(round(n_neg * cfg.hard_neg_fraction)))
        n_easy = min(easy.numel(), n_neg - n_hard)
        n_hard = min(hard.numel(), n_neg - n_easy)
        hard = hard[torch.randperm(hard.numel(), device=dev)[:n_hard]]
        easy = easy[torch.randperm(easy.numel(), device=dev)[:n_easy]]
        chosen.extend([pos, hard, easy])
    index = torch.cat(chosen) if chosen else torch.zeros(0, dtype=torch.long, device=dev)
    return RoiTargets(index, max_iou[index], gt[index], positive[index])


def training_rois(
    scores: torch.Tensor,
    batch_idx: torch.Tensor,
    score_threshold: float | None,
    max_per_sample: int | None,
    cap_labels: torch.Tensor | None = None,
) -> torch.Tensor:
    """Indices (K,) of the stage-1 boxes that become training RoIs: score > ``score_threshold`` and the
    ``max_per_sample`` best of each sample, or of each (sample, ``cap_labels`` value) (the release's rpn
    train_cfg, no NMS, per task head). None: no such filter. scores / batch_idx / cap_labels (R,)."""
    keep = torch.ones_like(scores, dtype=torch.bool)
    if score_threshold is not None:
        keep &= scores > score_threshold
    idx = keep.nonzero().squeeze(1)
    if max_per_sample is None or idx.numel() == 0:
        return idx
    unit = batch_idx[idx] if cap_labels is None else torch.stack([batch_idx[idx], cap_labels[idx]], 1)
    out = []
    for u in torch.unique(unit, dim=0):
        sel = idx[(unit == u).reshape(len(idx), -1).all(dim=1)]
        if sel.numel() > max_per_sample:
            sel = sel[torch.topk(scores[sel], max_per_sample).indices.sort().values]
        out.append(sel)
    return torch.cat(out).sort().values


class GroupCorrection(nn.Module):
    """SIR2 on the points of each enlarged RoI.

    forward(rois (R, 7), roi_batch (R,), xyz (P, 3), batch_idx (P,), point_feats (P, F), raw (P, raw_channels)
    or None) -> (iou logits (R,), residual codes (R, out_size), has_points (R,) bool); out_size is code_size
    plus, with ``cfg.direction_weight > 0``, a last column: the direction logit (positive: the box is turned
    by pi at decode). With
    ``raw_channels`` > 0 (the release) SIR2's input is [raw channels, point features, geometry / 10] and its
    later blocks see [raw channels, geometry / 10] again; otherwise [point features, geometry / 10].
    """

    def __init__(self, point_channels: int, cfg: GroupCorrectionConfig, raw_channels: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.raw_channels = raw_channels if cfg.raw_channels else 0
        self.code_size = RELEASE_RESIDUAL_SIZE if cfg.residual_code == "release" else CODE_SIZE
        self.has_direction = cfg.direction_weight > 0
        self.out_size = self.code_size + int(self.has_direction)
        self.sir = SIR(
            self.raw_channels + point_channels + GEOMETRY_CHANNELS,
            GEOMETRY_CHANNELS,
            cfg.sir,
            refeed_channels=self.raw_channels + GEOMETRY_CHANNELS,
        )
        c = self.sir.out_channels
        hidden = list(cfg.mlp)
        last = hidden[-1] if hidden else c
        act = cfg.activation
        self.cls = nn.Sequential(
            mlp([c, *hidden], norm="ln", act=act), nn.Dropout(cfg.dropout), nn.Linear(last, 1)
        )
        self.reg = nn.Sequential(
            mlp([c, *hidden], norm="ln", act=act), nn.Dropout(cfg.dropout), nn.Linear(last, self.out_size)
        )
        reg_out = self.reg[-1]
        assert isinstance(reg_out, nn.Linear)
        if cfg.output_init == "prior":
            nn.init.normal_(reg_out.weight, std=1e-3)
            with torch.no_grad():
                reg_out.bias.zero_()
                if self.code_size == CODE_SIZE:
                    reg_out.bias[7] = 1.0  # cos(dyaw) = 1: start at the RoI

    def forward(
        self,
        rois: torch.Tensor,
        roi_batch: torch.Tensor,
        xyz: torch.Tensor,
        batch_idx: torch.Tensor,
        point_feats: torch.Tensor,
        raw: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self.raw_channels and (raw is None or raw.shape[1] != self.raw_channels):
            got = None if raw is None else raw.shape[1]
            raise ValueError(f"GroupCorrection: raw needs {self.raw_channels} channels, got {got}")
        r = rois.shape[0]
        rois = rois.detach()
        big = enlarge_boxes(rois, self.cfg.enlarge)
        pi, ri = points_in_rois(xyz, batch_idx, big, roi_batch, self.cfg.max_points_per_roi, self.training)
        has_points = torch.bincount(ri, minlength=r) > 0
        geo = roi_geometry(xyz[pi], rois[ri], self.cfg.bottom_frame)
        geo_in = geo / 10.0
        if self.raw_channels:
            assert raw is not None
            raw_pi = raw.index_select(0, pi)
            feats = torch.cat([raw_pi, point_feats.index_select(0, pi), geo_in], dim=1)
            refeed = torch.cat([raw_pi, geo_in], dim=1)
        else:
            feats = torch.cat([point_feats.index_select(0, pi), geo_in], dim=1)
            refeed = geo_in
        groups = Groups.from_ids(ri, r)
        _, g = self.sir(feats, geo, ri, groups, refeed)
        return self.cls(g).squeeze(1), self.reg(g), has_points

    def decode(self, codes: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
        """Residual codes (R, out_size) on rois (R, 7) -> boxes (R, 7); a positive direction logit (the last
        column, where the head has one) turns the box by pi."""
        res = codes[:, : self.code_size]
        if self.cfg.residual_code == "release":
            boxes = decode_residual_release(res, rois)
        else:
            boxes = decode_residual(res, rois)
        if self.has_direction:
            yaw = wrap_angle(torch.where(codes[:, self.code_size] > 0, boxes[:, 6] + torch.pi, boxes[:, 6]))
            boxes = torch.cat([boxes[:, :6], yaw[:, None]], dim=1)
        return boxes

    def encode(self, gt: torch.Tensor, rois: torch.Tensor) -> torch.Tensor:
        """Target boxes (R, 7) on rois (R, 7) -> residual codes (R, code_size). The release's code always
        flips the target heading to within pi/2 of the RoI; the metric code only with ``flip_residual``."""
        if self.cfg.residual_code == "release":
            return encode_residual_release(gt, rois)
        if self.cfg.flip_residual:
            gt = torch.cat([gt[:, :6], flip_to_nearest(gt[:, 6], rois[:, 6])[:, None]], dim=1)
        return encode_residual(gt, rois)

    def loss(
        self,
        logits: torch.Tensor,
        codes: torch.Tensor,
        rois: torch.Tensor,
        roi_class: torch.Tensor,
        targets: RoiTargets,
        has_points: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """logits / codes / rois / roi_class of the sampled RoIs (R',). With ``drop_empty_rois`` and
        ``has_points`` (R',) the RoIs without points are left out of both losses (the release; the score loss
        keeps its normaliser, the number of sampled RoIs)."""
        cfg = self.cfg
        if cfg.soft_label == "paper":
            q = paper_iou_label(targets.iou)
        else:
            pos = torch.tensor(cfg.release_pos_iou, dtype=rois.dtype, device=rois.device)[roi_class]
            neg = torch.tensor(cfg.release_neg_iou, dtype=rois.dtype, device=rois.device)[roi_class]
            # the release's multi-class label (get_multi_class_soft_label): the ramp on the positives, 0 on
            # every sampled negative whatever its IoU
            q = torch.where(targets.positive, release_iou_label(targets.iou, pos, neg), 0.0)
        n = max(int(logits.shape[0]), 1)
        keep = torch.ones_like(targets.positive)
        if cfg.drop_empty_rois and has_points is not None:
            keep = has_points
        iou_loss = soft_bce_excess_sum(logits[keep], q[keep].detach()) / n
        p = targets.positive & keep
        num_pos = p.sum().clamp(min=1).to(codes.dtype)
        gt, r = targets.gt[p], rois[p].detach()
        res = l1_sum(codes[p][:, : self.code_size], self.encode(gt, r)) / num_pos
        out = {"loss_iou": cfg.iou_weight * iou_loss, "loss_res": cfg.reg_weight * res}
        if self.has_direction:
            against = (wrap_angle(gt[:, 6] - r[:, 6]).abs() > torch.pi / 2).to(codes.dtype)
            bce = F.binary_cross_entropy_with_logits(codes[p][:, self.code_size], against, reduction="sum")
            out["loss_gc_dir"] = cfg.direction_weight * bce / num_pos
        if cfg.corner_weight > 0:
            classes = torch.tensor(cfg.corner_classes, dtype=roi_class.dtype, device=roi_class.device)
            sel = torch.isin(roi_class[p], classes)
            release = cfg.corner_loss == "release"
            corner = flip_min_corner_loss(self.decode(codes[p][sel], r[sel]), gt[sel], per_corner=release)
            # the release: the mean over the corner classes' positives; else the sum over all positives
            norm = sel.sum().clamp(min=1).to(codes.dtype) if release else num_pos
            out["loss_corner"] = cfg.corner_weight * corner.sum() / norm
        return out
