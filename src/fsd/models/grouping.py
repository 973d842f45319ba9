"""Instance point grouping (paper Sec. 3.2): pre-voxelization, per-class foreground selection and CCL on voted
centres in BEV.

Foreground selection follows the release: score > threshold + buffer, where during training the first
``warmup_iters`` steps use the per-sample top-k points of each class instead, after which the buffer decays
linearly from ``buffer_start`` to 0 over ``buffer_decay_iters`` steps. In training at least one point per
sample is kept. Voted centres of a class are voxelized (``vote_voxel_sizes``), voxels with fewer than
``min_votes`` votes are dropped, and voxel means connected when closer than ``connect_dists`` in xy. A group
is keyed by (class, sample, component); a point selected for two classes appears in two groups.

With class groups (``FSDConfig.class_groups``, the release's AV2 tasks; :class:`ClassGroups`) every step above
runs per group instead of per class: the group's score is the sum of its classes' softmax probabilities (the
max of sigmoid ones), its points vote with the offsets of their arg-max member, and a group of the
:class:`Grouping` is keyed by (class group, sample, component).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from fsd.models.config import GroupingConfig
from fsd.ops.ccl import connected_components
from fsd.ops.scatter import Groups, scatter_mean
from fsd.ops.voxelize import voxelize


@dataclass
class PrevoxelPoints:
    """Points after averaging every field per pre-voxel. xyz (P, 3); batch_idx (P,); fields (P, F)
    concatenated fields in the order given; source (N,) int64 pre-voxel of every original point."""

    xyz: torch.Tensor
    batch_idx: torch.Tensor
    fields: torch.Tensor
    source: torch.Tensor


def pre_voxelize(
    xyz: torch.Tensor,
    batch_idx: torch.Tensor,
    fields: torch.Tensor | Sequence[torch.Tensor],
    voxel_size: float | None,
    point_range: tuple[float, ...],
) -> PrevoxelPoints:
    """Average xyz and the (N, F) fields per cubic voxel of ``voxel_size`` metres (None: identity).

    ``fields`` may be given as (N, F_i) pieces: they are pooled one by one and concatenated in order, so the
    (N, sum F_i) concatenation of the points is never built (only the smaller pooled one).
    """
    n = xyz.shape[0]
    pieces = [fields] if isinstance(fields, torch.Tensor) else list(fields)
    if voxel_size is None or n == 0:
        return PrevoxelPoints(xyz, batch_idx, _cat(pieces, xyz, n), torch.arange(n, device=xyz.device))
    vox = voxelize(xyz, batch_idx, (voxel_size,) * 3, point_range, policy="clamp")
    groups = Groups.from_ids(vox.point2voxel, int(vox.coords.shape[0]))
    # Pooled column block by column block; ``vox.means`` is the same per-voxel mean of xyz (same ids, same
    # row order, hence the same values).
    pooled = _cat([scatter_mean(f, groups) for f in pieces], xyz, len(vox))
    return PrevoxelPoints(vox.means, vox.coords[:, 0].clone(), pooled, vox.point2voxel)


def _cat(pieces: list[torch.Tensor], like: torch.Tensor, rows: int) -> torch.Tensor:
    if not pieces:
        return like.new_zeros(rows, 0)
    return pieces[0] if len(pieces) == 1 else torch.cat(pieces, dim=1)


def score_buffer(cfg: GroupingConfig, step: int) -> float:
    """Threshold buffer at a training step (0 after the decay)."""
    if step < cfg.warmup_iters:
        return cfg.buffer_start
    if cfg.buffer_decay_iters <= 0:
        return 0.0
    t = min(1.0, (step - cfg.warmup_iters) / cfg.buffer_decay_iters)
    return cfg.buffer_start * (1.0 - t)


def select_foreground(
    scores: torch.Tensor,
    batch_idx: torch.Tensor,
    batch_size: int,
    cfg: GroupingConfig,
    step: int,
    training: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """scores (P, K) probabilities -> (point index (S,), class index (S,)) of the selected (point, class)
    pairs."""
    p, k = scores.shape
    dev = scores.device
    picked = torch.zeros(p, k, dtype=torch.bool, device=dev)
    if p == 0:
        return torch.zeros(0, dtype=torch.long, device=dev), torch.zeros(0, dtype=torch.long, device=dev)
    if training and step < cfg.warmup_iters:
        if cfg.warmup_scope == "batch":
            samples = [torch.arange(p, device=dev)]
        else:
            samples = [(batch_idx == b).nonzero().flatten() for b in range(batch_size)]
        for sel in samples:
            if sel.numel() == 0:
                continue
            for c in range(k):
                top = min(cfg.warmup_topk[c], sel.numel())
                idx = torch.topk(scores[sel, c], top).indices
                picked[sel[idx], c] = True
    else:
        buf = score_buffer(cfg, step) if training else 0.0
        thr = torch.tensor(cfg.score_thresholds, dtype=scores.dtype, device=dev) + buf
        picked = scores > thr[None]
    if training:
        # Keep at least one point per sample so that every sample feeds the later stages.
        for b in range(batch_size):
            sel = (batch_idx == b).nonzero().flatten()
            if sel.numel() and not bool(picked[sel].any()):
                flat = int(torch.argmax(scores[sel]))
                picked[sel[flat // k], flat % k] = True
    pi, ci = picked.nonzero(as_tuple=True)
    return pi, ci


@dataclass(frozen=True)
class ClassGroups:
    """Which classes select foreground, vote and run CCL together: ``members[g]`` the class indices of group g
    (K classes in G groups). Where every class is its own group in class order (``identity``) every method
    hands its input back unchanged."""

    members: tuple[tuple[int, ...], ...]

    @property
    def num_groups(self) -> int:
        return len(self.members)

    @property
    def identity(self) -> bool:
        return all(m == (i,) for i, m in enumerate(self.members))

    def group_of(self, device: torch.device | str | None = None) -> torch.Tensor:
        """(K,) int64 the group of each class."""
        k = sum(len(m) for m in self.members)
        out = torch.zeros(k, dtype=torch.long, device=device)
        for g, m in enumerate(self.members):
            out[list(m)] = g
        return out

    def scores(self, class_scores: torch.Tensor, exclusive: bool) -> torch.Tensor:
        """(P, K) class probabilities -> (P, G) group scores: the sum of the members' probabilities where they
        are exclusive (a softmax: the release's ``gather_group_by_names``), else their max."""
        if self.identity:
            return class_scores
        cols = [class_scores[:, list(m)] for m in self.members]
        return torch.stack([c.sum(1) if exclusive else c.max(1).values for c in cols], dim=1)

    def votes(self, logits: torch.Tensor, votes: torch.Tensor) -> torch.Tensor:
        """(P, L) logits, (P, 3L) metric votes -> (P, 3G): each point's vote for group g is that of g's member
        with the highest logit (the release's ``offset_weight='max'``; a tie, of measure zero, takes the first
        member)."""
        if self.identity:
            return votes
        p = votes.shape[0]
        out = []
        for m in self.members:
            idx = torch.tensor(m, dtype=torch.long, device=logits.device)
            best = idx[logits.index_select(1, idx).argmax(dim=1)]  # (P,) class index
            chan = 3 * best[:, None] + torch.arange(3, device=logits.device)[None]
            out.append(votes.gather(1, chan))
        return torch.cat(out, dim=1) if out else votes.new_zeros(p, 0)

    def grouping_config(self, cfg: GroupingConfig) -> GroupingConfig:
        """``cfg`` with its per-class values per group (each group's first member's; FSDConfig checks that the
        members agree)."""
        if self.identity:
            return cfg

        first = [m[0] for m in self.members]
        return dataclasses.replace(
            cfg,
            score_thresholds=tuple(cfg.score_thresholds[i] for i in first),
            warmup_topk=tuple(cfg.warmup_topk[i] for i in first),
            vote_voxel_sizes=tuple(cfg.vote_voxel_sizes[i] for i in first),
            connect_dists=tuple(cfg.connect_dists[i] for i in first),
        )


@dataclass
class Grouping:
    """Groups of (point, class) copies.

    point_idx (S,) into the pre-voxelized points; class_idx (S,); centres (S, 3) voted centres; group_ids (S,)
    in 0..M-1, non-decreasing (the copies are in group order); groups: the Groups of group_ids
    (``sorted_rows``); group_class (M,), group_batch (M,); group_centre (M, 3) mean voted centre. With class
    groups, class_idx and group_class are class-group indices.
    """

    point_idx: torch.Tensor
    class_idx: torch.Tensor
    centres: torch.Tensor
    group_ids: torch.Tensor
    groups: Groups
    group_class: torch.Tensor
    group_batch: torch.Tensor
    group_centre: torch.Tensor

    @property
    def num_groups(self) -> int:
        return int(self.group_class.shape[0])


def _vote_range(centres: torch.Tensor, cell: float) -> tuple[float, ...]:
    lo = centres.min(0).values.floor() - cell
    hi = centres.max(0).values.ceil() + cell
    # A single z slab: grouping is in BEV.
    return (float(lo[0]), float(lo[1]), float(lo[2]) - 1.0, float(hi[0]), float(hi[1]), float(lo[2]) + 1e4)


def make_groups(
    point_idx: torch.Tensor,
    class_idx: torch.Tensor,
    centres: torch.Tensor,
    batch_idx: torch.Tensor,
    num_classes: int,
    cfg: GroupingConfig,
) -> Grouping:
    """CCL per class on voted ``centres`` (S, 3) of the selected copies; ``batch_idx`` (S,)."""
    dev = centres.device
    keep_all, gid_all = [], []
    offset = 0
    for c in range(num_classes):
        sel = (class_idx == c).nonzero().flatten()
        if sel.numel() == 0:
            continue
        cell = cfg.vote_voxel_sizes[c]
        cen = centres[sel].detach()
        rng = _vote_range(cen, cell)
        vox = voxelize(cen, batch_idx[sel], (cell, cell, rng[5] - rng[2]), rng, policy="clamp")
        nv = int(vox.coords.shape[0])
        counts = torch.bincount(vox.point2voxel, minlength=nv)
        vgroups = Groups.from_ids(vox.point2voxel, nv)
        vmean = scatter_mean(cen[:, :2], vgroups)
        good = counts >= cfg.min_votes
        if not bool(good.any()):
            continue
        good_idx = good.nonzero().flatten()
        labels = connected_components(
            vmean[good_idx], cfg.connect_dists[c], batch_idx=vox.coords[good_idx, 0]
        )
        vlabel = torch.full((nv,), -1, dtype=torch.long, device=dev)
        vlabel[good_idx] = labels
        plabel = vlabel[vox.point2voxel]
        ok = plabel >= 0
        keep_all.append(sel[ok])
        gid_all.append(plabel[ok] + offset)
        offset += int(labels.max()) + 1 if labels.numel() else 0
    if keep_all:
        keep = torch.cat(keep_all)
        gid = torch.cat(gid_all)
    else:
        keep = torch.zeros(0, dtype=torch.long, device=dev)
        gid = torch.zeros(0, dtype=torch.long, device=dev)
    return finish_groups(point_idx[keep], class_idx[keep], centres[keep], batch_idx[keep], gid)


def finish_groups(
    point_idx: torch.Tensor,
    class_idx: torch.Tensor,
    centres: torch.Tensor,
    batch_idx: torch.Tensor,
    gid: torch.Tensor,
) -> Grouping:
    """Compact group ids (S,) to 0..M-1, put the copies in group order and compute per-group class, sample
    and mean voted centre.

    The copies are permuted once here, every per-copy tensor with them (a stable sort by group: the copies
    of a group keep their order, and as ``make_groups`` numbers groups class by class, the copies of a point
    keep their class order). Every later per-point feature (SIR) is then born grouped, and each pooling over
    ``groups`` (``sorted_rows``) reads contiguous segments instead of shuffled rows (docs/ops.md). Only the
    order of the copies changes, not the groups or their numbering.
    """
    uniq, gid = torch.unique(gid, return_inverse=True)
    m = int(uniq.shape[0])
    if gid.numel() > 1 and not bool((gid[1:] >= gid[:-1]).all()):
        perm = torch.argsort(gid, stable=True)
        point_idx, class_idx, centres, batch_idx, gid = (
            t[perm] for t in (point_idx, class_idx, centres, batch_idx, gid)
        )
    groups = Groups.from_ids(gid, m)
    group_class = torch.zeros(m, dtype=torch.long, device=gid.device)
    group_batch = torch.zeros(m, dtype=torch.long, device=gid.device)
    group_class[gid] = class_idx
    group_batch[gid] = batch_idx
    group_centre = scatter_mean(centres, groups)
    return Grouping(point_idx, class_idx, centres, gid, groups, group_class, group_batch, group_centre)


def singleton_groups(
    point_idx: torch.Tensor, class_idx: torch.Tensor, centres: torch.Tensor, batch_idx: torch.Tensor
) -> Grouping:
    """Every selected copy its own group (FSD_plain)."""
    gid = torch.arange(point_idx.shape[0], device=point_idx.device)
    return finish_groups(point_idx, class_idx, centres, batch_idx, gid)
