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

from fsd.structures.se3 import inverse_se3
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


def _move_into(
    out: torch.Tensor,
    part: TimedPoints,
    city_T_current: NDArray[np.float64],
    current_T_city: NDArray[np.float64],
    now_ns: int,
) -> None:
    """Write ``part`` moved into the current frame, its other channels and its time offset into ``out``."""
    pts = part.points
    out[:, :3] = to_current_frame(pts[:, :3], part.city_T_ego, city_T_current, current_T_city)
    out[:, 3:-1] = pts[:, 3:]
    out[:, -1] = (part.timestamp_ns - now_ns) * 1e-9


def _move_all_into(
    out: torch.Tensor,
    parts: SequenceABC[TimedPoints],
    city_T_current: NDArray[np.float64],
    current_T_city: NDArray[np.float64],
    now_ns: int,
) -> int:
    """Write the parts one after another from the first row of ``out`` (see :func:`_move_into`); returns the
    number of rows written."""
    row = 0
    for part in parts:
        n = int(part.points.shape[0])
        _move_into(out[row : row + n], part, city_T_current, current_T_city, now_ns)
        row += n
    return row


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
    cur_T_city = inverse_se3(pose)
    cur = current.points
    bases = [to_current_frame(b.points[:, :3], b.city_T_ego, pose, cur_T_city) for b in base_frames]
    keep = residual_mask(cur[:, :3], bases, cell_size)
    residual = cur[keep]
    num_res = int(residual.shape[0])
    num_past = sum(int(p.points.shape[0]) for p in past_residuals)
    num_skel = sum(int(p.points.shape[0]) for p in past_skeletons)
    total = num_res + num_past + num_skel
    extra = cur[:0]
    if total < min_points and cur.shape[0] > 0:
        extra = cur[~keep][: min_points - total]
    # One output tensor, each part written in place (no per-part concatenation).
    out = torch.empty((total + extra.shape[0], cur.shape[1] + 1), dtype=cur.dtype, device=cur.device)
    out[:num_res, :-1] = residual
    out[:num_res, -1] = 0.0
    row = num_res + _move_all_into(out[num_res:], [*past_residuals, *past_skeletons], pose, cur_T_city, now)
    out[row:, :-1] = extra
    out[row:, -1] = 0.0
    return SuperSparseInput(
        points=out,
        residual=residual,
        num_residual=num_res,
        num_skeleton=num_skel,
        num_past_residual=num_past,
        num_padding=int(extra.shape[0]),
    )


def concat_frames(current: TimedPoints, previous: SequenceABC[TimedPoints]) -> torch.Tensor:
    """The multi-frame FSD baseline input (FSD_6f): all points of the previous sweeps moved into the current
    frame and concatenated with the current sweep; (P, 3 + C + 1) with the time offset (s) as last column."""
    parts = [current, *previous]
    pose, now = current.city_T_ego, current.timestamp_ns
    cur_T_city = inverse_se3(pose)
    width = current.points.shape[1] + 1
    out = torch.empty(
        (sum(int(p.points.shape[0]) for p in parts), width),
        dtype=current.points.dtype,
        device=current.points.device,
    )
    _move_all_into(out, parts, pose, cur_T_city, now)
    return out
