"""SST-style single-stride sparse regional attention encoder (FSD_sst).

Voxels are split into BEV windows of ``window`` voxels (x, y); self-attention runs among the voxels of each
window, the windows shifted by half a window every second layer (SST / Swin). Windows are padded in buckets of
similar size so that a few huge windows do not pad all the others. Positions enter as a learned embedding of
the voxel's position inside its window.
"""

from __future__ import annotations

import torch
from torch import nn

from fsd.models.config import SSTConfig

_BUCKETS = (16, 32, 64, 128, 256, 512, 1024, 1 << 30)


class _CosineAttention(nn.Module):
    """Multi-head attention on the cosine similarity of queries and keys divided by a learned per-head
    temperature clamped at ``tau_min`` (the release's SST layer, as Swin-V2)."""

    def __init__(self, d: int, heads: int, dropout: float, tau_min: float) -> None:
        super().__init__()
        if d % heads:
            raise ValueError(f"SSTConfig: d_model {d} must be a multiple of num_heads {heads}")
        self.heads, self.tau_min = heads, tau_min
        self.qk = nn.Linear(d, 2 * d)
        self.v = nn.Linear(d, d)
        self.out = nn.Linear(d, d)
        self.tau = nn.Parameter(torch.ones(heads, 1, 1))
        self.drop = nn.Dropout(dropout)

    def forward(self, q_in: torch.Tensor, v_in: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """q_in (queries and keys), v_in: (W, T, d); pad (W, T) True = padding."""
        w, t, d = q_in.shape
        h = self.heads
        q, k = self.qk(q_in).view(w, t, 2, h, d // h).permute(2, 0, 3, 1, 4)
        v = self.v(v_in).view(w, t, h, d // h).transpose(1, 2)
        cos = torch.nn.functional.normalize(q, dim=-1) @ torch.nn.functional.normalize(k, dim=-1).transpose(
            -2, -1
        )
        logits = cos / self.tau.clamp(min=self.tau_min)
        logits = logits.masked_fill(pad[:, None, None, :], float("-inf"))
        attn = self.drop(torch.softmax(logits, dim=-1))
        return self.out((attn @ v).transpose(1, 2).reshape(w, t, d))


def _token_norm(norm: nn.Module, x: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
    """LayerNorm of (W, T, d) window tokens, or BatchNorm1d over the real (unpadded) tokens only."""
    if isinstance(norm, nn.LayerNorm):
        out: torch.Tensor = norm(x)
        return out
    real = ~pad
    out = x.new_zeros(x.shape)
    out[real] = norm(x[real])
    return out


class _AttentionLayer(nn.Module):
    def __init__(self, d: int, heads: int, ffn: int, cfg: SSTConfig) -> None:
        super().__init__()
        self.attn: nn.Module
        if cfg.attention == "cosine":
            self.attn = _CosineAttention(d, heads, cfg.dropout, cfg.tau_min)
        else:
            self.attn = nn.MultiheadAttention(d, heads, dropout=cfg.dropout, batch_first=True)
        self.norm1: nn.Module = nn.BatchNorm1d(d) if cfg.norm == "batch" else nn.LayerNorm(d)
        self.norm2: nn.Module = nn.BatchNorm1d(d) if cfg.norm == "batch" else nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, ffn), nn.GELU(), nn.Linear(ffn, d))

    def forward(self, x: torch.Tensor, pos: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """x, pos: (W, T, d); pad: (W, T) bool, True = padding."""
        q = x + pos
        if isinstance(self.attn, nn.MultiheadAttention):
            y, _ = self.attn(q, q, x, key_padding_mask=pad, need_weights=False)
        else:
            y = self.attn(q, x, pad)
        x = _token_norm(self.norm1, x + y, pad)
        return _token_norm(self.norm2, x + self.ffn(x), pad)


def window_partition(
    coords: torch.Tensor, window: tuple[int, int], shift: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """coords (V, 4) [b, z, y, x] -> (window id (V,) int64 dense in 0..W-1, in-window xy position (V, 2)
    long)."""
    wx, wy = window
    x = coords[:, 3] + (wx // 2 if shift else 0)
    y = coords[:, 2] + (wy // 2 if shift else 0)
    # A 1-D key (torch.unique with dim=0 is far slower on CPU).
    gy, gx = y // wy, x // wx
    ny, nx = int(gy.max()) + 1, int(gx.max()) + 1
    key = (coords[:, 0] * ny + gy) * nx + gx
    _, win = torch.unique(key, return_inverse=True)
    return win, torch.stack([x % wx, y % wy], dim=1)


class SSTEncoder(nn.Module):
    """(V, in_channels) voxel features + coords -> (V, out_channels) voxel features (same voxels)."""

    def __init__(self, in_channels: int, cfg: SSTConfig, grid_z: int) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.grid_z = max(grid_z, 1)
        self.proj_in = nn.Linear(in_channels, d)
        self.pos = nn.Sequential(nn.Linear(3, d), nn.ReLU(inplace=True), nn.Linear(d, d))
        self.layers = nn.ModuleList(
            [_AttentionLayer(d, cfg.num_heads, cfg.ffn_channels, cfg) for _ in range(cfg.num_layers)]
        )
        self.proj_out = nn.Sequential(
            nn.Linear(d, cfg.out_channels), nn.LayerNorm(cfg.out_channels), nn.GELU()
        )
        self.out_channels = cfg.out_channels

    def forward(
        self, feats: torch.Tensor, coords: torch.Tensor, batch_size: int | None = None
    ) -> torch.Tensor:  # batch_size: the VoxelEncoder interface's; windows are keyed by coords[:, 0]
        x = self.proj_in(feats)
        if x.shape[0] == 0:
            return self.proj_out(x)
        wx, wy = self.cfg.window
        for i in range(len(self.layers)):
            layer = self.layers[i]
            assert isinstance(layer, _AttentionLayer)
            win, local = window_partition(coords, self.cfg.window, shift=i % 2 == 1)
            rel = torch.stack(
                [
                    local[:, 0] / wx - 0.5,
                    local[:, 1] / wy - 0.5,
                    coords[:, 1].to(x.dtype) / self.grid_z - 0.5,
                ],
                1,
            ).to(x.dtype)
            x = self._windowed(layer, x, self.pos(rel), win)
        return self.proj_out(x)

    @staticmethod
    def _windowed(
        layer: _AttentionLayer, x: torch.Tensor, pos: torch.Tensor, win: torch.Tensor
    ) -> torch.Tensor:
        order = torch.argsort(win, stable=True)
        win_sorted = win[order]
        num_win = int(win_sorted[-1]) + 1
        counts = torch.bincount(win_sorted, minlength=num_win)
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.arange(win.shape[0], device=x.device) - starts[win_sorted]
        out = x.clone()
        lower = 0
        for cap in _BUCKETS:
            sel_win = ((counts > lower) & (counts <= cap)).nonzero().flatten()
            lower = cap
            if sel_win.numel() == 0:
                continue
            t = int(counts[sel_win].max())
            slot = torch.full((num_win,), -1, dtype=torch.long, device=x.device)
            slot[sel_win] = torch.arange(sel_win.numel(), device=x.device)
            member = slot[win_sorted] >= 0
            idx = order[member]
            w_i, r_i = slot[win_sorted[member]], rank[member]
            dense = x.new_zeros(sel_win.numel(), t, x.shape[1])
            dense_pos = x.new_zeros(sel_win.numel(), t, x.shape[1])
            pad = torch.ones(sel_win.numel(), t, dtype=torch.bool, device=x.device)
            dense[w_i, r_i] = x[idx]
            dense_pos[w_i, r_i] = pos[idx]
            pad[w_i, r_i] = False
            y = layer(dense, dense_pos, pad)
            out[idx] = y[w_i, r_i]
        return out
