"""Dynamic max pooling as a Triton kernel: the CUDA path of :func:`fsd.ops.scatter.scatter_amax`.

Optional: used on CUDA float32 inputs when ``triton`` is importable (it ships with PyTorch's CUDA wheels),
otherwise PyTorch's ``scatter_reduce`` kernel runs. The layout follows the paper's appendix: the rows are in
group order once per grouping (``Groups.order``, the identity when ``Groups.sorted_rows``), and large groups
are cut into chunks of at most ``max_rows`` rows so that one huge group does not serialise the whole pooling
on one program (the imbalanced case of the appendix tables). One program reduces one chunk over a block of
channels, tile by tile of rows, and writes the chunk's maximum; a group of one chunk is then done, and the
few groups of several chunks are combined by a max-scatter of their (K, C) partial maxima. No atomics, so the
result is deterministic, and NaN propagates as in ``torch.amax``.

The chunk plan (a few small index tensors) is built once per ``Groups`` and cached on it. On CPU the same
kernel runs under Triton's interpreter (``TRITON_INTERPRET=1``): the tests check it there against the
reference, as no GPU is at hand; ``FSD_TRITON_ON_CPU=1`` then routes ``scatter_amax``'s CPU inputs to it.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import Tensor

if TYPE_CHECKING:
    from fsd.ops.groups import Groups

# Rows per chunk: enough work per program to hide the launch and the final combine, small enough that a
# 10k-row group is still spread over ~40 programs.
DEFAULT_MAX_ROWS = 256
_BLOCK_ROWS = 16
_BLOCK_CHANNELS = 64


try:  # optional: the CUDA path (PyTorch's CUDA wheels ship triton)
    import triton
    import triton.language as tl
except ImportError:  # pragma: no cover - depends on the installation
    triton = None

if triton is not None:
    # At module level: compiled Triton resolves names through the kernel's globals, not closures.
    @triton.jit
    def _chunk_amax(
        values,
        rows_of,
        partial,
        starts,
        ends,
        channels,
        row_stride,
        SORTED: tl.constexpr,
        BLOCK_R: tl.constexpr,
        BLOCK_C: tl.constexpr,
    ):  # pragma: no cover - compiled / interpreted by triton
        chunk = tl.program_id(0)
        cols = tl.program_id(1) * BLOCK_C + tl.arange(0, BLOCK_C)
        col_ok = cols < channels
        start = tl.load(starts + chunk)
        end = tl.load(ends + chunk)
        acc = tl.full((BLOCK_C,), float("-inf"), tl.float32)
        nan = tl.zeros((BLOCK_C,), tl.int32)
        for r0 in range(start, end, BLOCK_R):
            pos = r0 + tl.arange(0, BLOCK_R)
            row_ok = pos < end
            if SORTED:
                rows = pos
            else:
                rows = tl.load(rows_of + pos, mask=row_ok, other=0)
            ok = row_ok[:, None] & col_ok[None, :]
            tile = tl.load(values + rows[:, None] * row_stride + cols[None, :], mask=ok, other=float("-inf"))
            acc = tl.maximum(acc, tl.max(tile, axis=0))
            # tl.max's NaN handling differs between backends: track NaN explicitly, as torch.amax returns it
            nan = nan | tl.max((tile != tile).to(tl.int32), axis=0)
        acc = tl.where(nan > 0, float("nan"), acc)
        tl.store(partial + chunk * channels + cols, acc, mask=col_ok)


_failed: list[str] = []  # the first launch error: the kernel is then not tried again in this process


def available() -> bool:
    """Whether the Triton kernel can run (triton importable, not switched off by ``FSD_DISABLE_TRITON=1``,
    no earlier launch failure)."""
    return os.environ.get("FSD_DISABLE_TRITON", "") != "1" and triton is not None and not _failed


def use_for(values: Tensor) -> bool:
    """Whether :func:`fsd.ops.scatter.scatter_amax` should pool ``values`` with the kernel: 2-D float32 on
    CUDA (or on CPU under the interpreter with ``FSD_TRITON_ON_CPU=1``), triton available."""
    if values.dim() != 2 or values.dtype != torch.float32:
        return False
    from fsd.ops.groups import TRITON_ON_CPU

    on_device = values.is_cuda or TRITON_ON_CPU
    return on_device and available()


@dataclass(frozen=True)
class ChunkPlan:
    """Chunks of at most ``max_rows`` consecutive rows of one group each, in group order.

    starts / ends: (K,) int64 positions in ``Groups.order``; group: (K,) int64 group of each chunk;
    one_per_group: every group has exactly one chunk (then the partial maxima are the output).
    """

    starts: Tensor
    ends: Tensor
    group: Tensor
    one_per_group: bool


def chunk_plan(groups: Groups, max_rows: int = DEFAULT_MAX_ROWS) -> ChunkPlan:
    """Split every non-empty group of ``groups`` into chunks of at most ``max_rows`` rows."""
    if max_rows < 1:
        raise ValueError(f"chunk_plan: max_rows must be >= 1, got {max_rows}")
    counts, dev = groups.counts, groups.ids.device
    per_group = (counts + (max_rows - 1)) // max_rows  # 0 for empty groups
    group = torch.repeat_interleave(torch.arange(groups.num_groups, device=dev), per_group)
    first_chunk = torch.cumsum(per_group, 0) - per_group
    within = torch.arange(group.numel(), device=dev) - first_chunk[group]
    starts = groups.offsets[group] + within * max_rows
    ends = torch.minimum(starts + max_rows, groups.offsets[group + 1])
    one = bool((per_group == 1).all())  # every group non-empty and none split
    return ChunkPlan(starts.contiguous(), ends.contiguous(), group, one)


def _cached_plan(groups: Groups, max_rows: int) -> ChunkPlan:
    key = ("triton_chunks", max_rows)
    plan = groups._cache.get(key)
    if not isinstance(plan, ChunkPlan):
        plan = groups._cache[key] = chunk_plan(groups, max_rows)
    return plan


def try_triton_amax(values: Tensor, groups: Groups) -> Tensor | None:
    """:func:`triton_amax` where :func:`use_for` allows it, else None (the caller's torch path runs).

    A compile or launch error (an unsupported GPU or triton version) warns once and switches the kernel off
    for the process instead of stopping a training run.
    """
    if not use_for(values):
        return None
    try:
        return triton_amax(values, groups)
    except ValueError:  # bad input stays an error
        raise
    except Exception as err:  # noqa: BLE001 - triton's compiler errors have no common base class
        _failed.append(repr(err))
        warnings.warn(f"Triton max pooling failed ({err!r}); using torch.scatter_reduce", stacklevel=2)
        return None


def triton_amax(values: Tensor, groups: Groups, max_rows: int = DEFAULT_MAX_ROWS) -> Tensor:
    """Per-group maximum (N, C) float32 -> (M, C), 0 for empty groups, NaN where a group has a NaN.

    The forward of ``scatter_amax`` on CUDA (no autograd here; ``scatter_amax`` adds its own backward).
    Equal to ``torch.scatter_reduce(zeros, 0, ids, values, "amax", include_self=False)``.
    """
    if triton is None:
        raise RuntimeError("triton_amax: triton is not installed (pip install triton)")
    if values.dim() != 2 or values.dtype != torch.float32:
        shape = tuple(values.shape)
        raise ValueError(f"triton_amax: values must be (N, C) float32, got {values.dtype} {shape}")
    if values.shape[0] != groups.ids.shape[0]:
        raise ValueError(f"triton_amax: values has {values.shape[0]} rows, groups has {groups.ids.shape[0]}")
    m, c = groups.num_groups, values.shape[1]
    if values.shape[0] == 0 or c == 0 or m == 0:
        return values.new_zeros(m, c)
    if values.stride(1) != 1:
        values = values.contiguous()
    plan = _cached_plan(groups, max_rows)
    k = plan.starts.numel()
    partial = values.new_empty(k, c)
    grid = (k, (c + _BLOCK_CHANNELS - 1) // _BLOCK_CHANNELS)
    _chunk_amax[grid](
        values,
        groups.order,
        partial,
        plan.starts,
        plan.ends,
        c,
        values.stride(0),
        SORTED=groups.sorted_rows,
        BLOCK_R=_BLOCK_ROWS,
        BLOCK_C=_BLOCK_CHANNELS,
    )
    if plan.one_per_group:
        return partial
    out = values.new_zeros(m, c)
    return out.scatter_reduce_(0, plan.group.unsqueeze(1).expand(-1, c), partial, "amax", include_self=False)
