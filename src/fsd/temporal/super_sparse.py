"""The super sparse input of FSD++ (paper Sec. 4.4).

P_in(t) = (∪_{i=1..N} skeleton points of t−i) ∪ (∪_{i=0..M−1} ΔP_{t−i}), every point in the current ego frame
and carrying its time offset in seconds (negative for the past; at 10 Hz the release's −k/10 frame channel).
The same function builds the input online (the stream) and for training (offline predictions as seeds).
"""

from __future__ import annotations

from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from fsd.temporal.residual import residual_mask, to_current_frame


@dataclass(frozen=True)
class TimedPoints:
    """Points of one past (or the current) sweep in that sweep's ego frame.

    points: (N, 3 + C) float32, x/y/z metres first.  city_T_ego: (4, 4) pose of that sweep.
    """

    points: torch.Tensor
    city_T_ego: NDArray[np.float64]
    timestamp_ns: int


@dataclass(frozen=True)
class SuperSparseInput:
    """points: (P, 3 + C + 1) float32 in the current ego frame, last column the time offset (s).

    residual: (R, 3 + C) residual points of the current sweep (its own frame), to be cached for later steps.
    num_residual / num_skeleton / num_past_residual / num_padding: point counts of each part of ``points``.
    """

    points: torch.Tensor
    residual: torch.Tensor
    num_residual: int
    num_skeleton: int
    num_past_residual: int
    num_padding: int


def _moved(part: TimedPoints, city_T_current: NDArray[np.float64], now_ns: int) -> torch.Tensor:
    pts = part.points
    xyz = to_current_frame(pts[:, :3], part.city_T_ego, city_T_current)
    dt = torch.full(
        (pts.shape[0], 1), (part.timestamp_ns - now_ns) * 1e-9, dtype=pts.dtype, device=pts.device
    )
    return torch.cat([xyz, pts[:, 3:], dt], dim=1)


def build_super_sparse_input(
    current: TimedPoints,
    base_frames: SequenceABC[TimedPoints],
    past_residuals: SequenceABC[TimedPoints],
    past_skeletons: SequenceABC[TimedPoints],
    cell_size: tuple[float, float, float],
    min_points: int = 500,
) -> SuperSparseInput:
    """Residual points of ``current`` against ``base_frames`` plus the cached parts, in the current frame.

    base_frames:     the B previous raw sweeps (xyz are enough) for residual point probing.
    past_residuals:  ΔP of the previous M − 1 steps (max age M).
    past_skeletons:  skeleton points of the previous N steps.
    min_points:      below this many input points, the first non-residual raw current points are added
                     (the release does this: sparse convolution on a nearly empty input is degenerate).
    """
    pose, now = current.city_T_ego, current.timestamp_ns
    cur = current.points
    bases = [to_current_frame(b.points[:, :3], b.city_T_ego, pose) for b in base_frames]
    keep = residual_mask(cur[:, :3], bases, cell_size)
    residual = cur[keep]
    zeros = torch.zeros((residual.shape[0], 1), dtype=cur.dtype, device=cur.device)
    parts = [torch.cat([residual, zeros], dim=1)]
    past_res = [_moved(p, pose, now) for p in past_residuals]
    skel = [_moved(p, pose, now) for p in past_skeletons]
    parts += past_res + skel
    total = sum(int(p.shape[0]) for p in parts)
    padding = 0
    if total < min_points and cur.shape[0] > 0:
        extra = cur[~keep][: min_points - total]
        padding = int(extra.shape[0])
        parts.append(torch.cat([extra, torch.zeros((padding, 1), dtype=cur.dtype, device=cur.device)], dim=1))
    return SuperSparseInput(
        points=torch.cat(parts, dim=0),
        residual=residual,
        num_residual=int(residual.shape[0]),
        num_skeleton=sum(int(p.shape[0]) for p in skel),
        num_past_residual=sum(int(p.shape[0]) for p in past_res),
        num_padding=padding,
    )


def concat_frames(current: TimedPoints, previous: SequenceABC[TimedPoints]) -> torch.Tensor:
    """The multi-frame FSD baseline input (FSD_6f): all points of the previous sweeps moved into the current
    frame and concatenated with the current sweep; (P, 3 + C + 1) with the time offset (s) as last column."""
    return torch.cat(
        [_moved(current, current.city_T_ego, current.timestamp_ns)]
        + [_moved(p, current.city_T_ego, current.timestamp_ns) for p in previous],
        dim=0,
    )
