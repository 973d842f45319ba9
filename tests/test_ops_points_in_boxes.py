"""Points in rotated boxes vs a numpy reference and AV2's own num_interior_pts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.feather as feather
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import fsd.ops.points_in_boxes as pib
from fsd.ops.points_in_boxes import points_in_boxes_first, points_in_boxes_mask, points_in_boxes_pairs
from fsd.structures import Boxes3D


def numpy_mask(p: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    out = np.zeros((len(p), len(boxes)), dtype=bool)
    for m, (x, y, z, l, w, h, yaw) in enumerate(boxes[:, :7]):
        d = p - np.array([x, y, z])
        rot = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
        local = d[:, :2] @ rot.T
        out[:, m] = (
            (np.abs(local[:, 0]) <= l / 2 + margin)
            & (np.abs(local[:, 1]) <= w / 2 + margin)
            & (np.abs(d[:, 2]) <= h / 2 + margin)
        )
    return out


@settings(max_examples=30, deadline=None)
@given(
    n=st.integers(0, 200), m=st.integers(0, 6), seed=st.integers(0, 2**16), margin=st.sampled_from([0.0, 0.3])
)
def test_matches_numpy(n: int, m: int, seed: int, margin: float) -> None:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-5, 5, (n, 3))
    boxes = np.c_[rng.uniform(-3, 3, (m, 3)), rng.uniform(0.5, 4, (m, 3)), rng.uniform(-np.pi, np.pi, m)]
    ref = numpy_mask(p, boxes, margin)
    pt, bt = torch.from_numpy(p), torch.from_numpy(boxes)
    mask = points_in_boxes_mask(pt, bt, margin)
    assert mask.shape == (n, m) and np.array_equal(mask.numpy(), ref)
    pi, bi = points_in_boxes_pairs(pt, bt, margin)
    assert np.array_equal(np.stack([pi.numpy(), bi.numpy()], 1).reshape(-1, 2), np.argwhere(ref))
    first = points_in_boxes_first(pt, bt, margin).numpy()
    assert np.array_equal(first, np.where(ref.any(1), ref.argmax(1) if m else -1, -1))


def test_overlapping_boxes_give_every_pair_and_chunking(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pib, "_CHUNK_PAIRS", 7)  # many small chunks
    p = torch.tensor([[0.0, 0.0, 0.0], [0.9, 0.0, 0.0], [5.0, 5.0, 5.0]])
    boxes = torch.tensor([[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0], [0.5, 0.0, 0.0, 2.0, 1.0, 1.0, 0.3]])
    pi, bi = points_in_boxes_pairs(p, boxes)
    assert list(zip(pi.tolist(), bi.tolist())) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert points_in_boxes_first(p, boxes).tolist() == [0, 0, -1]
    rng = np.random.default_rng(0)
    q = rng.uniform(-2, 2, (50, 3))
    assert np.array_equal(
        points_in_boxes_mask(torch.from_numpy(q), boxes.double()).numpy(),
        numpy_mask(q, boxes.double().numpy()),
    )


def test_rotation_direction() -> None:
    # A long thin box yawed by 90 degrees lies along +y.
    box = torch.tensor([[0.0, 0.0, 0.0, 4.0, 0.5, 1.0, np.pi / 2]])
    p = torch.tensor([[0.0, 1.8, 0.0], [1.8, 0.0, 0.0]])
    assert points_in_boxes_mask(p, box)[:, 0].tolist() == [True, False]


def test_reproduces_av2_num_interior_pts(av2_log: Path) -> None:
    ann = feather.read_table(av2_log / "annotations.feather").to_pandas()
    sweeps = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))
    assert sweeps
    for sweep in sweeps:
        ts = int(sweep.stem)
        rows = ann[ann.timestamp_ns == ts]
        assert len(rows) > 0
        table = feather.read_table(sweep, columns=["x", "y", "z"])
        xyz = np.stack([table[c].to_numpy().astype(np.float32) for c in "xyz"], 1)
        boxes = Boxes3D.from_av2(
            rows[["tx_m", "ty_m", "tz_m"]].to_numpy(),
            rows[["length_m", "width_m", "height_m"]].to_numpy(),
            rows[["qw", "qx", "qy", "qz"]].to_numpy(),
        )
        mask = points_in_boxes_mask(torch.from_numpy(xyz), torch.from_numpy(boxes.tensor).float())
        assert np.array_equal(mask.sum(0).numpy(), rows.num_interior_pts.to_numpy())


def test_empty_and_bad_input() -> None:
    assert points_in_boxes_mask(torch.zeros(0, 3), torch.zeros(2, 7)).shape == (0, 2)
    assert points_in_boxes_mask(torch.zeros(3, 3), torch.zeros(0, 7)).shape == (3, 0)
    pi, bi = points_in_boxes_pairs(torch.zeros(0, 3), torch.zeros(0, 7))
    assert pi.shape == (0,) and bi.dtype == torch.int64
    assert points_in_boxes_first(torch.zeros(2, 3), torch.zeros(0, 7)).tolist() == [-1, -1]
    with pytest.raises(ValueError, match="non-finite"):
        points_in_boxes_mask(torch.tensor([[0.0, float("nan"), 0.0]]), torch.zeros(1, 7))
    with pytest.raises(ValueError, match="boxes must be"):
        points_in_boxes_mask(torch.zeros(1, 3), torch.zeros(1, 6))
    with pytest.raises(ValueError, match="negative size"):
        points_in_boxes_mask(torch.zeros(1, 3), torch.tensor([[0.0, 0, 0, -1, 1, 1, 0]]))
    with pytest.raises(ValueError, match="float"):
        points_in_boxes_mask(torch.zeros(1, 3, dtype=torch.int64), torch.zeros(1, 7))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu() -> None:
    rng = np.random.default_rng(7)
    p = torch.from_numpy(rng.uniform(-5, 5, (3000, 3)))
    boxes = torch.from_numpy(
        np.c_[rng.uniform(-3, 3, (20, 3)), rng.uniform(0.5, 4, (20, 3)), rng.uniform(-np.pi, np.pi, 20)]
    )
    assert torch.equal(points_in_boxes_mask(p.cuda(), boxes.cuda()).cpu(), points_in_boxes_mask(p, boxes))


def test_pairs_through_the_cell_table_equal_the_dense_mask() -> None:
    """Many boxes spread over 3 km (coarser cells), one 60 m box, boxes sharing cells, points on box faces."""
    rng = np.random.default_rng(3)
    n, m = 4000, 300
    p = rng.uniform(-1500, 1500, (n, 3))
    p[:2000] = rng.uniform(-20, 20, (2000, 3))
    boxes = np.c_[rng.uniform(-20, 20, (m, 3)), rng.uniform(0.3, 6, (m, 3)), rng.uniform(-np.pi, np.pi, m)]
    boxes[0, 3:6] = 60.0
    boxes[1, :2] = 1400.0
    p[2000] = [
        boxes[2, 0] + boxes[2, 3] / 2 * np.cos(boxes[2, 6]),
        boxes[2, 1] + boxes[2, 3] / 2 * np.sin(boxes[2, 6]),
        boxes[2, 2],
    ]
    pt, bt = torch.from_numpy(p), torch.from_numpy(boxes)
    for margin in (0.0, 0.25, (0.1, 0.2, 0.3)):
        pi, bi = points_in_boxes_pairs(pt, bt, margin)
        ref = np.argwhere(points_in_boxes_mask(pt, bt, margin).numpy())
        assert len(ref) > 1500 and (ref[:, 1] > 0).sum() > 100
        assert np.array_equal(np.stack([pi.numpy(), bi.numpy()], 1), ref)
