"""The Triton max-pooling kernel (the CUDA path of scatter_amax), checked on CPU under Triton's interpreter
against a per-group loop, and its chunk plan (pure torch) against the groups it splits."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import textwrap

import pytest
import torch

from fsd.ops.scatter import Groups
from fsd.ops.triton_pooling import chunk_plan


@pytest.mark.parametrize("max_rows", [1, 3, 256])
def test_chunk_plan_covers_each_group_in_bounded_chunks(max_rows: int) -> None:
    gen = torch.Generator().manual_seed(max_rows)
    counts = torch.tensor([0, 1, 5, 0, 700, 3, 256, 257])
    ids = torch.repeat_interleave(torch.arange(counts.numel()), counts)
    ids = ids[torch.randperm(ids.numel(), generator=gen)]
    groups = Groups.from_ids(ids, counts.numel())
    plan = chunk_plan(groups, max_rows)
    sizes = plan.ends - plan.starts
    assert bool((sizes >= 1).all()) and bool((sizes <= max_rows).all())
    # the chunks tile [0, N) in order, and each lies inside its group's segment of the sorted order
    assert torch.equal(plan.starts[1:], plan.ends[:-1]) and int(plan.starts[0]) == 0
    assert int(plan.ends[-1]) == ids.numel()
    assert bool((plan.starts >= groups.offsets[plan.group]).all())
    assert bool((plan.ends <= groups.offsets[plan.group + 1]).all())
    per_group = torch.bincount(plan.group, minlength=counts.numel())
    assert torch.equal(per_group, (counts + max_rows - 1) // max_rows)
    assert plan.one_per_group == bool((per_group == 1).all())


def test_chunk_plan_rejects_a_non_positive_chunk() -> None:
    with pytest.raises(ValueError, match="max_rows"):
        chunk_plan(Groups.from_ids(torch.zeros(3, dtype=torch.long)), 0)


_INTERPRETED_CHECKS = textwrap.dedent(
    """
    import numpy as np
    import torch
    from fsd.ops.scatter import Groups, scatter_amax
    from fsd.ops.triton_pooling import triton_amax

    def reference(x, ids, m):
        out = np.zeros((m, x.shape[1]), dtype=np.float32)
        for g in range(m):
            rows = x[ids == g]
            if len(rows):
                out[g] = rows.max(0) if not np.isnan(rows).any() else np.where(
                    np.isnan(rows).any(0), np.nan, rows.max(0))
        return out

    gen = torch.Generator().manual_seed(0)
    for counts, channels, max_rows in [
        ([0, 3, 40, 1, 0, 300, 5], 70, 64),  # empty groups, a split group, two channel blocks
        ([1] * 9, 1, 256),  # one row per group: the partial maxima are the output
        ([17, 0, 33], 130, 8),  # three channel blocks, every group split
    ]:
        counts = torch.tensor(counts)
        m = counts.numel()
        ids = torch.repeat_interleave(torch.arange(m), counts)
        x = torch.randn(ids.numel(), channels, generator=gen)
        if channels > 5 and ids.numel() > 10:
            x[10, 5] = float("nan")
        for shuffled in (False, True):
            perm = torch.randperm(ids.numel(), generator=gen) if shuffled else torch.arange(ids.numel())
            xs, gs = x[perm].contiguous(), ids[perm]
            groups = Groups.from_ids(gs, m)
            out = triton_amax(xs, groups, max_rows=max_rows)
            np.testing.assert_array_equal(out.numpy(), reference(xs.numpy(), gs.numpy(), m))

    # scatter_amax routes CPU inputs to the kernel here (FSD_TRITON_ON_CPU=1): forward and its backward
    counts = torch.tensor([4, 0, 300, 2])
    ids = torch.repeat_interleave(torch.arange(4), counts)
    x = torch.randn(ids.numel(), 20, generator=gen, requires_grad=True)
    groups = Groups.from_ids(ids, 4)
    y = scatter_amax(x, groups)
    np.testing.assert_array_equal(y.detach().numpy(), reference(x.detach().numpy(), ids.numpy(), 4))
    up = torch.randn(4, 20, generator=gen)
    (grad,) = torch.autograd.grad(y, x, up)
    expected = torch.zeros_like(x)
    for g in (0, 2, 3):
        rows = (ids == g).nonzero().flatten()
        arg = x.detach()[rows].argmax(0)
        expected[rows[arg], torch.arange(20)] = up[g]
    assert torch.equal(grad, expected)

    empty = Groups.from_ids(torch.zeros(0, dtype=torch.long), 3)
    assert torch.equal(triton_amax(torch.zeros(0, 4), empty), torch.zeros(3, 4))
    print("ok")
    """
)


@pytest.mark.skipif(importlib.util.find_spec("triton") is None, reason="triton is not installed")
def test_triton_kernel_under_the_interpreter_equals_the_reference() -> None:
    env = dict(os.environ, TRITON_INTERPRET="1", FSD_TRITON_ON_CPU="1", OMP_NUM_THREADS="1")
    env.pop("FSD_DISABLE_TRITON", None)
    done = subprocess.run(
        [sys.executable, "-c", _INTERPRETED_CHECKS], env=env, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stdout + done.stderr


def test_a_failing_kernel_warns_once_and_falls_back(monkeypatch: pytest.MonkeyPatch) -> None:
    from fsd.ops import triton_pooling

    def broken(values: torch.Tensor, groups: Groups) -> torch.Tensor:
        raise OSError("no kernel image for this GPU")

    monkeypatch.setattr(triton_pooling, "use_for", lambda values: True)
    monkeypatch.setattr(triton_pooling, "triton_amax", broken)
    monkeypatch.setattr(triton_pooling, "_failed", [])
    groups = Groups.from_ids(torch.tensor([0, 0, 1]))
    with pytest.warns(UserWarning, match="no kernel image"):
        assert triton_pooling.try_triton_amax(torch.ones(3, 2), groups) is None
    assert not triton_pooling.available()
