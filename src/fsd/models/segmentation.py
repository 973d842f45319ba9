"""Point segmentation and centre voting (paper Sec. 3.2, "Classification and Voting").

Segmentation, chosen by ``seg.loss`` (:func:`build_seg_head`):

- ``sigmoid_focal`` (:class:`SegVoteHead`, the release's Waymo): K sigmoid logits per point (background = all
  zero), focal loss averaged over all N x K logits (``seg_norm: elements``, the release) or summed and divided
  by the foreground count (``foreground``);
- ``softmax_ce`` (:class:`SoftmaxSegVoteHead`, the release's AV2): K + 1 logits (background last) under a
  softmax, cross entropy weighted 1 per class and ``background_weight`` for background, averaged over all N
  points: (1 / N) sum_i w[y_i] * -log softmax(z_i)[y_i].

Voting: 3 offsets per logit; the target is GT gravity centre minus point, encoded sign(d)*sqrt(|d|)
(decode p*|p|); L1 only on foreground points and only on the channel of their class.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fsd.models.config import SegVoteConfig
from fsd.models.losses import l1_sum, sigmoid_focal_loss
from fsd.ops.points_in_boxes import points_in_boxes_first

IGNORE = -2  # point label inside a GT box labelled -1 (ignore)
_ROWS = 8192  # points per block of the inference forward
BACKGROUND = -1


def mlp(
    channels: list[int], norm: str = "ln", act: str = "relu", last_plain: bool = False, eps: float = 1e-3
) -> nn.Sequential:
    """Linear -> Norm(eps) -> Act stack over ``channels`` (in, h1, ..., out); BatchNorm momentum 0.1."""
    layers: list[nn.Module] = []
    for i in range(len(channels) - 1):
        plain = last_plain and i == len(channels) - 2
        layers.append(nn.Linear(channels[i], channels[i + 1], bias=plain))
        if plain:
            continue
        if norm == "ln":
            layers.append(nn.LayerNorm(channels[i + 1], eps=eps))
        else:
            layers.append(nn.BatchNorm1d(channels[i + 1], eps=eps, momentum=0.1))
        layers.append(nn.GELU() if act == "gelu" else nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def encode_votes(offsets: torch.Tensor, sqrt: bool) -> torch.Tensor:
    return offsets.sign() * offsets.abs().sqrt() if sqrt else offsets


def decode_votes(codes: torch.Tensor, sqrt: bool) -> torch.Tensor:
    return codes * codes.abs() if sqrt else codes


def point_targets(
    xyz: torch.Tensor,
    batch_idx: torch.Tensor,
    gt_boxes: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    ignored_boxes: str = "background",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per point: label (N,) int64 (class index, BACKGROUND, or IGNORE) and centre offset (N, 3) (zero on
    bg). Boxes labelled -1: dropped first (``ignored_boxes`` "background", the release), or their points
    IGNORE ("ignore")."""
    n = xyz.shape[0]
    labels = torch.full((n,), BACKGROUND, dtype=torch.long, device=xyz.device)
    offsets = xyz.new_zeros(n, 3)
    for b, (boxes, lab) in enumerate(zip(gt_boxes, gt_labels)):
        if ignored_boxes == "background":
            boxes, lab = boxes[lab >= 0], lab[lab >= 0]
        if boxes.shape[0] == 0:
            continue
        sel = (batch_idx == b).nonzero().flatten()
        if sel.numel() == 0:
            continue
        first = points_in_boxes_first(xyz[sel], boxes[:, :7].to(xyz.dtype))
        inside = first >= 0
        idx, box = sel[inside], first[inside]
        box_lab = lab[box]
        labels[idx] = torch.where(box_lab >= 0, box_lab, torch.full_like(box_lab, IGNORE))
        offsets[idx] = boxes[box, :3].to(xyz.dtype) - xyz[idx]
    return labels, offsets


class SegVoteHead(nn.Module):
    """(N, in_channels) point features -> seg logits (N, L) and encoded votes (N, 3L), L = ``num_logits``:
    K sigmoid logits, focal loss."""

    #: a background logit after the K class logits (the softmax head)
    background_logit = False
    #: the class probabilities of a point sum to at most 1 (a softmax), so a class group's probability is
    #: their sum; independent sigmoid scores combine by their max instead
    exclusive_scores = False

    def __init__(self, in_channels: int, num_classes: int, cfg: SegVoteConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.num_classes = num_classes
        self.num_logits = num_classes + int(self.background_logit)
        hidden = list(cfg.hidden)
        self.trunk = mlp([in_channels, *hidden], norm="bn", eps=cfg.norm_eps)
        c = hidden[-1] if hidden else in_channels
        self.seg = nn.Linear(c, self.num_logits)
        self.vote = nn.Linear(c, 3 * self.num_logits)
        # a focal prior has no meaning for a softmax: that head always starts as the release's
        if cfg.output_init == "prior" and not self.background_logit:
            # Focal-loss prior: start with a low foreground probability (RetinaNet init).
            nn.init.constant_(self.seg.bias, -2.19)
        else:
            # the release's VoteSegHead.init_weights (no init_bias in its configs): normal_init, std 0.01
            nn.init.normal_(self.seg.weight, std=0.01)
            nn.init.zeros_(self.seg.bias)
        if cfg.output_init == "prior":
            nn.init.normal_(self.vote.weight, std=1e-3)
            nn.init.zeros_(self.vote.bias)

    def class_scores(self, logits: torch.Tensor) -> torch.Tensor:
        """(N, L) logits -> (N, K) foreground probability of each class."""
        return torch.sigmoid(logits)

    def forward(self, feats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.training or torch.is_grad_enabled():
            h = self.trunk(feats)
            return self.seg(h), self.vote(h)
        # Inference: every layer is row-wise (BatchNorm uses its running statistics), so blocks of rows give
        # the same values without the (N, hidden) activations of all points at once.
        n = feats.shape[0]
        logits = feats.new_empty(n, self.seg.out_features)
        votes = feats.new_empty(n, self.vote.out_features)
        for a in range(0, n, _ROWS):
            h = self.trunk(feats[a : a + _ROWS])
            logits[a : a + _ROWS] = self.seg(h)
            votes[a : a + _ROWS] = self.vote(h)
        return logits, votes

    def decoded_votes(self, vote_codes: torch.Tensor) -> torch.Tensor:
        """(N, 3K) codes -> (N, 3K) metric offsets."""
        return decode_votes(vote_codes, self.cfg.sqrt_vote_encoding)

    def seg_loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """The segmentation term (before ``seg_weight``) of logits (N, L) with labels (N,) from
        :func:`point_targets`."""
        fg = labels >= 0
        targets = torch.zeros_like(logits)
        targets[fg, labels[fg]] = 1.0
        weights = (labels != IGNORE).to(logits.dtype)[:, None]
        focal = sigmoid_focal_loss(logits, targets, self.cfg.focal_gamma, self.cfg.focal_alpha, weights)
        if self.cfg.seg_norm == "elements":
            # the release (mmdet FocalLoss, reduction mean): the mean over all N x K logits
            return focal / max(logits.numel(), 1)
        return focal / fg.sum().clamp(min=1).to(logits.dtype)

    def loss(
        self, logits: torch.Tensor, vote_codes: torch.Tensor, labels: torch.Tensor, offsets: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """labels (N,) from :func:`point_targets`; offsets (N, 3) metric."""
        k = self.num_classes
        fg = labels >= 0
        num_fg = fg.sum().clamp(min=1).to(logits.dtype)
        seg = self.seg_loss(logits, labels)
        fg_idx = fg.nonzero().flatten()
        cls = labels[fg_idx]
        chan = 3 * cls[:, None] + torch.arange(3, device=logits.device)[None]
        pred = vote_codes[fg_idx[:, None], chan] if k else vote_codes[:0, :3]
        target = encode_votes(offsets[fg_idx], self.cfg.sqrt_vote_encoding)
        vote = l1_sum(pred, target) / (3 * num_fg)
        return {"loss_seg": self.cfg.seg_weight * seg, "loss_vote": self.cfg.vote_weight * vote}


class SoftmaxSegVoteHead(SegVoteHead):
    """The release's AV2 segmentation (VoteSegHead with ``use_sigmoid=False``): K + 1 logits, background last,
    under a softmax; weighted cross entropy; votes (N, 3(K + 1)), the background's never trained."""

    background_logit = True
    exclusive_scores = True

    def class_scores(self, logits: torch.Tensor) -> torch.Tensor:
        """(N, K + 1) logits -> (N, K) softmax probabilities of the K classes (background's left out)."""
        return torch.softmax(logits, dim=1)[:, : self.num_classes]

    def seg_loss(self, logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """(1 / N) sum_i w[y_i] * -log softmax(z_i)[y_i]: y_i the class, or background (index K) for
        BACKGROUND points; w 1 per class, ``background_weight`` for background; IGNORE points count 0 but stay
        in N (mmseg 0.14's cross_entropy, the release's: class weights inside, a plain mean over the points
        outside)."""
        k = self.num_classes
        target = torch.where(labels == BACKGROUND, torch.full_like(labels, k), labels)
        target = torch.where(labels == IGNORE, torch.full_like(labels, -100), target)
        weight = logits.new_ones(k + 1)
        weight[k] = self.cfg.background_weight
        ce = F.cross_entropy(logits, target, weight=weight, ignore_index=-100, reduction="none")
        return ce.sum() / max(int(logits.shape[0]), 1)


def build_seg_head(in_channels: int, num_classes: int, cfg: SegVoteConfig) -> SegVoteHead:
    """The segmentation / vote head of ``seg.loss``."""
    if cfg.loss == "softmax_ce":
        return SoftmaxSegVoteHead(in_channels, num_classes, cfg)
    return SegVoteHead(in_channels, num_classes, cfg)
