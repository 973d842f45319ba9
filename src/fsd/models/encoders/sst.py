"""SST-style single-stride sparse regional attention encoder (FSD_sst).

Voxels are split into BEV windows of ``window`` voxels (x, y); self-attention runs among the voxels of each
window, the windows shifted by half a window every second layer (SST / Swin). Windows are batched by their
number of voxels: in the release's levels (``SSTConfig.token_caps_train`` / ``token_caps_test``), whose last
cap bounds the voxels a window keeps (:meth:`SSTEncoder.keep_voxels`, the release's token drop), or in
power-of-two buckets without a drop. Positions enter the queries and keys as the release's sine embedding of
the in-window offset (:func:`sine_position`) or a learned embedding of the in-window position.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fsd.models.config import SSTConfig

_BUCKETS = (16, 32, 64, 128, 256, 512, 1024, 1 << 30)
# Eval-mode token drop: a fixed seed, so that inference repeats (the release draws a new shuffle per call).
_EVAL_DROP_SEED = 0


def sine_position(local: Tensor, window: tuple[int, int], channels: int, temperature: float) -> Tensor:
    """The release's sine position embedding (SSTInputLayerV2, 2-D windows): local (V, 2) in-window (x, y)
    voxel indices -> (V, channels) float32. Offsets from the window centre u = x - wx / 2 (voxels, not
    normalised); with h = channels / 2 and f_j = temperature ** (2 j / h), channels [2j, 2j + 1] are
    (sin(u / f_j), cos(u / f_j)) for j < h / 2, the first h channels for x and the next h for y."""
    half = channels // 2
    i = torch.arange(half, dtype=torch.float32, device=local.device)
    freq = temperature ** (2.0 * torch.div(i, 2, rounding_mode="floor") / half)
    parts = []
    for axis, size in enumerate(window):
        angle = (local[:, axis].to(torch.float32) - size / 2)[:, None] / freq[None]
        parts.append(torch.stack([angle[:, 0::2].sin(), angle[:, 1::2].cos()], dim=-1).flatten(1))
    return torch.cat(parts, dim=1)


def window_levels(counts: Tensor, caps: tuple[int, ...] | None) -> Tensor:
    """(W,) voxels per window -> (W,) batching level: with ``caps``, level i holds caps[i - 1] <= count <
    caps[i] (the release's drop ranges; the last level unbounded); None: the power-of-two bucket with
    count <= bucket."""
    if caps is None:
        return torch.searchsorted(torch.tensor(_BUCKETS, device=counts.device), counts)
    lower = torch.tensor(caps[:-1], dtype=counts.dtype, device=counts.device)
    return torch.searchsorted(lower, counts, right=True)


def token_keep(win: Tensor, priority: Tensor, caps: tuple[int, ...]) -> Tensor:
    """One shift of the release's token drop: win (V,) window ids (dense 0..W-1), priority (V,) distinct
    ranks (the release's shuffled order) -> (V,) bool, True for the voxels each window keeps: the ``cap`` of
    lowest priority, cap = caps[level of the window's voxel count] (:func:`window_levels`)."""
    counts = torch.bincount(win)
    cap = torch.tensor(caps, dtype=torch.long, device=win.device)[window_levels(counts, caps)]
    by_priority = torch.argsort(priority)
    order = by_priority[torch.argsort(win[by_priority], stable=True)]
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.empty_like(win)
    rank[order] = torch.arange(win.shape[0], device=win.device) - starts[win[order]]
    return rank < cap[win]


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

    def attend(self, x: torch.Tensor, pos: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """The attention output (before the residual): x, pos (W, T, d) with the position added to the queries
        and keys, not the values; pad (W, T) bool, True = padding."""
        q = x + pos
        if isinstance(self.attn, nn.MultiheadAttention):
            y, _ = self.attn(q, q, x, key_padding_mask=pad, need_weights=False)
            return y
        out: torch.Tensor = self.attn(q, x, pad)
        return out

    def update(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Residual, norm, FFN, residual, norm of (V, d) tokens ``x`` and their attention output ``y``: over
        the flat voxels, as the release (its BatchNorm statistics are those of every voxel, not of one
        window batch)."""
        x = self.norm1(x + y)
        out: torch.Tensor = self.norm2(x + self.ffn(x))
        return out

    def forward(self, x: torch.Tensor, pos: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
        """One batch of windows: x, pos (W, T, d); pad (W, T) bool, True = padding; the norms see the real
        tokens only."""
        y = self.attend(x, pos, pad)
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
    """(V, in_channels) voxel features + coords -> (V, out_channels) voxel features (same voxels). The
    release's token drop is a separate step, :meth:`keep_voxels`, which the detector runs before the VFE so
    that the dropped voxels and their points leave the model."""

    def __init__(self, in_channels: int, cfg: SSTConfig, grid_z: int) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.grid_z = max(grid_z, 1)
        if not cfg.projections and (in_channels != d or cfg.out_channels != d):
            raise ValueError(
                f"SSTEncoder: sst.projections false needs in_channels ({in_channels}) and "
                f"sst.out_channels ({cfg.out_channels}) equal to sst.d_model ({d})"
            )
        # nn.Identity where cfg.projections is false (EncoderConfig checks the widths match)
        self.proj_in: nn.Module = nn.Linear(in_channels, d) if cfg.projections else nn.Identity()
        self.pos: nn.Module | None = None
        if cfg.position == "learned":
            self.pos = nn.Sequential(nn.Linear(3, d), nn.ReLU(inplace=True), nn.Linear(d, d))
        self.layers = nn.ModuleList(
            [_AttentionLayer(d, cfg.num_heads, cfg.ffn_channels, cfg) for _ in range(cfg.num_layers)]
        )
        self.proj_out: nn.Module = (
            nn.Sequential(nn.Linear(d, cfg.out_channels), nn.LayerNorm(cfg.out_channels), nn.GELU())
            if cfg.projections
            else nn.Identity()
        )
        self.out_channels = cfg.out_channels

    @property
    def token_caps(self) -> tuple[int, ...] | None:
        """The caps of the current mode (training or test)."""
        return self.cfg.token_caps_train if self.training else self.cfg.token_caps_test

    @torch.no_grad()
    def keep_voxels(self, coords: Tensor) -> Tensor | None:
        """The release's token drop (SSTInputLayerV2.drop_voxel): coords (V, 4) [b, z, y, x] -> (V,) bool,
        True for the voxels kept, or None where nothing is dropped (no caps, or no window over the last cap).
        The voxels get a random order (training: the global generator; eval: a fixed seed); each window of
        the unshifted partition keeps the first cap of them, then each window of the shifted partition the
        first cap of the survivors."""
        caps = self.token_caps
        v = coords.shape[0]
        if caps is None or v == 0:
            return None
        # No window over the last cap in either partition: nothing to drop (and no random draw spent).
        fits = [
            int(torch.bincount(window_partition(coords, self.cfg.window, shift)[0]).max()) <= caps[-1]
            for shift in (False, True)
        ]
        if all(fits):
            return None
        if self.training:
            perm = torch.randperm(v, device=coords.device)
        else:
            gen = torch.Generator().manual_seed(_EVAL_DROP_SEED)
            perm = torch.randperm(v, generator=gen).to(coords.device)
        priority = torch.empty_like(perm)
        priority[perm] = torch.arange(v, device=coords.device)
        keep = torch.ones(v, dtype=torch.bool, device=coords.device)
        for shift in (False, True):
            idx = keep.nonzero().squeeze(1)
            win, _ = window_partition(coords[idx], self.cfg.window, shift)
            keep[idx[~token_keep(win, priority[idx], caps)]] = False
        return keep

    def forward(
        self, feats: torch.Tensor, coords: torch.Tensor, batch_size: int | None = None
    ) -> torch.Tensor:  # batch_size: the VoxelEncoder interface's; windows are keyed by coords[:, 0]
        x = self.proj_in(feats)
        if x.shape[0] == 0:
            return self.proj_out(x)
        caps = self.token_caps
        for i in range(len(self.layers)):
            layer = self.layers[i]
            assert isinstance(layer, _AttentionLayer)
            win, local = window_partition(coords, self.cfg.window, shift=i % 2 == 1)
            pos = self.position(self.position_input(local, coords, x.dtype))
            x = self._windowed(layer, x, pos, win, caps)
        return self.proj_out(x)

    def position_input(self, local: Tensor, coords: Tensor, dtype: torch.dtype) -> Tensor:
        """What the position embedding reads per voxel, from its in-window (x, y) ``local`` (V, 2) and coords
        (V, 4): the sine embedding itself (V, d_model) (no parameters), or for the learned one the in-window
        x, y and the z cell, each normalised to [-0.5, 0.5) (V, 3)."""
        if self.pos is None:
            return sine_position(local, self.cfg.window, self.cfg.d_model, self.cfg.pos_temperature).to(dtype)
        wx, wy = self.cfg.window
        rel = [local[:, 0] / wx - 0.5, local[:, 1] / wy - 0.5, coords[:, 1].to(dtype) / self.grid_z - 0.5]
        return torch.stack(rel, 1).to(dtype)

    def position(self, position_input: Tensor) -> Tensor:
        """(V, d_model) position embedding from :meth:`position_input`."""
        return position_input if self.pos is None else self.pos(position_input)

    @staticmethod
    def _windowed(
        layer: _AttentionLayer,
        x: torch.Tensor,
        pos: torch.Tensor,
        win: torch.Tensor,
        caps: tuple[int, ...] | None,
    ) -> torch.Tensor:
        """Attention within each window, the windows batched by level (:func:`window_levels`), each level's
        windows padded to its largest; the rest of the layer over the flat voxels."""
        order = torch.argsort(win, stable=True)
        win_sorted = win[order]
        num_win = int(win_sorted[-1]) + 1
        counts = torch.bincount(win_sorted, minlength=num_win)
        starts = torch.cumsum(counts, 0) - counts
        rank = torch.arange(win.shape[0], device=x.device) - starts[win_sorted]
        levels = window_levels(counts, caps)
        # BatchNorm: attention per window batch, the rest over the flat voxels, so that its statistics are
        # those of every voxel (the release). LayerNorm is per token: the whole layer on the window batches
        # gives the same values (and keeps the small preset's numbers bit for bit).
        flat = isinstance(layer.norm1, nn.BatchNorm1d)
        out = torch.zeros_like(x) if flat else x.clone()
        for level in torch.unique(levels).tolist():
            sel_win = (levels == level).nonzero().flatten()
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
            y = layer.attend(dense, dense_pos, pad) if flat else layer(dense, dense_pos, pad)
            out[idx] = y[w_i, r_i]
        return layer.update(x, out) if flat else out
