"""Skeleton point sampling (paper Sec. 4.2): keep a few points inside previously predicted boxes.

Points inside the boxes (enlarged by ``enlarge`` metres in total per dimension) are reduced per box by random
sampling or farthest point sampling with a cap of ``max_points_per_box`` points, or by voxel sampling (dynamic
voxelization then the mean point per voxel).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from fsd.ops.points_in_boxes import points_in_boxes_pairs

SamplingMode = Literal["random", "fps", "voxel", "none"]


@dataclass(frozen=True)
class SkeletonConfig:
    """How skeleton points are drawn from the points inside past predictions.

    mode:               random (paper default), fps, voxel, or none (all points in the boxes).
    max_points_per_box: N_T, the cap for random and fps (paper: 128).
    enlarge:            metres added to each box's length, width and height before cropping (paper: 1.0).
    voxel_size:         metres, for voxel sampling.
    """

    mode: SamplingMode = "random"
    max_points_per_box: int = 128
    enlarge: float = 1.0
    voxel_size: tuple[float, float, float] = (0.2, 0.2, 0.2)


def _enlarged(boxes: torch.Tensor, enlarge: float) -> torch.Tensor:
    out = boxes[:, :7].clone()
    out[:, 3:6] += enlarge
    return out


def _rank_within_group(group: torch.Tensor, key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sort (P,) entries by (group, key); returns the order and each sorted entry's rank inside its group."""
    order = torch.argsort(key, stable=True)
    order = order[torch.argsort(group[order], stable=True)]
    g = group[order]
    starts = torch.ones_like(g, dtype=torch.bool)
    starts[1:] = g[1:] != g[:-1]
    start_pos = torch.cummax(torch.where(starts, torch.arange(len(g), device=g.device), 0), 0).values
    return order, torch.arange(len(g), device=g.device) - start_pos


def _farthest_point_sampling(xyz: torch.Tensor, box_idx: torch.Tensor, cap: int) -> torch.Tensor:
    """Per box, up to ``cap`` farthest-point samples of the (P, 3) ``xyz``; returns indices into ``xyz``."""
    order, rank = _rank_within_group(box_idx, torch.zeros_like(box_idx))
    boxes, counts = torch.unique_consecutive(box_idx[order], return_counts=True)
    k, pmax = len(boxes), int(counts.max())
    row = torch.repeat_interleave(torch.arange(k, device=xyz.device), counts)
    padded = torch.full((k, pmax, 3), float("inf"), dtype=xyz.dtype, device=xyz.device)
    padded[row, rank] = xyz[order]
    index = torch.full((k, pmax), -1, dtype=torch.long, device=xyz.device)
    index[row, rank] = order
    valid = index >= 0
    # Distances to the chosen set; padding stays at -1 so it is never picked.
    dist = torch.where(
        valid, torch.full_like(padded[..., 0], float("inf")), torch.full_like(padded[..., 0], -1.0)
    )
    chosen = torch.zeros((k, min(cap, pmax)), dtype=torch.long, device=xyz.device)
    current = torch.zeros(k, dtype=torch.long, device=xyz.device)  # start from each box's first point
    arange_k = torch.arange(k, device=xyz.device)
    for j in range(chosen.shape[1]):
        chosen[:, j] = current
        d = ((padded - padded[arange_k, current][:, None]) ** 2).sum(-1)
        dist = torch.minimum(dist, torch.where(valid, d, dist))
        current = dist.argmax(1)
    take = torch.arange(chosen.shape[1], device=xyz.device)[None] < torch.clamp(counts, max=cap)[:, None]
    return index[arange_k[:, None].expand_as(chosen)[take], chosen[take]]


def sample_skeleton_points(
    points: torch.Tensor,
    boxes: torch.Tensor,
    config: SkeletonConfig,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Skeleton points of one sweep.

    points: (N, 3 + C) float, x/y/z in metres first, in the frame of ``boxes``.
    boxes:  (K, 7+) predicted boxes (x, y, z, l, w, h, yaw).
    Returns (S, 3 + C): a point inside several boxes is kept at most once (voxel mode returns voxel means).
    """
    if points.shape[0] == 0 or boxes.shape[0] == 0:
        return points[:0]
    point_idx, box_idx = points_in_boxes_pairs(points[:, :3], _enlarged(boxes, config.enlarge))
    if point_idx.numel() == 0:
        return points[:0]
    if config.mode == "none":
        return points[torch.unique(point_idx)]
    if config.mode == "voxel":
        inside = points[torch.unique(point_idx)]
        size = torch.tensor(config.voxel_size, dtype=inside.dtype, device=inside.device)
        cells = torch.floor(inside[:, :3] / size).long()
        _, voxel = torch.unique(cells, dim=0, return_inverse=True)
        num = int(voxel.max()) + 1
        sums = torch.zeros((num, inside.shape[1]), dtype=inside.dtype, device=inside.device).index_add_(
            0, voxel, inside
        )
        counts = torch.bincount(voxel, minlength=num).to(inside.dtype)
        return sums / counts[:, None]
    if config.mode == "random":
        key = torch.rand(point_idx.shape[0], generator=generator, device="cpu").to(points.device)
        order, rank = _rank_within_group(box_idx, key)
        keep = order[rank < config.max_points_per_box]
        return points[torch.unique(point_idx[keep])]
    if config.mode == "fps":
        picked = _farthest_point_sampling(points[point_idx, :3], box_idx, config.max_points_per_box)
        return points[torch.unique(point_idx[picked])]
    raise ValueError(f"unknown skeleton sampling mode {config.mode!r}; use random, fps, voxel or none")
