"""Sparse Instance Recognition (paper Sec. 3.3, Eq. 1-2).

One block, for points F (S, C) in groups I (S,) with relative coordinates R = X - p_avg(X', I)[I]:

    F'  = LinNormAct(CAT(F, R))                       (Eq. 1)
    F'' = LinNormAct(CAT(F', p_max(F', I)[I]))        (Eq. 2)

LinNormAct = Linear -> LayerNorm -> GELU. As in the release, the block input CAT(F, R) is optionally
multiplied element-wise by a small MLP of R / 10 (``rel_mlp``). The block's group feature is CAT(p_max(F'),
p_max(F'')); the SIR group feature concatenates those of all blocks.
"""

from __future__ import annotations

import torch
from torch import nn

from fsd.models.config import SIRConfig
from fsd.ops.scatter import Groups, scatter_amax

# Rows per block of the inference path (temporaries of a few MB at SIR widths).
_ROWS = 4096


class LinNormAct(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, eps: float) -> None:
        super().__init__(nn.Linear(c_in, c_out), nn.LayerNorm(c_out, eps=eps), nn.GELU())


class SIRBlock(nn.Module):
    """(S, in_channels) point features -> (S, hidden) point features and (M, 2 * hidden) group features."""

    def __init__(self, in_channels: int, rel_channels: int, hidden: int, rel_mlp: bool, eps: float) -> None:
        super().__init__()
        c = in_channels + rel_channels
        self.rel_mlp = (
            nn.Sequential(
                nn.Linear(rel_channels, 16),
                nn.ReLU(inplace=True),
                nn.Linear(16, 32),
                nn.ReLU(inplace=True),
                nn.Linear(32, c),
            )
            if rel_mlp
            else None
        )
        self.hidden = hidden
        self.lin1 = LinNormAct(c, hidden, eps)
        self.lin2 = LinNormAct(2 * hidden, hidden, eps)

    def forward(
        self, feats: torch.Tensor, rel: torch.Tensor, ids: torch.Tensor, groups: Groups
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if not torch.is_grad_enabled():
            return self._forward_rows(feats, rel, ids, groups)
        x = torch.cat([feats, rel], dim=1)
        if self.rel_mlp is not None:
            x = x * self.rel_mlp(rel / 10.0)
        f1 = self.lin1(x)
        # Values only: SIR never uses the argmax. Grouped rows (``groups.sorted_rows``, as the grouping gives
        # them) pool over contiguous segments; broadcast by index_select (advanced indexing ``g1[ids]`` and
        # its backward take 3-4x longer).
        g1 = scatter_amax(f1, groups)
        f2 = self.lin2(torch.cat([f1, groups.broadcast(g1)], dim=1))
        g2 = scatter_amax(f2, groups)
        return f2, torch.cat([g1, g2], dim=1)

    def _first(self, feats: torch.Tensor, rel: torch.Tensor) -> torch.Tensor:
        x = torch.cat([feats, rel], dim=1)
        if self.rel_mlp is not None:
            x.mul_(self.rel_mlp(rel / 10.0))
        out: torch.Tensor = self.lin1(x)
        return out

    def _forward_rows(
        self, feats: torch.Tensor, rel: torch.Tensor, ids: torch.Tensor, groups: Groups
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The same computation without autograd, the per-point layers on blocks of ``_ROWS`` rows: only
        the (S, hidden) outputs are full size, not the (S, C) concatenations and layer temporaries.
        Every layer is row-wise (Linear, LayerNorm, GELU), so the values are those of the batched path."""
        return self.rows_second(self.rows_first(feats, rel), ids, groups)

    def rows_first(self, feats: torch.Tensor, rel: torch.Tensor) -> torch.Tensor:
        """Eq. 1 without autograd, on row blocks: (S, C), (S, R) -> F' (S, hidden)."""
        f1 = feats.new_empty(feats.shape[0], self.hidden)
        for a in range(0, feats.shape[0], _ROWS):
            f1[a : a + _ROWS] = self._first(feats[a : a + _ROWS], rel[a : a + _ROWS])
        return f1

    def rows_second(
        self, f1: torch.Tensor, ids: torch.Tensor, groups: Groups
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. 2 and the pooling without autograd, on row blocks: F' -> (F'' (S, hidden), (M, 2 hidden))."""
        g1 = scatter_amax(f1, groups)
        f2 = f1.new_empty(f1.shape[0], self.hidden)
        for a in range(0, f1.shape[0], _ROWS):
            g1_rows = torch.index_select(g1, 0, ids[a : a + _ROWS])
            f2[a : a + _ROWS] = self.lin2(torch.cat([f1[a : a + _ROWS], g1_rows], dim=1))
        g2 = scatter_amax(f2, groups)
        return f2, torch.cat([g1, g2], dim=1)


class SIR(nn.Module):
    """A stack of ``cfg.num_blocks`` SIR blocks.

    forward(feats (S, C), rel (S, R), ids (S,), groups) -> (point features (S, hidden),
    group features (M, 2 * hidden * num_blocks)). ``ids`` is ``groups.ids``; the rows should be in group order
    (``groups.sorted_rows``, as ``fsd.models.grouping`` gives them and group correction's RoI points are):
    every pooling then reads contiguous segments. Any order gives the same values.
    """

    def __init__(self, in_channels: int, rel_channels: int, cfg: SIRConfig) -> None:
        super().__init__()
        blocks = []
        c = in_channels
        for _ in range(cfg.num_blocks):
            blocks.append(SIRBlock(c, rel_channels, cfg.hidden, cfg.rel_mlp, cfg.norm_eps))
            c = cfg.hidden
        self.blocks = nn.ModuleList(blocks)
        self.out_channels = 2 * cfg.hidden * cfg.num_blocks
        self.point_channels = cfg.hidden

    def forward(
        self, feats: torch.Tensor, rel: torch.Tensor, ids: torch.Tensor, groups: Groups
    ) -> tuple[torch.Tensor, torch.Tensor]:
        pooled = []
        if torch.is_grad_enabled():
            for block in self.blocks:
                feats, g = block(feats, rel, ids, groups)
                pooled.append(g)
            return feats, torch.cat(pooled, dim=1)
        for block in self.blocks:
            assert isinstance(block, SIRBlock)
            f1 = block.rows_first(feats, rel)
            del feats  # a block's input is dead once F' is computed (the caller keeps the first one)
            feats, g = block.rows_second(f1, ids, groups)
            del f1
            pooled.append(g)
        return feats, torch.cat(pooled, dim=1)
