"""Dynamic pooling over group ids (N points -> M groups) and broadcast back, as in the paper's appendix.

A :class:`Groups` is computed once per grouping (sorted order, offsets, counts) and reused by every SIR layer.

- max: ``Tensor.scatter_reduce_`` with an *expanded* (stride-0) index. On CPU that is PyTorch's sorted-segment
  kernel (radix-sort the index, reduce each group's rows vectorised over the channels), the fastest max
  reduction over arbitrary groups torch has (``segment_reduce``, ``index_reduce_`` and ``embedding_bag(max)``
  measured 2-30x slower, docs/ops.md). It reads rows in group order, so it runs at near memory speed when
  the rows are already grouped (``Groups.sorted_rows``; see :meth:`Groups.sort_rows`) and 2-4x slower on
  shuffled rows.
- sum / mean: ``embedding_bag(mode="sum")`` over the sorted order and the offsets: one fused gather + segment
  sum (FBGEMM on x86 CPUs, prefetching the shuffled rows), 2-4x faster than ``index_add_``.

Optional kernels behind the same functions: on CUDA, max pooling runs a Triton kernel
(``fsd.ops.triton_pooling``); on CPU (float32 / float64), numba kernels when numba is installed
(``fsd.ops.numba_pooling``: one pass over the rows, 1.2-2x the read-once bound against 1.5-7x for the
torch paths above; ``FSD_DISABLE_NUMBA=1`` switches them off).

Broadcasting back is plain indexing: ``pooled[groups.ids]``. Validation on the pooling hot path is O(1)
(types and shapes); the ids themselves are checked once, in :meth:`Groups.from_ids`.
"""

from __future__ import annotations

import functools
from types import ModuleType

import torch
import torch.nn.functional as F
from torch import Tensor

from fsd.ops.groups import TRITON_ON_CPU, BlockPlan, Groups


@functools.cache
def _numba_kernels() -> ModuleType:
    """The optional numba CPU kernels of max pooling (fsd.ops.numba_pooling; FSD_DISABLE_NUMBA=1 switches them
    off), imported on the first CPU pooling: importing numba takes about 2 s, which `import fsd` should not
    pay."""
    from fsd.ops import numba_pooling

    return numba_pooling


def _check(values: Tensor, groups: Groups, op: str) -> None:
    # O(1): this runs in every pooling layer, and the small-group cases are overhead-bound.
    if not isinstance(values, Tensor) or not values.is_floating_point() or values.dim() not in (1, 2):
        raise ValueError(
            f"{op}: values must be a floating-point (N,) or (N, C) tensor, got "
            f"{getattr(values, 'dtype', type(values))} {tuple(getattr(values, 'shape', ()))}"
        )
    if values.shape[0] != groups.num_rows:
        raise ValueError(f"{op}: values has {values.shape[0]} rows but groups has {groups.num_rows} ids")


def _zeros(values: Tensor, m: int) -> Tensor:
    # new_zeros with plain ints: a shape tuple built from torch.Size costs several microseconds more.
    return values.new_zeros(m, values.shape[1]) if values.dim() == 2 else values.new_zeros(m)


class _SegmentSum(torch.autograd.Function):
    """Per-group sum through ``embedding_bag`` (a fused gather + segment sum); backward gathers."""

    @staticmethod
    def forward(ctx, values: Tensor, groups: Groups) -> Tensor:
        ctx.groups = groups
        v2 = values if values.dim() == 2 else values.unsqueeze(1)
        out = F.embedding_bag(groups.order, v2, groups.offsets, mode="sum", include_last_offset=True)
        return out if values.dim() == 2 else out.squeeze(1)

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:
        return torch.index_select(grad, 0, ctx.groups.ids), None


def scatter_sum(values: Tensor, groups: Groups) -> Tensor:
    """Per-group sum: values (N, C) or (N,) -> (M, C) or (M,); empty groups give 0. Differentiable."""
    _check(values, groups, "scatter_sum")
    if values.shape[0] == 0 or groups.num_groups == 0:
        return _zeros(values, groups.num_groups) + values.sum() * 0  # keeps the graph for empty inputs
    out: Tensor = _SegmentSum.apply(values, groups)
    return out


def scatter_mean(values: Tensor, groups: Groups) -> Tensor:
    """Per-group mean: values (N, C) or (N,) -> (M, C) or (M,); empty groups give 0. Differentiable."""
    total = scatter_sum(values, groups)
    denom = groups.counts.clamp(min=1).to(values.dtype)
    return total / (denom.unsqueeze(1) if values.dim() == 2 else denom)


# Sorted-segment max over grouped rows (``Groups.sorted_rows``): blocks of B consecutive rows that lie inside
# one group are reduced through a strided (nb, B, C) view, ``amax(1)``, which runs near the speed of
# ``x.sum()`` at C <= 128, where ``scatter_reduce``'s segment kernel (and torch's own ``x.amax(0)``) takes
# about twice that; the block maxima (N / B rows) and the few rows of blocks that straddle a group boundary
# are then scatter-reduced. Measured on CPU only (docs/ops.md): the block path is taken on CPU, for at most
# ``_BLOCK_MAX_CHANNELS`` channels, from ``_BLOCK_MIN_ROWS`` rows, and when straddling blocks hold at most
# ``_BLOCK_MAX_EDGE`` of the rows; everything else is the plain segment kernel.
# Block sizes tried, with the measured cost of the (nb, B, C) reduction relative to ``x.sum()`` at C = 64;
# a row of a straddling block costs about ``_EDGE_COST`` (a gather and a scatter).
_BLOCK_SIZES = {64: 1.1, 32: 1.17, 16: 1.3}
_EDGE_COST = 6.0
_BLOCK_MAX_CHANNELS = 128
_BLOCK_MIN_ROWS = 4096
_BLOCK_MAX_EDGE = 0.125


def _block_plan(groups: Groups) -> BlockPlan | None:
    """The cheapest block split of grouped rows, or None where the plain segment kernel is the better one."""
    if groups._plan:
        return groups._plan[0]
    plan: BlockPlan | None = None
    n, m, ids = groups.num_rows, groups.num_groups, groups.ids
    if groups.sorted_rows and n and ids.device.type == "cpu":
        counts = groups.counts
        lo, hi = int(counts.min()), int(counts.max())
        sizes = dict(_BLOCK_SIZES) if n >= _BLOCK_MIN_ROWS else {}
        if lo == hi and hi > 1:
            sizes[hi] = 1.1  # equal group sizes: one block per group, no edges, no scatter (any N)
        best = float("inf")
        for b, cost in sizes.items():
            nb = n // b
            if nb == 0:
                continue
            first, last = ids[0 : nb * b : b], ids[b - 1 : nb * b : b]
            inside = first == last
            straddle = (~inside).nonzero().flatten()
            edge = straddle.numel() * b + (n - nb * b)
            total = cost * n + _EDGE_COST * edge
            if edge > n * _BLOCK_MAX_EDGE or total >= best:
                continue
            rows = (straddle.unsqueeze(1) * b + torch.arange(b, device=ids.device)).flatten()
            rows = torch.cat([rows, torch.arange(nb * b, n, device=ids.device)])
            plan = BlockPlan(
                size=b,
                num_blocks=nb,
                block_ids=torch.where(inside, first, m),
                edge_rows=rows,
                edge_ids=ids[rows],
                identity=lo == hi == b and nb == m,
            )
            best = total
    groups._plan.append(plan)
    return plan


def _amax_values(values: Tensor, groups: Groups) -> Tensor:
    """The per-group max without autograd: (N, C) -> (M, C) or (N,) -> (M,), 0 for empty groups."""
    if values.is_cuda or TRITON_ON_CPU:
        from fsd.ops.triton_pooling import try_triton_amax

        pooled = try_triton_amax(values, groups)
        if pooled is not None:
            return pooled
    else:
        pooled = _numba_kernels().try_numba_amax(values, groups)
        if pooled is not None:
            return pooled
    shape = values.shape
    m = groups.num_groups
    if len(shape) == 2:
        c = shape[1]
        if c <= _BLOCK_MAX_CHANNELS and groups.sorted_rows:
            plan = _block_plan(groups)
            if plan is not None:
                return _block_amax(values, groups, plan)
        idx = groups.expanded_ids(c)
        # Every scattered row is overwritten, so only empty groups need the zero start.
        # (Sizes unpacked: a tuple argument costs about 1.5 us more, a tenth of the smallest calls.)
        out = values.new_empty(m, c) if groups.all_nonempty else values.new_zeros(m, c)
        return out.scatter_reduce_(0, idx, values, "amax", include_self=False)
    out = values.new_empty(m) if groups.all_nonempty else values.new_zeros(m)
    return out.scatter_reduce_(0, groups.ids, values, "amax", include_self=False)


def _block_amax(values: Tensor, groups: Groups, plan: BlockPlan) -> Tensor:
    b, nb, c, m = plan.size, plan.num_blocks, values.shape[1], groups.num_groups
    if not values.is_contiguous():
        values = values.contiguous()
    blocks = values[: nb * b].view(nb, b, c).amax(1)
    if plan.identity:
        return blocks
    block_idx, edge_idx = plan.expanded(c)
    out = values.new_full((m + 1, c), float("-inf"))  # row m collects the straddling blocks
    out.scatter_reduce_(0, block_idx, blocks, "amax", include_self=True)
    if plan.edge_rows.numel():
        edge = torch.index_select(values, 0, plan.edge_rows)
        out.scatter_reduce_(0, edge_idx, edge, "amax", include_self=True)
    out = out[:m]
    if not groups.all_nonempty:
        out = out.masked_fill((groups.counts == 0).unsqueeze(1), 0.0)
    return out


def _hit_count(hit: Tensor) -> int:
    """Exact number of ones in a 0/1 float tensor (column sums in float32 are exact below 2**24 rows)."""
    if hit.shape[0] < 2**24:
        return int(hit.sum(0).sum(dtype=torch.float64))
    return int(torch.count_nonzero(hit))


def _nonempty(groups: Groups) -> int:
    return groups.num_groups if groups.all_nonempty else int((groups.counts > 0).sum())


# From this many elements (and C >= 32) the CPU backward runs in row chunks (measured 1.5-2x faster there,
# slower on small or narrow inputs).
_BACKWARD_CHUNKED_FROM = 1 << 21


def _amax_backward_chunked(values: Tensor, out: Tensor, grad: Tensor, groups: Groups) -> Tensor | None:
    """The tie-free gradient written chunk by chunk of rows (the chunk's temporaries stay in cache, one
    (N, C) buffer in all); None when there are ties or NaN maxima (the caller then takes the general path)."""
    n, c = values.shape
    gin = values.new_empty(n, c)
    rows = max(1, _ARGMAX_CHUNK_ELEMS // c)
    ids = groups.ids
    hits = 0
    for a in range(0, n, rows):
        chunk, idc = gin[a : a + rows], ids[a : a + rows]
        torch.index_select(out, 0, idc, out=chunk)
        chunk.eq_(values[a : a + rows])
        hits += _hit_count(chunk)
        chunk.mul_(torch.index_select(grad, 0, idc))
    return gin if hits == _nonempty(groups) * c else None


class _Amax(torch.autograd.Function):
    """Per-group max with PyTorch's gradient rule (shared evenly by the rows attaining the maximum).

    ``scatter_reduce``'s own backward takes 30-60x its forward on CPU (a full ``scatter`` and four
    comparisons over (N, C)); this one is a gather, one comparison, one count and a masked gather.
    """

    @staticmethod
    def forward(ctx, values: Tensor, groups: Groups) -> Tensor:
        out = _amax_values(values, groups)
        ctx.groups = groups
        ctx.save_for_backward(values, out)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:
        values, out = ctx.saved_tensors
        groups: Groups = ctx.groups
        if (
            values.device.type == "cpu"
            and values.dim() == 2
            and values.shape[1] >= 32
            and values.numel() >= _BACKWARD_CHUNKED_FROM
        ):
            chunked = _amax_backward_chunked(values, out, grad, groups)
            if chunked is not None:
                return chunked, None
        # Float arithmetic in one (N, C) buffer: on CPU the boolean ops (==, where, masked_fill) run 3-15x
        # slower than an in-place comparison, and every fresh (N, C) tensor costs page faults.
        hit = torch.index_select(out, 0, groups.ids).eq_(values)  # 1.0 where a row attains the max, else 0
        # Ties share the gradient. Without ties (the generic case) each (group, channel) of a non-empty group
        # has exactly one hit, which one exact count shows on CPU (a NaN maximum has no hit and fails it);
        # elsewhere always divide, as the count would cost a host synchronisation. Tie counts in float32 at
        # least (float16 counts are exact only to 2048).
        if values.device.type != "cpu" or _hit_count(hit) != _nonempty(groups) * hit[0].numel():
            ties = scatter_sum(hit if hit.element_size() >= 4 else hit.float(), groups).clamp(min=1)
            grad = grad / ties.to(grad.dtype)
        return hit.mul_(torch.index_select(grad, 0, groups.ids)), None


def scatter_amax(values: Tensor, groups: Groups) -> Tensor:
    """Per-group maximum without the argmax (the fast path SIR layers use): (N, C) -> (M, C).

    Empty groups give 0. Gradient (PyTorch's ``scatter_reduce`` rule): the upstream gradient is shared evenly
    by the rows that attain the maximum (one row in the generic, tie-free case). Grouped rows
    (``groups.sorted_rows``) take the sorted-segment path (block maxima over strided views).
    """
    # The common case checked inline (this runs in every SIR layer, and small inputs are overhead-bound):
    # (N, C) floating point with N == len(ids); anything else takes the full check, which raises clearly.
    if not isinstance(values, Tensor):
        _check(values, groups, "scatter_amax")
    shape = values.shape
    if not (len(shape) == 2 and shape[0] == groups._num_rows and values.is_floating_point()):
        _check(values, groups, "scatter_amax")
    if shape[0] == 0:
        out_shape = (groups.num_groups, shape[1]) if len(shape) == 2 else (groups.num_groups,)
        return values.new_zeros(out_shape) + values.sum() * 0  # keeps the autograd graph for empty inputs
    if values.requires_grad and torch.is_grad_enabled():
        out: Tensor = _Amax.apply(values, groups)
        return out
    return _amax_values(values, groups)


# Rows per chunk of the argmax pass: (chunk, C) temporaries of about 1 MB stay in cache (measured 2-3x faster
# than whole-tensor passes, which also pay page faults on every fresh (N, C) buffer).
_ARGMAX_CHUNK_ELEMS = 1 << 18


def _argmax_of(values: Tensor, pooled: Tensor, groups: Groups) -> Tensor:
    """(M, C) int64 row index of the first maximum per group and channel, -1 for empty groups.

    One more max pooling, over hits weighted ``n - row``: its group maximum is ``n - first hit row``. Float
    arithmetic throughout (on CPU the boolean ops ``==`` / ``where`` take 3-15x longer), in float32 when that
    holds the row indices and the values exactly, else float64; row chunk by row chunk, each chunk's
    weighted hits max-scattered into one output.
    """
    n = values.shape[0]
    if n == 0:
        return torch.full(pooled.shape, -1, dtype=torch.int64, device=values.device)
    exact32 = n < 2**24 and values.dtype in (torch.float32, torch.float16, torch.bfloat16)
    fdtype = torch.float32 if exact32 else torch.float64
    two_d = values.dim() == 2
    width = values.shape[1] if two_d else 1
    weight = torch.arange(n, 0, -1, device=values.device, dtype=fdtype)
    if two_d:
        weight = weight.unsqueeze(1)
    best = torch.zeros(pooled.shape, dtype=fdtype, device=values.device)  # 0: no hit (empty, NaN maximum)
    # Chunks for the CPU's caches; elsewhere one pass (each chunk is several kernel launches).
    rows = max(1, _ARGMAX_CHUNK_ELEMS // max(width, 1)) if values.device.type == "cpu" else n
    ids = groups.ids
    for a in range(0, n, rows):
        idc = ids[a : a + rows]
        hit = torch.index_select(pooled, 0, idc).to(fdtype).eq_(values[a : a + rows])  # 1.0 at the max
        hit.mul_(weight[a : a + rows])
        index = idc.unsqueeze(1).expand(-1, width) if two_d else idc
        best.scatter_reduce_(0, index, hit, "amax", include_self=True)
    return (n - best.to(torch.int64)).masked_fill_(best == 0, -1)


def _max_argmax_values(values: Tensor, groups: Groups) -> tuple[Tensor, Tensor]:
    """pooled and argmax of :func:`scatter_max` without autograd."""
    both = _numba_kernels().try_numba_max_argmax(values, groups) if values.numel() and values.is_cpu else None
    if both is not None:
        return both
    pooled = _amax_values(values, groups) if values.numel() else _zeros(values, groups.num_groups)
    return pooled, _argmax_of(values, pooled, groups)


class _ScatterMax(torch.autograd.Function):
    @staticmethod
    def forward(ctx, values: Tensor, groups: Groups) -> tuple[Tensor, Tensor]:
        with torch.no_grad():
            pooled, argmax = _max_argmax_values(values, groups)
        ctx.save_for_backward(argmax)
        ctx.n = values.shape[0]
        ctx.mark_non_differentiable(argmax)
        return pooled, argmax

    @staticmethod
    def backward(ctx, grad_pooled: Tensor, _grad_arg: Tensor) -> tuple[Tensor, None]:
        (argmax,) = ctx.saved_tensors
        grad = grad_pooled.new_zeros((ctx.n, *grad_pooled.shape[1:]))
        valid = argmax >= 0
        # The whole upstream gradient goes to the argmax row (torch_scatter's rule); empty groups send none.
        grad.scatter_add_(0, argmax.clamp(min=0), torch.where(valid, grad_pooled, 0))
        return grad, None


def scatter_max(values: Tensor, groups: Groups) -> tuple[Tensor, Tensor]:
    """Per-group maximum and its argmax.

    Args:
        values: (N, C) or (N,) float.
        groups: the grouping of the N rows into M groups.

    Returns:
        pooled (M, C) (0 for empty groups) and argmax (M, C) int64: the first row (lowest index) attaining the
        maximum, -1 for empty groups. The gradient flows to the argmax row only.
    """
    _check(values, groups, "scatter_max")
    if not (values.requires_grad and torch.is_grad_enabled()):
        return _max_argmax_values(values, groups)  # no autograd node: it costs ~35 us a call
    pooled, argmax = _ScatterMax.apply(values, groups)
    return pooled, argmax


def broadcast(pooled: Tensor, groups: Groups) -> Tensor:
    """(M, ...) -> (N, ...) by indexing with the group ids (differentiable)."""
    return groups.broadcast(pooled)
