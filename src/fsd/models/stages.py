"""The typed hand-offs between FSD's stages (:class:`fsd.models.fsd.FSD`).

``PointFields``: what every point (or pre-voxel) carries after segmentation and voting, by name;
``GroupPredictions``: stage-1 outputs per group; ``Proposals``: boxes with scores, classes and samples (stage
1 after NMS, RoIs, refined boxes); ``Intermediates``: what inference saw on the way.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from fsd.models.grouping import Grouping, pre_voxelize


@dataclass
class PointFields:
    """Named per-point fields. N points (or pre-voxels), K classes.

    xyz (N, 3) metres; batch_idx (N,) int64; scaled_xyz (N, 3) xyz divided by ``sir.coord_scale``; channels
    (N, C - 3) the prepared input channels after x, y, z (intensity, ...); seg_logits (N, L) segmentation
    logits (L = K, or K + 1 with a softmax's background last); votes (N, 3L) metric offsets from the point to
    its object centre, logit by logit; features (N, F) point features (encoder voxel feature + offset to the
    voxel centre); sir_votes (N, 3L) what SIR reads in the votes' place where that differs
    (``seg.handoff: detached_codes``: the vote layer's codes), else None.

    ``packed``: the :meth:`columns` side by side, (N, 3 + C - 3 + 4L + F), where the fields are views of one
    buffer (after :meth:`pool`); SIR reads them as one tensor.
    """

    xyz: Tensor
    batch_idx: Tensor
    scaled_xyz: Tensor
    channels: Tensor
    seg_logits: Tensor
    votes: Tensor
    features: Tensor
    packed: Tensor | None = None
    sir_votes: Tensor | None = None

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    def columns(self) -> list[Tensor]:
        """The fields in the order of :meth:`stacked` (the input of SIR and of FSD_plain's per-point head):
        scaled xyz, channels, seg logits, votes (or ``sir_votes``), features."""
        votes = self.votes if self.sir_votes is None else self.sir_votes
        return [self.scaled_xyz, self.channels, self.seg_logits, votes, self.features]

    def pooled_columns(self) -> list[Tensor]:
        """What :meth:`pool` averages: :meth:`columns`, then the votes where SIR reads other ones."""
        return self.columns() + ([] if self.sir_votes is None else [self.votes])

    def from_pooled(self, xyz: Tensor, batch_idx: Tensor, buffer: Tensor) -> PointFields:
        """Fields of P units from a (P, W) buffer of :meth:`pooled_columns` averages (views into it)."""
        widths = [int(c.shape[1]) for c in self.pooled_columns()]
        scaled, channels, logits, votes, features, *metric = torch.split(buffer, widths, 1)
        if not metric:
            return PointFields(xyz, batch_idx, scaled, channels, logits, votes, features, buffer)
        packed = buffer[:, : sum(widths[:5])]
        return PointFields(xyz, batch_idx, scaled, channels, logits, metric[0], features, packed, votes)

    def stacked(self) -> Tensor:
        """(N, F_all) the :attr:`COLUMNS` concatenated (no copy where they are already packed)."""
        return self.packed if self.packed is not None else torch.cat(self.columns(), dim=1)

    def rows(self, index: Tensor) -> Tensor:
        """(S, F_all) the stacked fields of the points ``index`` (S,)."""
        return self.stacked().index_select(0, index)

    def with_votes(self, votes: Tensor) -> PointFields:
        """These fields with other (N, 3G) votes (e.g. one per class group), no longer packed."""
        return dataclasses.replace(self, votes=votes, packed=None)

    def class_votes(self, point_idx: Tensor, class_idx: Tensor) -> Tensor:
        """(S, 3) the vote of point ``point_idx[s]`` for class ``class_idx[s]``."""
        chan = 3 * class_idx[:, None] + torch.arange(3, device=class_idx.device)[None]
        return self.votes[point_idx[:, None], chan]

    def pool(self, voxel_size: float | None, point_range: Sequence[float]) -> PointFields:
        """Every field averaged per cubic pre-voxel of ``voxel_size`` metres (None: unchanged), P <= N rows;
        the pooled fields are views of one packed buffer."""
        pre = pre_voxelize(self.xyz, self.batch_idx, self.pooled_columns(), voxel_size, tuple(point_range))
        return self.from_pooled(pre.xyz, pre.batch_idx, pre.fields)


@dataclass
class GroupPredictions:
    """Stage-1 outputs, M rows: one per group (its own class), or one per (group, class) where every class
    head scores every group (``head.score_all_classes``, the release). Score logits (M,); box codes (M, 8);
    direction logits (M,) or None; decoded boxes (M, 7) (x, y, z, l, w, h, yaw; metres, radians); labels (M,)
    int64 the row's class; batch_idx (M,) int64 samples; centres (M, 3) the group centres the codes are
    relative to; num_groups the number of groups; point_features (S, C) the per-copy SIR features of the
    grouped points (in ``Grouping.point_idx`` order) where the model has SIR, else None."""

    logits: Tensor
    codes: Tensor
    direction: Tensor | None
    boxes: Tensor
    labels: Tensor
    batch_idx: Tensor
    centres: Tensor
    num_groups: int
    point_features: Tensor | None = None


@dataclass
class CorrectionPoints:
    """The R rows group correction gathers into its RoIs: xyz (R, 3) metres; batch_idx (R,) int64;
    features (R, C_sir + F) the SIR feature (zero for a point in no group) then the point features; raw
    (R, C_raw) the raw channels SIR2 re-reads (``gc.raw_channels``), else None. A row is a pre-voxel, or with
    ``gc.point_copies: all`` a (pre-voxel, class) copy of a grouped point."""

    xyz: Tensor
    batch_idx: Tensor
    features: Tensor
    raw: Tensor | None

    def __len__(self) -> int:
        return int(self.xyz.shape[0])


@dataclass
class Proposals:
    """R boxes: boxes (R, 7) (x, y, z, l, w, h, yaw; metres, radians); scores (R,) in [0, 1]; labels (R,)
    int64 class indices; batch_idx (R,) int64 samples."""

    boxes: Tensor
    scores: Tensor
    labels: Tensor
    batch_idx: Tensor

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def __getitem__(self, index: Tensor | slice) -> Proposals:
        """The proposals at ``index`` (int64 indices, a bool mask or a slice)."""
        return Proposals(self.boxes[index], self.scores[index], self.labels[index], self.batch_idx[index])

    @staticmethod
    def cat(items: Sequence[Proposals]) -> Proposals:
        if not items:
            raise ValueError("Proposals.cat: no proposals to concatenate")
        return Proposals(
            torch.cat([p.boxes for p in items]),
            torch.cat([p.scores for p in items]),
            torch.cat([p.labels for p in items]),
            torch.cat([p.batch_idx for p in items]),
        )

    def to(self, device: torch.device | str) -> Proposals:
        return Proposals(
            self.boxes.to(device), self.scores.to(device), self.labels.to(device), self.batch_idx.to(device)
        )


@dataclass
class Intermediates:
    """What :meth:`FSD.predict_with_intermediates` saw on the way (for FSD++, visualisation and benchmarks).

    xyz (N, 3) / batch_idx (N,): the points kept by the range crop; seg_scores (N, K) probabilities; votes
    (N, 3K) metric offsets; pre_xyz (P, 3) the pre-voxelized points; grouping: the groups (indices into
    ``pre_xyz``); proposals: the stage-1 boxes after NMS (the RoIs of group correction); timings: seconds per
    stage ("voxelize+encoder", "seg+vote", "grouping", "sir", "nms", "group_correction"). ``grouping`` and
    ``proposals`` are None when no point lies in the range.
    """

    xyz: Tensor
    batch_idx: Tensor
    seg_scores: Tensor
    votes: Tensor
    pre_xyz: Tensor
    grouping: Grouping | None = None
    proposals: Proposals | None = None
    timings: dict[str, float] = field(default_factory=dict)
