"""Shared test fixtures: where the real data lives, and skips with a reason when it does not."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

# On an oversubscribed machine (load above the core count) intra-op threads spin against each other and every
# small torch op gets ~10x slower; one thread per test process is then much faster.
if os.getloadavg()[0] > (os.cpu_count() or 1):
    torch.set_num_threads(1)

SHARED = Path(os.environ.get("FSD_SHARED", Path(__file__).resolve().parents[1].parent / "shared"))
AV2_LOG = SHARED / "data" / "av2" / "val" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"
KITTI_ROOT = SHARED / "data" / "kitti"
WAYMO_FIXTURE = SHARED / "fixtures" / "waymo_metrics"


def _require(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"real data not available: {path} is absent (set FSD_SHARED to the shared/ folder)")
    return path


@pytest.fixture
def av2_log() -> Path:
    return _require(AV2_LOG)


@pytest.fixture
def kitti_root() -> Path:
    return _require(KITTI_ROOT)


@pytest.fixture
def waymo_fixture() -> Path:
    return _require(WAYMO_FIXTURE)


@pytest.fixture
def one_thread_seed0() -> Iterator[None]:
    """One torch thread and torch's seed 0 for the test (model outputs compared to references at 2 threads
    differ in the last bits with the reduction order), restored after."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(old)
