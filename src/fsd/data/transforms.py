"""Frame transforms for training: range crop, global flips / rotation / scaling / translation, point dropout.

Every function takes a :class:`~fsd.structures.Frame` and returns a new one with points and GT boxes moved
together (a point inside a box stays inside it). Numpy only, no torch: this runs in DataLoader workers.
Randomness comes from an explicit ``numpy.random.Generator`` so a run is repeatable sample by sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from numpy.typing import NDArray

from fsd.ops.points_in_boxes import points_in_boxes_mask
from fsd.structures import Boxes3D, Frame, wrap_angle


@dataclass(frozen=True)
class AugmentConfig:
    """Global augmentation of a training sweep (authors' Waymo defaults).

    flip_x:          probability of mirroring x -> -x (boxes: yaw -> pi - yaw, vx -> -vx).
    flip_y:          probability of mirroring y -> -y (boxes: yaw -> -yaw, vy -> -vy).
    rotation:        (low, high) uniform rotation about +z, radians.
    scaling:         (low, high) uniform isotropic scale factor.
    translation_std: (3,) standard deviation of a global translation, metres.
    point_dropout:   fraction of points removed at random (FSD++ uses 0.05).
    """

    flip_x: float = 0.5
    flip_y: float = 0.5
    rotation: tuple[float, float] = (-math.pi / 4, math.pi / 4)
    scaling: tuple[float, float] = (0.95, 1.05)
    translation_std: tuple[float, float, float] = (0.0, 0.0, 0.2)
    point_dropout: float = 0.0

    def __post_init__(self) -> None:
        for name in ("flip_x", "flip_y", "point_dropout"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"augment.{name} must be a probability in [0, 1], got {p}")
        if self.scaling[0] <= 0 or self.scaling[1] < self.scaling[0]:
            raise ValueError(f"augment.scaling must be 0 < low <= high, got {self.scaling}")
        if self.rotation[1] < self.rotation[0]:
            raise ValueError(f"augment.rotation must be low <= high, got {self.rotation}")


def points_in_boxes(xyz: NDArray[np.floating], boxes: NDArray[np.floating]) -> NDArray[np.bool_]:
    """(N, M) bool: point n lies inside (or on the surface of) box m (numpy face of ``fsd.ops``, float64).

    xyz: (N, 3) metres; boxes: (M, 7+) internal convention (gravity centre, l, w, h, yaw).
    """
    p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(boxes, dtype=np.float64)
    b = b.reshape(-1, b.shape[-1]) if b.size else np.zeros((0, 7))
    return points_in_boxes_mask(torch.from_numpy(p), torch.from_numpy(b[:, :7])).numpy()


def range_crop(frame: Frame, point_range: tuple[float, ...] | NDArray[np.floating]) -> Frame:
    """Keep points with ``min <= coord < max`` on each axis and boxes whose BEV centre lies in the xy range.

    point_range: (6,) ``(x_min, y_min, z_min, x_max, y_max, z_max)`` metres.
    """
    r = np.asarray(point_range, dtype=np.float64)
    if r.shape != (6,) or not (r[:3] < r[3:]).all():
        raise ValueError(f"point_range must be (x_min, y_min, z_min, x_max, y_max, z_max), got {r.tolist()}")
    xyz = frame.xyz
    keep: NDArray[np.bool_] = np.asarray(((xyz >= r[:3]) & (xyz < r[3:])).all(axis=1))
    out = frame.select_points(keep)
    if len(frame.boxes):
        ctr = frame.boxes.center
        box_keep = (ctr[:, 0] >= r[0]) & (ctr[:, 0] < r[3]) & (ctr[:, 1] >= r[1]) & (ctr[:, 1] < r[4])
        out = out.select_boxes(box_keep)
    return out


def _with(frame: Frame, xyz: NDArray[np.floating], boxes: NDArray[np.float64]) -> Frame:
    points = frame.points.copy()
    points[:, :3] = xyz
    return replace(frame, points=points, boxes=Boxes3D(boxes))


def flip(frame: Frame, axis: str) -> Frame:
    """Mirror the sweep: ``axis="x"`` negates x (yaw -> pi - yaw), ``axis="y"`` negates y (yaw -> -yaw)."""
    if axis not in ("x", "y"):
        raise ValueError(f"flip axis must be 'x' or 'y', got {axis!r}")
    k = 0 if axis == "x" else 1
    xyz = frame.xyz.copy()
    xyz[:, k] = -xyz[:, k]
    b = frame.boxes.tensor.copy()
    b[:, k] = -b[:, k]
    b[:, 6] = wrap_angle(np.pi - b[:, 6]) if axis == "x" else wrap_angle(-b[:, 6])
    if b.shape[1] == 9:
        b[:, 7 + k] = -b[:, 7 + k]
    return _with(frame, xyz, b)


def rotate(frame: Frame, angle: float) -> Frame:
    """Rotate the sweep by ``angle`` radians counter-clockwise about +z (points, centres, yaw, velocity)."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    xyz = frame.xyz.astype(np.float64)
    xyz[:, :2] = xyz[:, :2] @ rot.T
    b = frame.boxes.tensor.copy()
    b[:, :2] = b[:, :2] @ rot.T
    b[:, 6] = wrap_angle(b[:, 6] + angle)
    if b.shape[1] == 9:
        b[:, 7:9] = b[:, 7:9] @ rot.T
    return _with(frame, xyz, b)


def scale(frame: Frame, factor: float) -> Frame:
    """Scale coordinates, box centres, sizes and velocities by ``factor`` about the ego origin."""
    if factor <= 0:
        raise ValueError(f"scale factor must be positive, got {factor}")
    b = frame.boxes.tensor.copy()
    b[:, :6] *= factor
    if b.shape[1] == 9:
        b[:, 7:9] *= factor
    return _with(frame, frame.xyz.astype(np.float64) * factor, b)


def translate(frame: Frame, offset: NDArray[np.floating] | tuple[float, float, float]) -> Frame:
    """Shift points and box centres by ``offset`` (3,) metres."""
    t = np.asarray(offset, dtype=np.float64).reshape(3)
    b = frame.boxes.tensor.copy()
    b[:, :3] += t
    return _with(frame, frame.xyz.astype(np.float64) + t, b)


def drop_points(frame: Frame, rate: float, rng: np.random.Generator) -> Frame:
    """Remove each point independently with probability ``rate``."""
    if rate <= 0 or frame.num_points == 0:
        return frame
    return frame.select_points(rng.random(frame.num_points) >= rate)


def dropout_only(config: AugmentConfig) -> AugmentConfig:
    """``config`` without its flips, rotation, scaling and translation: only the point dropout is left."""
    return replace(
        config,
        flip_x=0.0,
        flip_y=0.0,
        rotation=(0.0, 0.0),
        scaling=(1.0, 1.0),
        translation_std=(0.0, 0.0, 0.0),
    )


def augment(frame: Frame, config: AugmentConfig, rng: np.random.Generator) -> Frame:
    """Random flips, then rotation, scaling, translation, then point dropout; all draws come from ``rng``.

    The same number of draws is made whatever the outcome, so a sample's augmentation depends only on ``rng``.
    """
    u = rng.random(2)
    angle = float(rng.uniform(*config.rotation))
    factor = float(rng.uniform(*config.scaling))
    offset = rng.normal(size=3) * np.asarray(config.translation_std)
    if u[0] < config.flip_x:
        frame = flip(frame, "x")
    if u[1] < config.flip_y:
        frame = flip(frame, "y")
    if angle != 0.0:
        frame = rotate(frame, angle)
    if factor != 1.0:
        frame = scale(frame, factor)
    if np.any(offset != 0):
        frame = translate(frame, offset)
    return drop_points(frame, config.point_dropout, rng)
