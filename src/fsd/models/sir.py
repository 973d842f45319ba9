"""Sparse Instance Recognition (paper Sec. 3.3, Eq. 1-2).

One block, for points F (S, C) in groups I (S,) with relative coordinates R = X - p_avg(X', I)[I]:

    F'  = LinNormAct(IN)                              (Eq. 1, IN = CAT(F, R) in the paper)
    F'' = LinNormAct(CAT(F', p_max(F', I)[I]))        (Eq. 2)

LinNormAct = Linear -> LayerNorm -> GELU, the Linear bias-free as the release's (``linear_bias``). The
release (and ``SIRConfig`` by default) differs from Eq. 1 in three ways: IN = F (no CAT with R,
``concat_rel``); IN is multiplied element-wise by an MLP of R / 10 (``rel_mlp``: 3 -> 16 -> 32 -> C,
bias-free Linear -> LayerNorm -> GELU on every layer, ``rel_mlp_norm``); and every block after the first sees
the raw channels again, IN = CAT(raw, F) (``refeed_raw``; the caller passes them as ``refeed``). The block's
group feature is CAT(p_max(F'), p_max(F'')); the SIR group feature concatenates those of all blocks.
"""

from __future__ import annotations

import torch
from torch import nn

from fsd.models.config import SIRConfig
from fsd.ops.scatter import Groups, scatter_amax

# Rows per block of the inference path (temporaries of a few MB at SIR widths).
_ROWS = 4096


class LinNormAct(nn.Sequential):
    def __init__(self, c_in: int, c_out: int, eps: float, bias: bool) -> None:
        super().__init__(nn.Linear(c_in, c_out, bias=bias), nn.LayerNorm(c_out, eps=eps), nn.GELU())


def rel_position_mlp(rel_channels: int, c_out: int, normed: bool, eps: float) -> nn.Sequential:
    """rel_channels -> 16 -> 32 -> c_out. ``normed`` (the release): bias-free Linear -> LayerNorm -> GELU on
    every layer; else Linear / ReLU with a plain last Linear."""
    dims = [rel_channels, 16, 32, c_out]
    layers: list[nn.Module] = []
    for i in range(3):
        if normed:
            layers += [
                nn.Linear(dims[i], dims[i + 1], bias=False),
                nn.LayerNorm(dims[i + 1], eps=eps),
                nn.GELU(),
            ]
        else:
            layers.append(nn.Linear(dims[i], dims[i + 1]))
            if i < 2:
                layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class SIRBlock(nn.Module):
    """(S, in_channels) point features -> (S, hidden) point features and (M, 2 * hidden) group features."""

    def __init__(self, in_channels: int, rel_channels: int, hidden: int, cfg: SIRConfig) -> None:
        super().__init__()
        self.concat_rel = cfg.concat_rel
        c = in_channels + (rel_channels if cfg.concat_rel else 0)
        self.in_channels = c
        self.rel_mlp = (
            rel_position_mlp(rel_channels, c, cfg.rel_mlp_norm, cfg.norm_eps) if cfg.rel_mlp else None
        )
        self.hidden = hidden
        self.lin1 = LinNormAct(c, hidden, cfg.norm_eps, cfg.linear_bias)
        self.lin2 = LinNormAct(2 * hidden, hidden, cfg.norm_eps, cfg.linear_bias)

    def forward(
        self, feats: torch.Tensor, rel: torch.Tensor, ids: torch.Tensor, groups: Groups
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if not torch.is_grad_enabled():
            return self.rows_second(self.rows_first(feats, rel), ids, groups)
        f1 = self._first(feats, rel)
        # Values only: SIR never uses the argmax. Grouped rows (``groups.sorted_rows``, as the grouping gives
        # them) pool over contiguous segments; broadcast by index_select (advanced indexing ``g1[ids]`` and
        # its backward take 3-4x longer).
        g1 = scatter_amax(f1, groups)
        f2 = self.lin2(torch.cat([f1, groups.broadcast(g1)], dim=1))
        g2 = scatter_amax(f2, groups)
        return f2, torch.cat([g1, g2], dim=1)

    def _first(self, feats: torch.Tensor, rel: torch.Tensor) -> torch.Tensor:
        """Eq. 1 on rows: the block input (with R when ``concat_rel``) times the relative MLP, LinNormAct."""
        x = torch.cat([feats, rel], dim=1) if self.concat_rel else feats
        if self.rel_mlp is not None:
            x = x * self.rel_mlp(rel / 10.0)
        out: torch.Tensor = self.lin1(x)
        return out

    def rows_first(self, feats: torch.Tensor, rel: torch.Tensor) -> torch.Tensor:
        """Eq. 1 without autograd, on row blocks: (S, C), (S, R) -> F' (S, hidden). Every layer is row-wise
        (Linear, LayerNorm, GELU), so the values are those of the batched path; only the (S, hidden) outputs
        are full size, not the (S, C) products and layer temporaries."""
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

    forward(feats (S, C), rel (S, R), ids (S,), groups, refeed (S, F) or None) -> (point features
    (S, hidden), group features (M, 2 * hidden * num_blocks)). With ``cfg.refeed_raw`` every block after the
    first gets CAT(refeed, previous point features) (``refeed_channels`` = F columns; the release: the raw
    point channels, plus the RoI geometry in group correction). ``ids`` is ``groups.ids``; the rows should be
    in group order (``groups.sorted_rows``, as ``fsd.models.grouping`` gives them and group correction's RoI
    points are): every pooling then reads contiguous segments. Any order gives the same values.
    """

    def __init__(self, in_channels: int, rel_channels: int, cfg: SIRConfig, refeed_channels: int = 0) -> None:
        super().__init__()
        self.refeed_channels = refeed_channels if cfg.refeed_raw else 0
        blocks = []
        c = in_channels
        for _ in range(cfg.num_blocks):
            blocks.append(SIRBlock(c, rel_channels, cfg.hidden, cfg))
            c = cfg.hidden + self.refeed_channels
        self.blocks = nn.ModuleList(blocks)
        self.out_channels = 2 * cfg.hidden * cfg.num_blocks
        self.point_channels = cfg.hidden

    def forward(
        self,
        feats: torch.Tensor,
        rel: torch.Tensor,
        ids: torch.Tensor,
        groups: Groups,
        refeed: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.refeed_channels:
            if refeed is None or refeed.shape[1] != self.refeed_channels:
                got = None if refeed is None else refeed.shape[1]
                raise ValueError(f"SIR: refeed needs {self.refeed_channels} channels, got {got}")
        pooled = []
        grad = torch.is_grad_enabled()
        for i, block in enumerate(self.blocks):
            assert isinstance(block, SIRBlock)
            if i > 0 and self.refeed_channels:
                assert refeed is not None
                feats = torch.cat([refeed, feats], dim=1)
            if grad:
                feats, g = block(feats, rel, ids, groups)
            else:
                f1 = block.rows_first(feats, rel)
                del feats  # a block's input is dead once F' is computed (the caller keeps the first one)
                feats, g = block.rows_second(f1, ids, groups)
                del f1
            pooled.append(g)
        return feats, torch.cat(pooled, dim=1)
