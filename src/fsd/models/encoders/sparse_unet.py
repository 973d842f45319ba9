"""Part-A2-style sparse U-Net (the release's SparseUNet): submanifold stages, stride-2 sparse convs between
stages, and a decoder that mirrors it with lateral blocks, concatenation, a submanifold merge conv, a channel
reduction (sum of channel pairs) added to the merge, and inverse convs back to the input voxels.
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


class SparseUNet(nn.Module):
    """(V, in_channels) voxel features at coords (V, 4) [b, z, y, x] -> (V, out_channels) at the same
    voxels."""

    def __init__(self, in_channels: int, cfg: UNetConfig, spatial_shape: tuple[int, int, int]) -> None:
        super().__init__()
        self.spatial_shape = spatial_shape
        ch = cfg.stage_channels
        self.encoder = nn.ModuleList()
        for i, (c, n) in enumerate(zip(ch, cfg.stage_blocks)):
            layers: list[nn.Module] = []
            if i == 0:
                layers.append(_subm(in_channels, c, "subm0"))
            else:
                layers.append(
                    _Conv(
                        SparseConv3d(ch[i - 1], c, 3, stride=2, padding=1, bias=False, indice_key=f"down{i}"),
                        c,
                    )
                )
            layers.extend(_subm(c, c, f"subm{i}") for _ in range(max(n - 1, 0)))
            self.encoder.append(nn.Sequential(*layers))
        self.lateral = nn.ModuleList(_subm(c, c, f"subm{i}") for i, c in enumerate(ch))
        self.merge = nn.ModuleList(_subm(2 * c, c, f"subm{i}") for i, c in enumerate(ch))
        self.up = nn.ModuleList(
            _Conv(SparseInverseConv3d(ch[i], ch[i - 1], 3, bias=False, indice_key=f"down{i}"), ch[i - 1])
            for i in range(1, len(ch))
        )
        self.out = _subm(ch[0], cfg.out_channels, "subm0")
        self.out_channels = cfg.out_channels

    def forward(self, feats: torch.Tensor, coords: torch.Tensor, batch_size: int) -> torch.Tensor:
        x = SparseTensor(feats, coords, self.spatial_shape, batch_size)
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
