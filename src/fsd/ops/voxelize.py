"""Dynamic voxelization: every point keeps its voxel index (no per-voxel point cap, nothing dropped for
capacity).

Used for the sparse encoder's input, for the 0.1 m "pre-voxelization" that averages every point field per
voxel before grouping, and for the voting voxelization of voted centres (``Voxels.counts``: votes per voxel).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from fsd.ops.scatter import Groups, scatter_mean

RangePolicy = Literal["drop", "clamp"]


@dataclass(frozen=True)
class Voxels:
    """Result of :func:`voxelize` for N points and V occupied voxels.

    Attributes:
        coords: (V, 4) int64 ``[b, z, y, x]`` voxel coordinates, sorted lexicographically (unique).
        point2voxel: (N,) int64 voxel of each point, -1 for points dropped by the range policy.
        kept: (N,) bool, points that have a voxel.
        counts: (V,) int64 points per voxel.
        centres: (V, 3) float voxel centres (x, y, z) in metres, dtype of the points.
        means: (V, 3) float mean (x, y, z) of each voxel's points, metres.
        spatial_shape: (nz, ny, nx) grid size.
        batch_size: number of samples B (coords[:, 0] < B).
        voxel_size: (sx, sy, sz) metres.
        point_range: (xmin, ymin, zmin, xmax, ymax, zmax) metres.
    """

    coords: Tensor
    point2voxel: Tensor
    kept: Tensor
    counts: Tensor
    centres: Tensor
    means: Tensor
    spatial_shape: tuple[int, int, int]
    batch_size: int
    voxel_size: tuple[float, float, float]
    point_range: tuple[float, float, float, float, float, float]

    def __len__(self) -> int:
        return int(self.coords.shape[0])

    def groups(self) -> Groups:
        """The grouping of the *kept* points (``points[kept]``) by voxel, for pooling per voxel."""
        return Groups.from_ids(self.point2voxel[self.kept], len(self))


def _floats(value: Sequence[float] | Tensor, n: int, name: str) -> tuple[float, ...]:
    vals = tuple(float(v) for v in (value.tolist() if isinstance(value, Tensor) else value))
    if len(vals) != n:
        raise ValueError(f"voxelize: {name} must have {n} values, got {len(vals)}")
    if not all(torch.isfinite(torch.tensor(vals))):
        raise ValueError(f"voxelize: {name} must be finite, got {vals}")
    return vals


def voxelize(
    points: Tensor,
    batch_idx: Tensor | None,
    voxel_size: Sequence[float] | Tensor,
    point_range: Sequence[float] | Tensor,
    policy: RangePolicy = "drop",
    batch_size: int | None = None,
) -> Voxels:
    """Dynamic voxelization of a flat batch of points.

    Args:
        points: (N, >=3) float; columns 0-2 are x, y, z in metres (further columns are ignored).
        batch_idx: (N,) int64 sample of each point, or None (all sample 0).
        voxel_size: (sx, sy, sz) metres, > 0.
        point_range: (xmin, ymin, zmin, xmax, ymax, zmax) metres; the grid is
            ``round((max - min) / size)`` voxels per axis.
        policy: "drop": points outside ``[min, max)`` get no voxel (``point2voxel = -1``); "clamp": their
            voxel index is clamped to the border voxel (what the official release does).
        batch_size: B (default ``batch_idx.max() + 1``).

    Voxel index per axis is ``floor((p - min) / size)`` computed in the points' dtype.
    """
    if not isinstance(points, Tensor) or not points.is_floating_point():
        raise ValueError(
            f"voxelize: points must be a float tensor, got {getattr(points, 'dtype', type(points))}"
        )
    if points.dim() != 2 or points.shape[1] < 3:
        raise ValueError(f"voxelize: points must be (N, >=3), got shape {tuple(points.shape)}")
    if policy not in ("drop", "clamp"):
        raise ValueError(f"voxelize: policy must be 'drop' or 'clamp', got {policy!r}")
    size = _floats(voxel_size, 3, "voxel_size")
    rng = _floats(point_range, 6, "point_range")
    if min(size) <= 0:
        raise ValueError(f"voxelize: voxel_size must be > 0, got {size}")
    if any(rng[i + 3] <= rng[i] for i in range(3)):
        raise ValueError(f"voxelize: point_range must have max > min per axis, got {rng}")
    n = points.shape[0]
    dev = points.device
    xyz = points[:, :3]
    if n and not bool(torch.isfinite(xyz).all()):
        bad = int(torch.nonzero(~torch.isfinite(xyz).all(1))[0, 0])
        raise ValueError(f"voxelize: points has a non-finite coordinate at row {bad}")
    if batch_idx is None:
        batch_idx = torch.zeros(n, dtype=torch.int64, device=dev)
    if not isinstance(batch_idx, Tensor) or batch_idx.dtype != torch.int64 or batch_idx.shape != (n,):
        raise ValueError(
            f"voxelize: batch_idx must be an int64 tensor of shape ({n},), got "
            f"{getattr(batch_idx, 'dtype', type(batch_idx))} {tuple(getattr(batch_idx, 'shape', ()))}"
        )
    if n and int(batch_idx.min()) < 0:
        raise ValueError(f"voxelize: batch_idx has a negative value {int(batch_idx.min())}")
    b_max = int(batch_idx.max()) + 1 if n else 0
    if batch_size is None:
        batch_size = b_max
    elif b_max > batch_size:
        raise ValueError(f"voxelize: batch_idx value {b_max - 1} out of range for batch_size={batch_size}")
    shape_xyz = [max(1, round((rng[i + 3] - rng[i]) / size[i])) for i in range(3)]
    lo = torch.tensor(rng[:3], dtype=points.dtype, device=dev)
    sz = torch.tensor(size, dtype=points.dtype, device=dev)
    grid = torch.floor((xyz - lo) / sz).to(torch.int64)
    hi = torch.tensor(shape_xyz, dtype=torch.int64, device=dev)
    if policy == "clamp":
        grid = torch.minimum(grid.clamp(min=0), hi - 1)
        kept = torch.ones(n, dtype=torch.bool, device=dev)
    else:
        kept = ((grid >= 0) & (grid < hi)).all(1)
    nx, ny, nz = shape_xyz
    key = ((batch_idx * nz + grid[:, 2]) * ny + grid[:, 1]) * nx + grid[:, 0]
    key_kept = key[kept]
    uniq, inverse, counts = torch.unique(key_kept, return_inverse=True, return_counts=True)
    point2voxel = torch.full((n,), -1, dtype=torch.int64, device=dev)
    point2voxel[kept] = inverse
    x = uniq % nx
    y = (uniq // nx) % ny
    z = (uniq // (nx * ny)) % nz
    b = uniq // (nx * ny * nz)
    coords = torch.stack([b, z, y, x], dim=1)
    centres = lo + (torch.stack([x, y, z], 1).to(points.dtype) + 0.5) * sz
    groups = Groups.from_ids(inverse, int(uniq.numel()))
    means = scatter_mean(xyz if policy == "clamp" else xyz[kept], groups)  # clamp keeps every point
    return Voxels(
        coords=coords,
        point2voxel=point2voxel,
        kept=kept,
        counts=counts,
        centres=centres,
        means=means,
        spatial_shape=(nz, ny, nx),
        batch_size=int(batch_size),
        voxel_size=(size[0], size[1], size[2]),
        point_range=(rng[0], rng[1], rng[2], rng[3], rng[4], rng[5]),
    )


def voxel_mean(values: Tensor, voxels: Voxels) -> Tensor:
    """Average per-point fields per voxel ("pre-voxelization"): values (N, C) for all N points -> (V, C)."""
    if values.shape[0] != voxels.kept.shape[0]:
        raise ValueError(
            f"voxel_mean: values has {values.shape[0]} rows, voxels has {voxels.kept.shape[0]} points"
        )
    return scatter_mean(values[voxels.kept], voxels.groups())


def voxel_downsample(
    points: Tensor,
    batch_idx: Tensor,
    voxel_size: Sequence[float] | Tensor,
    point_range: Sequence[float] | Tensor,
) -> tuple[Tensor, Tensor]:
    """Every channel of the points averaged per voxel (the release's FSD++ input downsampling,
    ``voxel_downsampling_size``): points (N, C) with x, y, z in metres first, inside ``point_range``,
    batch_idx (N,) int64 -> (M, C) one row per occupied voxel of each sample (the mean of all C channels of
    its points) and its (M,) sample, sorted by sample, then voxel z, y, x. Voxel index per axis
    floor((p - min) / size), clamped to the grid as :func:`voxelize`'s "clamp" policy."""
    if points.shape[0] == 0:
        return points, batch_idx
    vox = voxelize(points, batch_idx, voxel_size, point_range, policy="clamp")
    return voxel_mean(points, vox), vox.coords[:, 0].clone()
