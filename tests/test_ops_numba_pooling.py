"""The numba max-pooling kernels (the CPU path of scatter_amax / scatter_max when numba is installed), checked
against a per-group loop in numpy and against the pure-torch path (the kernels switched off)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("numba", reason="numba is not installed (optional: pip install numba)")

from fsd.ops import numba_pooling as nbp  # noqa: E402
from fsd.ops.scatter import Groups, scatter_amax, scatter_max  # noqa: E402


def reference(x: np.ndarray, ids: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-group max (NaN if the group has a NaN, 0 if empty) and first argmax (-1 if empty or NaN)."""
    c = x.shape[1]
    out = np.zeros((m, c), x.dtype)
    arg = np.full((m, c), -1, np.int64)
    for g in range(m):
        rows = np.flatnonzero(ids == g)
        if rows.size == 0:
            continue
        out[g] = x[rows].max(0)  # numpy's max propagates NaN, as torch.amax
        for j in range(c):
            if not np.isnan(out[g, j]):
                arg[g, j] = rows[np.flatnonzero(x[rows, j] == out[g, j])[0]]
    return out, arg


@pytest.fixture
def torch_path() -> Iterator[None]:
    """Run the body with the kernels off (the pure-torch path)."""
    nbp.set_enabled(False)
    try:
        yield
    finally:
        nbp.set_enabled(True)


def draw(n: int, m: int, c: int, seed: int, sort: bool, dtype: torch.dtype = torch.float32) -> tuple:
    gen = torch.Generator().manual_seed(seed)
    ids = torch.randint(0, max(m, 1), (n,), generator=gen) if m else torch.zeros(0, dtype=torch.int64)
    if sort:
        ids = ids.sort().values
    x = torch.randn(n, c, generator=gen, dtype=dtype)
    return x, ids, Groups.from_ids(ids, m)


KERNELS = ("_gather_amax", "_segment_amax", "_scatter_amax")  # the numba entry points of max pooling


@pytest.fixture
def kernel_calls(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """A list that gets one entry per call of a numba max-pooling kernel."""
    calls: list[int] = []
    for name in KERNELS:
        inner = getattr(nbp, name)

        def counted(*args: object, inner: Any = inner) -> int:
            calls.append(1)
            return int(inner(*args))

        monkeypatch.setattr(nbp, name, counted)
    return calls


@pytest.fixture(params=["gather", "one row"])
def kernel(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run the test with the four-row gather kernel (inputs in cache) and with the one-row kernels (segments
    of grouped rows, row scatter of shuffled rows) that larger inputs take."""
    gather = request.param == "gather"
    monkeypatch.setattr(nbp, "_GATHER_MAX_BYTES", 1 << 62 if gather else -1)
    monkeypatch.setattr(nbp, "_GATHER_MIN_ROW_BYTES", 0 if gather else 1 << 62)
    return str(request.param)


def test_kernels_are_available_and_used(kernel_calls: list[int]) -> None:
    assert nbp.available() and nbp.use_for(torch.zeros(2, 2))
    assert not nbp.use_for(torch.zeros(2, 2, dtype=torch.float16))
    calls = kernel_calls
    x, _, groups = draw(20, 4, 3, 0, False)
    scatter_amax(x, groups)
    assert calls == [1]


@pytest.mark.parametrize("sort", [True, False])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize(
    ("n", "m", "c"), [(1, 1, 1), (7, 3, 5), (300, 40, 64), (50, 200, 3), (40, 1, 130), (90, 4, 9), (23, 1, 3)]
)
def test_matches_loop_reference(n: int, m: int, c: int, sort: bool, dtype: torch.dtype, kernel: str) -> None:
    x, ids, groups = draw(n, m, c, n + m + c, sort, dtype)
    want, want_arg = reference(x.numpy(), ids.numpy(), m)
    assert groups.sorted_rows or not sort  # one group, or one row, is sorted either way
    pooled = nbp.numba_amax(x, groups)
    assert pooled.dtype == dtype and pooled.shape == (m, c)
    np.testing.assert_array_equal(pooled.numpy(), want)
    p2, arg = nbp.numba_max_argmax(x, groups)
    np.testing.assert_array_equal(p2.numpy(), want)
    np.testing.assert_array_equal(arg.numpy(), want_arg)


@pytest.mark.parametrize("sort", [True, False])
def test_empty_groups_single_rows_ties_and_infinities(sort: bool, kernel: str) -> None:
    ids = torch.tensor([0, 0, 2, 2, 2, 5, 6, 6])  # groups 1, 3, 4 and 7 empty
    x = torch.tensor(
        [
            [1.0, -np.inf],
            [1.0, -np.inf],
            [-3.0, 2.0],
            [-1.0, 2.0],
            [-2.0, 7.0],
            [4.0, 4.0],
            [np.inf, 0],
            [0, 0],
        ]
    )
    if not sort:
        perm = torch.tensor([5, 2, 7, 0, 3, 6, 1, 4])
        x, ids = x[perm], ids[perm]
    groups = Groups.from_ids(ids, 8)
    want, want_arg = reference(x.numpy(), ids.numpy(), 8)
    np.testing.assert_array_equal(nbp.numba_amax(x, groups).numpy(), want)
    pooled, arg = nbp.numba_max_argmax(x, groups)
    np.testing.assert_array_equal(pooled.numpy(), want)
    np.testing.assert_array_equal(arg.numpy(), want_arg)  # ties: the first row; all -inf: the first row


@pytest.mark.parametrize("sort", [True, False])
def test_nan_propagates_as_in_torch_amax(sort: bool, torch_path: None, kernel: str) -> None:
    x, ids, groups = draw(60, 5, 4, 3, sort)
    x[7, 1] = x[30, 0] = x[31, 0] = float("nan")
    x[59, 3] = float("nan")  # the last row: after every other row of its group
    want_torch = scatter_amax(x, groups)  # the torch path (the fixture switched the kernels off)
    want_arg = scatter_max(x, groups)[1]
    pooled = nbp.numba_amax(x, groups)
    torch.testing.assert_close(pooled, want_torch, equal_nan=True, rtol=0, atol=0)
    for g, j in ((int(ids[7]), 1), (int(ids[30]), 0), (int(ids[59]), 3)):
        assert torch.isnan(pooled[g, j])
    p2, arg = nbp.numba_max_argmax(x, groups)
    torch.testing.assert_close(p2, want_torch, equal_nan=True, rtol=0, atol=0)
    assert torch.equal(arg, want_arg)  # -1 at the NaN maxima


@pytest.mark.parametrize("sort", [True, False])
def test_same_as_torch_path_through_scatter_amax_and_scatter_max(sort: bool) -> None:
    """Forward and backward of the public ops, with the kernels and without (the same backward runs)."""
    x, ids, groups = draw(500, 37, 16, 11, sort)
    x[::3, 2] = 0.5  # ties inside groups: the gradient is shared
    up = torch.randn(37, 16, generator=torch.Generator().manual_seed(1))
    results = []
    for enabled in (True, False):
        nbp.set_enabled(enabled)
        try:
            xa, xb = x.clone().requires_grad_(), x.clone().requires_grad_()
            pooled = scatter_amax(xa, groups)
            pooled.backward(up)
            pm, arg = scatter_max(xb, groups)
            pm.backward(up)
            results.append((pooled.detach(), xa.grad, pm.detach(), arg, xb.grad))
        finally:
            nbp.set_enabled(True)
    for a, b in zip(*results, strict=True):
        assert a is not None and b is not None
        assert torch.equal(a, b)


def test_one_dimensional_and_non_contiguous_values() -> None:
    x, ids, groups = draw(90, 6, 8, 5, False)
    want, want_arg = reference(x.numpy(), ids.numpy(), 6)
    col = x[:, 3]  # (N,) with stride 8
    np.testing.assert_array_equal(nbp.numba_amax(col, groups).numpy(), want[:, 3])
    p1, a1 = nbp.numba_max_argmax(col, groups)
    assert p1.shape == a1.shape == (6,)
    np.testing.assert_array_equal(a1.numpy(), want_arg[:, 3])
    every_other = x[:, ::2]
    np.testing.assert_array_equal(nbp.numba_amax(every_other, groups).numpy(), want[:, ::2])
    np.testing.assert_array_equal(scatter_amax(every_other, groups).numpy(), want[:, ::2])


def test_empty_inputs() -> None:
    none = Groups.from_ids(torch.zeros(0, dtype=torch.int64), 3)
    x = torch.zeros(0, 4)
    assert torch.equal(nbp.numba_amax(x, none), torch.zeros(3, 4))
    pooled, arg = nbp.numba_max_argmax(x, none)
    assert torch.equal(pooled, torch.zeros(3, 4)) and torch.equal(arg, torch.full((3, 4), -1))
    zero_groups = Groups.from_ids(torch.zeros(0, dtype=torch.int64), 0)
    assert nbp.numba_amax(torch.zeros(0, 2), zero_groups).shape == (0, 2)
    x, _, groups = draw(10, 3, 0, 0, False)  # no channels
    assert nbp.numba_amax(x, groups).shape == (3, 0)


def test_bad_input(kernel: str) -> None:
    x, ids, groups = draw(10, 3, 2, 0, False)
    with pytest.raises(ValueError, match="float32 / float64"):
        nbp.numba_amax(x.half(), groups)
    with pytest.raises(ValueError, match="rows"):
        nbp.numba_amax(x[:5], groups)
    # A Groups built by hand with ids (or an order) out of range: the kernels check the indices they use.
    bad = Groups(ids=ids + 5, num_groups=3, order=groups.order, offsets=groups.offsets, counts=groups.counts)
    if kernel == "one row":  # the row scatter reads the ids
        with pytest.raises(ValueError, match="out of range"):
            nbp.numba_amax(x, bad)
    with pytest.raises(ValueError, match="out of range"):
        nbp.numba_max_argmax(x, bad)
    for order in (groups.order + 10, groups.order - 10):  # checked once per Groups, for the gather kernel
        bad_order = Groups(ids=ids, num_groups=3, order=order, offsets=groups.offsets, counts=groups.counts)
        with pytest.raises(ValueError, match="order has rows out of range"):
            nbp.numba_amax(x, bad_order)
    s = groups.sorted()
    bad_offsets = Groups(
        ids=s.ids, num_groups=3, order=s.order, offsets=s.offsets * 2, counts=s.counts, sorted_rows=True
    )
    with pytest.raises(ValueError, match="out of range"):
        nbp.numba_amax(x, bad_offsets)
    bad_sorted_ids = Groups(
        ids=s.ids + 5, num_groups=3, order=s.order, offsets=s.offsets, counts=s.counts, sorted_rows=True
    )
    with pytest.raises(ValueError, match="out of range"):
        nbp.numba_max_argmax(x, bad_sorted_ids)  # the segments are fine, the argmax pass reads the ids
    short_counts = Groups(
        ids=ids, num_groups=3, order=groups.order, offsets=groups.offsets, counts=s.counts[:2]
    )
    with pytest.raises(ValueError, match="counts"):
        nbp.numba_amax(x, short_counts)


def test_a_failing_kernel_warns_once_and_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(*args: object) -> int:
        raise RuntimeError("no kernel here")

    monkeypatch.setattr(nbp, "_failed", [])
    monkeypatch.setattr(nbp, "_active", [True])
    for name in KERNELS:
        monkeypatch.setattr(nbp, name, broken)
    x, ids, groups = draw(40, 5, 3, 2, False)
    want, _ = reference(x.numpy(), ids.numpy(), 5)
    with pytest.warns(UserWarning, match="numba max pooling failed"):
        pooled = scatter_amax(x, groups)
    np.testing.assert_array_equal(pooled.numpy(), want)  # the torch path's answer
    assert not nbp.available()
    np.testing.assert_array_equal(scatter_amax(x, groups).numpy(), want)  # no second warning


def test_environment_switch() -> None:
    code = (
        "import torch\n"
        "from fsd.ops import numba_pooling as nbp\n"
        "from fsd.ops.scatter import Groups, scatter_amax\n"
        "g = Groups.from_ids(torch.tensor([0, 1, 1]), 2)\n"
        "assert not nbp.available() and nbp.numba is None\n"
        "import sys; assert 'numba' not in sys.modules\n"
        "print(scatter_amax(torch.tensor([[1.0], [2.0], [3.0]]), g).flatten().tolist())\n"
    )
    env = {**os.environ, "FSD_DISABLE_NUMBA": "1"}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[1.0, 3.0]"


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 40),
    m=st.integers(0, 7),
    c=st.integers(1, 5),
    sort=st.booleans(),
    wide=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_property_random_sizes(n: int, m: int, c: int, sort: bool, wide: bool, seed: int) -> None:
    if m == 0:
        n = 0  # rows need a group
    x, ids, groups = draw(n, m, c, seed, sort, torch.float64 if wide else torch.float32)
    x = x.round(decimals=0)  # small integers: many ties
    want, want_arg = reference(x.numpy(), ids.numpy(), m)
    np.testing.assert_array_equal(nbp.numba_amax(x, groups).numpy(), want)
    pooled, arg = nbp.numba_max_argmax(x, groups)
    np.testing.assert_array_equal(pooled.numpy(), want)
    np.testing.assert_array_equal(arg.numpy(), want_arg)
    np.testing.assert_array_equal(scatter_amax(x, groups).detach().numpy(), want)


@pytest.mark.parametrize("sort", [True, False])
def test_torch_path_still_matches_with_numba_installed(sort: bool, torch_path: None) -> None:
    """With numba installed tests/test_ops_scatter.py runs the kernels; the pure-torch paths (the block path
    of grouped rows from 4096 rows, the segment kernel, the argmax passes) are checked here."""
    x, ids, groups = draw(20000, 20, 64, 4, sort)
    assert not nbp.available()
    if sort:
        from fsd.ops.scatter import _block_plan

        assert _block_plan(groups) is not None  # the block path runs
    want, want_arg = reference(x.numpy(), ids.numpy(), 20)
    np.testing.assert_array_equal(scatter_amax(x, groups).numpy(), want)
    pooled, arg = scatter_max(x, groups)
    np.testing.assert_array_equal(pooled.numpy(), want)
    np.testing.assert_array_equal(arg.numpy(), want_arg)


def test_large_grouped_rows_take_the_threaded_torch_path(
    monkeypatch: pytest.MonkeyPatch, kernel_calls: list[int]
) -> None:
    """With several torch threads, PyTorch's parallel kernels are faster on large grouped rows."""
    calls = kernel_calls
    monkeypatch.setattr(nbp, "_GROUPED_THREADED_TORCH_FROM", 1000)
    x, ids, groups = draw(200, 7, 8, 3, True)  # 1600 elements, grouped
    _, _, shuffled = draw(200, 7, 8, 3, False)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert not nbp.use_for(x, groups) and nbp.use_for(x, shuffled)
        want, _ = reference(x.numpy(), ids.numpy(), 7)
        np.testing.assert_array_equal(scatter_amax(x, groups).numpy(), want)
        assert calls == []
        torch.set_num_threads(1)
        assert nbp.use_for(x, groups)
        np.testing.assert_array_equal(scatter_amax(x, groups).numpy(), want)
        assert calls == [1]
    finally:
        torch.set_num_threads(threads)
