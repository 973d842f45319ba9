"""3D boxes in the library's one convention, with conversions at the dataset edges.

Internal convention (every layer): ``(x, y, z, length, width, height, yaw[, vx, vy])``, (x, y, z) the gravity
centre in metres, length along the heading, yaw counter-clockwise from +x in radians, velocity in m/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fsd.structures.se3 import quat_to_yaw, transform_points, wrap_angle, yaw_of_rotation, yaw_to_quat

# Unit-box corner signs (x along length, y along width, z along height): bottom face 0-3 then top face 4-7,
# counter-clockwise seen from above starting at front-left.
_CORNER_SIGNS = (
    np.array(
        [[1, 1, -1], [-1, 1, -1], [-1, -1, -1], [1, -1, -1], [1, 1, 1], [-1, 1, 1], [-1, -1, 1], [1, -1, 1]],
        dtype=np.float64,
    )
    / 2.0
)


@dataclass(frozen=True)
class Boxes3D:
    """M boxes as a float64 ``tensor`` of shape (M, 7) or (M, 9) (with vx, vy)."""

    tensor: NDArray[np.float64]

    def __post_init__(self) -> None:
        t = np.asarray(self.tensor, dtype=np.float64)
        if t.ndim == 1 and t.size == 0:
            t = t.reshape(0, 7)
        if t.ndim != 2 or t.shape[1] not in (7, 9):
            raise ValueError(f"Boxes3D expects shape (M, 7) or (M, 9), got {t.shape}")
        if not np.isfinite(t).all():
            bad = np.argwhere(~np.isfinite(t))[0]
            raise ValueError(f"Boxes3D has a non-finite value at box {bad[0]}, field {bad[1]}")
        object.__setattr__(self, "tensor", t)

    @staticmethod
    def empty(with_velocity: bool = False) -> Boxes3D:
        return Boxes3D(np.zeros((0, 9 if with_velocity else 7)))

    def __len__(self) -> int:
        return int(self.tensor.shape[0])

    def __getitem__(self, index: int | slice | NDArray[np.bool_] | NDArray[np.integer]) -> Boxes3D:
        t = self.tensor[index]
        return Boxes3D(t.reshape(-1, self.tensor.shape[1]))

    @property
    def center(self) -> NDArray[np.float64]:
        """(M, 3) gravity centres, metres."""
        return self.tensor[:, 0:3]

    @property
    def dims(self) -> NDArray[np.float64]:
        """(M, 3) length, width, height, metres."""
        return self.tensor[:, 3:6]

    @property
    def yaw(self) -> NDArray[np.float64]:
        """(M,) yaw, radians, counter-clockwise from +x."""
        return self.tensor[:, 6]

    @property
    def velocity(self) -> NDArray[np.float64] | None:
        """(M, 2) vx, vy in m/s, or None."""
        return self.tensor[:, 7:9] if self.tensor.shape[1] == 9 else None

    def corners(self) -> NDArray[np.float64]:
        """(M, 8, 3) corners: bottom face 0-3, top face 4-7, counter-clockwise from front-left."""
        local = _CORNER_SIGNS[None] * self.dims[:, None, :]
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        x = local[..., 0] * c[:, None] - local[..., 1] * s[:, None]
        y = local[..., 0] * s[:, None] + local[..., 1] * c[:, None]
        return np.stack([x, y, local[..., 2]], axis=-1) + self.center[:, None, :]

    def bev_corners(self) -> NDArray[np.float64]:
        """(M, 4, 2) BEV corners counter-clockwise from front-left."""
        return self.corners()[:, :4, :2]

    def transform(self, dst_T_src: NDArray[np.floating]) -> Boxes3D:
        """Boxes moved by a (4, 4) rigid transform; yaw gains the transform's heading, velocity is rotated."""
        T = np.asarray(dst_T_src, dtype=np.float64)
        t = self.tensor.copy()
        t[:, 0:3] = transform_points(T, self.center)
        t[:, 6] = wrap_angle(self.yaw + yaw_of_rotation(T[:3, :3]))
        if t.shape[1] == 9:
            t[:, 7:9] = self.tensor[:, 7:9] @ T[:2, :2].T
        return Boxes3D(t)

    def with_velocity(self, velocity: NDArray[np.floating] | None = None) -> Boxes3D:
        v = np.zeros((len(self), 2)) if velocity is None else np.asarray(velocity, dtype=np.float64)
        return Boxes3D(np.concatenate([self.tensor[:, :7], v.reshape(-1, 2)], axis=1))

    # --- Argoverse 2: centre (tx, ty, tz), (length, width, height), quaternion (qw, qx, qy, qz) ego_R_object.
    @staticmethod
    def from_av2(
        translation: NDArray[np.floating], dims_lwh: NDArray[np.floating], quat_wxyz: NDArray[np.floating]
    ) -> Boxes3D:
        """From AV2 columns: (M, 3) tx/ty/tz_m, (M, 3) length/width/height_m, (M, 4) qw/qx/qy/qz."""
        yaw = quat_to_yaw(quat_wxyz)
        return Boxes3D(np.concatenate([np.asarray(translation), np.asarray(dims_lwh), yaw[:, None]], axis=1))

    def to_av2(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(translation (M, 3), dims lwh (M, 3), quaternion wxyz (M, 4)) in AV2's convention."""
        return self.center.copy(), self.dims.copy(), yaw_to_quat(self.yaw)

    # --- KITTI labels: rectified camera frame, bottom centre, (h, w, l), rotation_y about camera +y (down).
    @staticmethod
    def from_kitti_camera(
        location_cam: NDArray[np.floating],
        dims_hwl: NDArray[np.floating],
        rotation_y: NDArray[np.floating],
        lidar_T_cam: NDArray[np.floating],
    ) -> Boxes3D:
        """From KITTI label fields to LiDAR-frame boxes.

        ``location_cam`` (M, 3) bottom centres in the rectified camera frame, ``dims_hwl`` (M, 3),
        ``rotation_y``
        (M,), ``lidar_T_cam`` (4, 4) = inverse(R0_rect @ Tr_velo_to_cam) (both padded to 4x4).
        """
        T = np.asarray(lidar_T_cam, dtype=np.float64)
        loc = np.asarray(location_cam, dtype=np.float64).reshape(-1, 3)
        hwl = np.asarray(dims_hwl, dtype=np.float64).reshape(-1, 3)
        ry = np.asarray(rotation_y, dtype=np.float64).reshape(-1)
        # Boxes stand upright in the LiDAR frame: the gravity centre is h/2 above the bottom centre along
        # LiDAR z
        # (the common convention; shifting along the slightly tilted camera y instead moves far boxes by
        # centimetres, e.g. 72 instead of 70 points in a 12 m truck at 69 m in KITTI 000001).
        centre = transform_points(T, loc)
        centre[:, 2] += hwl[:, 0] / 2
        # The heading vector in the camera frame is (cos ry, 0, -sin ry); rotate it into the LiDAR frame.
        heading_cam = np.stack([np.cos(ry), np.zeros_like(ry), -np.sin(ry)], axis=1)
        heading = heading_cam @ T[:3, :3].T
        yaw = np.arctan2(heading[:, 1], heading[:, 0])
        lwh = hwl[:, [2, 1, 0]]
        return Boxes3D(np.concatenate([centre, lwh, yaw[:, None]], axis=1))

    def to_kitti_camera(
        self, cam_T_lidar: NDArray[np.floating]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Inverse of :meth:`from_kitti_camera`: (bottom centres (M, 3), dims hwl (M, 3), rotation_y (M,))."""
        T = np.asarray(cam_T_lidar, dtype=np.float64)
        h = self.dims[:, 2]
        bottom = self.center - np.stack([np.zeros_like(h), np.zeros_like(h), h / 2], axis=1)
        loc = np.asarray(transform_points(T, bottom), dtype=np.float64)
        heading = np.stack([np.cos(self.yaw), np.sin(self.yaw), np.zeros_like(h)], axis=1) @ T[:3, :3].T
        ry = np.arctan2(-heading[:, 2], heading[:, 0])
        hwl = self.dims[:, [2, 1, 0]]
        return loc, hwl, ry
