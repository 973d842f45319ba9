"""Dataset readers (AV2, KITTI, custom, Waymo v2, synthetic logs in AV2 layout) -> :class:`Sequence`.

``open_dataset(path)`` / ``open_log(path)`` detect the layout; the per-dataset readers live in
``fsd.data.av2``, ``fsd.data.kitti``, ``fsd.data.custom`` (OpenPCDet's custom layout) and ``fsd.data.waymo``;
single sweep files (.bin, .npy, .pcd, .ply, .feather, .parquet) through ``read_points``; class names and group
maps in ``fsd.structures.classes``.
"""

from fsd.data.av2 import open_av2_log
from fsd.data.kitti import open_kitti
from fsd.data.loading import detect_layout, open_dataset, open_log
from fsd.data.point_files import read_points

__all__ = ["detect_layout", "open_av2_log", "open_dataset", "open_kitti", "open_log", "read_points"]
