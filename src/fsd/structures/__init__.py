"""Typed containers every layer passes: boxes, frames, sequences, point batches, detections."""

from fsd.structures.batch import Detections, PointBatch
from fsd.structures.boxes import Boxes3D
from fsd.structures.frame import Frame, Sequence
from fsd.structures.se3 import inverse_se3, make_se3, quat_to_yaw, transform_points, wrap_angle, yaw_to_quat

__all__ = [
    "Boxes3D",
    "Detections",
    "Frame",
    "PointBatch",
    "Sequence",
    "inverse_se3",
    "make_se3",
    "quat_to_yaw",
    "transform_points",
    "wrap_angle",
    "yaw_to_quat",
]
