"""``make gpu-check``'s measuring code under the device guard (tests/_device_guard.py): the FSD inference and
training step it times, fp32 and bf16, and its sparse-conv timing keep every input on the model's device, so
its first run on a CUDA machine does not stop at a host/device mix."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch

from _device_guard import DEVICE, DeviceGuard

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import gpu_check  # noqa: E402


@pytest.fixture
def guard(monkeypatch: pytest.MonkeyPatch) -> Iterator[DeviceGuard]:
    # torch.autocast knows real device types only: the guard's stand-in autocasts as the CPU (the
    # computation runs there anyway); what is checked is where the tensors live.
    autocast = torch.autocast

    def on_cpu(device_type: str, *args: Any, **kwargs: Any) -> Any:
        return autocast("cpu" if device_type == DEVICE.type else device_type, *args, **kwargs)

    monkeypatch.setattr(torch, "autocast", on_cpu)
    with DeviceGuard() as g:
        yield g


def test_gpu_check_detector_timing_is_device_correct(guard: DeviceGuard) -> None:
    rows = gpu_check.detector_rows(guard.device, 1000, "small", 1)
    assert [r[2] for r in rows] == ["float32", "bfloat16"] and guard.ops > 0


def test_gpu_check_sparse_conv_timing_is_device_correct(guard: DeviceGuard) -> None:
    rows = gpu_check.sparse_conv_rows(guard.device, 1, (500,))
    assert rows[0][0] == 500 and guard.ops > 0
