"""Rotated BEV / 3D IoU of boxes and rotated NMS, vectorized in torch (CPU and CUDA).

Boxes use the internal convention ``(x, y, z, length, width, height, yaw[, ...])``: gravity centre, metres,
yaw in radians counter-clockwise from +x. Extra columns (velocity) are ignored.

The BEV intersection of two rotated rectangles is computed by Sutherland-Hodgman clipping of one rectangle
by the four half-planes of the other, vectorized over pairs on fixed-size vertex buffers (a convex polygon
gains at most one vertex per half-plane, so 8 slots suffice). Unlike summing clipped edges (Green's theorem),
clipping always builds the polygon from its own vertices, so nearly collinear edges of near-identical boxes
stay exact. Coordinates are taken relative to the first box's centre, which keeps float32 accurate far from
the origin. Use float64 inputs for evaluation (about 1e-12 relative error); float32 is fine for training.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "bev_corners",
    "bev_intersection_aligned",
    "bev_iou",
    "bev_iou_aligned",
    "iou_3d",
    "iou_3d_aligned",
    "nms_rotated",
    "batched_nms_rotated",
]

# Pairs screened at once by the pairwise functions; bounds peak memory to a few hundred MB.
_PAIR_CHUNK = 1 << 18
# Pairs clipped at once: small enough for the vertex buffers to stay in cache (about 2x faster than 2^18).
_CLIP_CHUNK = 1 << 14


def _check_boxes(boxes: Tensor, name: str) -> Tensor:
    if not isinstance(boxes, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(boxes).__name__}")
    if boxes.dim() != 2 or boxes.shape[1] < 7:
        raise ValueError(f"{name} must have shape (N, >=7) (x, y, z, l, w, h, yaw), got {tuple(boxes.shape)}")
    if not boxes.is_floating_point():
        raise ValueError(f"{name} must be a floating point tensor, got {boxes.dtype}")
    if boxes.numel() and not bool(torch.isfinite(boxes[:, :7]).all()):
        raise ValueError(f"{name} contains non-finite values")
    if boxes.numel() and bool((boxes[:, 3:6] < 0).any()):
        raise ValueError(f"{name} has negative dimensions (columns 3..5 are length, width, height)")
    return boxes[:, :7]


def bev_corners(boxes: Tensor) -> Tensor:
    """BEV corners ``(N, 4, 2)`` of boxes ``(N, >=7)``, counter-clockwise, same dtype/device."""
    boxes = _check_boxes(boxes, "boxes")
    return _corners(boxes[:, 0:2], boxes[:, 3], boxes[:, 4], boxes[:, 6])


def box_corners(boxes: Tensor) -> Tensor:
    """3D corners ``(N, 8, 3)`` of boxes ``(N, >=7)``: the BEV corners of :func:`bev_corners` at the bottom
    (0-3) then at the top (4-7). Not validated and differentiable, for losses on predicted boxes."""
    bev = _corners(boxes[:, 0:2], boxes[:, 3], boxes[:, 4], boxes[:, 6])  # (N, 4, 2)
    half_h = boxes[:, 5:6, None].expand(-1, 4, 1) / 2
    z = boxes[:, 2:3, None].expand(-1, 4, 1)
    return torch.cat([torch.cat([bev, z - half_h], dim=-1), torch.cat([bev, z + half_h], dim=-1)], dim=1)


def _corners(center: Tensor, length: Tensor, width: Tensor, yaw: Tensor) -> Tensor:
    # Unit square corners in CCW order, scaled then rotated.
    sx = torch.tensor([0.5, -0.5, -0.5, 0.5], dtype=center.dtype, device=center.device)
    sy = torch.tensor([0.5, 0.5, -0.5, -0.5], dtype=center.dtype, device=center.device)
    lx = length[:, None] * sx  # (N, 4)
    ly = width[:, None] * sy
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    x = c * lx - s * ly + center[:, 0:1]
    y = s * lx + c * ly + center[:, 1:2]
    return torch.stack([x, y], dim=-1)


def _clip_halfplane(
    x: Tensor, y: Tensor, ex: Tensor, ey: Tensor, ux: Tensor, uy: Tensor, out_size: int
) -> tuple[Tensor, Tensor]:
    """One Sutherland-Hodgman step: clip cyclic polygons by the left half-plane of a directed line.

    x, y (P, V): polygon vertices in CCW order; unused trailing slots hold copies of vertex 0, so the polygon
    is always the cyclic sequence of all V slots (duplicates are zero-length edges and change nothing) and
    the next vertex is a roll. ex, ey (P, 1): a point on the line; ux, uy (P, 1): its direction. A vertex on
    the line counts as inside, so shared edges and identical boxes need no tolerance.
    Returns x, y (P, out_size).
    """
    p = x.shape[0]
    xn, yn = torch.roll(x, -1, 1), torch.roll(y, -1, 1)
    d = ux * (y - ey) - uy * (x - ex)  # > 0 left of the line (inside)
    dn = torch.roll(d, -1, 1)
    inside = d >= 0
    crossing = inside != (dn >= 0)
    t = d / torch.where(crossing, d - dn, torch.ones_like(d))
    # Emit [vertex_i if inside, crossing point of edge i if it crosses], compacted to the front in order.
    cx = torch.stack([x, x + t * (xn - x)], dim=2).reshape(p, -1)
    cy = torch.stack([y, y + t * (yn - y)], dim=2).reshape(p, -1)
    emit = torch.stack([inside, crossing], dim=2).reshape(p, -1)
    pos = torch.cumsum(emit, dim=1) - 1
    pos = torch.where(emit, pos.clamp(max=out_size), torch.full_like(pos, out_size))  # last slot is a dump
    ox = x.new_zeros(p, out_size + 1).scatter_(1, pos, cx)[:, :out_size]
    oy = y.new_zeros(p, out_size + 1).scatter_(1, pos, cy)[:, :out_size]
    used = torch.arange(out_size, device=x.device)[None, :] < emit.sum(dim=1, keepdim=True)
    return torch.where(used, ox, ox[:, :1]), torch.where(used, oy, oy[:, :1])


def bev_intersection_aligned(a: Tensor, b: Tensor) -> Tensor:
    """BEV intersection area (N,) of box pairs a[i], b[i]; a, b (N, >=7); m^2, dtype of the inputs."""
    a = _check_boxes(a, "a")
    b = _check_boxes(b, "b")
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"aligned IoU needs equal box counts, got {a.shape[0]} and {b.shape[0]}")
    out = a.new_zeros(a.shape[0])
    # Only pairs whose circumscribed circles overlap can intersect; clip those, in bounded chunks.
    reach = 0.5 * (torch.hypot(a[:, 3], a[:, 4]) + torch.hypot(b[:, 3], b[:, 4]))
    cand = torch.nonzero(torch.linalg.vector_norm(a[:, 0:2] - b[:, 0:2], dim=1) <= reach).squeeze(1)
    for idx in cand.split(_CLIP_CHUNK) if cand.numel() else ():
        out[idx] = _clipped_area(a[idx], b[idx])
    return out


def _clipped_area(a: Tensor, b: Tensor) -> Tensor:
    """Intersection area (P,) of the BEV rectangles of a[i] and b[i] (P, 7) by Sutherland-Hodgman."""
    origin = a[:, 0:2]  # relative coordinates keep float32 exact enough far from the ego
    ca = _corners(a[:, 0:2] - origin, a[:, 3], a[:, 4], a[:, 6])
    cb = _corners(b[:, 0:2] - origin, b[:, 3], b[:, 4], b[:, 6])
    x, y = ca[..., 0], ca[..., 1]
    bx, by = cb[..., 0], cb[..., 1]
    ux, uy = torch.roll(bx, -1, 1) - bx, torch.roll(by, -1, 1) - by
    # A convex polygon gains at most one vertex per half-plane: 4 -> 5 -> 6 -> 7 -> 8.
    for k in range(4):
        x, y = _clip_halfplane(
            x, y, bx[:, k : k + 1], by[:, k : k + 1], ux[:, k : k + 1], uy[:, k : k + 1], 5 + k
        )
    area = 0.5 * (x * torch.roll(y, -1, 1) - y * torch.roll(x, -1, 1)).sum(dim=1)
    return area.clamp(min=0)


def _iou_aligned(a: Tensor, b: Tensor, use_3d: bool) -> Tensor:
    inter = bev_intersection_aligned(a, b)
    if a.shape[0] == 0:
        return inter
    area_a = a[:, 3] * a[:, 4]
    area_b = b[:, 3] * b[:, 4]
    if use_3d:
        top = torch.minimum(a[:, 2] + a[:, 5] / 2, b[:, 2] + b[:, 5] / 2)
        bottom = torch.maximum(a[:, 2] - a[:, 5] / 2, b[:, 2] - b[:, 5] / 2)
        inter = inter * (top - bottom).clamp(min=0)
        area_a = area_a * a[:, 5]
        area_b = area_b * b[:, 5]
    union = area_a + area_b - inter
    # Degenerate (zero-volume) boxes have IoU 0 rather than NaN.
    return torch.where(
        union > 0, inter / union.clamp(min=torch.finfo(union.dtype).tiny), torch.zeros_like(union)
    )


def bev_iou_aligned(a: Tensor, b: Tensor) -> Tensor:
    """Rotated BEV IoU (N,) of pairs a[i], b[i]; a, b (N, >=7) float."""
    return _iou_aligned(a, b, use_3d=False)


def iou_3d_aligned(a: Tensor, b: Tensor) -> Tensor:
    """3D IoU (N,) of pairs a[i], b[i] (BEV intersection x z-overlap / union of volumes)."""
    return _iou_aligned(a, b, use_3d=True)


def _iou_pairwise(a: Tensor, b: Tensor, use_3d: bool) -> Tensor:
    a = _check_boxes(a, "a")
    b = _check_boxes(b, "b")
    if b.dtype != a.dtype or b.device != a.device:
        raise ValueError(
            f"a and b must share dtype and device, got {a.dtype}/{a.device} and {b.dtype}/{b.device}"
        )
    m, k = a.shape[0], b.shape[0]
    out = a.new_zeros(m, k)
    for ii, jj in _candidate_pairs(a, b, use_3d, upper=False):
        out[ii, jj] = _iou_aligned(a[ii], b[jj], use_3d)
    return out


def _candidate_pairs(a: Tensor, b: Tensor, use_3d: bool, upper: bool) -> Iterator[tuple[Tensor, Tensor]]:
    """Chunks of index pairs (i, j) that can overlap: circumscribed circles (and, in 3D, z-ranges) overlap.

    A sweep along x finds them without an M x K distance matrix: with b sorted by x, the only candidates of
    a[i] lie in the x-window ``x_i +- (r_i + max r_b)``, found by binary search. ``upper`` keeps only j > i
    (a and b the same boxes). Pairs come sorted by i, in chunks of about _PAIR_CHUNK window entries.
    """
    m, k = a.shape[0], b.shape[0]
    if m == 0 or k == 0:
        return
    dev = a.device
    ra = 0.5 * torch.hypot(a[:, 3], a[:, 4])
    rb = 0.5 * torch.hypot(b[:, 3], b[:, 4])
    bx, border = torch.sort(b[:, 0])
    reach = ra + rb.max()
    lo = torch.searchsorted(bx, a[:, 0] - reach)
    hi = torch.searchsorted(bx, a[:, 0] + reach, right=True)
    counts = hi - lo
    ends = torch.cumsum(counts, 0)
    start = 0
    while start < m:
        # Rows start..stop-1 hold at most _PAIR_CHUNK window entries (at least one row).
        base = int(ends[start - 1]) if start else 0
        stop = max(start + 1, int(torch.searchsorted(ends, base + _PAIR_CHUNK, right=True)))
        rows = torch.arange(start, stop, device=dev)
        cnt = counts[start:stop]
        total = int(cnt.sum())
        start = stop
        if total == 0:
            continue
        ii = torch.repeat_interleave(rows, cnt)
        first = torch.cumsum(cnt, 0) - cnt
        jj = border[lo[ii] + torch.arange(total, device=dev) - torch.repeat_interleave(first, cnt)]
        d = a[ii, 0:2] - b[jj, 0:2]
        keep = (d * d).sum(dim=1) <= (ra[ii] + rb[jj]) ** 2
        if use_3d:
            keep &= (a[ii, 2] - b[jj, 2]).abs() <= (a[ii, 5] + b[jj, 5]) / 2
        if upper:
            keep &= jj > ii
        if bool(keep.any()):
            yield ii[keep], jj[keep]


def bev_iou(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise rotated BEV IoU (M, K) of boxes a (M, >=7) and b (K, >=7); dtype of the inputs."""
    return _iou_pairwise(a, b, use_3d=False)


def iou_3d(a: Tensor, b: Tensor) -> Tensor:
    """Pairwise 3D IoU (M, K) of boxes a (M, >=7) and b (K, >=7); dtype of the inputs."""
    return _iou_pairwise(a, b, use_3d=True)


def nms_rotated(boxes: Tensor, scores: Tensor, iou_threshold: float, use_3d: bool = False) -> Tensor:
    """Greedy rotated NMS. Returns kept indices (K,) int64 into ``boxes``, sorted by score descending.

    boxes (N, >=7), scores (N,). A box is suppressed when its BEV IoU (3D IoU if ``use_3d``) with a kept,
    higher-scoring box is strictly greater than ``iou_threshold``. Ties in score keep the lower index first.
    """
    boxes = _check_boxes(boxes, "boxes")
    if scores.dim() != 1 or scores.shape[0] != boxes.shape[0]:
        raise ValueError(f"scores must have shape ({boxes.shape[0]},), got {tuple(scores.shape)}")
    if boxes.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    if not iou_threshold >= 0:
        raise ValueError(f"iou_threshold must be >= 0, got {iou_threshold}")
    order = torch.sort(scores, descending=True, stable=True).indices
    sb = boxes[order]
    n = sb.shape[0]
    # Sparse "i suppresses j" lists (j ranked below i): only candidate pairs are clipped, so memory stays
    # O(overlapping pairs) instead of an N x N matrix.
    src, dst = [], []
    for ii, jj in _candidate_pairs(sb, sb, use_3d, upper=True):
        over = _iou_aligned(sb[ii], sb[jj], use_3d) > iou_threshold
        src.append(ii[over])
        dst.append(jj[over])
    if src:
        s_all = torch.cat(src).cpu().numpy()
        d_all = torch.cat(dst).cpu().numpy()
    else:
        s_all = d_all = np.zeros(0, dtype=np.int64)
    # Chunks come in row order, so s_all is sorted: CSR by suppressing box.
    indptr = np.searchsorted(s_all, np.arange(n + 1))
    removed = np.zeros(n, dtype=bool)
    keep: list[int] = []
    for i in range(n):
        if removed[i]:
            continue
        keep.append(i)
        removed[d_all[indptr[i] : indptr[i + 1]]] = True
    keep_t = torch.as_tensor(keep, dtype=torch.long, device=boxes.device)
    return order[keep_t]


def batched_nms_rotated(
    boxes: Tensor, scores: Tensor, labels: Tensor, iou_threshold: float, use_3d: bool = False
) -> Tensor:
    """Class-wise rotated NMS: boxes only suppress boxes of the same label.

    boxes (N, >=7), scores (N,), labels (N,) integer. Returns kept indices (K,) int64, score descending.
    """
    boxes = _check_boxes(boxes, "boxes")
    if labels.dim() != 1 or labels.shape[0] != boxes.shape[0]:
        raise ValueError(f"labels must have shape ({boxes.shape[0]},), got {tuple(labels.shape)}")
    if scores.dim() != 1 or scores.shape[0] != boxes.shape[0]:
        raise ValueError(f"scores must have shape ({boxes.shape[0]},), got {tuple(scores.shape)}")
    if boxes.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    kept = []
    for lab in torch.unique(labels):
        idx = torch.nonzero(labels == lab, as_tuple=True)[0]
        kept.append(idx[nms_rotated(boxes[idx], scores[idx], iou_threshold, use_3d)])
    allk = torch.cat(kept)
    # Global order by score (stable on index for ties).
    allk = allk.sort().values
    return allk[torch.sort(scores[allk], descending=True, stable=True).indices]
