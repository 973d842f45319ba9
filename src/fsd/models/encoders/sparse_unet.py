"""Part-A2-style sparse U-Net (the release's SimpleSparseUNet, mmdet3d's SparseUNet without its dense
output): an optional submanifold input conv (``input_conv``), submanifold stages, stride-2 sparse convs
between stages (z padding 0 at ``no_z_pad_stages``), and a decoder that mirrors it with lateral blocks
(``lateral``: the release's residual SparseBasicBlock or one submanifold conv), concatenation, a submanifold
merge conv, a channel reduction (sum of channel pairs) added to the merge, and inverse convs back to the input
voxels. ``grid_z`` fixes the z size of the sparse grid (the release: 32).
"""

from __future__ import annotations

import torch
from torch import nn

from fsd.models.config import UNetConfig
from fsd.nn import SparseConv3d, SparseInverseConv3d, SparseTensor, SubMConv3d


class _NormAct(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.norm = nn.BatchNorm1d(c, eps=1e-3, momentum=0.1)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.replace_features(self.act(self.norm(x.features)))


class _Conv(nn.Module):
    """A sparse conv followed by BatchNorm and ReLU."""

    def __init__(self, conv: nn.Module, c_out: int) -> None:
        super().__init__()
        self.conv = conv
        self.post = _NormAct(c_out)

    def forward(self, x: SparseTensor) -> SparseTensor:
        return self.post(self.conv(x))


def _subm(c_in: int, c_out: int, key: str) -> _Conv:
    return _Conv(SubMConv3d(c_in, c_out, 3, bias=False, indice_key=key), c_out)


class _BasicBlock(nn.Module):
    """Residual block of two submanifold convs (spconv's SparseBasicBlock):
    ReLU(x + BN(conv(ReLU(BN(conv x)))))."""

    def __init__(self, c: int, key: str) -> None:
        super().__init__()
        self.conv1 = _subm(c, c, key)
        self.conv2 = SubMConv3d(c, c, 3, bias=False, indice_key=key)
        self.norm2 = nn.BatchNorm1d(c, eps=1e-3, momentum=0.1)

    def forward(self, x: SparseTensor) -> SparseTensor:
        y = self.conv2(self.conv1(x))
        return y.replace_features(torch.relu(self.norm2(y.features) + x.features))


def set_norm_momentum(net: nn.Module, momentum: float) -> None:
    """Every BatchNorm of ``net`` with this momentum (one setting for the whole network, as the release's
    ``norm_cfg``)."""
    for m in net.modules():
        if isinstance(m, nn.BatchNorm1d):
            m.momentum = momentum


class SparseUNet(nn.Module):
    """(V, in_channels) voxel features at coords (V, 4) [b, z, y, x] -> (V, out_channels) at the same
    voxels."""

    def __init__(self, in_channels: int, cfg: UNetConfig, spatial_shape: tuple[int, int, int]) -> None:
        super().__init__()
        if cfg.grid_z is not None:
            if cfg.grid_z < spatial_shape[0]:
                raise ValueError(
                    f"UNetConfig.grid_z {cfg.grid_z} is below the {spatial_shape[0]} z cells of the range"
                )
            spatial_shape = (cfg.grid_z, spatial_shape[1], spatial_shape[2])
        self.spatial_shape = spatial_shape
        ch = cfg.stage_channels
        self.input_conv = _subm(in_channels, ch[0], "subm0") if cfg.input_conv else None
        self.encoder = nn.ModuleList()
        for i, (c, n) in enumerate(zip(ch, cfg.stage_blocks)):
            layers: list[nn.Module] = []
            if i == 0:
                c0 = ch[0] if cfg.input_conv else in_channels
                layers.append(_subm(c0, c, "subm0"))
            else:
                pad = (0, 1, 1) if i in cfg.no_z_pad_stages else (1, 1, 1)
                down = SparseConv3d(ch[i - 1], c, 3, stride=2, padding=pad, bias=False, indice_key=f"down{i}")
                layers.append(_Conv(down, c))
            layers.extend(_subm(c, c, f"subm{i}") for _ in range(max(n - 1, 0)))
            self.encoder.append(nn.Sequential(*layers))
        self.lateral = nn.ModuleList(
            _BasicBlock(c, f"subm{i}") if cfg.lateral == "basic_block" else _subm(c, c, f"subm{i}")
            for i, c in enumerate(ch)
        )
        self.merge = nn.ModuleList(_subm(2 * c, c, f"subm{i}") for i, c in enumerate(ch))
        self.up = nn.ModuleList(
            _Conv(SparseInverseConv3d(ch[i], ch[i - 1], 3, bias=False, indice_key=f"down{i}"), ch[i - 1])
            for i in range(1, len(ch))
        )
        self.out = _subm(ch[0], cfg.out_channels, "subm0")
        self.out_channels = cfg.out_channels
        set_norm_momentum(self, cfg.norm_momentum)

    def keep_voxels(self, coords: torch.Tensor) -> torch.Tensor | None:
        """The U-Net drops no voxel (the :class:`fsd.models.encoders.VoxelEncoder` interface)."""
        return None

    def forward(self, feats: torch.Tensor, coords: torch.Tensor, batch_size: int) -> torch.Tensor:
        x = SparseTensor(feats, coords, self.spatial_shape, batch_size)
        if self.input_conv is not None:
            x = self.input_conv(x)
        skips = []
        for stage in self.encoder:
            x = stage(x)
            skips.append(x)
        for i in range(len(skips) - 1, -1, -1):
            lat = self.lateral[i](skips[i])
            cat = torch.cat([x.features, lat.features], dim=1)
            merged = self.merge[i](x.replace_features(cat))
            c = merged.features.shape[1]
            reduced = cat.view(cat.shape[0], c, 2).sum(dim=2)
            x = merged.replace_features(merged.features + reduced)
            if i > 0:
                x = self.up[i - 1](x)
        return self.out(x).features
