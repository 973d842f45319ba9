"""Deterministic kernels: ``torch.use_deterministic_algorithms`` switched on for a span and restored after.

Training turns it on with ``train.deterministic`` (default: on for CPU); CPU inference turns it on in
:meth:`fsd.models.fsd.FSD.predict` (and ``predict_with_intermediates``), so that a prediction repeats
exactly at any thread count.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import torch


def deterministic_algorithms(on: bool) -> Callable[[], None]:
    """Switch ``torch.use_deterministic_algorithms``; returns the function restoring the previous setting.

    Without it, two CPU runs with two or more threads differ from the second step (a kernel whose parallel
    reduction order varies). Uninitialised memory is not filled with NaN (what deterministic mode does by
    default): fsd never reads it, and the fills cost time on every allocation.
    """
    import torch.utils.deterministic as det

    fill = "fill_uninitialized_memory"  # a module property torch's stubs do not declare
    before = (torch.are_deterministic_algorithms_enabled(), bool(getattr(det, fill)))
    if on and torch.cuda.is_available():
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # cuBLAS's condition for determinism
    torch.use_deterministic_algorithms(on)
    setattr(det, fill, False)

    def restore() -> None:
        torch.use_deterministic_algorithms(before[0])
        setattr(det, fill, before[1])

    return restore


@contextmanager
def deterministic_on_cpu(device: torch.device) -> Iterator[None]:
    """Deterministic kernels for the span when ``device`` is a CPU (with two or more threads a prediction
    otherwise differs from call to call: 10 of 15 repeats on a demo sweep, about 1e-4 AP over the demo's 60
    held-out sweeps; the cost was ~6 % of the CPU prediction time); elsewhere nothing changes."""
    if device.type != "cpu":
        yield
        return
    restore = deterministic_algorithms(True)
    try:
        yield
    finally:
        restore()
