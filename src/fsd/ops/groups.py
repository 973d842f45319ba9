"""Groups: N rows (points) -> M groups, computed once per grouping and reused by every pooling over it.

The index structure of dynamic pooling (``fsd.ops.scatter``) and of its optional kernels
(``fsd.ops.numba_pooling``, ``fsd.ops.triton_pooling``), in a module of its own so that the kernels do not
import the functions that call them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import torch
from torch import Tensor

# FSD_TRITON_ON_CPU=1: CPU inputs of max pooling go to the Triton kernel too, which only runs on CPU under
# triton's interpreter (its tests; fsd.ops.triton_pooling). Read once: the pooling hot path checks it.
TRITON_ON_CPU = os.environ.get("FSD_TRITON_ON_CPU", "") == "1"


@dataclass(frozen=True)
class BlockPlan:
    """How grouped rows split into whole blocks and edge rows: max pooling's plan, computed once per Groups
    (``fsd.ops.scatter``)."""

    size: int  # B rows per block
    num_blocks: int  # nb = N // B
    block_ids: Tensor  # (nb,) group of each block, ``num_groups`` (a spill row) for straddling blocks
    edge_rows: Tensor  # (E,) rows of straddling blocks and the last N % B rows
    edge_ids: Tensor  # (E,) their groups
    identity: bool  # every group is exactly one block (equal group sizes B): the block maxima are the output
    _expanded: dict[int, tuple[Tensor, Tensor]] = field(default_factory=dict, repr=False, compare=False)

    def expanded(self, c: int) -> tuple[Tensor, Tensor]:
        e = self._expanded.get(c)
        if e is None:
            e = self._expanded[c] = (
                self.block_ids.unsqueeze(1).expand(-1, c),
                self.edge_ids.unsqueeze(1).expand(-1, c),
            )
        return e


@dataclass(frozen=True)
class Groups:
    """A grouping of N rows into M groups, computed once and shared by every pooling over it.

    Attributes:
        ids: (N,) int64 group of each row, in ``[0, num_groups)``.
        num_groups: M (groups with no rows are allowed: they pool to zeros).
        order: (N,) int64 stable argsort of ``ids`` (rows of group g are ``order[offsets[g]:offsets[g+1]]``).
        offsets: (M + 1,) int64 segment starts in ``order``.
        counts: (M,) int64 rows per group.
        sorted_rows: whether ``ids`` is non-decreasing (rows already grouped; ``order`` is then ``arange(N)``
            and max pooling reads the rows sequentially).
        all_nonempty: whether every group has at least one row.
    """

    ids: Tensor
    num_groups: int
    order: Tensor
    offsets: Tensor
    counts: Tensor
    # Expanded (N, C) views of ``ids`` by channel count, built on first use (views: no memory).
    _expanded: dict[int, Tensor] = field(default_factory=dict, repr=False, compare=False)
    # The block split of grouped rows used by max pooling, built on first use (``_block_plan``).
    _plan: list[BlockPlan | None] = field(default_factory=list, repr=False, compare=False)
    # Other per-grouping plans built on first use, by key (the Triton kernel's chunks).
    _cache: dict[object, object] = field(default_factory=dict, repr=False, compare=False)
    sorted_rows: bool = False
    all_nonempty: bool = False  # every group has a row (then max pooling needs no zero fill)
    # N as a plain int (set from ``ids``), read by every pooling's shape check (a tensor shape: ~0.4 us).
    _num_rows: int = field(init=False, repr=False, compare=False)

    @staticmethod
    def from_ids(ids: Tensor, num_groups: int | None = None) -> Groups:
        """Group rows by ``ids`` ((N,) int64 in ``[0, num_groups)``; default ``num_groups = max + 1``)."""
        if not isinstance(ids, Tensor) or ids.dtype != torch.int64:
            raise ValueError(
                f"Groups.from_ids: ids must be an int64 tensor, got {getattr(ids, 'dtype', type(ids))}"
            )
        if ids.dim() != 1:
            raise ValueError(f"Groups.from_ids: ids must be 1-D (N,), got shape {tuple(ids.shape)}")
        n = ids.numel()
        if n:
            lo_t, hi_t = torch.aminmax(ids)
            lo, hi = int(lo_t), int(hi_t)
            if lo < 0:
                raise ValueError(f"Groups.from_ids: group id {lo} is negative")
            if num_groups is None:
                num_groups = hi + 1
            elif hi >= num_groups:
                raise ValueError(f"Groups.from_ids: group id {hi} out of range for num_groups={num_groups}")
        elif num_groups is None:
            num_groups = 0
        if num_groups < 0:
            raise ValueError(f"Groups.from_ids: num_groups must be >= 0, got {num_groups}")
        is_sorted = n < 2 or bool((ids[1:] >= ids[:-1]).all())
        if is_sorted:
            order = torch.arange(n, device=ids.device)
        else:
            order = torch.argsort(ids, stable=True)
        counts = torch.bincount(ids, minlength=num_groups)
        offsets = torch.zeros(num_groups + 1, dtype=torch.int64, device=ids.device)
        torch.cumsum(counts, 0, out=offsets[1:])
        return Groups(
            ids=ids,
            num_groups=int(num_groups),
            order=order,
            offsets=offsets,
            counts=counts,
            sorted_rows=is_sorted,
            all_nonempty=bool(num_groups == 0 or int(counts.min()) > 0),
        )

    def __post_init__(self) -> None:
        object.__setattr__(self, "_num_rows", int(self.ids.shape[0]))

    def __len__(self) -> int:
        return self.num_groups

    @property
    def inverse(self) -> Tensor:
        """(N,) int64 position of each row in the sorted order (``order[inverse] == arange(N)``)."""
        inv = torch.empty_like(self.order)
        inv[self.order] = torch.arange(self.order.numel(), device=self.order.device)
        return inv

    @property
    def num_rows(self) -> int:
        """N, the rows grouped."""
        return self._num_rows

    def expanded_ids(self, channels: int) -> Tensor:
        """(N, channels) stride-0 view of ``ids``, cached per channel count: the index that selects PyTorch's
        sorted-segment CPU kernel of ``scatter_reduce``."""
        idx = self._expanded.get(channels)
        if idx is None:
            idx = self._expanded[channels] = self.ids.unsqueeze(1).expand(-1, channels)
        return idx

    def broadcast(self, pooled: Tensor) -> Tensor:
        """(M, ...) per-group values -> (N, ...) per-row values (``pooled[ids]``; differentiable).

        ``index_select``: with its backward 3-4x faster than advanced indexing on CPU.
        """
        if pooled.shape[0] != self.num_groups:
            raise ValueError(f"broadcast: pooled has {pooled.shape[0]} rows, groups has {self.num_groups}")
        return torch.index_select(pooled, 0, self.ids)

    def sort_rows(self, *rows: Tensor) -> tuple[Tensor, ...]:
        """Per-row tensors (N, ...) permuted into group order (``t[order]``; differentiable).

        Do it once where a grouping is made, pool any number of times with :meth:`sorted`, and undo it with
        :meth:`unsort_rows` only where the original row order is needed: max pooling over grouped rows reads
        them sequentially (2-4x faster than over shuffled rows for C >= 64).
        """
        for t in rows:
            if t.shape[0] != self.order.shape[0]:
                raise ValueError(f"sort_rows: a tensor has {t.shape[0]} rows, groups has {self.num_rows} ids")
        if self.sorted_rows:
            return tuple(rows)
        return tuple(torch.index_select(t, 0, self.order) for t in rows)

    def sorted(self) -> Groups:
        """The same grouping over the rows permuted by :meth:`sort_rows` (``sorted_rows`` is True)."""
        if self.sorted_rows:
            return self
        n = self.order.numel()
        return Groups(
            ids=torch.index_select(self.ids, 0, self.order),
            num_groups=self.num_groups,
            order=torch.arange(n, device=self.order.device),
            offsets=self.offsets,
            counts=self.counts,
            sorted_rows=True,
            all_nonempty=self.all_nonempty,
        )

    def unsort_rows(self, t: Tensor) -> Tensor:
        """Undo :meth:`sort_rows`: (N, ...) rows in group order -> original row order (differentiable)."""
        if t.shape[0] != self.order.shape[0]:
            raise ValueError(f"unsort_rows: tensor has {t.shape[0]} rows, groups has {self.num_rows} ids")
        if self.sorted_rows:
            return t
        return torch.index_select(t, 0, self.inverse)
