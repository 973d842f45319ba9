"""Pure functions on tensors (CPU and CUDA): pooling over groups, voxelization, connected components, points
in boxes, residual point probing (and, from their own modules, IoU / NMS and sparse convolution)."""

from fsd.ops.ccl import connected_components
from fsd.ops.points_in_boxes import points_in_boxes_first, points_in_boxes_mask, points_in_boxes_pairs
from fsd.ops.rpp import ProbeInfo, residual_points, residual_points_with_info
from fsd.ops.scatter import Groups, broadcast, scatter_amax, scatter_max, scatter_mean, scatter_sum
from fsd.ops.voxelize import Voxels, voxel_mean, voxelize

__all__ = [
    "Groups",
    "ProbeInfo",
    "Voxels",
    "broadcast",
    "connected_components",
    "points_in_boxes_first",
    "points_in_boxes_mask",
    "points_in_boxes_pairs",
    "residual_points",
    "residual_points_with_info",
    "scatter_amax",
    "scatter_max",
    "scatter_mean",
    "scatter_sum",
    "voxel_mean",
    "voxelize",
]
