"""Which points lie inside which rotated 3D boxes (internal convention: x, y, z gravity centre, l, w, h, yaw).

A point is inside when, in the box frame (rotated by -yaw about the centre), ``|x| <= l/2 + margin``,
``|y| <= w/2 + margin`` and ``|z| <= h/2 + margin`` (boundaries count as inside). Work is chunked over points
so the (chunk, M) temporaries stay bounded; overlapping boxes give every (point, box) pair. The pairs are
found through a BEV cell table (only points near a box are tested), with the same exact test.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import torch
from torch import Tensor

# About this many (point, box) pairs are evaluated at once: each (chunk, M) float temporary is then 1 MiB, so
# the working memory stays a few MiB however many points and boxes there are (larger chunks gain no speed).
_CHUNK_PAIRS = 1 << 18


def _check(xyz: Tensor, boxes: Tensor, op: str) -> tuple[Tensor, Tensor]:
    if not isinstance(xyz, Tensor) or not xyz.is_floating_point():
        raise ValueError(f"{op}: points must be a float tensor, got {getattr(xyz, 'dtype', type(xyz))}")
    if not isinstance(boxes, Tensor) or not boxes.is_floating_point():
        raise ValueError(f"{op}: boxes must be a float tensor, got {getattr(boxes, 'dtype', type(boxes))}")
    if xyz.dim() != 2 or xyz.shape[1] < 3:
        raise ValueError(f"{op}: points must be (N, >=3), got shape {tuple(xyz.shape)}")
    if boxes.dim() != 2 or boxes.shape[1] < 7:
        raise ValueError(
            f"{op}: boxes must be (M, >=7) (x, y, z, l, w, h, yaw, ...), got {tuple(boxes.shape)}"
        )
    if xyz.numel() and not bool(torch.isfinite(xyz[:, :3]).all()):
        bad = int(torch.nonzero(~torch.isfinite(xyz[:, :3]).all(1))[0, 0])
        raise ValueError(f"{op}: points has a non-finite coordinate at row {bad}")
    if boxes.numel() and not bool(torch.isfinite(boxes[:, :7]).all()):
        bad = int(torch.nonzero(~torch.isfinite(boxes[:, :7]).all(1))[0, 0])
        raise ValueError(f"{op}: boxes has a non-finite value at box {bad}")
    if boxes.numel() and bool((boxes[:, 3:6] < 0).any()):
        bad = int(torch.nonzero((boxes[:, 3:6] < 0).any(1))[0, 0])
        raise ValueError(f"{op}: box {bad} has a negative size {boxes[bad, 3:6].tolist()}")
    dtype = torch.promote_types(xyz.dtype, boxes.dtype)
    return xyz[:, :3].to(dtype), boxes[:, :7].to(dtype=dtype, device=xyz.device)


def _margin(margin: float | Sequence[float], like: Tensor) -> Tensor:
    m = torch.as_tensor(margin, dtype=like.dtype, device=like.device).reshape(-1)
    if m.numel() not in (1, 3) or not bool(torch.isfinite(m).all()):
        raise ValueError(f"points_in_boxes: margin must be a finite float or 3 floats, got {margin}")
    return m.expand(3)


def _chunks(xyz: Tensor, boxes: Tensor, margin: float | Sequence[float]) -> Iterator[tuple[int, Tensor]]:
    """Yield (first point index, (chunk, M) bool inside mask)."""
    n, m = xyz.shape[0], boxes.shape[0]
    half = boxes[:, 3:6] / 2 + _margin(margin, boxes)
    c, s = torch.cos(boxes[:, 6]), torch.sin(boxes[:, 6])
    step = max(1, _CHUNK_PAIRS // max(m, 1))
    bx, by, bz = boxes[:, 0], boxes[:, 1], boxes[:, 2]
    for lo in range(0, n, step):
        p = xyz[lo : lo + step]
        # Per axis (chunk, M) offsets instead of one (chunk, M, 3) tensor: the same values, a third of the
        # peak; each temporary is dropped as soon as it is used.
        dx = p[:, 0, None] - bx
        dy = p[:, 1, None] - by
        inside = (dx * c + dy * s).abs_() <= half[:, 0]
        inside &= (dy * c).sub_(dx * s).abs_() <= half[:, 1]
        del dx, dy
        inside &= (p[:, 2, None] - bz).abs_() <= half[:, 2]
        yield lo, inside
        del inside


def points_in_boxes_mask(xyz: Tensor, boxes: Tensor, margin: float | Sequence[float] = 0.0) -> Tensor:
    """(N, M) bool: point n inside box m.

    Args:
        xyz: (N, >=3) float points, metres (columns 0-2 used).
        boxes: (M, >=7) float boxes (x, y, z, l, w, h, yaw, ...), metres / radians.
        margin: metres added to every half-extent (the box grows by ``margin`` on each side); one value or
            (mx, my, mz).
    """
    xyz, boxes = _check(xyz, boxes, "points_in_boxes_mask")
    out = torch.zeros((xyz.shape[0], boxes.shape[0]), dtype=torch.bool, device=xyz.device)
    if out.numel() == 0:
        return out
    for lo, inside in _chunks(xyz, boxes, margin):
        out[lo : lo + inside.shape[0]] = inside
    return out


def points_in_boxes_pairs(
    xyz: Tensor, boxes: Tensor, margin: float | Sequence[float] = 0.0
) -> tuple[Tensor, Tensor]:
    """Every (point, box) pair with the point inside the box: (point_idx (P,), box_idx (P,)) int64.

    Sorted by point, then box. A point inside two overlapping boxes appears twice. Only the points that
    share a BEV cell with a box's bounding square are tested exactly (same test and values as
    :func:`points_in_boxes_mask`), so the cost follows the points near boxes, not N x M: on one CPU thread
    about 10x faster than the dense test for ~30k points and a few hundred RoIs.
    """
    xyz, boxes = _check(xyz, boxes, "points_in_boxes_pairs")
    n, k = xyz.shape[0], boxes.shape[0]
    empty = torch.zeros(0, dtype=torch.int64, device=xyz.device)
    if n == 0 or k == 0:
        return empty, empty.clone()
    half = boxes[:, 3:6] / 2 + _margin(margin, boxes)
    pair_point, pair_box = _bev_candidates(xyz, boxes[:, :2], torch.hypot(half[:, 0], half[:, 1]))
    b, h = boxes[pair_box], half[pair_box]
    p = xyz[pair_point]
    dx = p[:, 0] - b[:, 0]
    dy = p[:, 1] - b[:, 1]
    c, s = torch.cos(b[:, 6]), torch.sin(b[:, 6])
    inside = (dx * c + dy * s).abs_() <= h[:, 0]
    inside &= (dy * c).sub_(dx * s).abs_() <= h[:, 1]
    inside &= (p[:, 2] - b[:, 2]).abs_() <= h[:, 2]
    pair_point, pair_box = pair_point[inside], pair_box[inside]
    order = torch.argsort(pair_point * k + pair_box)
    return pair_point[order], pair_box[order]


def _bev_candidates(xyz: Tensor, centres: Tensor, radius: Tensor, cell: float = 1.0) -> tuple[Tensor, Tensor]:
    """(point, box) candidate pairs: the point lies in a BEV cell that the square around the box's bounding
    circle (centre (M, 2), radius (M,)) touches. A superset of the pairs inside (no order)."""
    k = centres.shape[0]
    # Slightly larger squares: no point on a circle's rim may fall outside its square by rounding.
    r = radius.clamp(min=0) * (1 + 1e-6) + 1e-6
    lo, hi = centres - r[:, None], centres + r[:, None]
    origin = lo.min(0).values
    # Coarser cells when the boxes are spread far apart: the table stays below ~4M cells.
    cell = max(cell, float((hi.max(0).values - origin).max()) / 2048.0)
    ilo = torch.floor((lo - origin) / cell).long()
    span = torch.floor((hi - origin) / cell).long() - ilo + 1
    dims_x = int((ilo[:, 0] + span[:, 0]).max())
    dims_y = int((ilo[:, 1] + span[:, 1]).max())
    # (cell, box) entries sorted by cell, and each cell's first entry and count.
    counts = span[:, 0] * span[:, 1]
    box_of = torch.repeat_interleave(torch.arange(k, device=xyz.device), counts)
    local = torch.arange(int(counts.sum()), device=xyz.device) - (torch.cumsum(counts, 0) - counts)[box_of]
    ex = ilo[box_of, 0] + local % span[box_of, 0]
    entry_cell = ex * dims_y + ilo[box_of, 1] + local // span[box_of, 0]
    entry_cell, order = torch.sort(entry_cell, stable=True)
    entry_box = box_of[order]
    per_cell = torch.bincount(entry_cell, minlength=dims_x * dims_y)
    cell_start = torch.cumsum(per_cell, 0) - per_cell
    # Points -> their cell's entries -> candidate pairs.
    q = torch.floor((xyz[:, :2] - origin) / cell).long()
    on_grid = (q[:, 0] >= 0) & (q[:, 0] < dims_x) & (q[:, 1] >= 0) & (q[:, 1] < dims_y)
    pidx = torch.nonzero(on_grid).flatten()
    pcell = q[pidx, 0] * dims_y + q[pidx, 1]
    first, num = cell_start[pcell], per_cell[pcell]
    pair_point = torch.repeat_interleave(pidx, num)
    start = torch.repeat_interleave(first - (torch.cumsum(num, 0) - num), num)
    pair_box = entry_box[start + torch.arange(pair_point.shape[0], device=xyz.device)]
    return pair_point, pair_box


def points_in_boxes_first(xyz: Tensor, boxes: Tensor, margin: float | Sequence[float] = 0.0) -> Tensor:
    """(N,) int64: index of the first (lowest-index) box containing each point, -1 when none (from the pairs
    of :func:`points_in_boxes_pairs`, so the cost follows the points near boxes)."""
    xyz, boxes = _check(xyz, boxes, "points_in_boxes_first")
    k = boxes.shape[0]
    point_idx, box_idx = points_in_boxes_pairs(xyz, boxes, margin)
    first = torch.full((xyz.shape[0],), k, dtype=torch.int64, device=xyz.device)
    first.scatter_reduce_(0, point_idx, box_idx, reduce="amin")
    return torch.where(first < k, first, -1)


def count_points_in_boxes(xyz: Tensor, boxes: Tensor, margin: float | Sequence[float] = 0.0) -> Tensor:
    """(M,) int64: how many of the (N, >=3) points lie inside each of the (M, >=7) boxes (AV2's
    ``num_interior_pts``); a point inside two overlapping boxes counts for both."""
    xyz, boxes = _check(xyz, boxes, "count_points_in_boxes")
    out = torch.zeros(boxes.shape[0], dtype=torch.int64, device=xyz.device)
    if xyz.shape[0] == 0 or boxes.shape[0] == 0:
        return out
    for _, inside in _chunks(xyz, boxes, margin):
        out += inside.sum(0)
    return out
