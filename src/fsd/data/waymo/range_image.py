"""Waymo range images -> points in the vehicle frame, with the geometry of the official conversion.

Conventions (those of the v2 release and its ``convert_range_image_to_point_cloud``):

- A range image is (H, W, 4) float32: range (m), intensity, elongation, no-label-zone flag (1 inside,
  -1 outside). A pixel is a return when its range is > 0.
- Row ``i`` looks along inclination ``incl[H - 1 - i]``, where ``incl`` is the calibration's ascending list
  (the TOP lidar lists all 64 beams) or, when none are listed, ``H`` uniform bin centres between ``min`` and
  ``max``: row 0 is the highest beam.
- Column ``j`` looks along azimuth ``((W - j - 0.5) / W * 2 - 1) * pi`` in the vehicle frame (``+pi`` at the
  left edge down to ``-pi`` at the right); in the sensor frame the extrinsic's yaw ``atan2(R[1,0], R[0,0])``
  is subtracted.
- A pixel's point in the sensor frame is ``r * (cos az cos inc, sin az cos inc, sin inc)``; the extrinsic maps
  it to the vehicle frame. The TOP lidar also has a per-pixel pose (roll, pitch, yaw, x, y, z) =
  world_from_vehicle at the instant the pixel was captured (rolling shutter); such points are mapped to the
  world with it and back into the vehicle frame of the frame's ``world_from_vehicle``.

Everything here is float64 numpy and only touches valid pixels; the official code runs in float32.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def uniform_inclinations(height: int, inclination_min: float, inclination_max: float) -> NDArray[np.float64]:
    """(height,) ascending bin-centre inclinations (radians) for a lidar without listed beam angles."""
    k = np.arange(height, dtype=np.float64)
    return inclination_min + (k + 0.5) / height * (inclination_max - inclination_min)


def row_inclinations(
    height: int,
    values: NDArray[np.floating] | None,
    inclination_min: float,
    inclination_max: float,
) -> NDArray[np.float64]:
    """(height,) inclination (radians) of each range-image row, row 0 first (the highest beam).

    ``values`` is the calibration's ascending ``beam_inclination.values`` (or None / empty for the uniform
    case).
    """
    if values is not None and len(values) > 0:
        asc = np.asarray(values, dtype=np.float64)
        if asc.shape != (height,):
            raise ValueError(f"beam_inclination.values has {asc.size} entries, range image has {height} rows")
    else:
        asc = uniform_inclinations(height, inclination_min, inclination_max)
    return asc[::-1].copy()


def extrinsic_yaw(extrinsic: NDArray[np.floating]) -> float:
    """Yaw (radians) of a (4, 4) vehicle_from_sensor extrinsic: ``atan2(R[1, 0], R[0, 0])``."""
    e = np.asarray(extrinsic, dtype=np.float64)
    return float(np.arctan2(e[1, 0], e[0, 0]))


def column_azimuths(width: int, extrinsic: NDArray[np.floating]) -> NDArray[np.float64]:
    """(width,) sensor-frame azimuth (radians) of each column, column 0 first."""
    ratios = (np.arange(width, 0, -1, dtype=np.float64) - 0.5) / width
    return (ratios * 2.0 - 1.0) * np.pi - extrinsic_yaw(extrinsic)


def euler_to_rotation(
    roll: NDArray[np.floating], pitch: NDArray[np.floating], yaw: NDArray[np.floating]
) -> NDArray[np.float64]:
    """(..., 3, 3) rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (3-2-1 Euler angles, radians)."""
    r, p, y = (np.asarray(a, dtype=np.float64) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    out = np.empty(r.shape + (3, 3), dtype=np.float64)
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def rotation_to_euler(rotation: NDArray[np.floating]) -> NDArray[np.float64]:
    """(..., 3) roll, pitch, yaw of (..., 3, 3) rotations (inverse of :func:`euler_to_rotation`
    for |pitch| < pi/2)."""
    R = np.asarray(rotation, dtype=np.float64)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def sensor_directions(
    rows: NDArray[np.integer],
    cols: NDArray[np.integer],
    inclination: NDArray[np.float64],
    azimuth: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(N, 3) unit ray directions in the sensor frame of pixels (rows (N,), cols (N,)).

    Trigonometry is done once per row and per column, then gathered.
    """
    cos_inc, sin_inc = np.cos(inclination)[rows], np.sin(inclination)[rows]
    cos_az, sin_az = np.cos(azimuth)[cols], np.sin(azimuth)[cols]
    return np.stack([cos_az * cos_inc, sin_az * cos_inc, sin_inc], axis=-1)


def rotate_euler(points: NDArray[np.float64], rpy: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3) ``Rz(yaw) @ Ry(pitch) @ Rx(roll) @ p`` per point for (N, 3) roll / pitch / yaw, without
    building (N, 3, 3) matrices."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    cr, sr = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    y, z = cr * y - sr * z, sr * y + cr * z
    cp, sp = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    x, z = cp * x + sp * z, -sp * x + cp * z
    cy, sy = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    x, y = cy * x - sy * y, sy * x + cy * y
    return np.stack([x, y, z], axis=-1)


def pixels_to_vehicle(
    ranges: NDArray[np.floating],
    rows: NDArray[np.integer],
    cols: NDArray[np.integer],
    extrinsic: NDArray[np.floating],
    inclination: NDArray[np.float64],
    azimuth: NDArray[np.float64],
    pixel_pose: NDArray[np.floating] | None = None,
    world_from_vehicle: NDArray[np.floating] | None = None,
) -> NDArray[np.float64]:
    """(N, 3) vehicle-frame points (m) of pixels with range ``ranges`` (N,) at (rows, cols).

    extrinsic:          (4, 4) vehicle_from_sensor.
    inclination:        (H,) per-row inclination from :func:`row_inclinations`.
    azimuth:            (W,) per-column sensor azimuth from :func:`column_azimuths`.
    pixel_pose:         optional (N, 6) roll, pitch, yaw, x, y, z: world_from_vehicle at each pixel's
                        capture.
    world_from_vehicle: (4, 4) the frame's pose, required with ``pixel_pose``.
    """
    ext = np.asarray(extrinsic, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    pts = sensor_directions(rows, cols, inclination, azimuth) * r[:, None]
    pts = pts @ ext[:3, :3].T + ext[:3, 3]
    if pixel_pose is None:
        return pts
    if world_from_vehicle is None:
        raise ValueError("world_from_vehicle is required when pixel_pose is given")
    pose = np.asarray(pixel_pose, dtype=np.float64)
    frame = np.asarray(world_from_vehicle, dtype=np.float64)
    # inv(frame) @ pixel_pose @ p, with the world translations subtracted first (t_pixel - t_frame) so that
    # kilometre-scale coordinates never meet metre-scale points.
    rel = rotate_euler(pts, pose[:, 0:3]) + (pose[:, 3:6] - frame[:3, 3])
    return rel @ frame[:3, :3]


def range_image_to_points(
    range_image: NDArray[np.floating],
    extrinsic: NDArray[np.floating],
    inclination: NDArray[np.float64],
    pixel_pose: NDArray[np.floating] | None = None,
    world_from_vehicle: NDArray[np.floating] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float32], NDArray[np.int64], NDArray[np.int64]]:
    """Valid pixels of one range image return to vehicle-frame points, in row-major pixel order.

    range_image: (H, W, 4) float32 range / intensity / elongation / no-label-zone flag.
    pixel_pose:  optional (H, W, 6) per-pixel world_from_vehicle (roll, pitch, yaw, x, y, z); needs
                 ``world_from_vehicle`` (4, 4).
    Returns (points (N, 3) float64 m, features (N, 3) float32 intensity / elongation / flag, rows (N,),
    cols (N,)). The order equals the official ``convert_range_image_to_point_cloud`` (``tf.where`` on
    ``range > 0``).
    """
    ri = np.asarray(range_image)
    h, w = ri.shape[:2]
    rows, cols = np.nonzero(ri[..., 0] > 0)
    azimuth = column_azimuths(w, extrinsic)
    pose = None if pixel_pose is None else np.asarray(pixel_pose)[rows, cols]
    if inclination.shape != (h,):
        raise ValueError(f"inclination has shape {inclination.shape}, range image has {h} rows")
    pts = pixels_to_vehicle(
        ri[rows, cols, 0], rows, cols, extrinsic, inclination, azimuth, pose, world_from_vehicle
    )
    feats = np.asarray(ri[rows, cols, 1:4], dtype=np.float32)
    return pts, feats, rows.astype(np.int64), cols.astype(np.int64)
