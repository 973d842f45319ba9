"""Residual points ΔP_t = P_t − ∪_{i=1..B} P_{t−i} (paper Eq. 3).

The B base frames are moved into the current ego frame with the poses, then residual point probing (RPP) runs
over the cells of the current sweep's bounding box: a base point outside it cannot share a cell with any
current point. That grid is small (a 40 m sweep at s = 0.25 m: ~2M cells), so a dense occupancy array (one
byte per cell, ``fsd.ops.rpp``'s ``method="dense"``) replaces the hash table there; the hash table takes
over for grids above ``DENSE_MAX_CELLS``. Both give the same mask (the set difference on cell keys).
"""

from __future__ import annotations

from collections.abc import Sequence as SequenceABC
from typing import Literal

import numpy as np
import torch
from numpy.typing import NDArray

from fsd.ops.rpp import grid_cells, residual_points
from fsd.structures.se3 import inverse_se3

# Paper defaults: quantization s = (0.25, 0.25, 0.4) m and B = 5 base frames.
DEFAULT_CELL_SIZE = (0.25, 0.25, 0.4)
DEFAULT_BASE_FRAMES = 5
# Above this many cells in the current sweep's grid the hash table is used (the dense array would pass 64 MB).
DENSE_MAX_CELLS = 1 << 26


def to_current_frame(
    xyz: torch.Tensor,
    city_T_src: NDArray[np.float64],
    city_T_current: NDArray[np.float64],
    current_T_city: NDArray[np.float64] | None = None,
) -> torch.Tensor:
    """Move (N, 3) points of a past sweep (its ego frame) into the current ego frame via the city poses.

    ``current_T_city``: the inverse of ``city_T_current`` when the caller already has it (one per step).
    """
    inv = inverse_se3(city_T_current) if current_T_city is None else current_T_city
    cur_T_src = torch.as_tensor(inv @ city_T_src, dtype=xyz.dtype, device=xyz.device)
    return xyz @ cur_T_src[:3, :3].T + cur_T_src[:3, 3]


def residual_mask(
    current_xyz: torch.Tensor,
    base_xyz: SequenceABC[torch.Tensor],
    cell_size: tuple[float, float, float] = DEFAULT_CELL_SIZE,
    point_range: tuple[float, float, float, float, float, float] | None = None,
    method: Literal["auto", "dense", "hash"] = "auto",
) -> torch.Tensor:
    """(N,) bool: which current points fall in a quantized cell that no base frame occupies.

    ``current_xyz`` (N, 3) and every ``base_xyz[i]`` (N_i, 3) are already in the current ego frame (metres).
    ``point_range`` anchors and bounds the cells; by default the current points' bounding box padded by one
    cell. ``method``: "dense" (occupancy array over the grid), "hash" (``fsd.ops.rpp`` hash table) or "auto"
    (dense up to ``DENSE_MAX_CELLS`` cells). With no base frames every point is residual.
    """
    if len(base_xyz) == 0 or current_xyz.shape[0] == 0:
        return torch.ones(current_xyz.shape[0], dtype=torch.bool, device=current_xyz.device)
    if point_range is None:
        lo_t, hi_t = torch.aminmax(current_xyz[:, :3], dim=0)
        pad = torch.tensor(cell_size, dtype=current_xyz.dtype, device=current_xyz.device)
        lo, hi = (lo_t - pad).tolist(), (hi_t + pad).tolist()
        point_range = (lo[0], lo[1], lo[2], hi[0], hi[1], hi[2])
    if method not in ("auto", "dense", "hash"):
        raise ValueError(f"residual_mask: method must be 'auto', 'dense' or 'hash', got {method!r}")
    if method == "auto":
        method = "dense" if grid_cells(cell_size, point_range) <= DENSE_MAX_CELLS else "hash"
    # Out-of-range current points are dropped (the ops' default policy); the default range has none.
    return residual_points(current_xyz, list(base_xyz), cell_size, point_range, method=method)
