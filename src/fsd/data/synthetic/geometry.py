"""Geometry the world builder needs: rotated-box membership (via fsd.ops) and rotated-rectangle overlap."""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

from fsd.ops.points_in_boxes import count_points_in_boxes as count_in_boxes
from fsd.ops.points_in_boxes import points_in_boxes_mask


def points_in_box_mask(xyz: NDArray[np.floating], box: NDArray[np.floating]) -> NDArray[np.bool_]:
    """(N,) bool: point inside (or on) one box (7,) = (x, y, z gravity centre, l, w, h, yaw)."""
    p = torch.from_numpy(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    b = torch.from_numpy(np.asarray(box, dtype=np.float64).reshape(1, -1)[:, :7])
    return points_in_boxes_mask(p, b)[:, 0].numpy()


def count_points_in_boxes(xyz: NDArray[np.floating], boxes: NDArray[np.floating]) -> NDArray[np.int64]:
    """(M,) int64 number of points of ``xyz`` (N, 3) inside each box of ``boxes`` (M, 7+)."""
    b = np.asarray(boxes, dtype=np.float64)
    b = b.reshape(-1, b.shape[-1]) if b.size else np.zeros((0, 7))
    p = torch.from_numpy(np.asarray(xyz, dtype=np.float64).reshape(-1, 3))
    return count_in_boxes(p, torch.from_numpy(b[:, :7])).numpy()


def rectangles_overlap(a: NDArray[np.floating], b: NDArray[np.floating]) -> NDArray[np.bool_]:
    """Separating-axis test of BEV rectangles ``a`` (..., 5) vs ``b`` (..., 5), broadcast -> (...) bool.

    A rectangle is (x, y, length, width, yaw) in metres / radians; touching counts as overlapping.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    d = b[..., :2] - a[..., :2]
    ua = np.stack([np.cos(a[..., 4]), np.sin(a[..., 4])], axis=-1)
    ub = np.stack([np.cos(b[..., 4]), np.sin(b[..., 4])], axis=-1)
    va = np.stack([-ua[..., 1], ua[..., 0]], axis=-1)
    vb = np.stack([-ub[..., 1], ub[..., 0]], axis=-1)
    ha, wa = a[..., 2] / 2, a[..., 3] / 2
    hb, wb = b[..., 2] / 2, b[..., 3] / 2
    sep = np.zeros(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]), dtype=bool)
    for axis in (ua, va, ub, vb):
        ra = ha * np.abs(np.sum(ua * axis, -1)) + wa * np.abs(np.sum(va * axis, -1))
        rb = hb * np.abs(np.sum(ub * axis, -1)) + wb * np.abs(np.sum(vb * axis, -1))
        sep |= np.abs(np.sum(d * axis, -1)) > ra + rb
    return ~sep
