"""Stage-1 sparse prediction head (paper Sec. 3.3, "Sparse Prediction"): one box per group and class.

A shared MLP (LayerNorm, ReLU or GELU) then, per class, one MLP per attribute (``class_hidden`` hidden layers,
the release's 2 x 128): a score logit, centre offset (3), log size (3) and (sin, cos) of yaw (2) relative to
the group centre (see :mod:`fsd.models.box_coding`), optionally a direction logit. With
``score_all_classes`` (the release) every class head scores and regresses every group
(:meth:`SparseHead.forward_all`, flattened to one row per (group, class) by :func:`all_class_rows`);
otherwise a group uses the outputs of the class it was grouped under (:meth:`SparseHead.forward`). With class
groups (the release's AV2 ``tasks``) a :class:`TaskHead` per group scores each of its classes and regresses
one box for all of them, on every group; :meth:`SparseHead.forward_all` still returns one column per class
(the classes of a task share its box code), and positives follow the release's per-task assignment
(:func:`assign_groups_to_task_gt`).

A row (group, class k) is positive when the group centre lies inside a GT box of class k and its sample; its
regression target is that box. Losses: focal on the score, normalised by the number of groups (``cls_norm:
clusters``, the release, whose regression terms are then normalised per class by that class's positives) or
by the positives; L1 (or smooth L1) on centre offset, log size and (sin, cos) of yaw over the positives
(``yaw_loss="flip_min"``: to the nearer of yaw and yaw + pi). With ``direction_weight > 0`` a per-class
direction logit (BCE over the positives) learns which half-turn of width pi the GT heading lies in
(``direction_target="bin"``; decode puts the regressed axis into it) or whether the regressed heading points
backwards (``"regressed"``; decode flips it).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from fsd.models.box_coding import (
    CODE_SIZE,
    decode_group,
    direction_bin,
    encode_group,
    flip_min_l1,
    heading_from_bin,
    wrap_angle,
)
from fsd.models.config import HeadConfig
from fsd.models.grouping import ClassGroups
from fsd.models.losses import l1_sum, sigmoid_focal_loss, smooth_l1_sum
from fsd.models.segmentation import mlp
from fsd.ops.points_in_boxes import points_in_boxes_mask


def assign_groups_to_gt(
    centres: torch.Tensor,
    group_class: torch.Tensor,
    group_batch: torch.Tensor,
    gt_boxes: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    rule: str = "nearest",
) -> tuple[torch.Tensor, torch.Tensor]:
    """For each group (centre (M, 3)), the GT box of its class and sample containing its centre.

    Returns (positive (M,) bool, target boxes (M, 7), zero where negative). Among several containing boxes
    ``rule`` picks: "nearest" centre, or "first" in GT order (the release's points_in_boxes).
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
        if rule == "first":
            best = inside.to(torch.uint8).argmax(dim=1)  # argmax returns the first maximal index
        else:
            dist = torch.cdist(centres[sel], boxes[:, :3])
            dist = torch.where(inside, dist, torch.full_like(dist, float("inf")))
            best = dist.argmin(dim=1)
        ok = inside.any(dim=1)
        pos[sel[ok]] = True
        target[sel[ok]] = boxes[best[ok]]
    return pos, target


@dataclass
class ClassRows:
    """Stage-1 outputs flattened to one row per (group, class) (the release's every-class scoring).

    logits (R,), codes (R, 8), direction (R,) or None, centre (R, 3), label (R,) class index, batch (R,)
    sample, group (R,) index of the group; R = groups x classes, group-major."""

    logits: torch.Tensor
    codes: torch.Tensor
    direction: torch.Tensor | None
    centre: torch.Tensor
    label: torch.Tensor
    batch: torch.Tensor
    group: torch.Tensor


def all_class_rows(
    logits: torch.Tensor,
    codes: torch.Tensor,
    direction: torch.Tensor | None,
    centres: torch.Tensor,
    group_batch: torch.Tensor,
) -> ClassRows:
    """(M, K) logits, (M, K, 8) codes, (M, K) direction logits or None of :meth:`SparseHead.forward_all`
    with the groups' centres (M, 3) and samples (M,) -> one row per (group, class)."""
    m, k = logits.shape
    group = torch.arange(m, device=logits.device).repeat_interleave(k)
    label = torch.arange(k, device=logits.device).repeat(m)
    return ClassRows(
        logits.reshape(m * k),
        codes.reshape(m * k, CODE_SIZE),
        direction.reshape(m * k) if direction is not None else None,
        centres.index_select(0, group),
        label,
        group_batch.index_select(0, group),
        group,
    )


def assign_groups_to_task_gt(
    centres: torch.Tensor,
    row_class: torch.Tensor,
    row_batch: torch.Tensor,
    gt_boxes: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    class_groups: tuple[tuple[int, ...], ...],
    rule: str = "first",
) -> tuple[torch.Tensor, torch.Tensor]:
    """The release's per-task assignment (SparseClusterHeadV2 ``modify_gt_for_single_task`` and
    ``assign_single``) on rows (group, class k): among the GT boxes of the row's sample whose class is in k's
    task and that contain the centre (R, 3), one box: the first in the task's order (by the class's place in
    the task, then GT order; ``rule="first"``) or the nearest centre. The row is positive when that box's
    class is k.

    Returns (positive (R,) bool, target boxes (R, 7), zero where negative): a group is positive for at most
    one class of each task."""
    r = centres.shape[0]
    dev = centres.device
    task = ClassGroups(class_groups).group_of(dev)
    rank = torch.zeros_like(task)  # a class's place in its task
    for members in class_groups:
        rank[list(members)] = torch.arange(len(members), device=dev)
    pos = torch.zeros(r, dtype=torch.bool, device=dev)
    target = centres.new_zeros(r, 7)
    for b, (boxes, lab) in enumerate(zip(gt_boxes, gt_labels)):
        valid = lab >= 0
        boxes, lab = boxes[valid][:, :7].to(centres.dtype), lab[valid]
        sel = (row_batch == b).nonzero().flatten()
        if boxes.shape[0] == 0 or sel.numel() == 0:
            continue
        inside = points_in_boxes_mask(centres[sel], boxes)
        inside &= task[row_class[sel]][:, None] == task[lab][None, :]
        if rule == "first":
            n = boxes.shape[0]
            key = (rank[lab] * n + torch.arange(n, device=dev)).to(centres.dtype)[None].expand_as(inside)
        else:
            key = torch.cdist(centres[sel], boxes[:, :3])
        best = torch.where(inside, key, torch.full_like(key, float("inf"))).argmin(dim=1)
        ok = inside.any(dim=1) & (lab[best] == row_class[sel])
        pos[sel[ok]] = True
        target[sel[ok]] = boxes[best[ok]]
    return pos, target


def _out_layer(seq: nn.Sequential) -> nn.Linear:
    last = seq[-1]
    assert isinstance(last, nn.Linear)
    return last


def _attr_mlp(c_in: int, hidden: tuple[int, ...], c_out: int, act: str, eps: float) -> nn.Sequential:
    """hidden Linear -> LayerNorm(eps) -> act layers, then a plain Linear to ``c_out`` (the release's
    build_mlp with is_head)."""
    layers: list[nn.Module] = [mlp([c_in, *hidden], norm="ln", act=act, eps=eps)] if hidden else []
    layers.append(nn.Linear(hidden[-1] if hidden else c_in, c_out))
    return nn.Sequential(*layers)


def prior_init(score: nn.Linear, boxes: list[nn.Linear]) -> None:
    """``output_init: prior``: the score bias at RetinaNet's focal-loss prior (probability 0.1), box outputs
    near zero (weights N(0, 1e-3), bias 0). ``release`` leaves PyTorch's defaults, as the release does."""
    nn.init.constant_(score.bias, -2.19)
    for layer in boxes:
        nn.init.normal_(layer.weight, std=1e-3)
        nn.init.zeros_(layer.bias)


class ClassHead(nn.Module):
    """One class's outputs from shared features (M, C): score logit (M,), code (M, 8), direction (M,) or
    None; one MLP per attribute."""

    def __init__(
        self,
        c_in: int,
        hidden: tuple[int, ...],
        act: str,
        direction: bool,
        num_scores: int = 1,
        output_init: str = "release",
        norm_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        self.score = _attr_mlp(c_in, hidden, num_scores, act, norm_eps)
        self.center = _attr_mlp(c_in, hidden, 3, act, norm_eps)
        self.size = _attr_mlp(c_in, hidden, 3, act, norm_eps)
        self.rot = _attr_mlp(c_in, hidden, 2, act, norm_eps)
        self.direction = _attr_mlp(c_in, hidden, 1, act, norm_eps) if direction else None
        if output_init == "prior":
            prior_init(_out_layer(self.score), [_out_layer(r) for r in (self.center, self.size, self.rot)])

    def outputs(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Score logits (M, num_scores), code (M, 8), direction (M,) or None."""
        code = torch.cat([self.center(h), self.size(h), self.rot(h)], dim=1)
        direction = self.direction(h).squeeze(1) if self.direction is not None else None
        return self.score(h), code, direction

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        score, code, direction = self.outputs(h)
        return score.squeeze(1), code, direction


class TaskHead(ClassHead):
    """One class group's head (the release's FSDSeparateHead of a task), built with ``num_scores`` = its n
    classes: from shared features (M, C), a score logit for each of them (M, n) and one box code (M, 8) /
    direction logit (M,) or None for all of them; one MLP per attribute."""

    def forward(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        return self.outputs(h)


class SparseHead(nn.Module):
    """(M, in_channels) group features -> per class score logits, box codes and direction logits.

    ``class_groups`` (class indices per group; None: a head per class): one :class:`TaskHead` per group."""

    def __init__(
        self,
        in_channels: int,
        num_classes: int,
        cfg: HeadConfig,
        class_groups: tuple[tuple[int, ...], ...] | None = None,
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.num_classes = num_classes
        self.shared = mlp([in_channels, *cfg.shared], norm="ln", act=cfg.activation, eps=cfg.norm_eps)
        c = cfg.shared[-1] if cfg.shared else in_channels
        self.has_direction = cfg.direction_weight > 0
        self.classes: nn.ModuleList | None = None
        self.tasks: nn.ModuleList | None = None
        self.class_groups = class_groups
        # Regression normaliser of each class (``cls_norm: clusters``): its own positives, or its task's.
        reg_group = torch.arange(num_classes)
        class_order: torch.Tensor | None = None
        if class_groups is not None:
            self.tasks = nn.ModuleList(
                TaskHead(
                    c,
                    cfg.class_hidden,
                    cfg.activation,
                    self.has_direction,
                    len(m),
                    cfg.output_init,
                    cfg.norm_eps,
                )
                for m in class_groups
            )
            reg_group = ClassGroups(class_groups).group_of()
            # forward_all's columns: the tasks' classes side by side -> class order
            class_order = torch.argsort(torch.tensor([i for m in class_groups for i in m]))
        elif cfg.class_hidden:
            self.classes = nn.ModuleList(
                ClassHead(
                    c, cfg.class_hidden, cfg.activation, self.has_direction, 1, cfg.output_init, cfg.norm_eps
                )
                for _ in range(num_classes)
            )
        else:
            # No hidden layers: one linear layer per class, stored as one Linear with K (score) and 8K (box)
            # outputs (the layout, and so the initialisation and checkpoints, of the pre-#17 head).
            self.cls = nn.Linear(c, num_classes)
            self.reg = nn.Linear(c, num_classes * CODE_SIZE)
            if cfg.output_init == "prior":
                prior_init(self.cls, [self.reg])
            self.direction = nn.Linear(c, num_classes) if self.has_direction else None
        self._reg_group: torch.Tensor
        self._class_order: torch.Tensor | None
        self.register_buffer("_reg_group", reg_group, persistent=False)
        self.register_buffer("_class_order", class_order, persistent=False)

    def forward(
        self, feats: torch.Tensor, group_class: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Outputs of each group's own class: logits (M,), codes (M, 8), direction (M,) or None. With hidden
        layers each class head runs only on its own groups."""
        if self.tasks is not None:
            # a task head runs on every group anyway: the class's column of its outputs
            all_logits, all_codes, all_dir = self.forward_all(feats)
            rows = torch.arange(feats.shape[0], device=feats.device)
            own_dir = all_dir[rows, group_class] if all_dir is not None else None
            return all_logits[rows, group_class], all_codes[rows, group_class], own_dir
        h = self.shared(feats)
        m = feats.shape[0]
        if self.classes is None:
            rows = torch.arange(m, device=feats.device)
            logits = self.cls(h)[rows, group_class]
            codes = self.reg(h).view(m, self.num_classes, CODE_SIZE)[rows, group_class]
            direction = self.direction(h)[rows, group_class] if self.direction is not None else None
            return logits, codes, direction
        logits = h.new_zeros(m)
        codes = h.new_zeros(m, CODE_SIZE)
        dir_out = h.new_zeros(m) if self.has_direction else None
        for k, head in enumerate(self.classes):
            sel = (group_class == k).nonzero().squeeze(1)
            if sel.numel() == 0:
                continue
            lk, ck, dk = head(h.index_select(0, sel))
            logits = logits.index_put((sel,), lk)
            codes = codes.index_put((sel,), ck)
            if dir_out is not None and dk is not None:
                dir_out = dir_out.index_put((sel,), dk)
        return logits, codes, dir_out

    def forward_all(self, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Every class head on every group: logits (M, K), codes (M, K, 8), direction (M, K) or None. With
        task heads the classes of a task share its code and direction."""
        h = self.shared(feats)
        m = feats.shape[0]
        if self.tasks is not None and self._class_order is not None:
            outs = [task(h) for task in self.tasks]
            order = self._class_order
            logits = torch.cat([o[0] for o in outs], dim=1)[:, order]
            codes = torch.cat([o[1][:, None].expand(-1, o[0].shape[1], -1) for o in outs], dim=1)[:, order]
            dirs = [o[2][:, None].expand(-1, o[0].shape[1]) for o in outs if o[2] is not None]
            return logits, codes, torch.cat(dirs, dim=1)[:, order] if dirs else None
        if self.classes is None:
            direction = self.direction(h) if self.direction is not None else None
            return self.cls(h), self.reg(h).view(m, self.num_classes, CODE_SIZE), direction
        outs = [head(h) for head in self.classes]
        logits = torch.stack([o[0] for o in outs], dim=1)
        codes = torch.stack([o[1] for o in outs], dim=1)
        dirs = [o[2] for o in outs if o[2] is not None]
        return logits, codes, torch.stack(dirs, dim=1) if dirs else None

    def targets(
        self,
        centres: torch.Tensor,
        labels: torch.Tensor,
        batch_idx: torch.Tensor,
        gt_boxes: list[torch.Tensor],
        gt_labels: list[torch.Tensor],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Positives (R,) and target boxes (R, 7) of rows (group, class): per class
        (:func:`assign_groups_to_gt`), or per task where the head has class groups
        (:func:`assign_groups_to_task_gt`); ``head.assign_rule`` picks among several containing boxes."""
        rule = self.cfg.assign_rule
        if self.class_groups is not None:
            return assign_groups_to_task_gt(
                centres, labels, batch_idx, gt_boxes, gt_labels, self.class_groups, rule
            )
        return assign_groups_to_gt(centres, labels, batch_idx, gt_boxes, gt_labels, rule)

    def decode(
        self, codes: torch.Tensor, centres: torch.Tensor, direction: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Boxes (M, 7) of codes (M, 8) and centres (M, 3). With direction logits (M,): ``direction_target``
        "bin" puts the regressed axis into the half-turn the logit picks (positive: [offset + pi, offset +
        2 pi)); "regressed" turns the headings whose logit is positive ("points backwards") by pi."""
        boxes = decode_group(codes, centres)
        if direction is not None:
            if self.cfg.direction_target == "bin":
                yaw = heading_from_bin(boxes[:, 6], direction > 0, self.cfg.direction_offset)
            else:
                yaw = wrap_angle(torch.where(direction > 0, boxes[:, 6] + torch.pi, boxes[:, 6]))
            boxes = torch.cat([boxes[:, :6], yaw[:, None]], dim=1)
        return boxes

    def loss(
        self,
        logits: torch.Tensor,
        codes: torch.Tensor,
        centres: torch.Tensor,
        pos: torch.Tensor,
        target: torch.Tensor,
        direction: torch.Tensor | None = None,
        labels: torch.Tensor | None = None,
        num_groups: int | None = None,
    ) -> dict[str, torch.Tensor]:
        """Rows (R,) of (group, class): logits, codes (R, 8), centres (R, 3); pos / target from
        :func:`assign_groups_to_gt` with the rows' classes ``labels`` (R,); direction (R,) logits when the
        head has them. ``num_groups``: the focal normaliser of ``cls_norm: clusters`` (default R)."""
        cfg = self.cfg
        num_pos = pos.sum().clamp(min=1).to(logits.dtype)
        focal = sigmoid_focal_loss(logits, pos.to(logits.dtype), cfg.focal_gamma, cfg.focal_alpha)
        # Per-positive row weights (P, 1) of the regression sums, or None with a division by num_pos after
        # the sum (the "positives" normalisation, computed as before these options existed).
        w: torch.Tensor | None = None
        if cfg.cls_norm == "clusters":
            cls = focal / max(int(num_groups if num_groups is not None else logits.shape[0]), 1)
            # the release's regression: per class, summed over the positives of that class / their count
            lab = labels[pos] if labels is not None else torch.zeros_like(pos.nonzero().squeeze(1))
            grp = self._reg_group[lab]  # the row's class, or its task (class groups: one avg factor per task)
            count = torch.bincount(grp, minlength=self.num_classes).clamp(min=1).to(logits.dtype)
            w = (1.0 / count)[grp][:, None]
            norm = torch.ones((), dtype=logits.dtype, device=logits.device)
        else:
            cls = focal / num_pos
            norm = num_pos
        tcode = encode_group(target[pos], centres[pos])
        pcode = codes[pos]
        reg = self._reg_loss
        if cfg.yaw_loss == "flip_min":
            flip = flip_min_l1(pcode[:, 6:8], target[pos, 6])
            rot = (flip * w[:, 0]).sum() if w is not None else flip.sum()
        else:
            rot = reg(pcode[:, 6:8], tcode[:, 6:8], w)
        out = {
            "loss_cls": cfg.cls_weight * cls,
            "loss_center": cfg.center_weight * reg(pcode[:, :3], tcode[:, :3], w) / norm,
            "loss_size": cfg.size_weight * reg(pcode[:, 3:6], tcode[:, 3:6], w) / norm,
            "loss_rot": cfg.rot_weight * rot / norm,
        }
        if direction is not None:
            if cfg.direction_target == "bin":
                # Target: the half-turn of the GT heading, whatever the regression does (learnable from
                # the object's front / back cues alone).
                want = direction_bin(target[pos, 6], cfg.direction_offset).to(logits.dtype)
            else:
                # Target: the regressed heading points away from the GT heading (a flip fixes it).
                regressed = torch.atan2(pcode[:, 6], pcode[:, 7]).detach()
                want = (wrap_angle(regressed - target[pos, 6]).abs() > torch.pi / 2).to(logits.dtype)
            if w is None:
                bce = F.binary_cross_entropy_with_logits(direction[pos], want, reduction="sum")
            else:
                bce = (
                    F.binary_cross_entropy_with_logits(direction[pos], want, reduction="none") * w[:, 0]
                ).sum()
            out["loss_dir"] = cfg.direction_weight * bce / norm
        return out

    def _reg_loss(self, pred: torch.Tensor, target: torch.Tensor, w: torch.Tensor | None) -> torch.Tensor:
        """Sum of the configured regression loss, each row weighted by ``w`` (P, 1) when given."""
        weights = w.expand_as(pred) if w is not None else None
        if self.cfg.reg_loss == "smooth_l1":
            return smooth_l1_sum(pred, target, self.cfg.smooth_l1_beta, weights)
        return l1_sum(pred, target, weights)
