"""Connected components vs scipy (cKDTree.query_pairs + csgraph.connected_components), compared as
partitions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.feather as feather
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components
from scipy.spatial import cKDTree

import fsd.ops.ccl as ccl
from fsd.ops.ccl import components_from_edges, connected_components, radius_pairs


def canonical(labels: np.ndarray) -> np.ndarray:
    """Relabel 0..K-1 by order of first appearance, so equal partitions give equal arrays."""
    uniq, first, inv = np.unique(labels, return_index=True, return_inverse=True)
    rank = np.empty(len(uniq), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(uniq))
    return rank[inv.reshape(-1)]


def scipy_reference(p: np.ndarray, radius: float, group: np.ndarray | None = None) -> np.ndarray:
    n = len(p)
    pairs = cKDTree(p).query_pairs(radius, output_type="ndarray")
    if group is not None and len(pairs):
        pairs = pairs[group[pairs[:, 0]] == group[pairs[:, 1]]]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return canonical(scipy_components(graph, directed=False)[1])


def check(p: np.ndarray, radius: float, **ids: np.ndarray) -> None:
    group = None
    if ids:
        group = np.zeros(len(p), dtype=np.int64)
        for v in ids.values():
            group = group * 1000 + v
    ref = scipy_reference(p, radius, group)
    got = connected_components(
        torch.from_numpy(p), radius, **{k: torch.from_numpy(v) for k, v in ids.items()}
    )
    assert got.dtype == torch.int64
    assert np.array_equal(got.numpy(), ref)  # already first-appearance order
    assert np.array_equal(canonical(got.numpy()), ref)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(0, 80),
    dim=st.sampled_from([2, 3]),
    radius=st.sampled_from([0.0, 0.05, 0.3, 1.0, 2.5]),
    seed=st.integers(0, 2**16),
    lattice=st.booleans(),
)
def test_random_small(n: int, dim: int, radius: float, seed: int, lattice: bool) -> None:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-3, 3, (n, dim))
    if lattice:
        p = np.round(p * 4) / 4  # duplicates and pairs at exactly the radius
    check(p, radius)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("radius", [0.1, 0.6])
def test_clustered(dim: int, radius: float) -> None:
    rng = np.random.default_rng(dim * 10 + int(radius * 10))
    n = 8000
    centres = rng.uniform(-40, 40, (n // 60, dim))
    p = centres[rng.integers(0, len(centres), n)] + rng.normal(0, 0.4, (n, dim))
    p = np.concatenate([p, rng.uniform(-40, 40, (1000, dim))])  # background
    check(p, radius)


@pytest.fixture
def every_stage(monkeypatch: pytest.MonkeyPatch) -> None:
    """Send every undecided cell pair through the box, extreme-point and batched point stages (by default
    small inputs go straight to the point checks)."""
    monkeypatch.setattr(ccl, "_FEW_POINT_PAIRS", 0)
    monkeypatch.setattr(ccl, "_FIRST_BATCH", 4)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("radius", [0.1, 0.6])
def test_clustered_every_stage(every_stage: None, dim: int, radius: float) -> None:
    rng = np.random.default_rng(dim * 10 + int(radius * 10) + 7)
    n = 4000
    centres = rng.uniform(-20, 20, (n // 60, dim))
    p = centres[rng.integers(0, len(centres), n)] + rng.normal(0, 0.4, (n, dim))
    p = np.concatenate([p, rng.uniform(-20, 20, (500, dim))])
    check(p, radius)
    lattice = np.round(rng.uniform(-3, 3, (600, dim)) * 4) / 4  # pairs at exactly the radius
    check(lattice, 0.5)
    check(lattice, 0.25 * 5**0.5)


@pytest.mark.parametrize("offset", [1e4, 1e7])
def test_far_from_origin(offset: float) -> None:
    # Large coordinates: the float32 first-point test shrinks its threshold by the rounding (1e4), or is
    # skipped for float64 (1e7, where float32 cannot resolve the radius).
    rng = np.random.default_rng(6)
    p = offset + np.round(rng.uniform(0, 4, (3000, 2)) * 8) / 8
    check(p, 0.25)
    check(np.concatenate([p, offset + rng.uniform(0, 4, (1000, 2))]), 0.1)


def test_sparse_grids_fall_back_to_searches() -> None:
    rng = np.random.default_rng(7)
    # Tall, nearly empty columns (the per-row tables would be mostly empty): binary searches over keys.
    xy = rng.uniform(0, 3, (400, 2))
    z = np.where(rng.random(400) < 0.5, 0.0, 600.0) + rng.normal(0, 0.05, 400)
    check(np.c_[xy, z], 0.12)
    # A wide, sparse grid (more grid rows than a dense row table allows): rows found by binary search.
    p = rng.uniform(0, 3000, (300, 3))
    p = np.concatenate([p, p[:100] + rng.normal(0, 0.05, (100, 3))])
    check(p, 0.1)


def test_uniform_random_3d() -> None:
    rng = np.random.default_rng(1)
    check(rng.uniform(0, 20, (10000, 3)), 0.5)


def test_never_across_batch_or_class() -> None:
    rng = np.random.default_rng(2)
    p = rng.uniform(0, 5, (3000, 2))
    b = rng.integers(0, 2, 3000)
    c = rng.integers(0, 3, 3000)
    check(p, 0.2, batch_idx=b, class_idx=c)
    check(p, 0.2, batch_idx=b)
    same = np.zeros((4, 2))
    got = connected_components(torch.from_numpy(same), 1.0, class_idx=torch.tensor([0, 1, 0, 1]))
    assert got.tolist() == [0, 1, 0, 1]


@pytest.mark.parametrize(("dim", "radius"), [(2, 0.05), (2, 0.15), (3, 0.2), (3, 0.4)])
def test_real_av2_sweep(av2_log: Path, dim: int, radius: float) -> None:
    sweep = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0]
    table = feather.read_table(sweep, columns=["x", "y", "z"])
    p = np.stack([table[c].to_numpy().astype(np.float64) for c in "xyz"], 1)[:, :dim]
    assert len(p) > 90000
    check(p, radius)


def test_float32_points_compare_in_float64() -> None:
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 10, (2000, 2)).astype(np.float32)
    got = connected_components(torch.from_numpy(p), 0.2)
    assert np.array_equal(got.numpy(), scipy_reference(p.astype(np.float64), 0.2))


def test_pairs_and_edges_helpers() -> None:
    rng = np.random.default_rng(4)
    p = rng.uniform(0, 10, (500, 3))
    i, j = radius_pairs(torch.from_numpy(p), 1.0)
    ref = {tuple(x) for x in cKDTree(p).query_pairs(1.0, output_type="ndarray").tolist()}
    assert set(zip(i.tolist(), j.tolist())) == ref
    assert components_from_edges(4, torch.tensor([3, 1]), torch.tensor([1, 3])).tolist() == [0, 1, 2, 1]


def test_empty_single_and_bad_input() -> None:
    assert connected_components(torch.zeros(0, 2), 1.0).shape == (0,)
    assert connected_components(torch.zeros(1, 3), 1.0).tolist() == [0]
    with pytest.raises(ValueError, match="non-finite"):
        connected_components(torch.tensor([[0.0, float("inf")]]), 1.0)
    with pytest.raises(ValueError, match="radius"):
        connected_components(torch.zeros(2, 2), -1.0)
    with pytest.raises(ValueError, match=r"\(N, 2\) or \(N, 3\)"):
        connected_components(torch.zeros(2, 4), 1.0)
    with pytest.raises(ValueError, match="batch_idx"):
        connected_components(torch.zeros(2, 2), 1.0, batch_idx=torch.zeros(3, dtype=torch.int64))
    with pytest.raises(ValueError, match="class_idx"):
        connected_components(torch.zeros(2, 2), 1.0, class_idx=torch.zeros(2, dtype=torch.float32))
    with pytest.raises(ValueError, match="float"):
        connected_components(torch.zeros(2, 2, dtype=torch.int64), 1.0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_scipy() -> None:
    rng = np.random.default_rng(5)
    for dim in (2, 3):
        p = rng.uniform(0, 20, (20000, dim))
        got = connected_components(torch.from_numpy(p).cuda(), 0.3)
        assert np.array_equal(got.cpu().numpy(), scipy_reference(p, 0.3))
