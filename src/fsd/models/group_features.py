"""How FSD turns groups into features (the paper's ablations, Table 3 / 6), and how it groups.

Each variant is a triple chosen by :class:`fsd.models.fsd.FSD`'s constructor: the units it groups (the points
averaged per pre-voxel, or, for FSD_plain, per encoder voxel), a grouping rule (CCL on voted centres, or every
foreground unit its own group) and a group-feature extractor:

- :class:`PointFieldsPerGroup` (FSD_plain): the stacked fields of the single unit of each group;
- :class:`MaxPooledFields` (FSD_agg): max over each group's stacked fields and offsets to the group centre;
- :class:`SIRFeatures` (FSD_nogc, FSD): sparse instance recognition (Sec. 3.3).

The extractors hold no parameters of their own (``SIRFeatures`` uses the ``SIR`` module that FSD registers as
``sir``, the name checkpoints have), so they are plain callables, not modules.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import torch
from torch import Tensor

from fsd.models.config import GroupingConfig
from fsd.models.encoders.voxel_feature import VoxelGrid
from fsd.models.grouping import Grouping, make_groups, singleton_groups
from fsd.models.sir import SIR
from fsd.models.stages import PointFields
from fsd.ops.scatter import scatter_amax, scatter_mean


class GroupUnits(Protocol):
    def __call__(self, points: PointFields, grid: VoxelGrid) -> PointFields:
        """The units that grouping selects from: the N points' fields (``points``, voxelized in ``grid``) ->
        P units' fields."""
        ...


class PreVoxels:
    """Every field averaged per cubic pre-voxel of ``voxel_size`` metres (None: the points themselves);
    FSD, FSD_nogc, FSD_agg and the pre-voxel FSD_plain."""

    def __init__(self, voxel_size: float | None, point_range: Sequence[float]) -> None:
        self.voxel_size, self.point_range = voxel_size, tuple(point_range)

    def __call__(self, points: PointFields, grid: VoxelGrid) -> PointFields:
        return points.pool(self.voxel_size, self.point_range)


def encoder_voxel_fields(points: PointFields, grid: VoxelGrid) -> PointFields:
    """FSD_plain's units: every field averaged per encoder voxel, V rows in ``grid.coords`` order. A point's
    feature is its voxel's encoder feature and its offset to the voxel centre, so the unit's feature is the
    voxel's encoder feature and the offset of its point mean."""
    packed = torch.cat([scatter_mean(c, grid.groups) for c in points.pooled_columns()], dim=1)
    xyz = scatter_mean(points.xyz, grid.groups)
    return points.from_pooled(xyz, grid.coords[:, 0].clone(), packed)


class GroupRule(Protocol):
    def __call__(
        self, fields: PointFields, point_idx: Tensor, class_idx: Tensor, num_classes: int, cfg: GroupingConfig
    ) -> Grouping:
        """Groups of the selected (point, class) copies: ``point_idx`` (S,) into ``fields``, ``class_idx``
        (S,)."""
        ...


def ccl_groups(
    fields: PointFields, point_idx: Tensor, class_idx: Tensor, num_classes: int, cfg: GroupingConfig
) -> Grouping:
    """CCL per class on the voted centres (point + its class's vote) in BEV (Sec. 3.2)."""
    centres = fields.xyz[point_idx].detach() + fields.class_votes(point_idx, class_idx).detach()
    return make_groups(point_idx, class_idx, centres, fields.batch_idx[point_idx], num_classes, cfg)


def point_groups(
    fields: PointFields, point_idx: Tensor, class_idx: Tensor, num_classes: int, cfg: GroupingConfig
) -> Grouping:
    """Every selected copy its own group, centred on its point (FSD_plain)."""
    return singleton_groups(point_idx, class_idx, fields.xyz[point_idx].detach(), fields.batch_idx[point_idx])


def voted_point_groups(
    fields: PointFields, point_idx: Tensor, class_idx: Tensor, num_classes: int, cfg: GroupingConfig
) -> Grouping:
    """Every selected copy its own group, centred on its voted centre: the unit's mean point plus its vote
    for the copy's class (FSD_plain per encoder voxel)."""
    centres = fields.xyz[point_idx].detach() + fields.class_votes(point_idx, class_idx).detach()
    return singleton_groups(point_idx, class_idx, centres, fields.batch_idx[point_idx])


class GroupFeatures(Protocol):
    """fields (P pre-voxels), grouping (M groups of S copies) -> (per-copy features (S, C) for group
    correction or None, group features (M, out_channels))."""

    out_channels: int

    def __call__(self, fields: PointFields, grouping: Grouping) -> tuple[Tensor | None, Tensor]: ...


def _offsets(fields: PointFields, g: Grouping) -> Tensor:
    """(S, 3) metres from each copy's group centre to its point."""
    return fields.xyz[g.point_idx] - g.group_centre[g.group_ids]


class PointFieldsPerGroup:
    """FSD_plain: a group is one point; its feature is that point's stacked fields."""

    def __init__(self, field_channels: int) -> None:
        self.out_channels = field_channels

    def __call__(self, fields: PointFields, grouping: Grouping) -> tuple[Tensor | None, Tensor]:
        return None, fields.rows(grouping.point_idx)


class MaxPooledFields:
    """FSD_agg: the per-group max of [stacked fields, offset to the group centre] (no SIR)."""

    def __init__(self, field_channels: int) -> None:
        self.out_channels = field_channels + 3

    def __call__(self, fields: PointFields, grouping: Grouping) -> tuple[Tensor | None, Tensor]:
        g = grouping
        rows = torch.cat([fields.rows(g.point_idx), _offsets(fields, g)], dim=1)
        return None, scatter_amax(rows, g.groups)


class SIRFeatures:
    """FSD_nogc / FSD: SIR over each group's stacked fields with the offsets to the group centre; where SIR
    re-feeds raw channels (``sir.refeed_channels``, the release) they are the first columns of the stacked
    fields: the scaled xyz and the other input channels."""

    def __init__(self, sir: SIR) -> None:
        self.sir = sir
        self.out_channels = int(sir.out_channels)

    def __call__(self, fields: PointFields, grouping: Grouping) -> tuple[Tensor | None, Tensor]:
        g = grouping
        rows = fields.rows(g.point_idx)
        refeed = rows[:, : self.sir.refeed_channels] if self.sir.refeed_channels else None
        return self.sir(rows, _offsets(fields, g), g.group_ids, g.groups, refeed)
