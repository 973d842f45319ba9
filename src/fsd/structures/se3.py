"""Rigid transforms as 4x4 float64 numpy matrices (``dst_T_src`` maps src-frame points into dst)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def make_se3(rotation: NDArray[np.floating], translation: NDArray[np.floating]) -> NDArray[np.float64]:
    """Build a (4, 4) transform from a (3, 3) rotation and a (3,) translation in metres."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def inverse_se3(T: NDArray[np.floating]) -> NDArray[np.float64]:
    """Inverse of a (4, 4) rigid transform (or a (..., 4, 4) stack) without a general matrix inverse."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: NDArray[np.floating], xyz: NDArray[np.floating]) -> NDArray[np.floating]:
    """Apply (4, 4) ``T`` to (N, 3) points; returns (N, 3) in the dtype of ``xyz``."""
    T = np.asarray(T, dtype=np.float64)
    out = np.asarray(xyz, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    return out.astype(np.asarray(xyz).dtype, copy=False)


def yaw_to_quat(yaw: NDArray[np.floating]) -> NDArray[np.float64]:
    """Rotation about +z by ``yaw`` (M,) radians -> (M, 4) quaternions (qw, qx, qy, qz)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    q = np.zeros((*yaw.shape, 4))
    q[..., 0] = np.cos(yaw / 2)
    q[..., 3] = np.sin(yaw / 2)
    return q


def quat_to_yaw(quat: NDArray[np.floating]) -> NDArray[np.float64]:
    """(M, 4) quaternions (qw, qx, qy, qz) -> (M,) yaw of the rotated +x axis in the xy plane, radians.

    Exact for rotations about z; for others it is the heading of the rotated x axis (what AV2's yaw means).
    """
    q = np.asarray(quat, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_to_rotation(quat: NDArray[np.floating]) -> NDArray[np.float64]:
    """(M, 4) quaternions (qw, qx, qy, qz), normalised here -> (M, 3, 3) rotation matrices."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(*q.shape[:-1], 3, 3)


def yaw_of_rotation(R: NDArray[np.floating]) -> float:
    """Heading (radians) of the x axis of (3, 3) rotation ``R`` projected on the xy plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def wrap_angle(angle: NDArray[np.floating] | float) -> NDArray[np.float64]:
    """Wrap radians to [-pi, pi)."""
    return np.asarray((np.asarray(angle, dtype=np.float64) + np.pi) % (2 * np.pi) - np.pi)
