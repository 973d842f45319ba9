"""Connected components of points under a distance threshold, in BEV (xy) or 3D, in pure torch.

Two points are connected when ``||p_i - p_j|| <= radius`` (``scipy.spatial.cKDTree.query_pairs``'s rule,
squared distances in float64); components never span two batch samples or two classes. Memory is linear in
the number of points and neighbour cell pairs (no N x N matrix):

1. hash points into sub-cells of side ``radius / sqrt(D)`` (the key packs sample, class and cell) and sort;
   points sharing a sub-cell are always within the radius, so sub-cells are the graph's nodes;
2. neighbouring sub-cells (half of the 5^D stencil) are linked outright when the bounding boxes of their
   points lie entirely within the radius, dropped when the boxes are farther apart than it, and otherwise
   decided by their facing extreme points, then point by point (closest cell pairs first, skipping pairs
   already connected);
3. label propagation with hooking and pointer jumping; labels ``0..K-1`` come out in order of each
   component's first point (scipy's order too).
"""

from __future__ import annotations

import itertools

import torch
from torch import Tensor

# Enumerate candidate pairs in chunks of about this many, to bound temporary memory.
_PAIR_CHUNK = 1 << 22
# First batch of undecided cell pairs checked point by point (later batches double).
_FIRST_BATCH = 1024


def _half_stencil(dim: int) -> list[tuple[int, ...]]:
    """Neighbour cell offsets with the zero offset first and one of each (+o, -o) pair."""
    offs = [o for o in itertools.product((-1, 0, 1), repeat=dim) if o > (0,) * dim]
    return [(0,) * dim, *offs]


def _check_ids(ids: Tensor | None, n: int, name: str, dev: torch.device) -> Tensor:
    if ids is None:
        return torch.zeros(n, dtype=torch.int64, device=dev)
    if not isinstance(ids, Tensor) or ids.dtype != torch.int64 or ids.shape != (n,):
        raise ValueError(
            f"connected_components: {name} must be an int64 tensor of shape ({n},), got "
            f"{getattr(ids, 'dtype', type(ids))} {tuple(getattr(ids, 'shape', ()))}"
        )
    if n and int(ids.min()) < 0:
        raise ValueError(f"connected_components: {name} has a negative value {int(ids.min())}")
    return ids.to(dev)


def _segment_pairs(first: Tensor, start: Tensor, length: Tensor) -> tuple[Tensor, Tensor]:
    """Expand (first[i], start[i] + k) for k < length[i]: (P,), (P,) int64."""
    total = int(length.sum())
    rows = torch.repeat_interleave(
        torch.arange(first.numel(), device=first.device), length, output_size=total
    )
    shift = start - (torch.cumsum(length, 0) - length)
    return _take(first, rows), _take(shift, rows) + torch.arange(total, device=first.device)


def radius_pairs(points: Tensor, radius: float, group: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """All pairs (i < j) with ``||p_i - p_j|| <= radius`` and ``group[i] == group[j]``.

    Args:
        points: (N, D) float, D in {2, 3}, metres (computed in float64).
        radius: >= 0 metres.
        group: (N,) int64 >= 0, pairs only within a group (default: one group).

    Returns:
        (i (P,), j (P,)) int64 with i < j, in no particular order.
    """
    n, dim = points.shape
    dev = points.device
    p = points.to(torch.float64)
    group = torch.zeros(n, dtype=torch.int64, device=dev) if group is None else group
    empty = torch.zeros(0, dtype=torch.int64, device=dev)
    if n < 2:
        return empty, empty
    if radius == 0.0:
        # Only coincident points connect: group equal rows.
        _, inv = torch.unique(torch.cat([group[:, None].to(torch.float64), p], 1), dim=0, return_inverse=True)
        order = torch.argsort(inv, stable=True)
        same = inv[order][1:] == inv[order][:-1]
        a, b = order[:-1][same], order[1:][same]
        return torch.minimum(a, b), torch.maximum(a, b)
    # Cells slightly larger than the radius, so that float rounding in p / cell can never put two points
    # within the radius more than one cell apart.
    cell = torch.floor(p / (radius * (1.0 + 1e-9))).to(torch.int64)
    cell = cell - cell.min(0).values + 1  # >= 1 so that neighbours (-1) stay >= 0 without wrapping
    span = cell.max(0).values + 2
    key = group.clone()
    for d in range(dim):
        key = key * int(span[d]) + cell[:, d]
    limit = int(group.max() + 1)
    for d in range(dim):
        limit *= int(span[d])
    if limit >= 2**62:
        raise ValueError(
            f"connected_components: the cell grid is too large to hash ({limit} cells); the points span "
            f"{(p.max(0).values - p.min(0).values).tolist()} m at radius {radius}"
        )
    order = torch.argsort(key)
    skey = key[order]
    ps = p[order]
    ukey, counts = torch.unique_consecutive(skey, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    cell_of = torch.repeat_interleave(torch.arange(ukey.numel(), device=dev), counts)
    pos = torch.arange(n, device=dev)
    r2 = float(radius) * float(radius)
    out_i: list[Tensor] = []
    out_j: list[Tensor] = []
    strides = [1] * dim
    for d in range(dim - 2, -1, -1):
        strides[d] = strides[d + 1] * int(span[d + 1])
    for off in _half_stencil(dim):
        delta = sum(o * s for o, s in zip(off, strides))
        if delta == 0:
            # Same cell: partners after me in the sorted order.
            first = pos
            start = pos + 1
            length = starts[cell_of] + counts[cell_of] - start
        else:
            target = ukey + delta
            hit = torch.searchsorted(ukey, target).clamp(max=ukey.numel() - 1)
            found = ukey[hit] == target
            # Per point: the neighbour cell's segment (empty when the cell is not occupied).
            first = pos
            start = starts[hit][cell_of]
            length = torch.where(found, counts[hit], 0)[cell_of]
        keep = length > 0
        first, start, length = first[keep], start[keep], length[keep]
        if first.numel() == 0:
            continue
        csum = torch.cumsum(length, 0)
        m = first.numel()
        lo, done = 0, 0
        while lo < m:
            # Rows [lo, hi) expand to at most _PAIR_CHUNK candidates (at least one row).
            hi = max(int(torch.searchsorted(csum, done + _PAIR_CHUNK, right=True)), lo + 1)
            a, b = _segment_pairs(first[lo:hi], start[lo:hi], length[lo:hi])
            diff = ps[a] - ps[b]
            d2 = diff[:, 0] * diff[:, 0]
            for d in range(1, dim):
                d2 = d2 + diff[:, d] * diff[:, d]
            close = d2 <= r2
            out_i.append(a[close])
            out_j.append(b[close])
            done = int(csum[hi - 1])
            lo = hi
    if not out_i:
        return empty, empty
    a = order[torch.cat(out_i)]
    b = order[torch.cat(out_j)]
    return torch.minimum(a, b), torch.maximum(a, b)


def components_from_edges(num_nodes: int, i: Tensor, j: Tensor) -> Tensor:
    """Connected components of an undirected graph: (N,) int64 labels 0..K-1 in order of first appearance."""
    if num_nodes == 0:
        return torch.zeros(0, dtype=torch.int64, device=i.device)
    return _first_appearance(_propagate(torch.arange(num_nodes, device=i.device), i, j), num_nodes)


def _first_appearance(labels: Tensor, num_labels: int) -> Tensor:
    """Relabel (N,) ids in ``[0, num_labels)`` to 0..K-1 in order of each id's lowest point index."""
    n = labels.numel()
    dev = labels.device
    pos = torch.arange(n, device=dev)
    first = torch.full((num_labels,), n, dtype=torch.int64, device=dev)
    first.scatter_reduce_(0, labels, pos, "amin")
    # No sort: a point opens a component when it is its label's first point; the running count of openers
    # at a label's first point is that label's rank.
    first_of_point = torch.index_select(first, 0, labels)
    opened = torch.cumsum(first_of_point == pos, 0)
    return torch.index_select(opened, 0, first_of_point) - 1


def _take(x: Tensor, idx: Tensor) -> Tensor:
    # index_select is several times faster than advanced indexing (x[idx]) on CPU.
    return torch.index_select(x, 0, idx)


def _components_by_cells(p: Tensor, radius: float, group: Tensor) -> tuple[Tensor, int]:
    """Component of each point via sub-cells of side radius / sqrt(D).

    Returns ((N,) int64 root cell of each point, number of cells).

    Points sharing a sub-cell are always within the radius, so sub-cells are the graph's nodes. A pair of
    nearby sub-cells is linked outright when the bounding boxes of their points are entirely within the
    radius, skipped when they are farther apart than it, and otherwise decided point by point, but only when
    the two sub-cells are not already known to be connected.
    """
    n, dim = p.shape
    dev = p.device
    r2 = radius * radius
    side = radius / dim**0.5 * (1.0 - 1e-7)  # margin: in-cell distances stay < radius despite rounding
    inv = 1.0 / side
    # floor(p * inv) is monotone in p, so the cell range comes from the point range (one pass).
    p_lo, p_hi = torch.aminmax(p, dim=0)
    c_lo = torch.floor(p_lo * inv).to(torch.int64)
    cell = torch.floor(p * inv).to(torch.int64) - (c_lo - 2)  # >= 2: neighbours (-2) stay >= 0, no wrapping
    span = (torch.floor(p_hi * inv).to(torch.int64) - c_lo + 5).tolist()
    limit = int(group.max() + 1)
    for d in range(dim):
        limit *= int(span[d])
    if limit >= 2**62:
        raise ValueError(
            f"connected_components: the cell grid is too large to hash ({limit} cells); the points span "
            f"{(p.max(0).values - p.min(0).values).tolist()} m at radius {radius}"
        )
    strides = [1] * dim
    for d in range(dim - 2, -1, -1):
        strides[d] = strides[d + 1] * int(span[d + 1])
    key = cell[:, dim - 1].clone()  # int64 matmul is CPU-only: pack by hand
    for d in range(dim - 1):
        key += cell[:, d] * strides[d]
    if limit > strides[0] * span[0]:
        key = key + group * (strides[0] * span[0])
    skey, order = torch.sort(key)
    ps = _take(p, order)
    ukey, cell_of, counts = torch.unique_consecutive(skey, return_inverse=True, return_counts=True)
    nc = ukey.numel()
    starts = torch.cumsum(counts, 0) - counts
    idx = cell_of[:, None].expand(n, dim)
    # Per-cell bounding boxes of the actual points: 2*dim contiguous (nc,) tensors (min x, .., max x, ..).
    lo_box = ps.new_empty(nc, dim).scatter_reduce_(0, idx, ps, "amin", include_self=False).T
    hi_box = ps.new_empty(nc, dim).scatter_reduce_(0, idx, ps, "amax", include_self=False).T
    box = [lo_box[d].contiguous() for d in range(dim)] + [hi_box[d].contiguous() for d in range(dim)]
    cells = torch.arange(nc, device=dev)
    # Candidate neighbour cell pairs: half of the 5^D neighbourhood, one row (all last-axis offsets -2..2) at
    # a time. Cells of one row are consecutive in the sorted keys, so one binary search per row offset finds
    # all five candidates.
    cand_a: list[Tensor] = []
    cand_b: list[Tensor] = []
    for t in (1, 2):
        # Same row: the next one or two cells in sorted order, when within +2 along the last axis.
        close = ukey[t:] - ukey[: nc - t] <= 2
        cand_a.append(cells[: nc - t][close])
        cand_b.append(cells[t:][close])
    bases = [
        sum(o * s for o, s in zip(off, strides))
        for off in itertools.product(range(-2, 3), repeat=dim - 1)
        if off > (0,) * (dim - 1)
    ]
    if bases:
        shifts = torch.tensor(bases, dtype=torch.int64, device=dev)
        centre = (ukey[None, :] + shifts[:, None]).flatten()
        # The cells of each target row within -2..+2 along the last axis form one run of the sorted keys.
        first = torch.searchsorted(ukey, centre - 2)
        count = torch.searchsorted(ukey, centre + 2, right=True) - first
        src, pos = _segment_pairs(cells.repeat(len(bases)), first, count)
        cand_a.append(src)
        cand_b.append(pos)
    a, b = torch.cat(cand_a), torch.cat(cand_b)
    # Bounding-box tests: all pairs within the radius (link), none possibly within (drop), or undecided.
    ba = [_take(v, a) for v in box]
    bb = [_take(v, b) for v in box]
    far2 = torch.zeros(a.shape, dtype=p.dtype, device=dev)
    near2 = torch.zeros(a.shape, dtype=p.dtype, device=dev)
    for d in range(dim):
        far = torch.maximum(ba[dim + d] - bb[d], bb[dim + d] - ba[d])
        near = torch.maximum(bb[d] - ba[dim + d], ba[d] - bb[dim + d]).clamp_(min=0)
        far2 += far * far
        near2 += near * near
    sure = torch.nonzero(far2 <= r2).squeeze(1)
    maybe = torch.nonzero((near2 <= r2) & (far2 > r2)).squeeze(1)
    labels = _propagate(cells, _take(a, sure), _take(b, sure))
    # Closest cell pairs first: they are the likeliest links, and each batch's links let later batches skip
    # cell pairs already connected. Batches grow geometrically, so there are O(log) of them.
    ma, mb = _take(a, maybe), _take(b, maybe)
    if ma.numel():
        # Cheap links first: each cell's extreme points (lowest / highest along each axis) face the other
        # cell; any such pair within the radius links the cells. Only the rest are checked point by point.
        pos = torch.arange(n, device=dev)
        reps = []
        for d in range(dim):
            for v in (box[d], box[dim + d]):
                at = torch.where(ps[:, d] == _take(v, cell_of), pos, n)
                reps.append(
                    torch.full((nc,), n, dtype=torch.int64, device=dev).scatter_reduce_(
                        0, cell_of, at, "amin"
                    )
                )
        # Per axis, the two facing extremes: the highest point of the lower cell against the lowest point of
        # the upper one (D checks per pair).
        cols = [ps[:, d].contiguous() for d in range(dim)]
        rep_of = torch.stack(reps)  # (2D, nc): rows min-x, max-x, min-y, max-y, ...
        linked = torch.zeros(ma.shape, dtype=torch.bool, device=dev)
        for d in range(dim):
            a_low = (_take(box[d], ma) + _take(box[dim + d], ma)) <= (
                _take(box[d], mb) + _take(box[dim + d], mb)
            )
            ia = torch.where(a_low, 2 * d + 1, 2 * d) * nc + ma
            ib = torch.where(a_low, 2 * d, 2 * d + 1) * nc + mb
            pa_, pb_ = _take(rep_of.flatten(), ia), _take(rep_of.flatten(), ib)
            d2 = (_take(cols[0], pa_) - _take(cols[0], pb_)).square_()
            for e in range(1, dim):
                d2 += (_take(cols[e], pa_) - _take(cols[e], pb_)).square_()
            linked |= d2 <= r2
        hit = torch.nonzero(linked).squeeze(1)
        labels = _propagate(labels, _take(ma, hit), _take(mb, hit))
        rest = torch.nonzero(~linked).squeeze(1)
        maybe = _take(maybe, rest)
        ma, mb = _take(ma, rest), _take(mb, rest)
    by_gap = torch.argsort(_take(near2, maybe))
    ma, mb = _take(ma, by_gap), _take(mb, by_gap)
    bounds = [0]
    while bounds[-1] < ma.numel():
        bounds.append(min(ma.numel(), max(_FIRST_BATCH, 2 * bounds[-1])))
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        a, b = ma[lo:hi], mb[lo:hi]
        open_ = torch.nonzero(_take(labels, a) != _take(labels, b)).squeeze(1)
        a, b = _take(a, open_), _take(b, open_)
        if a.numel() == 0:
            continue
        # Every point of cell a against every point of cell b (pairs expanded in bounded batches).
        na = _take(counts, a)
        rows_a = torch.repeat_interleave(torch.arange(a.numel(), device=dev), na)
        seg = torch.cumsum(na, 0) - na
        pa = _take(_take(starts, a) - seg, rows_a) + torch.arange(rows_a.numel(), device=dev)
        b_rows = _take(b, rows_a)
        i, j = _close_pairs(ps, pa, _take(starts, b_rows), _take(counts, b_rows), r2)
        labels = _propagate(labels, _take(cell_of, i), _take(cell_of, j))
    point_label = torch.empty(n, dtype=torch.int64, device=dev)
    point_label.index_copy_(0, order, _take(labels, cell_of))
    return point_label, nc


def _close_pairs(
    ps: Tensor, first: Tensor, start: Tensor, length: Tensor, r2: float
) -> tuple[Tensor, Tensor]:
    """Pairs (first[k], start[k] + t), t < length[k], whose squared distance is <= r2 (sorted-point
    indices)."""
    out_i: list[Tensor] = []
    out_j: list[Tensor] = []
    keep = length > 0
    first, start, length = first[keep], start[keep], length[keep]
    m = first.numel()
    if m == 0:
        e = torch.zeros(0, dtype=torch.int64, device=ps.device)
        return e, e
    csum = torch.cumsum(length, 0)
    lo, done = 0, 0
    dim = ps.shape[1]
    while lo < m:
        # Rows [lo, hi) expand to at most _PAIR_CHUNK candidates (at least one row).
        hi = max(int(torch.searchsorted(csum, done + _PAIR_CHUNK, right=True)), lo + 1)
        a, b = _segment_pairs(first[lo:hi], start[lo:hi], length[lo:hi])
        diff = _take(ps, a) - _take(ps, b)
        d2 = diff[:, 0] * diff[:, 0]
        for d in range(1, dim):
            d2 = d2 + diff[:, d] * diff[:, d]
        close = torch.nonzero(d2 <= r2).squeeze(1)
        out_i.append(_take(a, close))
        out_j.append(_take(b, close))
        done = int(csum[hi - 1])
        lo = hi
    return torch.cat(out_i), torch.cat(out_j)


def _propagate(labels: Tensor, i: Tensor, j: Tensor) -> Tensor:
    """Merge the components of ``labels`` along the edges (i, j).

    ``labels`` (N,) int64 is a forest of rooted trees, fully compressed (every node points at its root, a root
    at itself) with ``labels[k] <= k``. Each round hooks the larger root of every disagreeing edge onto the
    smaller one, then pointer-jumps until compressed again. Only roots are ever re-pointed, so trees only
    merge and an edge whose ends agree keeps agreeing: it is dropped. Returns labels pointing at each
    component's lowest node.
    """
    src, dst = i, j
    while src.numel():
        ls, ld = _take(labels, src), _take(labels, dst)
        new = labels.clone()
        new.scatter_reduce_(0, torch.maximum(ls, ld), torch.minimum(ls, ld), "amin")
        while True:
            jumped = _take(new, new)
            if torch.equal(jumped, new):
                break
            new = jumped
        labels = new
        differ = torch.nonzero(_take(labels, src) != _take(labels, dst)).squeeze(1)
        src, dst = _take(src, differ), _take(dst, differ)
    return labels


def connected_components(
    points: Tensor,
    radius: float,
    batch_idx: Tensor | None = None,
    class_idx: Tensor | None = None,
) -> Tensor:
    """Connected components of points linked when within ``radius``.

    Args:
        points: (N, 2) for BEV or (N, 3), float, metres; distances are computed in float64.
        radius: link distance in metres (>= 0); ``||p_i - p_j|| <= radius`` links i and j.
        batch_idx: (N,) int64 sample of each point; never linked across samples.
        class_idx: (N,) int64 class of each point; never linked across classes.

    Returns:
        (N,) int64 labels in ``0..K-1``, numbered in order of each component's first point.
    """
    if not isinstance(points, Tensor) or not points.is_floating_point():
        raise ValueError(
            "connected_components: points must be a float tensor, got "
            f"{getattr(points, 'dtype', type(points))}"
        )
    if points.dim() != 2 or points.shape[1] not in (2, 3):
        raise ValueError(f"connected_components: points must be (N, 2) or (N, 3), got {tuple(points.shape)}")
    radius = float(radius)
    if not radius >= 0 or radius == float("inf"):
        raise ValueError(f"connected_components: radius must be finite and >= 0, got {radius}")
    n = points.shape[0]
    dev = points.device
    if n and not bool(torch.isfinite(points).all()):
        bad = int(torch.nonzero(~torch.isfinite(points).all(1))[0, 0])
        raise ValueError(f"connected_components: points has a non-finite coordinate at row {bad}")
    b = _check_ids(batch_idx, n, "batch_idx", dev)
    c = _check_ids(class_idx, n, "class_idx", dev)
    if n == 0:
        return torch.zeros(0, dtype=torch.int64, device=dev)
    if batch_idx is None and class_idx is None:
        group = b
    else:
        _, group = torch.unique(b * (int(c.max()) + 1) + c, return_inverse=True)
    if radius == 0.0:
        i, j = radius_pairs(points, radius, group)
        return components_from_edges(n, i, j)
    cell_label, num_cells = _components_by_cells(points.to(torch.float64), radius, group)
    return _first_appearance(cell_label, num_cells)
