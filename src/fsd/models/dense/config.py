"""Typed, frozen configs of the dense BEV baselines (CenterPoint-Voxel and SST_center)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from fsd.models.config import SSTConfig, UNetConfig, VFEConfig
from fsd.structures.task import Task

DenseVariant = Literal["centerpoint", "sst_center"]


@dataclass(frozen=True)
class NeckConfig:
    """SECOND/RPN-style 2D neck. Block i runs at the encoder stride times ``2**i`` with ``layers[i]``
    3x3 convs of ``channels[i]``; every block is upsampled (transposed conv) to the head's BEV stride with
    ``up_channels[i]`` channels and the results are concatenated."""

    channels: tuple[int, ...] = (128, 256)
    layers: tuple[int, ...] = (5, 5)
    up_channels: tuple[int, ...] = (256, 256)


@dataclass(frozen=True)
class CenterHeadConfig:
    """Centre heatmap head: a shared 3x3 conv, then a heatmap and a regression branch (two convs each)."""

    shared_channels: int = 64
    head_channels: int = 64
    gaussian_overlap: float = 0.1
    min_radius: int = 2
    heatmap_weight: float = 1.0
    offset_weight: float = 1.0
    z_weight: float = 1.0
    size_weight: float = 1.0
    rot_weight: float = 1.0
    init_bias: float = -2.19
    max_per_sample: int = 500
    score_threshold: float = 0.1
    nms_iou: float | None = 0.2
    pre_max: int = 1000


@dataclass(frozen=True)
class DenseConfig:
    """The dense baseline. ``bev_stride``: head cells per voxel along x / y (centerpoint: a divisor of the
    encoder's stride ``2 ** (len(encoder.stage_channels) - 1)``; sst_center: 1). Lengths are metres."""

    class_names: tuple[str, ...] = ("Vehicle", "Pedestrian", "Cyclist")
    point_channels: tuple[str, ...] = ("x", "y", "z", "intensity", "elongation")
    tanh_channels: tuple[str, ...] = ("intensity", "elongation")
    point_range: tuple[float, float, float, float, float, float] = (-75.2, -75.2, -2.0, 75.2, 75.2, 4.0)
    variant: DenseVariant = "centerpoint"
    voxel_size: tuple[float, float, float] = (0.1, 0.1, 0.15)
    bev_stride: int = 8
    vfe: VFEConfig = field(default_factory=VFEConfig)
    encoder: UNetConfig = field(
        default_factory=lambda: UNetConfig(stage_channels=(16, 32, 64, 128), stage_blocks=(2, 3, 3, 3))
    )
    sst: SSTConfig = field(default_factory=SSTConfig)
    neck: NeckConfig = field(default_factory=NeckConfig)
    head: CenterHeadConfig = field(default_factory=CenterHeadConfig)

    def __post_init__(self) -> None:
        if not self.class_names:
            raise ValueError("DenseConfig.class_names: at least one class is required")
        if tuple(self.point_channels[:3]) != ("x", "y", "z"):
            raise ValueError(f"DenseConfig.point_channels must start with x, y, z, got {self.point_channels}")
        if self.variant not in ("centerpoint", "sst_center"):
            raise ValueError(f"DenseConfig.variant: {self.variant!r} is not one of centerpoint / sst_center")
        r = self.point_range
        if not (r[0] < r[3] and r[1] < r[4] and r[2] < r[5]):
            raise ValueError(f"DenseConfig.point_range {r} must be (xmin, ymin, zmin, xmax, ymax, zmax)")
        if any(v <= 0 for v in self.voxel_size):
            raise ValueError(f"DenseConfig.voxel_size must be positive, got {self.voxel_size}")
        e = self.encoder
        if not e.stage_channels or len(e.stage_channels) != len(e.stage_blocks):
            raise ValueError("DenseConfig.encoder: stage_channels and stage_blocks must have the same length")
        n = self.neck
        if not n.channels or not (len(n.channels) == len(n.layers) == len(n.up_channels)):
            raise ValueError("DenseConfig.neck: channels, layers and up_channels must have the same length")
        if self.variant == "centerpoint":
            if self.bev_stride < 1 or self.encoder_stride % self.bev_stride:
                raise ValueError(
                    f"DenseConfig.bev_stride {self.bev_stride} must divide the encoder stride "
                    f"{self.encoder_stride} (2 ** (len(encoder.stage_channels) - 1))"
                )
        elif self.bev_stride != 1:
            raise ValueError(f"DenseConfig.bev_stride must be 1 for sst_center, got {self.bev_stride}")

    @property
    def encoder_stride(self) -> int:
        """Voxels per BEV cell after the sparse encoder (centerpoint) along x / y."""
        return 2 ** (len(self.encoder.stage_channels) - 1) if self.variant == "centerpoint" else 1

    @property
    def task(self) -> Task:
        """The task description (class names, point channels, point range)."""
        return Task(tuple(self.class_names), tuple(self.point_channels), self.point_range)

    @property
    def cell_size(self) -> tuple[float, float]:
        """Head cell size (x, y) in metres."""
        return (self.voxel_size[0] * self.bev_stride, self.voxel_size[1] * self.bev_stride)


def small_dense_config(variant: DenseVariant = "centerpoint", **overrides: object) -> DenseConfig:
    """CPU preset with the widths of :func:`fsd.models.config.small_config` (VFE 16/32, sparse stages 16/32/64
    at 0.3 m voxels, BEV stride 4 = 1.2 m cells; SST d_model 32), a 64/128 neck and 32-channel heads."""
    sst_voxel = (0.3, 0.3, 6.0)  # SST works on pillars: one voxel over the whole height
    cfg = DenseConfig(
        class_names=("Vehicle", "Pedestrian", "Cyclist"),
        point_channels=("x", "y", "z", "intensity"),
        tanh_channels=(),
        point_range=(-51.2, -51.2, -3.0, 51.2, 51.2, 3.0),
        variant=variant,
        voxel_size=(0.3, 0.3, 0.3) if variant == "centerpoint" else sst_voxel,
        bev_stride=4 if variant == "centerpoint" else 1,
        vfe=VFEConfig(channels=(16, 32), norm_momentum=0.1),
        encoder=UNetConfig(stage_channels=(16, 32, 64), stage_blocks=(1, 2, 2), out_channels=32),
        # the learned position, size buckets and projections the dense baselines were measured with
        sst=SSTConfig(
            d_model=32,
            num_heads=4,
            num_layers=2,
            ffn_channels=64,
            window=(12, 12),
            out_channels=32,
            position="learned",
            token_caps_train=None,
            token_caps_test=None,
            projections=True,
        ),
        neck=NeckConfig(channels=(64, 128), layers=(2, 2), up_channels=(64, 64)),
        head=CenterHeadConfig(shared_channels=32, head_channels=32),
    )
    return dataclasses.replace(cfg, **overrides)  # type: ignore[arg-type]
