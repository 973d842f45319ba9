"""Stage-1 sparse prediction head (paper Sec. 3.3, "Sparse Prediction"): one box per group.

A shared MLP (LayerNorm, ReLU or GELU) then, per class, a score logit and an 8-d box code relative to the
group centre (see :mod:`fsd.models.box_coding`); a group uses the outputs of its own class. A group is
positive when its centre lies inside a GT box of its class and sample; its regression target is that box.
Losses: focal on the score (normalised by the number of positives), L1 on centre offset, log size and (sin,
cos) of yaw over the positives (``yaw_loss="flip_min"``: to the nearer of yaw and yaw + pi). With
``direction_weight > 0`` a per-class direction logit learns whether the decoded heading points backwards (BCE
over the positives) and flips it at decode time.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fsd.models.box_coding import CODE_SIZE, decode_group, encode_group, flip_min_l1, wrap_angle
from fsd.models.config import HeadConfig
from fsd.models.losses import l1_sum, sigmoid_focal_loss
from fsd.models.segmentation import mlp
from fsd.ops.points_in_boxes import points_in_boxes_mask


def assign_groups_to_gt(
    centres: torch.Tensor,
    group_class: torch.Tensor,
    group_batch: torch.Tensor,
    gt_boxes: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor]:
    """For each group (centre (M, 3)), the GT box of its class and sample containing its centre.

    Returns (positive (M,) bool, target boxes (M, 7), zero where negative). Among several containing boxes the
    one with the nearest centre wins.
    """
    m = centres.shape[0]
    pos = torch.zeros(m, dtype=torch.bool, device=centres.device)
    target = centres.new_zeros(m, 7)
    for b, (boxes, lab) in enumerate(zip(gt_boxes, gt_labels)):
        if boxes.shape[0] == 0:
            continue
        sel = (group_batch == b).nonzero().flatten()
        if sel.numel() == 0:
            continue
        boxes = boxes[:, :7].to(centres.dtype)
        inside = points_in_boxes_mask(centres[sel], boxes)
        inside &= group_class[sel][:, None] == lab[None, :]
        dist = torch.cdist(centres[sel], boxes[:, :3])
        dist = torch.where(inside, dist, torch.full_like(dist, float("inf")))
        best = dist.argmin(dim=1)
        ok = inside.any(dim=1)
        pos[sel[ok]] = True
        target[sel[ok]] = boxes[best[ok]]
    return pos, target


class SparseHead(nn.Module):
    """(M, in_channels) group features -> score logits (M,), box codes (M, 8) and direction logits (M,) or
    None of each group's class."""

    def __init__(self, in_channels: int, num_classes: int, cfg: HeadConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.num_classes = num_classes
        self.shared = mlp([in_channels, *cfg.shared], norm="ln", act=cfg.activation)
        c = cfg.shared[-1] if cfg.shared else in_channels
        self.cls = nn.Linear(c, num_classes)
        self.reg = nn.Linear(c, num_classes * CODE_SIZE)
        nn.init.constant_(self.cls.bias, -2.19)
        nn.init.normal_(self.reg.weight, std=1e-3)
        nn.init.zeros_(self.reg.bias)
        self.direction = nn.Linear(c, num_classes) if cfg.direction_weight > 0 else None

    def forward(
        self, feats: torch.Tensor, group_class: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        h = self.shared(feats)
        m = feats.shape[0]
        rows = torch.arange(m, device=feats.device)
        logits = self.cls(h)[rows, group_class]
        codes = self.reg(h).view(m, self.num_classes, CODE_SIZE)[rows, group_class]
        direction = self.direction(h)[rows, group_class] if self.direction is not None else None
        return logits, codes, direction

    @staticmethod
    def decode(
        codes: torch.Tensor, centres: torch.Tensor, direction: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Boxes (M, 7); headings whose direction logit is positive ("points backwards") are turned by pi."""
        boxes = decode_group(codes, centres)
        if direction is not None:
            yaw = torch.where(direction > 0, boxes[:, 6] + torch.pi, boxes[:, 6])
            boxes = torch.cat([boxes[:, :6], wrap_angle(yaw)[:, None]], dim=1)
        return boxes

    def loss(
        self,
        logits: torch.Tensor,
        codes: torch.Tensor,
        centres: torch.Tensor,
        pos: torch.Tensor,
        target: torch.Tensor,
        direction: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """centres (M, 3) group centres; pos / target from :func:`assign_groups_to_gt`; direction (M,) logits
        when the head has them."""
        cfg = self.cfg
        num_pos = pos.sum().clamp(min=1).to(logits.dtype)
        cls = sigmoid_focal_loss(logits, pos.to(logits.dtype), cfg.focal_gamma, cfg.focal_alpha) / num_pos
        tcode = encode_group(target[pos], centres[pos])
        pcode = codes[pos]
        if cfg.yaw_loss == "flip_min":
            rot = flip_min_l1(pcode[:, 6:8], target[pos, 6]).sum()
        else:
            rot = l1_sum(pcode[:, 6:8], tcode[:, 6:8])
        out = {
            "loss_cls": cfg.cls_weight * cls,
            "loss_center": cfg.center_weight * l1_sum(pcode[:, :3], tcode[:, :3]) / num_pos,
            "loss_size": cfg.size_weight * l1_sum(pcode[:, 3:6], tcode[:, 3:6]) / num_pos,
            "loss_rot": cfg.rot_weight * rot / num_pos,
        }
        if direction is not None:
            # Target: the regressed heading points away from the GT heading (a flip fixes it).
            regressed = torch.atan2(pcode[:, 6], pcode[:, 7]).detach()
            backwards = (wrap_angle(regressed - target[pos, 6]).abs() > torch.pi / 2).to(logits.dtype)
            bce = F.binary_cross_entropy_with_logits(direction[pos], backwards, reduction="sum")
            out["loss_dir"] = cfg.direction_weight * bce / num_pos
        return out
