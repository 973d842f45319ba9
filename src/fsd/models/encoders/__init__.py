"""Sparse voxel encoders and the voxel feature encoder.

Every voxel encoder has one interface, :class:`VoxelEncoder`: ``encoder(voxel_features (V, C_in),
coords (V, 4) int64 [b, z, y, x], batch_size) -> (V, out_channels)`` features at the same voxels, in the same
order; ``encoder.keep_voxels(coords) -> (V,) bool | None``: the voxels it keeps (SST's token drop; None: all),
which the detector applies before the VFE. :func:`build_encoder` makes the configured one
(``EncoderConfig.kind``).
"""

from __future__ import annotations

from typing import Protocol

from torch import Tensor

from fsd.models.config import EncoderConfig
from fsd.models.encoders.sparse_unet import SparseUNet
from fsd.models.encoders.sst import SSTEncoder


class VoxelEncoder(Protocol):
    out_channels: int

    def __call__(self, feats: Tensor, coords: Tensor, batch_size: int) -> Tensor: ...

    def keep_voxels(self, coords: Tensor) -> Tensor | None: ...


def build_encoder(
    in_channels: int, cfg: EncoderConfig, spatial_shape: tuple[int, int, int]
) -> SparseUNet | SSTEncoder:
    """The sparse U-Net (``kind="unet"``) or the SST encoder (``"sst"``) over a grid of ``spatial_shape``
    (nz, ny, nx) voxels, reading ``in_channels`` per voxel. Both satisfy :class:`VoxelEncoder`."""
    if cfg.kind == "unet":
        return SparseUNet(in_channels, cfg.unet, spatial_shape)
    if cfg.kind == "sst":
        return SSTEncoder(in_channels, cfg.sst, spatial_shape[0])
    raise ValueError(f"EncoderConfig.kind: {cfg.kind!r} is not one of unet/sst")


__all__ = ["SSTEncoder", "SparseUNet", "VoxelEncoder", "build_encoder"]
