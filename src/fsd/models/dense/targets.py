"""CenterPoint targets and decoding: per-class Gaussian heatmaps, centre-cell regression, the CenterNet focal
loss and 3x3 max-pool peak extraction. Pure functions on tensors."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

# Regression channels of the head, in order: dx, dy (sub-cell offset), z, log l/w/h, sin yaw, cos yaw.
REG_CHANNELS = 8


def gaussian_radius(length: torch.Tensor, width: torch.Tensor, min_overlap: float) -> torch.Tensor:
    """CenterNet's Gaussian radius (cells) for boxes of (M,) ``length`` x ``width`` cells: the largest corner
    shift keeping IoU >= ``min_overlap`` (minimum of the three quadratic cases)."""
    h, w = length, width
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + torch.sqrt(b1**2 - 4 * c1)) / 2
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + torch.sqrt(b2**2 - 16 * c2)) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + torch.sqrt(b3**2 - 4 * a3 * c3)) / 2
    return torch.minimum(torch.minimum(r1, r2), r3)


@dataclass
class CenterTargets:
    """Training targets of one batch.

    heatmap (B, K, H, W) float32 in [0, 1]; batch / label / iy / ix (M,) int64 centre cells of the kept GT
    boxes;
    reg (M, 8) float32 [dx, dy, z, log l, log w, log h, sin yaw, cos yaw].
    """

    heatmap: torch.Tensor
    batch: torch.Tensor
    label: torch.Tensor
    iy: torch.Tensor
    ix: torch.Tensor
    reg: torch.Tensor


def center_targets(
    gt_boxes: list[torch.Tensor],
    gt_labels: list[torch.Tensor],
    num_classes: int,
    bev_shape: tuple[int, int],
    origin: tuple[float, float],
    cell: tuple[float, float],
    min_overlap: float,
    min_radius: int,
) -> CenterTargets:
    """Per-class Gaussian heatmaps (element-wise max over boxes) and centre-cell regression targets.

    gt_boxes: per sample (M_b, 7+) boxes (x, y, z, l, w, h, yaw); gt_labels (M_b,) int64 (-1 = ignored).
    bev_shape (H, W) cells; origin (x_min, y_min) metres of cell (0, 0)'s corner; cell (dx, dy) metres.
    Boxes whose centre falls outside the map are skipped. sigma = (2 r + 1) / 6 with r the Gaussian radius.
    """
    h_, w_ = bev_shape
    dev = gt_boxes[0].device if gt_boxes else torch.device("cpu")
    heat = torch.zeros(len(gt_boxes), num_classes, h_, w_, device=dev)
    out_b, out_k, out_y, out_x, out_r = [], [], [], [], []
    ys = torch.arange(h_, device=dev, dtype=torch.float32)
    xs = torch.arange(w_, device=dev, dtype=torch.float32)
    for b, (boxes, labels) in enumerate(zip(gt_boxes, gt_labels)):
        if boxes.shape[0] == 0:
            continue
        boxes = boxes[:, :7].float()
        cx = (boxes[:, 0] - origin[0]) / cell[0]
        cy = (boxes[:, 1] - origin[1]) / cell[1]
        ix, iy = torch.floor(cx).long(), torch.floor(cy).long()
        ok = (labels >= 0) & (labels < num_classes) & (ix >= 0) & (ix < w_) & (iy >= 0) & (iy < h_)
        ok &= (boxes[:, 3] > 0) & (boxes[:, 4] > 0)
        if not bool(ok.any()):
            continue
        boxes, labels, cx, cy, ix, iy = boxes[ok], labels[ok], cx[ok], cy[ok], ix[ok], iy[ok]
        radius = gaussian_radius(boxes[:, 3] / cell[0], boxes[:, 4] / cell[1], min_overlap)
        radius = torch.clamp(radius.floor(), min=min_radius)
        sigma = (2 * radius + 1) / 6
        for j in range(boxes.shape[0]):
            r = int(radius[j])
            y0, y1 = max(int(iy[j]) - r, 0), min(int(iy[j]) + r + 1, h_)
            x0, x1 = max(int(ix[j]) - r, 0), min(int(ix[j]) + r + 1, w_)
            dy = ys[y0:y1] - iy[j].float()
            dx = xs[x0:x1] - ix[j].float()
            g = torch.exp(-(dy[:, None] ** 2 + dx[None, :] ** 2) / (2 * sigma[j] ** 2))
            k = int(labels[j])
            heat[b, k, y0:y1, x0:x1] = torch.maximum(heat[b, k, y0:y1, x0:x1], g)
        reg = torch.stack(
            [
                cx - ix.float(),
                cy - iy.float(),
                boxes[:, 2],
                boxes[:, 3].log(),
                boxes[:, 4].log(),
                boxes[:, 5].log(),
                torch.sin(boxes[:, 6]),
                torch.cos(boxes[:, 6]),
            ],
            dim=1,
        )
        out_b.append(torch.full_like(ix, b))
        out_k.append(labels.long())
        out_y.append(iy)
        out_x.append(ix)
        out_r.append(reg)
    if not out_b:
        z = torch.zeros(0, dtype=torch.long, device=dev)
        return CenterTargets(heat, z, z, z, z, torch.zeros(0, REG_CHANNELS, device=dev))
    return CenterTargets(
        heat, torch.cat(out_b), torch.cat(out_k), torch.cat(out_y), torch.cat(out_x), torch.cat(out_r)
    )


def decode_boxes(
    reg: torch.Tensor,
    iy: torch.Tensor,
    ix: torch.Tensor,
    origin: tuple[float, float],
    cell: tuple[float, float],
) -> torch.Tensor:
    """(M, 8) regression at cells (iy, ix) (M,) -> (M, 7) boxes (x, y, z, l, w, h, yaw); inverse of the
    targets."""
    x = (ix.to(reg.dtype) + reg[:, 0]) * cell[0] + origin[0]
    y = (iy.to(reg.dtype) + reg[:, 1]) * cell[1] + origin[1]
    size = reg[:, 3:6].clamp(max=6.0).exp()
    yaw = torch.atan2(reg[:, 6], reg[:, 7])
    return torch.cat([x[:, None], y[:, None], reg[:, 2:3], size, yaw[:, None]], dim=1)


def penalty_reduced_focal_loss(
    logits: torch.Tensor, heatmap: torch.Tensor, alpha: float = 2.0, beta: float = 4.0
) -> torch.Tensor:
    """CenterNet focal loss summed over all cells (divide by the number of objects).

    logits / heatmap (B, K, H, W); cells with heatmap == 1 are positives, others negatives weighted by
    (1 - heatmap) ** beta.
    """
    logp = F.logsigmoid(logits)
    log1mp = F.logsigmoid(-logits)
    p = torch.sigmoid(logits)
    pos = heatmap.eq(1).to(logits.dtype)
    pos_loss = -logp * (1 - p).pow(alpha) * pos
    neg_loss = -log1mp * p.pow(alpha) * (1 - heatmap).pow(beta) * (1 - pos)
    return pos_loss.sum() + neg_loss.sum()


def topk_peaks(heatmap: torch.Tensor, k: int) -> tuple[torch.Tensor, ...]:
    """Local maxima (3x3) of (B, K, H, W) scores, top ``k`` per sample.

    Returns scores, batch, label, iy, ix: (B * k',) each with k' = min(k, K * H * W).
    """
    bsz, nk, h, w = heatmap.shape
    peak = F.max_pool2d(heatmap, 3, stride=1, padding=1)
    scores = heatmap * (peak == heatmap).to(heatmap.dtype)
    kk = min(k, nk * h * w)
    top, idx = scores.reshape(bsz, -1).topk(kk, dim=1)
    label = idx // (h * w)
    iy = (idx % (h * w)) // w
    ix = idx % w
    batch = torch.arange(bsz, device=heatmap.device)[:, None].expand(bsz, kk)
    return top.flatten(), batch.flatten(), label.flatten(), iy.flatten(), ix.flatten()
