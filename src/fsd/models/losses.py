"""Loss functions of FSD: sigmoid focal loss, masked L1 and soft-label binary cross entropy.

Each returns a sum; the caller divides by the normaliser it wants (number of positives, of points, ...).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def sigmoid_focal_loss(
    logits: torch.Tensor,
    targets: torch.Tensor,
    gamma: float,
    alpha: float,
    weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Sum of the binary focal loss (Lin et al.) over all elements.

    logits, targets: (N, K) or (N,) float; targets in [0, 1]. weights: broadcastable to logits, e.g. 0 for
    ignored.
    """
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    p_t = p * targets + (1 - p) * (1 - targets)
    loss = ce * (1 - p_t).pow(gamma)
    if alpha >= 0:
        loss = loss * (alpha * targets + (1 - alpha) * (1 - targets))
    if weights is not None:
        loss = loss * weights
    return loss.sum()


def l1_sum(pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Sum of |pred - target| (same shapes), optionally weighted element-wise."""
    loss = (pred - target).abs()
    if weights is not None:
        loss = loss * weights
    return loss.sum()


def soft_bce_sum(logits: torch.Tensor, soft_targets: torch.Tensor) -> torch.Tensor:
    """Sum of binary cross entropy of ``sigmoid(logits)`` against soft labels in [0, 1]; (N,) each."""
    return F.binary_cross_entropy_with_logits(logits, soft_targets, reduction="sum")


def soft_bce_excess_sum(logits: torch.Tensor, soft_targets: torch.Tensor) -> torch.Tensor:
    """:func:`soft_bce_sum` minus the labels' own entropy: the KL divergence from the soft labels, (N,) each.

    The same gradient as the cross entropy (the entropy does not depend on the logits), but zero when the
    prediction equals the label, so a logged loss of 0 means a perfect fit (the cross entropy against a label
    of 0.5 cannot fall below log 2).
    """
    q = soft_targets.detach()
    # -(q log q + (1 - q) log(1 - q)): 0 at q = 0 or 1 (the log is clamped)
    entropy = F.binary_cross_entropy(q, q, reduction="sum")
    return soft_bce_sum(logits, soft_targets) - entropy


def paper_iou_label(iou: torch.Tensor) -> torch.Tensor:
    """The paper's soft label q = min(1, max(0, 2 IoU - 0.5)) (Sec. 3.4)."""
    return (2 * iou - 0.5).clamp(0.0, 1.0)


def release_iou_label(iou: torch.Tensor, pos: torch.Tensor, neg: torch.Tensor) -> torch.Tensor:
    """The release's soft label clip((IoU - neg) / (pos - neg), 0, 1); pos/neg per element (N,)."""
    return ((iou - neg) / (pos - neg)).clamp(0.0, 1.0)


def smooth_l1_sum(
    pred: torch.Tensor, target: torch.Tensor, beta: float, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Sum of the smooth L1 (Huber / beta) loss: 0.5 d^2 / beta where |d| < beta, else |d| - 0.5 beta."""
    d = (pred - target).abs()
    loss = torch.where(d < beta, 0.5 * d * d / beta, d - 0.5 * beta) if beta > 0 else d
    if weights is not None:
        loss = loss * weights
    return loss.sum()
