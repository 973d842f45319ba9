"""Dynamic pooling over groups vs a per-group python loop, gradcheck, hypothesis properties, bad input."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from fsd.ops.scatter import Groups, broadcast, scatter_amax, scatter_max, scatter_mean, scatter_sum


def _loop_reference(values: torch.Tensor, ids: torch.Tensor, m: int) -> dict[str, torch.Tensor]:
    c = values.shape[1]
    out = {k: torch.zeros(m, c, dtype=values.dtype) for k in ("max", "mean", "sum")}
    arg = torch.full((m, c), -1, dtype=torch.int64)
    for g in range(m):
        rows = torch.nonzero(ids == g).flatten()
        if rows.numel() == 0:
            continue
        v = values[rows]
        out["sum"][g] = v.sum(0)
        out["mean"][g] = v.mean(0)
        out["max"][g] = v.max(0).values
        for ch in range(c):
            # first row attaining the maximum
            arg[g, ch] = rows[torch.nonzero(v[:, ch] == out["max"][g, ch])[0, 0]]
    out["argmax"] = arg
    return out


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(0, 40),
    m=st.integers(1, 8),
    c=st.integers(1, 4),
    seed=st.integers(0, 2**16),
    ties=st.booleans(),
)
def test_matches_loop_reference(n: int, m: int, c: int, seed: int, ties: bool) -> None:
    g = torch.Generator().manual_seed(seed)
    ids = torch.randint(0, m, (n,), generator=g)
    values = torch.randn(n, c, generator=g, dtype=torch.float64)
    if ties:
        values = values.round()  # many equal values: argmax must be the first row
    groups = Groups.from_ids(ids, m)
    ref = _loop_reference(values, ids, m)
    pooled, arg = scatter_max(values, groups)
    assert torch.equal(pooled, ref["max"])
    assert torch.equal(arg, ref["argmax"])
    assert torch.equal(scatter_amax(values, groups), ref["max"])
    assert torch.allclose(scatter_sum(values, groups), ref["sum"])
    assert torch.allclose(scatter_mean(values, groups), ref["mean"])
    assert torch.equal(broadcast(pooled, groups), pooled[ids])
    # the grouping itself
    assert torch.equal(groups.counts, torch.bincount(ids, minlength=m))
    assert torch.equal(ids[groups.order], torch.sort(ids, stable=True).values)
    assert int(groups.offsets[-1]) == n
    assert torch.equal(groups.order[groups.inverse], torch.arange(n))


@settings(max_examples=30, deadline=None)
@given(n=st.integers(0, 40), m=st.integers(1, 8), c=st.integers(1, 4), seed=st.integers(0, 2**16))
def test_grouped_rows_pool_the_same(n: int, m: int, c: int, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    ids = torch.randint(0, m, (n,), generator=g)
    values = torch.randn(n, c, generator=g, dtype=torch.float64)
    groups = Groups.from_ids(ids, m)
    (sv, sid) = groups.sort_rows(values, ids)
    sg = groups.sorted()
    assert sg.sorted_rows and torch.equal(sg.ids, sid) and torch.equal(sg.order, torch.arange(n))
    assert Groups.from_ids(sid, m).sorted_rows  # detected from the ids alone
    assert torch.equal(groups.unsort_rows(sv), values)
    assert torch.equal(scatter_amax(sv, sg), scatter_amax(values, groups))
    assert torch.equal(scatter_max(sv, sg)[0], scatter_max(values, groups)[0])
    # argmax rows index the grouped rows: map them back through the order
    arg_sorted = scatter_max(sv, sg)[1]
    arg = scatter_max(values, groups)[1]
    if n:
        assert torch.equal(torch.where(arg_sorted >= 0, groups.order[arg_sorted.clamp(min=0)], -1), arg)
    assert torch.allclose(scatter_mean(sv, sg), scatter_mean(values, groups))
    assert torch.equal(
        sg.broadcast(scatter_amax(sv, sg)),
        groups.sort_rows(groups.broadcast(scatter_amax(values, groups)))[0],
    )


def test_sort_rows_is_differentiable_and_checks_lengths() -> None:
    ids = torch.tensor([2, 0, 1, 0])
    groups = Groups.from_ids(ids, 3)
    assert not groups.sorted_rows
    x = torch.randn(4, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: scatter_amax(groups.sort_rows(v)[0], groups.sorted()), (x,))
    assert torch.autograd.gradcheck(lambda v: groups.unsort_rows(groups.sort_rows(v)[0] * 2), (x,))
    with pytest.raises(ValueError, match="rows"):
        groups.sort_rows(torch.zeros(3, 2))
    with pytest.raises(ValueError, match="rows"):
        groups.unsort_rows(torch.zeros(5))


def test_sum_and_mean_of_one_dimensional_values() -> None:
    ids = torch.tensor([1, 1, 3, 0])
    groups = Groups.from_ids(ids, 5)
    v = torch.tensor([1.0, 2.0, 4.0, 8.0], dtype=torch.float64, requires_grad=True)
    assert scatter_sum(v, groups).tolist() == [8.0, 3.0, 0.0, 4.0, 0.0]
    assert scatter_mean(v, groups).tolist() == [8.0, 1.5, 0.0, 4.0, 0.0]
    assert torch.autograd.gradcheck(lambda t: scatter_mean(t, groups), (v,))


def test_gradcheck_double() -> None:
    torch.manual_seed(0)
    ids = torch.tensor([0, 2, 2, 0, 1, 2, 4])  # group 3 empty
    groups = Groups.from_ids(ids, 5)
    x = torch.randn(7, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: scatter_max(v, groups)[0], (x,))
    assert torch.autograd.gradcheck(lambda v: scatter_amax(v, groups), (x,))
    assert torch.autograd.gradcheck(lambda v: scatter_mean(v, groups), (x,))
    assert torch.autograd.gradcheck(lambda v: scatter_sum(v, groups), (x,))
    assert torch.autograd.gradcheck(lambda v: broadcast(scatter_max(v, groups)[0], groups), (x,))


def test_amax_gradient_when_the_maximum_is_zero() -> None:
    # PyTorch's scatter_reduce backward counts a zero output start as a tied maximum: the whole gradient
    # must still reach the row attaining a maximum of exactly 0 (common after ReLU).
    ids = torch.tensor([0, 0, 2])
    x = torch.tensor([[0.0, -1.0], [-2.0, -3.0], [0.0, 0.0]], requires_grad=True)
    pooled = scatter_amax(x, Groups.from_ids(ids, 3))  # group 1 empty
    assert pooled.tolist() == [[0.0, -1.0], [0.0, 0.0], [0.0, 0.0]]
    pooled.sum().backward()
    assert torch.equal(x.grad, torch.tensor([[1.0, 1.0], [0.0, 0.0], [1.0, 1.0]]))
    with torch.no_grad():  # the no-gradient path: no zero fill when every group has a row
        full = Groups.from_ids(torch.tensor([1, 0, 1]))
        assert full.all_nonempty
        assert scatter_amax(x, full).tolist() == [[-2.0, -3.0], [0.0, 0.0]]


def test_max_gradient_goes_to_argmax_row() -> None:
    ids = torch.tensor([0, 0, 1])
    x = torch.tensor([[1.0, 5.0], [3.0, 2.0], [7.0, 7.0]], requires_grad=True)
    pooled, arg = scatter_max(x, Groups.from_ids(ids, 3))
    pooled.sum().backward()
    assert torch.equal(arg, torch.tensor([[1, 0], [2, 2], [-1, -1]]))
    assert torch.equal(x.grad, torch.tensor([[0.0, 1.0], [1.0, 0.0], [1.0, 1.0]]))


def test_one_dimensional_values_and_single_element() -> None:
    groups = Groups.from_ids(torch.tensor([0]))
    v = torch.tensor([2.5])
    assert scatter_max(v, groups)[0].tolist() == [2.5]
    assert scatter_mean(v, groups).tolist() == [2.5]


def test_empty() -> None:
    groups = Groups.from_ids(torch.zeros(0, dtype=torch.int64), 3)
    v = torch.zeros(0, 4)
    pooled, arg = scatter_max(v, groups)
    assert pooled.shape == (3, 4) and bool((pooled == 0).all()) and bool((arg == -1).all())
    assert scatter_mean(v, groups).shape == (3, 4)
    assert scatter_amax(v, groups).shape == (3, 4)
    assert Groups.from_ids(torch.zeros(0, dtype=torch.int64)).num_groups == 0


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="int64"):
        Groups.from_ids(torch.tensor([0, 1], dtype=torch.int32))
    with pytest.raises(ValueError, match="out of range"):
        Groups.from_ids(torch.tensor([0, 3]), 3)
    with pytest.raises(ValueError, match="negative"):
        Groups.from_ids(torch.tensor([0, -1]))
    groups = Groups.from_ids(torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="rows"):
        scatter_max(torch.zeros(3, 2), groups)
    with pytest.raises(ValueError, match="floating"):
        scatter_sum(torch.zeros(2, 2, dtype=torch.int64), groups)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu() -> None:
    torch.manual_seed(0)
    ids = torch.randint(0, 50, (5000,))
    x = torch.randn(5000, 16)
    g_cpu, g_gpu = Groups.from_ids(ids, 60), Groups.from_ids(ids.cuda(), 60)
    for fn in (scatter_amax, scatter_mean, scatter_sum):
        assert torch.allclose(fn(x.cuda(), g_gpu).cpu(), fn(x, g_cpu))
    pooled, arg = scatter_max(x.cuda(), g_gpu)
    assert torch.equal(arg.cpu(), scatter_max(x, g_cpu)[1])


# ---------------------------------------------------------------- grouped rows: the sorted-segment block path
def _segment_max_reference(values: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    return _segment_argmax_reference(values, counts)[0]


def _segment_argmax_reference(
    values: torch.Tensor, counts: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Max and first row attaining it (-1 for empty groups) of each contiguous segment."""
    out = torch.zeros(counts.numel(), *values.shape[1:], dtype=values.dtype)
    arg = torch.full(out.shape, -1, dtype=torch.int64)
    start = 0
    for g, k in enumerate(counts.tolist()):
        if k:
            seg = values[start : start + k]
            out[g] = seg.amax(0)
            arg[g] = start + (seg == out[g]).to(torch.int64).argmax(0)  # argmax: the first maximal row
        start += k
    return out, arg


@pytest.mark.parametrize(
    ("sizes", "c", "ties"),
    [
        ("balanced", 64, False),
        ("imbalanced", 64, True),
        ("with_empty", 16, False),
        ("equal", 64, True),  # one block per group: the block maxima are the output
        ("balanced", 3, True),
        ("balanced", 200, False),  # wide rows take the segment kernel
    ],
)
def test_grouped_rows_block_path_matches_reference(sizes: str, c: int, ties: bool) -> None:
    import fsd.ops.scatter as sc

    g = torch.Generator().manual_seed(c)
    m = 60
    if sizes == "equal":
        counts = torch.full((m,), 96)
    else:
        counts = torch.randint(80, 300, (m,), generator=g)
        if sizes == "imbalanced":
            counts[::7] *= 10
        if sizes == "with_empty":
            counts[[0, 5, 59]] = 0
    ids = torch.repeat_interleave(torch.arange(m), counts)
    values = torch.randn(ids.numel(), c, generator=g, dtype=torch.float64)
    if ties:
        values = (values * 2).round()
    groups = Groups.from_ids(ids, m)
    assert groups.sorted_rows
    plan = sc._block_plan(groups)
    assert plan is not None  # used for c <= _BLOCK_MAX_CHANNELS; wider rows take the segment kernel
    if sizes == "equal":
        assert plan is not None and plan.identity
    ref, ref_arg = _segment_argmax_reference(values, counts)
    assert torch.equal(scatter_amax(values, groups), ref)
    pooled, arg = scatter_max(values, groups)
    assert torch.equal(pooled, ref) and torch.equal(arg, ref_arg)
    # with autograd: the same values, and PyTorch's gradient rule (ties share it evenly)
    x = values.clone().requires_grad_()
    x_ref = values.clone().requires_grad_()
    up = torch.randn(m, c, generator=g, dtype=torch.float64)
    out = scatter_amax(x, groups)
    assert torch.equal(out, ref)
    out.backward(up)
    start = torch.full((m, c), float("nan"), dtype=torch.float64)
    idx = ids[:, None].expand(-1, c)
    ref_out = start.scatter_reduce(0, idx, x_ref, "amax", include_self=False)
    ref_out.backward(up)
    assert torch.allclose(x.grad, x_ref.grad, rtol=1e-12, atol=0)


@settings(max_examples=40, deadline=None)
@given(
    counts=st.lists(st.integers(0, 12), min_size=1, max_size=10),
    c=st.integers(1, 3),
    seed=st.integers(0, 2**16),
    ties=st.booleans(),
)
def test_block_path_on_small_inputs(counts: list[int], c: int, seed: int, ties: bool) -> None:
    # Force the block path (blocks of 2 and 4 rows, any share of edge rows) on tiny inputs.
    import fsd.ops.scatter as sc

    old = (sc._BLOCK_SIZES, sc._BLOCK_MIN_ROWS, sc._BLOCK_MAX_EDGE)
    sc._BLOCK_SIZES, sc._BLOCK_MIN_ROWS, sc._BLOCK_MAX_EDGE = {4: 1.0, 2: 1.1}, 1, 1.0
    try:
        cnt = torch.tensor(counts)
        ids = torch.repeat_interleave(torch.arange(len(counts)), cnt)
        g = torch.Generator().manual_seed(seed)
        values = torch.randn(ids.numel(), c, generator=g, dtype=torch.float64)
        if ties:
            values = values.round()
        groups = Groups.from_ids(ids, len(counts))
        if ids.numel() >= 2:
            assert sc._block_plan(groups) is not None
        ref, ref_arg = _segment_argmax_reference(values, cnt)
        assert torch.equal(scatter_amax(values, groups), ref)
        pooled, arg = scatter_max(values, groups)
        assert torch.equal(pooled, ref) and torch.equal(arg, ref_arg)
        if ids.numel() and not ties:
            x = values.clone().requires_grad_()
            assert torch.autograd.gradcheck(lambda v: scatter_amax(v, groups), (x,))
    finally:
        sc._BLOCK_SIZES, sc._BLOCK_MIN_ROWS, sc._BLOCK_MAX_EDGE = old


def test_amax_gradient_with_ties_is_shared() -> None:
    ids = torch.tensor([0, 0, 0, 1, 1])
    x = torch.tensor([[2.0], [2.0], [1.0], [0.0], [0.0]], requires_grad=True)
    scatter_amax(x, Groups.from_ids(ids, 2)).sum().backward()
    assert x.grad.flatten().tolist() == [0.5, 0.5, 0.0, 0.5, 0.5]


@pytest.mark.parametrize("chunk", [1, 5, 64])
def test_argmax_in_row_chunks(monkeypatch: pytest.MonkeyPatch, chunk: int) -> None:
    # The argmax pass runs chunk by chunk of rows; tiny chunks split groups and channels across many of them.
    import fsd.ops.scatter as sc

    monkeypatch.setattr(sc, "_ARGMAX_CHUNK_ELEMS", chunk)
    g = torch.Generator().manual_seed(chunk)
    for n, m, c in ((0, 3, 2), (1, 1, 1), (37, 6, 3), (50, 4, 1)):
        ids = torch.randint(0, m, (n,), generator=g)
        values = torch.randn(n, c, generator=g, dtype=torch.float64).round()  # ties: first row wins
        ref = _loop_reference(values, ids, m)
        for v, grp in ((values, Groups.from_ids(ids, m)), (values[:, 0], Groups.from_ids(ids, m))):
            pooled, arg = scatter_max(v, grp)
            want = ref["argmax"] if v.dim() == 2 else ref["argmax"][:, 0]
            assert torch.equal(arg, want)
        sv, sid = Groups.from_ids(ids, m).sort_rows(values, ids)
        pooled, arg = scatter_max(sv, Groups.from_ids(sid, m))
        assert torch.equal(pooled, ref["max"])


@pytest.mark.parametrize("ties", [False, True])
def test_chunked_amax_backward(monkeypatch: pytest.MonkeyPatch, ties: bool) -> None:
    # The CPU backward of large inputs runs in row chunks; force it on a small input with tiny chunks.
    import fsd.ops.scatter as sc

    monkeypatch.setattr(sc, "_BACKWARD_CHUNKED_FROM", 1)
    monkeypatch.setattr(sc, "_ARGMAX_CHUNK_ELEMS", 64)
    g = torch.Generator().manual_seed(int(ties))
    m, n, c = 7, 300, 32
    for ids in (
        torch.randint(0, m, (n,), generator=g),
        torch.sort(torch.randint(0, m - 1, (n,), generator=g))[0],
    ):
        values = torch.randn(n, c, generator=g, dtype=torch.float64)
        if ties:
            values = values.round()
        x = values.clone().requires_grad_()
        x_ref = values.clone().requires_grad_()
        up = torch.randn(m, c, generator=g, dtype=torch.float64)
        scatter_amax(x, Groups.from_ids(ids, m)).backward(up)
        start = torch.full((m, c), float("nan"), dtype=torch.float64)
        start.scatter_reduce(0, ids[:, None].expand(-1, c), x_ref, "amax", include_self=False).backward(up)
        assert torch.allclose(x.grad, x_ref.grad, rtol=1e-12, atol=0)
