"""Residual point probing vs a set difference on packed keys (np.isin) and vs a KD-tree on cell
coordinates."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from fsd.ops.rpp import (
    bitset_build,
    bitset_contains,
    build_hash_table,
    cell_keys,
    hash_contains,
    residual_points,
    residual_points_with_info,
)

CELL = (0.25, 0.25, 0.4)
RANGE = (-10.0, -10.0, -2.0, 10.0, 10.0, 4.0)


def set_difference(cur: torch.Tensor, base: list[torch.Tensor], outside: str = "drop") -> np.ndarray:
    key, ok = cell_keys(cur, CELL, RANGE)
    base_keys = np.concatenate(
        [cell_keys(b, CELL, RANGE)[0].numpy() for b in base] or [np.zeros(0, np.int64)]
    )
    base_keys = base_keys[base_keys >= 0]
    keep = ~np.isin(key.numpy(), base_keys)
    return np.where(ok.numpy(), keep, outside == "keep")


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(0, 300),
    frames=st.integers(0, 4),
    seed=st.integers(0, 2**16),
    method=st.sampled_from(["hash", "bitset", "dense"]),
    outside=st.sampled_from(["drop", "keep"]),
    load=st.sampled_from([0.3, 0.5, 0.9]),
)
def test_equals_set_difference(
    n: int, frames: int, seed: int, method: str, outside: str, load: float
) -> None:
    rng = np.random.default_rng(seed)
    world = rng.uniform(-11, 11, (400, 3)) * np.array([1, 1, 0.3])
    cur = torch.from_numpy(world[rng.integers(0, 400, n)] + rng.normal(0, 0.1, (n, 3))).float()
    base = [torch.from_numpy(world[rng.integers(0, 400, 200)]).float() for _ in range(frames)]
    keep = residual_points(cur, base, CELL, RANGE, load_factor=load, method=method, outside=outside)  # type: ignore[arg-type]
    assert keep.dtype == torch.bool and keep.shape == (n,)
    assert np.array_equal(keep.numpy(), set_difference(cur, base, outside))


def test_realistic_frames_match_reference_and_kdtree() -> None:
    rng = np.random.default_rng(0)
    world = np.c_[rng.uniform(-10, 10, (20000, 2)), rng.normal(-1.5, 0.1, 20000)]

    def frame(shift: float) -> torch.Tensor:
        p = world[rng.integers(0, len(world), 20000)] + rng.normal(0, 0.05, (20000, 3))
        p[:, 0] += shift
        return torch.from_numpy(p).float()

    cur, base = frame(0.0), [frame(-0.3 * k) for k in range(1, 6)]
    keep, info = residual_points_with_info(cur, base, CELL, RANGE)
    ref = set_difference(cur, base)
    assert np.array_equal(keep.numpy(), ref)
    assert 0 < ref.sum() < len(ref)

    # KD-tree on integer cell coordinates (what a ball query on quantized points does): identical output.
    def cells(p: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        key, ok = cell_keys(p, CELL, RANGE)
        k = key.numpy()
        nz, ny = 15, 80
        return np.stack([k // (ny * nz), (k // nz) % ny, k % nz], 1).astype(np.float64), ok.numpy()

    base_cells = np.concatenate([c[o] for c, o in map(cells, base)])
    cur_cells, cur_ok = cells(cur)
    dist, _ = cKDTree(base_cells).query(cur_cells, k=1, distance_upper_bound=0.5)
    assert np.array_equal(keep.numpy(), cur_ok & ~(dist < 0.5))
    # The table is sized from the data: slots = next power of two >= keys / load factor.
    n_keys = sum(int(cell_keys(b, CELL, RANGE)[1].sum()) for b in base)
    assert info.num_slots == 1 << int(np.ceil(np.log2(n_keys / 0.5)))
    assert info.memory_bytes == info.num_slots * 4  # int32 slots: every key fits
    bits = residual_points_with_info(cur, base, CELL, RANGE, method="bitset")[1]
    assert bits.memory_bytes == (80 * 80 * 15 + 63) // 64 * 8 and bits.num_base_keys == info.num_base_keys


def test_hash_table_collisions_and_large_keys() -> None:
    # Many colliding keys in a tiny table, duplicates, and keys beyond int32 (int64 slots).
    keys = torch.tensor([5, 5, 13, 21, 29, 37, 2**40, 2**40 + 8, 0])
    table = build_hash_table(keys, load_factor=0.9)
    assert table.slots.dtype == torch.int64 and table.num_keys == 8
    q = torch.tensor([0, 5, 13, 21, 29, 37, 2**40, 2**40 + 8, 1, 45, 2**40 + 1])
    assert hash_contains(table, q).tolist() == [True] * 8 + [False] * 3
    small = build_hash_table(torch.arange(1000) * 1024)
    assert small.slots.dtype == torch.int32 and small.load_factor <= 0.5
    assert hash_contains(small, torch.tensor([0, 1024, 1023, 2**33])).tolist() == [True, True, False, False]
    words = bitset_build(torch.tensor([0, 63, 64, 127, 63]), 130)
    assert bitset_contains(words, torch.arange(130)).nonzero().flatten().tolist() == [0, 63, 64, 127]


def test_empty_and_bad_input() -> None:
    assert residual_points(torch.zeros(0, 3), [], CELL, RANGE).shape == (0,)
    assert residual_points(torch.zeros(2, 3), [], CELL, RANGE).tolist() == [True, True]
    assert residual_points(torch.zeros(2, 3), [torch.zeros(0, 3)], CELL, RANGE).tolist() == [True, True]
    with pytest.raises(ValueError, match="non-finite"):
        residual_points(torch.tensor([[0.0, float("nan"), 0.0]]), [], CELL, RANGE)
    with pytest.raises(ValueError, match="cell_size"):
        residual_points(torch.zeros(1, 3), [], (0.25, 0.0, 0.4), RANGE)
    with pytest.raises(ValueError, match="point_range"):
        residual_points(torch.zeros(1, 3), [], CELL, (0, 0, 0, -1, 1, 1))
    with pytest.raises(ValueError, match="float"):
        residual_points(torch.zeros(1, 3, dtype=torch.int64), [], CELL, RANGE)
    with pytest.raises(ValueError, match="load_factor"):
        residual_points(torch.zeros(1, 3), [torch.zeros(1, 3)], CELL, RANGE, load_factor=1.5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_reference() -> None:
    rng = np.random.default_rng(6)
    cur = torch.from_numpy(rng.uniform(-11, 11, (5000, 3))).float()
    base = [torch.from_numpy(rng.uniform(-11, 11, (5000, 3))).float() for _ in range(3)]
    for method in ("hash", "bitset"):
        keep = residual_points(cur.cuda(), [b.cuda() for b in base], CELL, RANGE, method=method)  # type: ignore[arg-type]
        assert np.array_equal(keep.cpu().numpy(), set_difference(cur, base))
