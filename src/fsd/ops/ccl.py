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

import numpy as np
import torch
from torch import Tensor

# Enumerate candidate pairs in chunks of about this many, to bound temporary memory.
_PAIR_CHUNK = 1 << 22
# Below this many point pairs, undecided cell pairs skip the extreme-point test.
_FEW_POINT_PAIRS = 1 << 17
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
    """Expand (first[i], start[i] + k) for k < length[i]: (P,), (P,) of the inputs' integer dtype."""
    total = int(length.sum())
    dt, dev = start.dtype, start.device
    rows = torch.repeat_interleave(
        torch.arange(first.numel(), dtype=dt, device=dev), length, output_size=total
    )
    shift = start - (torch.cumsum(length, 0, dtype=dt) - length)
    return _take(first, rows), _take(shift, rows) + torch.arange(total, dtype=dt, device=dev)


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


def _nonzero(mask: Tensor) -> Tensor:
    """(K,) int64 positions of the True entries of a 1-D bool mask."""
    if mask.device.type == "cpu":
        # numpy's flatnonzero is about 5x faster than torch.nonzero on one CPU thread.
        return torch.from_numpy(np.flatnonzero(mask.numpy()))
    return torch.nonzero(mask).squeeze(1)


def _search(sorted_keys: Tensor, queries: Tensor) -> Tensor:
    """torch.searchsorted (left); on CPU numpy's, which exploits sorted queries (2-3x faster here)."""
    if sorted_keys.device.type == "cpu":
        return torch.from_numpy(np.searchsorted(sorted_keys.numpy(), queries.numpy()))
    return torch.searchsorted(sorted_keys, queries)


class _RowRuns:
    """Runs of the sorted distinct cell keys ``ukey`` (``key = row * width + last``: a grid row and the
    last-axis coordinate) by row: ``run(delta)`` gives, for every cell, the run of cells in grid row
    ``row + delta`` whose last coordinate is within 2 of the cell's.

    Rows are looked up per occupied row (a dense table over the grid rows when it is small, else a binary
    search), and the runs within a row come from a prefix count over each row's last-axis extent (a small
    dense table), so each cell costs a few gathers instead of two binary searches (about 25 ns each here;
    3D needs 24 per cell). When the rows' extents are too sparse for the table, it falls back to binary
    searches over all keys.
    """

    def __init__(self, ukey: Tensor, width: int, num_rows: int) -> None:
        nc = ukey.numel()
        dev = ukey.device
        self.ukey, self.width = ukey, width
        self.grid_count: Tensor | None = None
        if num_rows * width <= 16 * nc + (1 << 16):
            # The whole grid is small (typical in BEV): one prefix count over all keys, a gather per query.
            occ = torch.zeros(num_rows * width + 1, dtype=torch.int32, device=dev)
            occ[ukey + 1] = 1
            self.grid_count = torch.cumsum(occ, 0, dtype=torch.int32)  # cells with key < i
            return
        rows = torch.div(ukey, width, rounding_mode="floor")
        self.last = ukey - rows * width
        self.urow, self.row_of, row_len = torch.unique_consecutive(
            rows, return_inverse=True, return_counts=True
        )
        nrow = self.urow.numel()
        row_start = torch.cumsum(row_len, 0) - row_len
        lo = _take(self.last, row_start)
        # Each row's table covers last coordinates lo - 2 .. hi + 3 (every query of a cell within 2).
        ext = _take(self.last, row_start + row_len - 1) - lo + 6
        total = int(ext.sum())
        self.dense = total <= 16 * nc + (1 << 16)
        if not self.dense:
            return
        tab = torch.cumsum(ext, 0) - ext
        occ = torch.zeros(total + 1, dtype=torch.int32, device=dev)
        # A cell at last coordinate z is counted by the queries above z: entry (z - (lo - 2)) + 1.
        occ[_take(tab - lo, self.row_of) + self.last + 3] = 1
        # count[i]: cells before table entry i (cells of earlier rows included: one global prefix sum).
        self.count = torch.cumsum(occ, 0, dtype=torch.int32)
        # Per occupied row, plus a sentinel row (index nrow) for rows not occupied: clamped to entry 0 at
        # both ends, its runs are empty. int32: half the memory traffic of the per-cell gathers.
        zero = torch.zeros(1, dtype=torch.int64, device=dev)
        self.base = torch.cat([tab - lo + 2, zero]).to(torch.int32)
        self.first_entry = torch.cat([tab, zero]).to(torch.int32)
        self.last_entry = torch.cat([tab + ext - 1, zero]).to(torch.int32)
        self.last32 = self.last.to(torch.int32)
        self.row_start, self.row_len = row_start, row_len
        self.rank: Tensor | None = None
        if num_rows <= max(64 * nc, 1 << 20):
            self.rank = torch.full((num_rows,), nrow, dtype=torch.int32, device=dev)
            self.rank[self.urow] = torch.arange(nrow, dtype=torch.int32, device=dev)

    def runs(self, deltas: list[int]) -> tuple[Tensor, Tensor, Tensor]:
        """Each cell's run of cells in row ``row + delta`` (last coordinate within 2 of its own), for every
        offset in ``deltas`` at once (a few large ops instead of many small ones).

        Returns (source cell, first cell of the run, number of cells), (Q,) each, int32 or int64; entries
        whose target row is empty may be left out.
        """
        dev = self.ukey.device
        nc = self.ukey.numel()
        shift = torch.tensor(deltas, dtype=torch.int64, device=dev)[:, None]
        if self.grid_count is not None or not self.dense:
            q = (self.ukey[None, :] + shift * self.width).flatten()
            src = torch.arange(nc, device=dev).repeat(len(deltas))
            if self.grid_count is not None:
                first = _take(self.grid_count, q - 2)
                return src, first, _take(self.grid_count, q + 3) - first
            first = _search(self.ukey, q - 2)
            return src, first, _search(self.ukey, q + 3) - first
        nrow = self.urow.numel()
        target = (self.urow[None, :] + shift).flatten()
        if self.rank is not None:
            row_rank = _take(self.rank, target)
        else:
            pos = _search(self.urow, target).clamp_(max=nrow - 1)
            row_rank = torch.where(_take(self.urow, pos) == target, pos, nrow).to(torch.int32)
        # Only (offset, row) pairs whose target row is occupied (a minority in sparse 3D scans), expanded to
        # the cells of the source row.
        pair = _nonzero(row_rank != nrow)
        src_row = torch.remainder(pair, nrow)
        pair_id, src = _segment_pairs(
            torch.arange(pair.numel(), device=dev),
            _take(self.row_start, src_row),
            _take(self.row_len, src_row),
        )
        r = _take(_take(row_rank, pair), pair_id)
        base = _take(self.base, r) + _take(self.last32, src)
        lo, hi = _take(self.first_entry, r), _take(self.last_entry, r)
        first = _take(self.count, torch.clamp(base - 2, lo, hi))
        end = _take(self.count, torch.clamp(base + 3, lo, hi))
        return src, first, end - first  # int32 counts: the caller widens only the non-empty runs


def _candidate_cell_pairs(ukey: Tensor, span: list[int], limit: int) -> tuple[Tensor, Tensor]:
    """Pairs (a, b) of occupied cells (indices into the sorted keys ``ukey``) whose cell coordinates differ
    by at most 2 along every axis: half of the 5^D neighbourhood, each unordered pair once.

    Cells of one grid row (all last-axis offsets) are consecutive in the sorted keys, so one run per row
    offset (2 offsets in BEV, 12 in 3D) holds a cell's neighbours in that row.
    """
    nc = ukey.numel()
    dim = len(span)
    cand_a: list[Tensor] = []
    cand_b: list[Tensor] = []
    # Cell indices as int32 (half the memory traffic of the gathers downstream) when they fit.
    idt = torch.int32 if nc < 2**31 else torch.int64
    for t in (1, 2):
        # Same row: the next one or two cells in sorted order, when within +2 along the last axis.
        close = _nonzero(ukey[t:] - ukey[: nc - t] <= 2).to(idt)
        cand_a.append(close)
        cand_b.append(close + t)
    row_strides = [1] * (dim - 1)
    for d in range(dim - 3, -1, -1):
        row_strides[d] = row_strides[d + 1] * span[d + 1]
    deltas = [
        sum(o * s for o, s in zip(off, row_strides))
        for off in itertools.product(range(-2, 3), repeat=dim - 1)
        if off > (0,) * (dim - 1)
    ]
    src, first, count = _RowRuns(ukey, span[-1], limit // span[-1]).runs(deltas)
    keep = _nonzero(count > 0)
    src, pos = _segment_pairs(
        _take(src, keep).to(idt), _take(first, keep).to(idt), _take(count, keep).to(idt)
    )
    cand_a.append(src)
    cand_b.append(pos)
    return torch.cat(cand_a), torch.cat(cand_b)


def _sort_keys(key: Tensor, limit: int) -> tuple[Tensor, Tensor]:
    """(sorted keys, permutation) of (N,) int64 keys in ``[0, limit)``; equal keys keep their input order."""
    n = key.numel()
    shift = max(n - 1, 1).bit_length()
    if key.device.type == "cpu" and limit.bit_length() + shift <= 62:
        # Sort (key, index) packed into one int64 with numpy's vectorised sort: about 2x faster than an
        # argsort, and stable by construction.
        packed = np.sort((key.numpy() << shift) | np.arange(n))
        return torch.from_numpy(packed >> shift), torch.from_numpy(packed & ((1 << shift) - 1))
    skey, order = torch.sort(key, stable=True)
    return skey, order


def _components_by_cells(
    p: Tensor, radius: float, group: Tensor | None, p_lo: Tensor, p_hi: Tensor
) -> Tensor:
    """Component of each point via sub-cells of side radius / sqrt(D).

    Args: points (N, D) float64, the radius, (N,) int64 group of each point (None: one group) and the
    points' per-axis minimum and maximum (D,).

    Returns (N,) int64 labels 0..K-1 in order of each component's first point.

    Points sharing a sub-cell are always within the radius, so sub-cells are the graph's nodes. Candidate
    pairs of nearby sub-cells are decided in stages, each stage only on the pairs whose cells are not yet
    known to be connected (over 90 % of the candidates end inside one component, so most are never tested
    beyond the first, cheapest stage):

    1. the first point of each cell against the other's: within the radius -> linked;
    2. bounding boxes of the cells' points: entirely within the radius -> linked, farther than it -> never;
    3. facing extreme points (per axis, the highest point of the lower cell against the lowest of the upper);
    4. point by point, closest cell pairs first.
    """
    n, dim = p.shape
    dev = p.device
    r2 = radius * radius
    side = radius / dim**0.5 * (1.0 - 1e-7)  # margin: in-cell distances stay < radius despite rounding
    inv = 1.0 / side
    # floor(p * inv) is monotone in p, so the cell range comes from the point range.
    c_lo = torch.floor(p_lo * inv).to(torch.int64)
    span = (torch.floor(p_hi * inv).to(torch.int64) - c_lo + 5).tolist()
    limit = 1 if group is None else int(group.max() + 1)
    for d in range(dim):
        limit *= int(span[d])
    if limit >= 2**62:
        raise ValueError(
            f"connected_components: the cell grid is too large to hash ({limit} cells); the points span "
            f"{(p_hi - p_lo).tolist()} m at radius {radius}"
        )
    strides = [1] * dim
    for d in range(dim - 2, -1, -1):
        strides[d] = strides[d + 1] * int(span[d + 1])
    # Cell coordinates floor(p / side) - (c_lo - 2) are >= 2 (neighbours at -2 stay >= 0, no wrapping).
    cell_f = (p * inv).floor_().sub_((c_lo - 2).to(p.dtype))
    if limit < 2**53:
        # Integers below 2**53 are exact in float64: pack with one matrix-vector product, convert once.
        key = torch.mv(cell_f, torch.tensor(strides, dtype=p.dtype, device=dev)).to(torch.int64)
    else:
        cell = cell_f.to(torch.int64)
        key = cell[:, dim - 1].clone()  # int64 matmul is CPU-only: pack by hand
        for d in range(dim - 1):
            key += cell[:, d] * strides[d]
    if group is not None and limit > strides[0] * span[0]:
        key = key + group * (strides[0] * span[0])
    skey, order = _sort_keys(key, limit)
    ukey, cell_of, counts = torch.unique_consecutive(skey, return_inverse=True, return_counts=True)
    nc = ukey.numel()
    starts = torch.cumsum(counts, 0) - counts
    # Per-axis columns of the sorted points (1-D gathers are several times faster than (N, D) rows).
    cols = [_take(p[:, d], order) for d in range(dim)]
    cells = torch.arange(nc, device=dev)
    a, b = _candidate_cell_pairs(ukey, span, limit)

    # Stage 1: the first point of each cell against the other cell's first point (a real pair when close).
    # In float32 (half the memory traffic) with a threshold shrunk by the worst-case rounding of the
    # coordinates (relative to the points' minimum) and of the arithmetic: a float32 hit is a pair within the
    # radius in exact arithmetic, hence also in float64; borderline pairs are left to the exact stages.
    u32 = 2.0**-24
    extent = float((p_hi - p_lo).max())
    slack = dim**0.5 * (2.0 * extent + 2.0 * radius) * u32
    if radius > 8.0 * slack:
        rep = [(_take(c, starts) - float(p_lo[d])).to(torch.float32) for d, c in enumerate(cols)]
        thr = (radius - slack) ** 2 / (1.0 + (dim + 3) * u32) * (1.0 - 1e-6)
        # Beyond this the pair is farther than the radius for sure.
        thr_far = (radius + slack) ** 2 * (1.0 + (dim + 3) * u32) * (1.0 + 1e-6)
    else:
        rep, thr = [_take(c, starts) for c in cols], r2
        thr_far = r2  # the same float64 arithmetic as the point checks
    d2 = (_take(rep[0], a) - _take(rep[0], b)).square_()
    for d in range(1, dim):
        d2 += (_take(rep[d], a) - _take(rep[d], b)).square_()
    hit = _nonzero(d2 <= thr)
    labels = _propagate(cells, _take(a, hit), _take(b, hit), singletons=True)  # a < b: see candidates
    # Only the pairs of cells still in different components can change anything.
    open_ = _nonzero(_take(labels, a) != _take(labels, b))
    a, b = _take(a, open_), _take(b, open_)
    if a.numel() == 0 or int((_take(counts, a) * _take(counts, b)).sum()) <= _FEW_POINT_PAIRS:
        # Few point pairs left (sparse cells, the usual case in BEV): check them all at once, but for the
        # first-point pairs already found farther than the radius.
        if a.numel():
            tested = (_take(d2, open_) > thr_far).to(torch.int64)
            labels = _link_by_points(labels, a, b, cols, starts, counts, cell_of, r2, tested)
        return _label_points(labels, cell_of, order, starts)

    # Stage 2: bounding boxes of the actual points: all pairs within the radius (link), none possibly within
    # (drop), or undecided. Points are sorted by cell, so boxes are contiguous segment reductions.
    ps = torch.stack(cols, 1)
    lo_box = torch.segment_reduce(ps, "min", lengths=counts, axis=0).T
    hi_box = torch.segment_reduce(ps, "max", lengths=counts, axis=0).T
    box = [lo_box[d].contiguous() for d in range(dim)] + [hi_box[d].contiguous() for d in range(dim)]
    ba = [_take(v, a) for v in box]
    bb = [_take(v, b) for v in box]
    far2 = torch.zeros(a.shape, dtype=p.dtype, device=dev)
    near2 = torch.zeros(a.shape, dtype=p.dtype, device=dev)
    for d in range(dim):
        far = torch.maximum(ba[dim + d] - bb[d], bb[dim + d] - ba[d])
        near = torch.maximum(bb[d] - ba[dim + d], ba[d] - bb[dim + d]).clamp_(min=0)
        far2 += far * far
        near2 += near * near
    sure = _nonzero(far2 <= r2)
    maybe = _nonzero((near2 <= r2) & (far2 > r2))
    labels = _propagate(labels, _take(a, sure), _take(b, sure))
    ma, mb = _take(a, maybe), _take(b, maybe)
    open_ = _nonzero(_take(labels, ma) != _take(labels, mb))
    maybe, ma, mb = _take(maybe, open_), _take(ma, open_), _take(mb, open_)
    # Few point pairs left (the usual case): straight to the point-by-point stage.
    if ma.numel() and int((_take(counts, ma) * _take(counts, mb)).sum()) > _FEW_POINT_PAIRS:
        # Stage 3: each cell's extreme points (lowest / highest along each axis) face the other cell; any
        # such pair within the radius links the cells. Only the rest are checked point by point. The extreme
        # points are found for the cells still involved only.
        involved = torch.zeros(nc, dtype=torch.bool, device=dev)
        involved[ma] = True
        involved[mb] = True
        inv_cells = _nonzero(involved)
        pts = _segment_pairs(inv_cells, _take(starts, inv_cells), _take(counts, inv_cells))[1]
        seg_len = _take(counts, inv_cells)
        pos_f = pts.to(p.dtype)  # exact (N < 2**53); segment_reduce takes floating point only
        rows = torch.repeat_interleave(torch.arange(inv_cells.numel(), device=dev), seg_len)
        slot = torch.full((nc,), -1, dtype=torch.int64, device=dev)
        slot[inv_cells] = torch.arange(inv_cells.numel(), device=dev)
        reps = []
        for d in range(dim):
            coord = _take(cols[d], pts)
            for v in (box[d], box[dim + d]):
                at = torch.where(coord == _take(_take(v, inv_cells), rows), pos_f, float(n))
                reps.append(torch.segment_reduce(at, "min", lengths=seg_len).to(torch.int64))
        rep_of = torch.stack(reps)  # (2D, #involved): rows min-x, max-x, min-y, max-y, ...
        ni = inv_cells.numel()
        sa, sb = _take(slot, ma), _take(slot, mb)
        linked = torch.zeros(ma.shape, dtype=torch.bool, device=dev)
        for d in range(dim):
            a_low = (_take(box[d], ma) + _take(box[dim + d], ma)) <= (
                _take(box[d], mb) + _take(box[dim + d], mb)
            )
            ia = torch.where(a_low, 2 * d + 1, 2 * d) * ni + sa
            ib = torch.where(a_low, 2 * d, 2 * d + 1) * ni + sb
            pa_, pb_ = _take(rep_of.flatten(), ia), _take(rep_of.flatten(), ib)
            d2 = (_take(cols[0], pa_) - _take(cols[0], pb_)).square_()
            for e in range(1, dim):
                d2 += (_take(cols[e], pa_) - _take(cols[e], pb_)).square_()
            linked |= d2 <= r2
        hit = _nonzero(linked)
        labels = _propagate(labels, _take(ma, hit), _take(mb, hit))
        rest = _nonzero(~linked)
        maybe = _take(maybe, rest)
        ma, mb = _take(ma, rest), _take(mb, rest)
    # Stage 4: point by point. Closest cell pairs first: they are the likeliest links, and each batch's links
    # let later batches skip cell pairs already connected. Batches grow geometrically: O(log) of them.
    by_gap = torch.argsort(_take(near2, maybe))
    ma, mb = _take(ma, by_gap), _take(mb, by_gap)
    bounds = [0]
    if ma.numel() and int((_take(counts, ma) * _take(counts, mb)).sum()) <= _FEW_POINT_PAIRS:
        bounds.append(ma.numel())  # little work: one batch (each batch has a fixed cost)
    while bounds[-1] < ma.numel():
        bounds.append(min(ma.numel(), max(_FIRST_BATCH, 2 * bounds[-1])))
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        a, b = ma[lo:hi], mb[lo:hi]
        open_ = _nonzero(_take(labels, a) != _take(labels, b))
        a, b = _take(a, open_), _take(b, open_)
        if a.numel() == 0:
            continue
        labels = _link_by_points(labels, a, b, cols, starts, counts, cell_of, r2)
    return _label_points(labels, cell_of, order, starts)


def _link_by_points(
    labels: Tensor,
    a: Tensor,
    b: Tensor,
    cols: list[Tensor],
    starts: Tensor,
    counts: Tensor,
    cell_of: Tensor,
    r2: float,
    skip_first: Tensor | None = None,
) -> Tensor:
    """``labels`` merged along every point pair of cells (a[k], b[k]) within sqrt(r2).

    ``skip_first`` (K,) int64 0/1: 1 where the pair of the two cells' first points is known to be farther.

    Points are sorted by cell (cell c holds sorted points ``starts[c] .. starts[c] + counts[c] - 1``) and
    given as per-axis columns ``cols``. The na * nb point pairs of a cell pair are enumerated directly
    (pair t: point t // nb of a, point t % nb of b), in chunks of about _PAIR_CHUNK pairs.
    """
    dev = labels.device
    na, nb = _take(counts, a), _take(counts, b)
    skip = torch.zeros_like(na) if skip_first is None else skip_first
    size = na * nb - skip  # pair t of cell pair k is t + skip[k] of its na * nb
    csum = torch.cumsum(size, 0)
    hits_i: list[Tensor] = []
    hits_j: list[Tensor] = []
    k_lo, done = 0, 0
    while k_lo < a.numel() and done < int(csum[-1]):
        k_hi = max(int(torch.searchsorted(csum, done + _PAIR_CHUNK, right=True)), k_lo + 1)
        sz = size[k_lo:k_hi]
        total = int(csum[k_hi - 1]) - done
        k = torch.repeat_interleave(torch.arange(k_lo, k_hi, device=dev), sz, output_size=total)
        t = torch.arange(total, device=dev) - _take(csum - size - skip - done, k)
        nb_k = _take(nb, k)
        pi = _take(_take(starts, a), k) + torch.div(t, nb_k, rounding_mode="floor")
        pj = _take(_take(starts, b), k) + torch.remainder(t, nb_k)
        d2 = (_take(cols[0], pi) - _take(cols[0], pj)).square_()
        for d in range(1, len(cols)):
            d2 += (_take(cols[d], pi) - _take(cols[d], pj)).square_()
        close = _nonzero(d2 <= r2)
        hits_i.append(_take(pi, close))
        hits_j.append(_take(pj, close))
        done = int(csum[k_hi - 1])
        k_lo = k_hi
    if not hits_i:
        return labels
    i, j = torch.cat(hits_i), torch.cat(hits_j)
    return _propagate(labels, _take(cell_of, i), _take(cell_of, j))


def _label_points(labels: Tensor, cell_of: Tensor, order: Tensor, starts: Tensor) -> Tensor:
    """(N,) labels 0..K-1 of the points in input order, numbered by each component's first point.

    ``labels`` (C,) is each cell's root cell (a component's lowest cell, a root points at itself); the points
    are sorted by cell (``order``), stably, so a cell's first point is its lowest input index.
    """
    nc = labels.numel()
    n = order.numel()
    dev = labels.device
    cell_first = _take(order, starts)
    comp_first = torch.full((nc,), n, dtype=torch.int64, device=dev)
    comp_first.scatter_reduce_(0, labels, cell_first, "amin")
    roots = _nonzero(labels == torch.arange(nc, device=dev))
    # Rank of each component's first point among all components' first points: mark them, count.
    root_first = _take(comp_first, roots)
    opened = torch.zeros(n, dtype=torch.int32, device=dev)
    opened[root_first] = 1
    rank = torch.empty(nc, dtype=torch.int64, device=dev)
    rank[roots] = _take(torch.cumsum(opened, 0, dtype=torch.int32), root_first).to(torch.int64) - 1
    point_label = torch.empty(n, dtype=torch.int64, device=dev)
    point_label.index_copy_(0, order, _take(_take(rank, labels), cell_of))
    return point_label


def _propagate(labels: Tensor, i: Tensor, j: Tensor, singletons: bool = False) -> Tensor:
    """Merge the components of ``labels`` along the edges (i, j).

    ``labels`` (N,) int64 is a forest of rooted trees, fully compressed (every node points at its root, a root
    at itself) with ``labels[k] <= k``. Each round hooks the larger root of every disagreeing edge onto the
    smaller one, then pointer-jumps until compressed again. Only roots are ever re-pointed, so trees only
    merge and an edge whose ends agree keeps agreeing: it is dropped. Returns labels pointing at each
    component's lowest node. ``singletons``: ``labels`` is ``arange(N)`` and every edge has i < j.
    """
    if not singletons and 0 < 8 * i.numel() < labels.numel():
        # Few edges: merge their roots in a small problem (a few passes over the edges) and relabel all
        # nodes once, instead of pointer-jumping over every node each round.
        roots, inv = torch.unique(torch.cat([_take(labels, i), _take(labels, j)]), return_inverse=True)
        m = roots.numel()
        merged = _propagate(torch.arange(m, device=labels.device), inv[: i.numel()], inv[i.numel() :])
        remap = torch.arange(labels.numel(), device=labels.device)
        remap[roots] = _take(roots, merged)  # roots ascending: the lowest root of each merged set
        return _take(remap, labels)
    src, dst = i, j
    first_round = singletons
    while src.numel():
        if first_round:
            # Every node its own root and i < j: the roots are the ends themselves, all disagreeing.
            ls, ld = src.to(labels.dtype), dst.to(labels.dtype)
            first_round = False
        else:
            ls, ld = _take(labels, src), _take(labels, dst)
            differ = _nonzero(ls != ld)
            if differ.numel() == 0:
                break
            src, dst = _take(src, differ), _take(dst, differ)
            ls, ld = _take(ls, differ), _take(ld, differ)
        new = labels.clone()
        new.scatter_reduce_(0, torch.maximum(ls, ld), torch.minimum(ls, ld), "amin")
        while True:
            jumped = _take(new, new)
            if torch.equal(jumped, new):
                break
            new = jumped
        labels = new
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
    p64 = points.to(torch.float64)
    p_lo, p_hi = torch.aminmax(p64, dim=0) if n else (p64.new_zeros(0), p64.new_zeros(0))
    # min / max propagate NaN and show infinities: one pass checks finiteness and gives the cell range.
    if n and not bool(torch.isfinite(torch.cat([p_lo, p_hi])).all()):
        bad = int(torch.nonzero(~torch.isfinite(points).all(1))[0, 0])
        raise ValueError(f"connected_components: points has a non-finite coordinate at row {bad}")
    b = _check_ids(batch_idx, n, "batch_idx", dev)
    c = _check_ids(class_idx, n, "class_idx", dev)
    if n == 0:
        return torch.zeros(0, dtype=torch.int64, device=dev)
    group: Tensor | None = None
    if batch_idx is not None or class_idx is not None:
        _, group = torch.unique(b * (int(c.max()) + 1) + c, return_inverse=True)
    if radius == 0.0:
        i, j = radius_pairs(points, radius, b if group is None else group)
        return components_from_edges(n, i, j)
    return _components_by_cells(p64, radius, group, p_lo, p_hi)
