"""``make gpu-check`` (tools/gpu_check.py): what can be checked without a GPU."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import gpu_check  # noqa: E402


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present: the check would run")
def test_without_cuda_it_says_so_and_writes_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    doc = gpu_check.ROOT / "docs" / "benchmarks.md"
    before = doc.read_text()
    assert gpu_check.main([]) == 3
    assert "no CUDA device" in capsys.readouterr().out
    assert doc.read_text() == before


def test_the_synthetic_sweep_is_dense_and_in_range() -> None:
    pts = gpu_check.synthetic_sweep(150_000, ("x", "y", "z", "intensity", "elongation"))
    assert pts.shape == (150_000, 5) and pts.dtype == np.float32
    assert np.abs(pts[:, :2]).max() <= 60.0 and np.isfinite(pts).all()


def test_the_measuring_code_runs_on_cpu(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--device", "cpu", "--points", "1000", "--config", "small", "--repeat", "1", "--no-section"]
    assert gpu_check.main([*args, "--skip-tests"]) == 0
    out = capsys.readouterr().out
    assert "| small | 1000 | float32 |" in out and "| small | 1000 | bfloat16 |" in out
    assert "pure torch ms" in out
