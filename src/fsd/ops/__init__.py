"""Pure functions on tensors (CPU and CUDA).

Pooling over groups, voxelization, connected components, points in boxes, residual point probing, rotated
IoU / NMS and sparse convolution; each lives in its own module (``fsd.ops.<module>``).
"""

from fsd.ops.ccl import connected_components
from fsd.ops.iou3d import batched_nms_rotated, bev_iou, bev_iou_aligned, iou_3d, iou_3d_aligned, nms_rotated
from fsd.ops.points_in_boxes import (
    count_points_in_boxes,
    points_in_boxes_first,
    points_in_boxes_mask,
    points_in_boxes_pairs,
)
from fsd.ops.rpp import ProbeInfo, residual_points, residual_points_with_info
from fsd.ops.scatter import Groups, broadcast, scatter_amax, scatter_max, scatter_mean, scatter_sum
from fsd.ops.sparse_conv import SparseTensor, sparse_conv3d, sparse_inverse_conv3d, subm_conv3d
from fsd.ops.voxelize import Voxels, voxel_downsample, voxel_mean, voxelize

__all__ = [
    "Groups",
    "ProbeInfo",
    "SparseTensor",
    "Voxels",
    "batched_nms_rotated",
    "bev_iou",
    "bev_iou_aligned",
    "broadcast",
    "connected_components",
    "iou_3d",
    "iou_3d_aligned",
    "nms_rotated",
    "count_points_in_boxes",
    "points_in_boxes_first",
    "points_in_boxes_mask",
    "points_in_boxes_pairs",
    "residual_points",
    "residual_points_with_info",
    "scatter_amax",
    "scatter_max",
    "scatter_mean",
    "scatter_sum",
    "sparse_conv3d",
    "sparse_inverse_conv3d",
    "subm_conv3d",
    "voxel_downsample",
    "voxel_mean",
    "voxelize",
]
