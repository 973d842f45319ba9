"""Dynamic voxelization vs a numpy reference: coords, point->voxel, centres, means, range policies."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from fsd.ops.voxelize import voxel_mean, voxelize

SIZE = (0.5, 0.5, 1.0)
RANGE = (-4.0, -4.0, -2.0, 4.0, 4.0, 2.0)


def _numpy_reference(p: np.ndarray, b: np.ndarray, policy: str) -> dict[tuple[int, ...], list[int]]:
    """(b, z, y, x) -> the rows in that voxel, one point at a time."""
    lo, size = np.array(RANGE[:3]), np.array(SIZE)
    shape = np.round((np.array(RANGE[3:]) - lo) / size).astype(int)
    vox: dict[tuple[int, ...], list[int]] = {}
    for i, (pt, bi) in enumerate(zip(p, b)):
        g = np.floor((pt - lo) / size).astype(int)
        if policy == "clamp":
            g = np.clip(g, 0, shape - 1)
        elif ((g < 0) | (g >= shape)).any():
            continue
        vox.setdefault((int(bi), int(g[2]), int(g[1]), int(g[0])), []).append(i)
    return vox


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 60), seed=st.integers(0, 2**16), policy=st.sampled_from(["drop", "clamp"]))
def test_matches_numpy(n: int, seed: int, policy: str) -> None:
    rng = np.random.default_rng(seed)
    # float64 points on a coarse lattice so that duplicates and exact borders occur.
    p = np.round(rng.uniform(-5, 5, (n, 3)) * 4) / 4
    b = rng.integers(0, 3, n)
    v = voxelize(torch.from_numpy(p), torch.from_numpy(b), SIZE, RANGE, policy=policy)
    ref = _numpy_reference(p, b, policy)
    keys = sorted(ref)
    assert v.coords.tolist() == [list(k) for k in keys]
    assert v.coords.dtype == torch.int64 and v.point2voxel.dtype == torch.int64
    for vi, k in enumerate(keys):
        rows = ref[k]
        assert sorted(torch.nonzero(v.point2voxel == vi).flatten().tolist()) == rows
        assert int(v.counts[vi]) == len(rows)
        assert np.allclose(v.means[vi].numpy(), p[rows].mean(0))
        xyz = np.array(k[1:][::-1])
        assert np.allclose(v.centres[vi].numpy(), np.array(RANGE[:3]) + (xyz + 0.5) * np.array(SIZE))
    dropped = set(range(n)) - {i for k in keys for i in ref[k]}
    assert set(torch.nonzero(v.point2voxel < 0).flatten().tolist()) == dropped
    assert torch.equal(v.kept, v.point2voxel >= 0)
    assert v.spatial_shape == (4, 16, 16)


def test_voxel_mean_prevoxelization() -> None:
    p = torch.tensor([[0.01, 0.01, 0.0], [0.02, 0.03, 0.0], [0.5, 0.5, 0.5], [9.0, 9.0, 9.0]])
    feats = torch.tensor([[1.0, 10.0], [3.0, 20.0], [5.0, 30.0], [7.0, 40.0]])
    v = voxelize(p, None, (0.1, 0.1, 0.1), (-1, -1, -1, 1, 1, 1), policy="drop")
    assert len(v) == 2 and v.point2voxel.tolist() == [0, 0, 1, -1]
    assert voxel_mean(feats, v).tolist() == [[2.0, 15.0], [5.0, 30.0]]


def test_empty_and_bad_input() -> None:
    v = voxelize(torch.zeros(0, 3), None, SIZE, RANGE)
    assert v.coords.shape == (0, 4) and v.point2voxel.shape == (0,) and v.means.shape == (0, 3)
    with pytest.raises(ValueError, match="non-finite"):
        voxelize(torch.tensor([[0.0, float("nan"), 0.0]]), None, SIZE, RANGE)
    with pytest.raises(ValueError, match="batch_idx"):
        voxelize(torch.zeros(2, 3), torch.zeros(3, dtype=torch.int64), SIZE, RANGE)
    with pytest.raises(ValueError, match="batch_idx"):
        voxelize(torch.zeros(2, 3), torch.zeros(2, dtype=torch.int32), SIZE, RANGE)
    with pytest.raises(ValueError, match="policy"):
        voxelize(torch.zeros(2, 3), None, SIZE, RANGE, policy="wrap")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="voxel_size"):
        voxelize(torch.zeros(2, 3), None, (0.1, 0.0, 0.1), RANGE)
    with pytest.raises(ValueError, match="float"):
        voxelize(torch.zeros(2, 3, dtype=torch.int64), None, SIZE, RANGE)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu() -> None:
    p = torch.rand(2000, 3, dtype=torch.float64) * 10 - 5
    b = torch.randint(0, 2, (2000,))
    cpu = voxelize(p, b, SIZE, RANGE, policy="clamp")
    gpu = voxelize(p.cuda(), b.cuda(), SIZE, RANGE, policy="clamp")
    assert torch.equal(gpu.coords.cpu(), cpu.coords) and torch.equal(gpu.point2voxel.cpu(), cpu.point2voxel)
