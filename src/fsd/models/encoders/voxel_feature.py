"""Dynamic voxel feature encoder (the release's DynamicVFE).

Every point gets [raw channels, offset to its voxel's point mean, offset to its voxel centre]; linear layers
with BatchNorm and ReLU; after every layer but the last the per-voxel max is concatenated back onto the points
(VFE); the last layer is max-pooled per voxel.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from fsd.ops.scatter import Groups, scatter_amax, scatter_mean
from fsd.ops.voxelize import voxelize


@dataclass
class VoxelGrid:
    """Voxels of a batch.

    coords: (V, 4) int64 [b, z, y, x]; point2voxel: (N,) int64 (every point lies in the range, so none is -1);
    centres: (V, 3) float32 metres; spatial_shape: (nz, ny, nx); groups: points grouped by voxel.
    """

    coords: torch.Tensor
    point2voxel: torch.Tensor
    centres: torch.Tensor
    spatial_shape: tuple[int, int, int]
    batch_size: int
    groups: Groups


def grid_shape(
    voxel_size: tuple[float, float, float], point_range: tuple[float, ...]
) -> tuple[int, int, int]:
    """(nz, ny, nx) voxels covering ``point_range`` (xmin, ymin, zmin, xmax, ymax, zmax)."""
    n = [int(round((point_range[i + 3] - point_range[i]) / voxel_size[i])) for i in range(3)]
    return (n[2], n[1], n[0])


def make_grid(
    xyz: torch.Tensor,
    batch_idx: torch.Tensor,
    batch_size: int,
    voxel_size: tuple[float, float, float],
    point_range: tuple[float, ...],
) -> VoxelGrid:
    """Voxelize (N, 3) points already inside ``point_range`` (points on the far border are clamped in)."""
    vox = voxelize(xyz, batch_idx, voxel_size, point_range, policy="clamp")
    coords = vox.coords
    size = torch.tensor(voxel_size, dtype=xyz.dtype, device=xyz.device)
    low = torch.tensor(point_range[:3], dtype=xyz.dtype, device=xyz.device)
    centres = (coords[:, [3, 2, 1]].to(xyz.dtype) + 0.5) * size + low
    groups = Groups.from_ids(vox.point2voxel, int(coords.shape[0]))
    return VoxelGrid(
        coords, vox.point2voxel, centres, grid_shape(voxel_size, point_range), batch_size, groups
    )


class DynamicVFE(nn.Module):
    """(N, in_channels) points -> (V, channels[-1]) voxel features.

    in_channels counts the raw point channels (x, y, z, ...); 6 offset channels are added inside.
    norm_momentum: of the BatchNorms (eps 1e-3 as the release's).
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], norm_momentum: float = 0.01) -> None:
        super().__init__()
        layers = []
        c_in = in_channels + 6
        for i, c in enumerate(channels):
            layers.append(
                nn.Sequential(
                    nn.Linear(c_in, c, bias=False),
                    nn.BatchNorm1d(c, eps=1e-3, momentum=norm_momentum),
                    nn.ReLU(inplace=True),
                )
            )
            c_in = 2 * c if i < len(channels) - 1 else c
        self.layers = nn.ModuleList(layers)
        self.out_channels = channels[-1]

    def forward(self, points: torch.Tensor, grid: VoxelGrid) -> torch.Tensor:
        """points: (N, C) float32 raw channels (x, y, z first); returns (V, out_channels)."""
        xyz = points[:, :3]
        p2v = grid.point2voxel
        mean = scatter_mean(xyz, grid.groups)
        feats = torch.cat([points, xyz - mean[p2v], xyz - grid.centres[p2v]], dim=1)
        pooled = feats
        for i, layer in enumerate(self.layers):
            feats = layer(feats)
            pooled = scatter_amax(feats, grid.groups)  # values only: no argmax pass
            if i < len(self.layers) - 1:
                feats = torch.cat([feats, pooled.index_select(0, p2v)], dim=1)  # faster than pooled[p2v]
        return pooled
