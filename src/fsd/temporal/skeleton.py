"""Skeleton point sampling (paper Sec. 4.2): keep a few points inside previously predicted boxes.

Points inside the boxes (enlarged by ``enlarge`` metres on every side, as the release's ``enlarged_box``)
are reduced per box by random sampling or farthest point sampling with a cap of ``max_points_per_box``
points, or by voxel sampling (dynamic voxelization then the mean point per voxel). A point inside several
boxes belongs to the first of them (as the release's ``points_in_boxes``): it counts against one box's cap.

Which predictions seed the crops is :func:`select_seed_boxes`: the release crops with its detector's final
output (class-wise rotated NMS at IoU 0.25, score > 0.1); a detector that outputs without that NMS (our small
preset) gets it here, so that duplicates of one object do not each add ``max_points_per_box`` points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from fsd.ops.iou3d import nms_rotated
from fsd.ops.points_in_boxes import points_in_boxes_first

SamplingMode = Literal["random", "fps", "voxel", "none"]


@dataclass(frozen=True)
class SkeletonConfig:
    """How skeleton points are drawn from the points inside past predictions.

    mode:               random (paper default), fps, voxel, or none (all points in the boxes).
    max_points_per_box: N_T, the cap for random and fps (paper: 128).
    enlarge:            metres added on every side of a box before cropping (release: 1.0, so a box grows
                        by 2 m in length, width and height).
    voxel_size:         metres, for voxel sampling.
    """

    mode: SamplingMode = "random"
    max_points_per_box: int = 128
    enlarge: float = 1.0
    voxel_size: tuple[float, float, float] = (0.2, 0.2, 0.2)


def select_seed_boxes(
    boxes: torch.Tensor,
    scores: torch.Tensor,
    labels: torch.Tensor | None,
    score_threshold: float,
    nms_iou: float | None,
) -> torch.Tensor:
    """The predictions that seed skeleton points: score > ``score_threshold``, then class-wise rotated BEV NMS
    at ``nms_iou`` (None: no NMS). boxes (K, 7+) float, scores (K,), labels (K,) int or None (one class).

    Returns (K', 7) float boxes, highest score first. The release's seeds are its FSD's final detections
    (rotated NMS 0.25, score > 0.1); its optional ``pre_score_thr`` must equal that test threshold.
    """
    keep = scores > score_threshold
    boxes, scores = boxes[keep, :7], scores[keep]
    if nms_iou is None or boxes.shape[0] < 2:
        return boxes[torch.argsort(scores, descending=True, stable=True)]
    if labels is None or bool((labels[keep] == labels[keep][0]).all()):
        return boxes[nms_rotated(boxes, scores, nms_iou)]
    # Class-wise NMS in one call: each class moved far from the others in BEV, so boxes of different classes
    # never overlap (one pass of the exact rotated IoU instead of one per class).
    lab = labels[keep].long()
    reach = float(boxes[:, :2].abs().max() + boxes[:, 3:5].max()) + 10.0
    shifted = boxes.clone()
    shifted[:, 0] += (lab - lab.min()).to(boxes.dtype) * (2.0 * reach)
    return boxes[nms_rotated(shifted, scores, nms_iou)]


def _enlarged(boxes: torch.Tensor, enlarge: float) -> torch.Tensor:
    out = boxes[:, :7].clone()
    out[:, 3:6] += 2 * enlarge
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
    boxes:  (K, 7+) predicted boxes (x, y, z, l, w, h, yaw), already selected (:func:`select_seed_boxes`).
    Returns (S, 3 + C) in the order of ``points``; each point at most once (voxel mode returns voxel means).
    """
    if points.shape[0] == 0 or boxes.shape[0] == 0:
        return points[:0]
    first_box = points_in_boxes_first(points[:, :3], _enlarged(boxes, config.enlarge))
    point_idx = torch.nonzero(first_box >= 0).flatten()
    box_idx = first_box[point_idx]
    if point_idx.numel() == 0:
        return points[:0]
    if config.mode == "none":
        return points[point_idx]
    if config.mode == "voxel":
        inside = points[point_idx]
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
        return points[torch.sort(point_idx[keep]).values]
    if config.mode == "fps":
        picked = _farthest_point_sampling(points[point_idx, :3], box_idx, config.max_points_per_box)
        return points[torch.sort(point_idx[picked]).values]
    raise ValueError(f"unknown skeleton sampling mode {config.mode!r}; use random, fps, voxel or none")
