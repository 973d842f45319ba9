"""Rotated BEV / 3D IoU and rotated NMS against shapely polygons and a greedy python reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from fsd.ops.iou3d import (
    batched_nms_rotated,
    bev_corners,
    bev_iou,
    bev_iou_aligned,
    iou_3d,
    iou_3d_aligned,
    nms_rotated,
)


def _poly(box: np.ndarray) -> Polygon:
    x, y, _, length, width, _, yaw = box[:7]
    c, s = math.cos(yaw), math.sin(yaw)
    pts = [
        (x + c * dx - s * dy, y + s * dx + c * dy)
        for dx, dy in [
            (length / 2, width / 2),
            (-length / 2, width / 2),
            (-length / 2, -width / 2),
            (length / 2, -width / 2),
        ]
    ]
    return Polygon(pts)


def _ref_iou(a: np.ndarray, b: np.ndarray, use_3d: bool) -> np.ndarray:
    out = np.zeros((len(a), len(b)))
    for i, ba in enumerate(a):
        pa = _poly(ba)
        for j, bb in enumerate(b):
            pb = _poly(bb)
            inter = pa.intersection(pb).area
            va, vb = pa.area, pb.area
            if use_3d:
                zo = max(
                    0.0, min(ba[2] + ba[5] / 2, bb[2] + bb[5] / 2) - max(ba[2] - ba[5] / 2, bb[2] - bb[5] / 2)
                )
                inter, va, vb = inter * zo, va * ba[5], vb * bb[5]
            union = va + vb - inter
            out[i, j] = inter / union if union > 0 else 0.0
    return out


def _random_boxes(rng: np.random.Generator, n: int, spread: float = 6.0) -> np.ndarray:
    b = np.empty((n, 7))
    b[:, 0:2] = rng.uniform(-spread, spread, (n, 2))
    b[:, 2] = rng.uniform(-1, 1, n)
    b[:, 3:6] = rng.uniform(0.2, 5.0, (n, 3))
    b[:, 6] = rng.uniform(-math.pi, math.pi, n)
    return b


def _special_boxes() -> np.ndarray:
    base = np.array([1.0, 2.0, 0.5, 4.0, 2.0, 1.5, 0.3])
    boxes = [base.copy()]
    boxes.append(base.copy())  # identical
    ident_rot = base.copy()
    ident_rot[6] += math.pi  # same rectangle, yaw + pi
    boxes.append(ident_rot)
    swapped = base.copy()
    swapped[3], swapped[4], swapped[6] = (
        base[4],
        base[3],
        base[6] + math.pi / 2,
    )  # same rectangle, l/w swapped
    boxes.append(swapped)
    inner = base.copy()
    inner[3:6] = [1.0, 0.5, 0.5]  # contained
    boxes.append(inner)
    far = base.copy()
    far[0] += 100.0  # disjoint
    boxes.append(far)
    axis = np.array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0])
    boxes.append(axis)
    boxes.append(axis + np.array([2.0, 0, 0, 0, 0, 0, 0]))  # touching along an edge
    boxes.append(axis + np.array([2.0, 2.0, 0, 0, 0, 0, 0]))  # touching at a corner
    boxes.append(axis + np.array([1.0, 0.5, 0, 0, 0, 0, 0]))  # overlapping with collinear edges
    boxes.append(axis + np.array([0, 0, 0, 0, 0, 0, 1e-9]))  # near-degenerate rotation
    boxes.append(axis + np.array([1e-12, 0, 0, 0, 0, 0, 0]))  # near-degenerate shift
    boxes.append(axis + np.array([0, 0, 0, 0, 0, 0, math.pi / 4]))
    thin = axis.copy()
    thin[4] = 1e-6  # sliver
    boxes.append(thin)
    zero = axis.copy()
    zero[3] = 0.0  # zero area
    boxes.append(zero)
    stacked = axis + np.array([0, 0, 2.0, 0, 0, 0, 0])  # same BEV, touching in z
    boxes.append(stacked)
    return np.stack(boxes)


@pytest.mark.parametrize("use_3d", [False, True])
def test_pairwise_matches_shapely_random_and_special(use_3d: bool) -> None:
    rng = np.random.default_rng(0)
    a = np.concatenate([_random_boxes(rng, 40), _special_boxes()])
    b = np.concatenate([_random_boxes(rng, 30), _special_boxes()])
    fn = iou_3d if use_3d else bev_iou
    got = fn(torch.from_numpy(a), torch.from_numpy(b)).numpy()
    ref = _ref_iou(a, b, use_3d)
    assert got.shape == (len(a), len(b))
    np.testing.assert_allclose(got, ref, atol=1e-9, rtol=0)
    assert (ref > 0).mean() > 0.1  # the test exercises real overlaps


def test_special_values() -> None:
    s = torch.from_numpy(_special_boxes())
    iou = bev_iou(s, s)
    assert torch.allclose(iou[0, 1:4], torch.ones(3, dtype=torch.float64), atol=1e-12)
    assert iou[0, 5] == 0.0
    assert iou[6, 7] == 0.0 and iou[6, 8] == 0.0  # touching boxes
    assert iou[6, 9] == pytest.approx(1.5 / 6.5, abs=1e-12)
    assert iou[14, 14] == 0.0  # zero-area box
    assert iou_3d(s[6:7], s[15:16])[0, 0] == 0.0  # touching in z
    inner_ratio = (1.0 * 0.5) / (4.0 * 2.0)
    assert iou[0, 4] == pytest.approx(inner_ratio, abs=1e-12)


def test_aligned_matches_diagonal_and_float32() -> None:
    rng = np.random.default_rng(1)
    a = torch.from_numpy(_random_boxes(rng, 200, spread=2.0))
    b = torch.from_numpy(_random_boxes(rng, 200, spread=2.0))
    for fa, fp in [(bev_iou_aligned, bev_iou), (iou_3d_aligned, iou_3d)]:
        al = fa(a, b)
        assert torch.allclose(al, fp(a, b).diagonal(), atol=1e-12)
        # float32 far from the origin stays accurate because clipping is done relative to the box centre.
        off = torch.tensor([150.0, -80.0, 0, 0, 0, 0, 0], dtype=torch.float64)
        f32 = fa((a + off).float(), (b + off).float())
        assert f32.dtype == torch.float32
        assert torch.allclose(f32.double(), al, atol=2e-5)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(-3, 3),
            st.floats(-3, 3),
            st.floats(0.01, 4),
            st.floats(0.01, 4),
            st.floats(-4, 4),
            st.sampled_from([0.0, math.pi / 2, math.pi / 4, None]),
        ),
        min_size=0,
        max_size=6,
    )
)
def test_property_bev_iou_vs_shapely(
    raw: list[tuple[float, float, float, float, float, float | None]],
) -> None:
    # Sampled yaws include exact multiples of pi/4 so collinear / touching configurations occur.
    boxes = np.array(
        [[x, y, 0.0, lo, wi, 1.0, yaw if snap is None else snap] for x, y, lo, wi, yaw, snap in raw]
    )
    boxes = boxes.reshape(-1, 7)
    t = torch.from_numpy(boxes)
    got = bev_iou(t, t).numpy()
    np.testing.assert_allclose(got, _ref_iou(boxes, boxes, False), atol=1e-9)
    np.testing.assert_allclose(got, got.T, atol=1e-12)


def _ref_nms(boxes: np.ndarray, scores: np.ndarray, thr: float, use_3d: bool = False) -> list[int]:
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    iou = _ref_iou(boxes, boxes, use_3d)
    keep: list[int] = []
    for i in order:
        if all(iou[i, k] <= thr for k in keep):
            keep.append(i)
    return keep


@pytest.mark.parametrize("thr", [0.0, 0.1, 0.5])
def test_nms_matches_greedy_reference(thr: float) -> None:
    rng = np.random.default_rng(2)
    boxes = _random_boxes(rng, 80, spread=5.0)
    scores = rng.uniform(0, 1, 80)
    scores[10] = scores[11]  # a tie: lower index first
    got = nms_rotated(torch.from_numpy(boxes).float(), torch.from_numpy(scores).float(), thr)
    assert got.dtype == torch.long
    assert got.tolist() == _ref_nms(boxes, scores.astype(np.float32).astype(np.float64), thr)


def test_nms_3d_and_duplicates() -> None:
    rng = np.random.default_rng(4)
    boxes = _random_boxes(rng, 60, spread=4.0)
    boxes = np.concatenate([boxes, boxes[:10]])  # exact duplicates are suppressed by their twin
    scores = rng.uniform(0, 1, 70)
    got = nms_rotated(torch.from_numpy(boxes), torch.from_numpy(scores), 0.3, use_3d=True)
    assert got.tolist() == _ref_nms(boxes, scores, 0.3, use_3d=True)
    with pytest.raises(ValueError, match="iou_threshold"):
        nms_rotated(torch.from_numpy(boxes), torch.from_numpy(scores), -0.1)


def test_batched_nms_is_class_wise() -> None:
    rng = np.random.default_rng(3)
    boxes = _random_boxes(rng, 60, spread=4.0)
    scores = rng.uniform(0, 1, 60)
    labels = rng.integers(0, 3, 60)
    got = batched_nms_rotated(
        torch.from_numpy(boxes), torch.from_numpy(scores), torch.from_numpy(labels), 0.2
    )
    expected: list[int] = []
    for c in range(3):
        idx = np.nonzero(labels == c)[0]
        expected += [int(idx[k]) for k in _ref_nms(boxes[idx], scores[idx], 0.2)]
    expected.sort(key=lambda i: -scores[i])
    assert got.tolist() == expected


def test_empty_and_bad_input() -> None:
    e = torch.zeros(0, 7)
    x = torch.tensor([[0.0, 0, 0, 1, 1, 1, 0]])
    assert bev_iou(e, x).shape == (0, 1)
    assert iou_3d(x, e).shape == (1, 0)
    assert bev_iou_aligned(e, e).shape == (0,)
    assert nms_rotated(e, torch.zeros(0), 0.5).shape == (0,)
    assert batched_nms_rotated(e, torch.zeros(0), torch.zeros(0, dtype=torch.long), 0.5).shape == (0,)
    assert bev_corners(x).shape == (1, 4, 2)
    with pytest.raises(ValueError, match="shape"):
        bev_iou(torch.zeros(3, 5), x)
    with pytest.raises(ValueError, match="non-finite"):
        bev_iou(torch.tensor([[float("nan"), 0, 0, 1, 1, 1, 0]]), x)
    with pytest.raises(ValueError, match="equal box counts"):
        bev_iou_aligned(x, torch.cat([x, x]))
    with pytest.raises(ValueError, match="scores"):
        nms_rotated(x, torch.zeros(2), 0.5)
    with pytest.raises(ValueError, match="floating"):
        bev_iou(torch.zeros(1, 7, dtype=torch.long), x)
    # velocity columns are ignored
    xv = torch.cat([x, torch.ones(1, 2)], dim=1)
    assert bev_iou(xv, x)[0, 0] == pytest.approx(1.0)
