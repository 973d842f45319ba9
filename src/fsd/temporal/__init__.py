"""FSD++ (paper Sec. 4): residual points, skeleton points, max age, super sparse input, the online stream."""

from fsd.temporal.residual import residual_mask, to_current_frame
from fsd.temporal.skeleton import SkeletonConfig, sample_skeleton_points, select_seed_boxes
from fsd.temporal.stream import Stream, StreamConfig, StreamOutput

__all__ = [
    "SkeletonConfig",
    "Stream",
    "StreamConfig",
    "StreamOutput",
    "residual_mask",
    "sample_skeleton_points",
    "select_seed_boxes",
    "to_current_frame",
]
