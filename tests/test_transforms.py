"""Transforms against numpy / shapely references: points and boxes move together, membership is preserved."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely.geometry as sg

from fsd.data.transforms import (
    AugmentConfig,
    augment,
    drop_points,
    flip,
    points_in_boxes,
    range_crop,
    rotate,
    scale,
    translate,
)
from fsd.structures import Boxes3D, Frame


def _frame(rng: np.random.Generator, n_points: int = 3000, n_boxes: int = 6, velocity: bool = True) -> Frame:
    boxes = np.zeros((n_boxes, 9 if velocity else 7))
    boxes[:, 0:2] = rng.uniform(-30, 30, size=(n_boxes, 2))
    boxes[:, 2] = rng.uniform(-1, 1, size=n_boxes)
    boxes[:, 3:6] = rng.uniform([2, 1, 1], [6, 3, 3], size=(n_boxes, 3))
    boxes[:, 6] = rng.uniform(-math.pi, math.pi, size=n_boxes)
    if velocity:
        boxes[:, 7:9] = rng.normal(size=(n_boxes, 2)) * 5
    # Half the points inside boxes, half scattered; intensity as an extra channel.
    inside = []
    for b in boxes:
        local = rng.uniform(-0.5, 0.5, size=(n_points // (2 * n_boxes), 3)) * b[3:6]
        c, s = math.cos(b[6]), math.sin(b[6])
        inside.append(
            np.stack([local[:, 0] * c - local[:, 1] * s, local[:, 0] * s + local[:, 1] * c, local[:, 2]], 1)
            + b[:3]
        )
    scattered = rng.uniform([-40, -40, -2], [40, 40, 3], size=(n_points // 2, 3))
    xyz = np.concatenate([*inside, scattered]).astype(np.float32)
    pts = np.concatenate([xyz, rng.uniform(0, 1, size=(len(xyz), 1)).astype(np.float32)], axis=1)
    return Frame(
        points=pts,
        timestamp_ns=1,
        channels=("x", "y", "z", "intensity"),
        boxes=Boxes3D(boxes),
        class_names=np.array(["REGULAR_VEHICLE"] * n_boxes),
        log_id="t",
    )


def _ref_membership(xyz: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Shapely BEV containment and a z interval check, point by point."""
    out = np.zeros((len(xyz), len(boxes)), dtype=bool)
    polys = [sg.Polygon(c) for c in Boxes3D(boxes[:, :7]).bev_corners()]
    for j, (poly, b) in enumerate(zip(polys, boxes)):
        for i, p in enumerate(xyz):
            out[i, j] = poly.covers(sg.Point(p[0], p[1])) and abs(p[2] - b[2]) <= b[5] / 2
    return out


def _boundary_margin(xyz: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(N,) smallest distance of each point to any box face along the box axes (float-safe comparisons)."""
    d = xyz[:, None, :] - boxes[None, :, :3]
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    lx = d[..., 0] * c + d[..., 1] * s
    ly = -d[..., 0] * s + d[..., 1] * c
    m = np.minimum.reduce(
        [
            np.abs(np.abs(lx) - boxes[:, 3] / 2),
            np.abs(np.abs(ly) - boxes[:, 4] / 2),
            np.abs(np.abs(d[..., 2]) - boxes[:, 5] / 2),
        ]
    )
    return m.min(axis=1)


def test_points_in_boxes_matches_shapely() -> None:
    rng = np.random.default_rng(0)
    f = _frame(rng, n_points=600, n_boxes=4)
    got = points_in_boxes(f.xyz, f.boxes.tensor)
    ref = _ref_membership(f.xyz.astype(np.float64), f.boxes.tensor)
    safe = _boundary_margin(f.xyz.astype(np.float64), f.boxes.tensor) > 1e-6
    np.testing.assert_array_equal(got[safe], ref[safe])
    assert got.any()
    assert points_in_boxes(np.zeros((0, 3)), f.boxes.tensor).shape == (0, 4)
    assert points_in_boxes(f.xyz, np.zeros((0, 7))).shape == (f.num_points, 0)


@pytest.mark.parametrize(
    "name,fn,linear",
    [
        ("flip_x", lambda f: flip(f, "x"), np.diag([-1.0, 1.0, 1.0])),
        ("flip_y", lambda f: flip(f, "y"), np.diag([1.0, -1.0, 1.0])),
        (
            "rotate",
            lambda f: rotate(f, 0.7),
            np.array([[math.cos(0.7), -math.sin(0.7), 0], [math.sin(0.7), math.cos(0.7), 0], [0, 0, 1]]),
        ),
        ("scale", lambda f: scale(f, 1.04), np.eye(3) * 1.04),
    ],
)
def test_linear_transforms_move_points_and_boxes_together(name: str, fn, linear: np.ndarray) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(1)
    f = _frame(rng)
    g = fn(f)
    # Points: the numpy reference map; extra channels untouched.
    np.testing.assert_allclose(g.xyz, f.xyz.astype(np.float64) @ linear.T, atol=1e-4)
    np.testing.assert_array_equal(g.points[:, 3], f.points[:, 3])
    # Boxes: the transformed box has the transformed corners (as a set: flips reorder them).
    ref_corners = Boxes3D(f.boxes.tensor[:, :7]).corners() @ linear.T
    got = Boxes3D(g.boxes.tensor[:, :7]).corners()
    dist = np.linalg.norm(got[:, :, None, :] - ref_corners[:, None, :, :], axis=-1)  # (M, 8, 8)
    assert dist.min(axis=2).max() < 1e-9 and dist.min(axis=1).max() < 1e-9, name
    # Velocity follows the xy part of the map.
    np.testing.assert_allclose(g.boxes.tensor[:, 7:9], f.boxes.tensor[:, 7:9] @ linear[:2, :2].T, atol=1e-9)
    # Membership is preserved (away from faces, where float32 rounding could decide either way).
    safe = _boundary_margin(f.xyz.astype(np.float64), f.boxes.tensor) > 1e-3
    np.testing.assert_array_equal(
        points_in_boxes(g.xyz, g.boxes.tensor)[safe], points_in_boxes(f.xyz, f.boxes.tensor)[safe]
    )
    assert np.all(np.abs(g.boxes.yaw) <= math.pi + 1e-9)


def test_translate_and_membership() -> None:
    rng = np.random.default_rng(2)
    f = _frame(rng)
    g = translate(f, (1.0, -2.0, 0.3))
    np.testing.assert_allclose(g.xyz, f.xyz + np.array([1.0, -2.0, 0.3], dtype=np.float32), atol=1e-5)
    np.testing.assert_allclose(g.boxes.center, f.boxes.center + [1.0, -2.0, 0.3])
    np.testing.assert_array_equal(g.boxes.tensor[:, 3:], f.boxes.tensor[:, 3:])
    safe = _boundary_margin(f.xyz.astype(np.float64), f.boxes.tensor) > 1e-3
    np.testing.assert_array_equal(
        points_in_boxes(g.xyz, g.boxes.tensor)[safe], points_in_boxes(f.xyz, f.boxes.tensor)[safe]
    )


def test_range_crop() -> None:
    rng = np.random.default_rng(3)
    f = _frame(rng)
    r = (-20.0, -10.0, -1.0, 20.0, 10.0, 2.0)
    g = range_crop(f, r)
    lo, hi = np.array(r[:3]), np.array(r[3:])
    ref = ((f.xyz >= lo) & (f.xyz < hi)).all(1)
    np.testing.assert_array_equal(g.points, f.points[ref])
    ref_boxes = (np.abs(f.boxes.center[:, 0]) < 20) & (np.abs(f.boxes.center[:, 1]) < 10)
    np.testing.assert_array_equal(g.boxes.tensor, f.boxes.tensor[ref_boxes])
    assert len(g.class_names) == len(g.boxes)
    with pytest.raises(ValueError, match="point_range"):
        range_crop(f, (1, 1, 1, 0, 0, 0))


def test_augment_is_repeatable_and_empty_input_survives() -> None:
    rng = np.random.default_rng(4)
    f = _frame(rng)
    cfg = AugmentConfig(point_dropout=0.1)
    a = augment(f, cfg, np.random.default_rng(7))
    b = augment(f, cfg, np.random.default_rng(7))
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.boxes.tensor, b.boxes.tensor)
    c = augment(f, cfg, np.random.default_rng(8))
    assert not np.array_equal(a.boxes.tensor, c.boxes.tensor)
    empty = Frame(points=np.zeros((0, 4), np.float32), timestamp_ns=0, channels=("x", "y", "z", "intensity"))
    e = range_crop(augment(empty, cfg, np.random.default_rng(0)), (-1, -1, -1, 1, 1, 1))
    assert e.points.shape == (0, 4) and len(e.boxes) == 0
    with pytest.raises(ValueError, match="flip_x"):
        AugmentConfig(flip_x=1.5)


def test_drop_points_rate() -> None:
    rng = np.random.default_rng(5)
    f = _frame(rng, n_points=20000, n_boxes=2)
    g = drop_points(f, 0.25, np.random.default_rng(0))
    assert abs(g.num_points / f.num_points - 0.75) < 0.02
    assert drop_points(f, 0.0, np.random.default_rng(0)) is f
