"""Point segmentation and centre voting (paper Sec. 3.2, "Classification and Voting").

Segmentation: K sigmoid logits per point (background = all zero), focal loss averaged over all N x K logits
(``seg_norm: elements``, the release) or summed and divided by the foreground count (``foreground``).
Voting: 3 offsets per class; the target is GT gravity centre minus point, encoded sign(d)*sqrt(|d|)
(decode p*|p|); L1 only on foreground points and only on the channel of their class.
"""

from __future__ import annotations

import torch
from torch import nn

from fsd.models.config import SegVoteConfig
from fsd.models.losses import l1_sum, sigmoid_focal_loss
from fsd.ops.points_in_boxes import points_in_boxes_first

IGNORE = -2  # point label inside a GT box labelled -1 (ignore)
_ROWS = 8192  # points per block of the inference forward
BACKGROUND = -1


def mlp(channels: list[int], norm: str = "ln", act: str = "relu", last_plain: bool = False) -> nn.Sequential:
    """Linear -> Norm -> Act stack over ``channels`` (in, h1, ..., out)."""
    layers: list[nn.Module] = []
    for i in range(len(channels) - 1):
        plain = last_plain and i == len(channels) - 2
        layers.append(nn.Linear(channels[i], channels[i + 1], bias=plain))
        if plain:
            continue
        if norm == "ln":
            layers.append(nn.LayerNorm(channels[i + 1], eps=1e-3))
        else:
            layers.append(nn.BatchNorm1d(channels[i + 1], eps=1e-3, momentum=0.1))
        layers.append(nn.GELU() if act == "gelu" else nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def encode_votes(offsets: torch.Tensor, sqrt: bool) -> torch.Tensor:
    return offsets.sign() * offsets.abs().sqrt() if sqrt else offsets


def decode_votes(codes: torch.Tensor, sqrt: bool) -> torch.Tensor:
    return codes * codes.abs() if sqrt else codes


def point_targets(
    xyz: torch.Tensor, batch_idx: torch.Tensor, gt_boxes: list[torch.Tensor], gt_labels: list[torch.Tensor]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per point: label (N,) int64 (class index, BACKGROUND, or IGNORE) and centre offset (N, 3) (zero on
    bg)."""
    n = xyz.shape[0]
    labels = torch.full((n,), BACKGROUND, dtype=torch.long, device=xyz.device)
    offsets = xyz.new_zeros(n, 3)
    for b, (boxes, lab) in enumerate(zip(gt_boxes, gt_labels)):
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
    """(N, in_channels) point features -> seg logits (N, K) and encoded votes (N, 3K)."""

    def __init__(self, in_channels: int, num_classes: int, cfg: SegVoteConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.num_classes = num_classes
        hidden = list(cfg.hidden)
        self.trunk = mlp([in_channels, *hidden], norm="bn")
        c = hidden[-1] if hidden else in_channels
        self.seg = nn.Linear(c, num_classes)
        self.vote = nn.Linear(c, 3 * num_classes)
        # Focal-loss prior: start with a low foreground probability (RetinaNet init).
        nn.init.constant_(self.seg.bias, -2.19)
        nn.init.normal_(self.vote.weight, std=1e-3)
        nn.init.zeros_(self.vote.bias)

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

    def loss(
        self, logits: torch.Tensor, vote_codes: torch.Tensor, labels: torch.Tensor, offsets: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """labels (N,) from :func:`point_targets`; offsets (N, 3) metric."""
        k = self.num_classes
        fg = labels >= 0
        num_fg = fg.sum().clamp(min=1).to(logits.dtype)
        targets = torch.zeros_like(logits)
        targets[fg, labels[fg]] = 1.0
        weights = (labels != IGNORE).to(logits.dtype)[:, None]
        focal = sigmoid_focal_loss(logits, targets, self.cfg.focal_gamma, self.cfg.focal_alpha, weights)
        if self.cfg.seg_norm == "elements":
            # the release (mmdet FocalLoss, reduction mean): the mean over all N x K logits
            seg = focal / max(logits.numel(), 1)
        else:
            seg = focal / num_fg
        fg_idx = fg.nonzero().flatten()
        cls = labels[fg_idx]
        chan = 3 * cls[:, None] + torch.arange(3, device=logits.device)[None]
        pred = vote_codes[fg_idx[:, None], chan] if k else vote_codes[:0, :3]
        target = encode_votes(offsets[fg_idx], self.cfg.sqrt_vote_encoding)
        vote = l1_sum(pred, target) / (3 * num_fg)
        return {"loss_seg": self.cfg.seg_weight * seg, "loss_vote": self.cfg.vote_weight * vote}
