"""Waymo Open Dataset v2 (parquet components) reader, range-image conversion and submission writer.

Public API: :func:`is_waymo_root`, :func:`find_waymo_segments`, :func:`open_waymo_segment`,
:func:`open_waymo_sequences`, :class:`WaymoSegment`, :func:`write_waymo_submission`; see docs/waymo.md.
"""

from fsd.data.waymo.reader import (
    ALL_CHANNELS,
    LaserImages,
    LidarCalibration,
    WaymoSegment,
    find_waymo_segments,
    is_waymo_root,
    open_waymo_segment,
    open_waymo_sequences,
)
from fsd.data.waymo.schema import CLASS_NAMES, TYPE_NAMES, TYPE_OF_CLASS
from fsd.data.waymo.submission import write_waymo_submission

__all__ = [
    "ALL_CHANNELS",
    "CLASS_NAMES",
    "TYPE_NAMES",
    "TYPE_OF_CLASS",
    "LaserImages",
    "LidarCalibration",
    "WaymoSegment",
    "find_waymo_segments",
    "is_waymo_root",
    "open_waymo_segment",
    "open_waymo_sequences",
    "write_waymo_submission",
]
