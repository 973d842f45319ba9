"""Residual points ΔP_t = P_t − ∪_{i=1..B} P_{t−i} (paper Eq. 3).

The B base frames are moved into the current ego frame with the poses, then residual point probing (RPP) runs.
"""

from __future__ import annotations

from collections.abc import Sequence as SequenceABC

import numpy as np
import torch
from numpy.typing import NDArray

from fsd.ops.rpp import residual_points
from fsd.structures.se3 import inverse_se3

# Paper defaults: quantization s = (0.25, 0.25, 0.4) m and B = 5 base frames.
DEFAULT_CELL_SIZE = (0.25, 0.25, 0.4)
DEFAULT_BASE_FRAMES = 5


def to_current_frame(
    xyz: torch.Tensor, city_T_src: NDArray[np.float64], city_T_current: NDArray[np.float64]
) -> torch.Tensor:
    """Move (N, 3) points of a past sweep (its ego frame) into the current ego frame via the city poses."""
    cur_T_src = torch.as_tensor(inverse_se3(city_T_current) @ city_T_src, dtype=xyz.dtype, device=xyz.device)
    return xyz @ cur_T_src[:3, :3].T + cur_T_src[:3, 3]


def residual_mask(
    current_xyz: torch.Tensor,
    base_xyz: SequenceABC[torch.Tensor],
    cell_size: tuple[float, float, float] = DEFAULT_CELL_SIZE,
    point_range: tuple[float, float, float, float, float, float] | None = None,
) -> torch.Tensor:
    """(N,) bool: which current points fall in a quantized cell that no base frame occupies.

    ``current_xyz`` (N, 3) and every ``base_xyz[i]`` (N_i, 3) are already in the current ego frame (metres).
    ``point_range`` bounds the packed keys; by default the bounding box of all points padded by one cell.
    With no base frames every point is residual.
    """
    if len(base_xyz) == 0 or current_xyz.shape[0] == 0:
        return torch.ones(current_xyz.shape[0], dtype=torch.bool, device=current_xyz.device)
    if point_range is None:
        every = torch.cat([current_xyz, *base_xyz], dim=0)
        lo = (every.min(0).values - torch.tensor(cell_size, device=every.device)).tolist()
        hi = (every.max(0).values + torch.tensor(cell_size, device=every.device)).tolist()
        point_range = (lo[0], lo[1], lo[2], hi[0], hi[1], hi[2])
    return residual_points(current_xyz, list(base_xyz), cell_size, point_range)
