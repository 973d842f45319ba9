"""Write logs in the Argoverse 2 sensor-dataset layout, with the official files' columns and dtypes.

Layout written (what the reader in :mod:`fsd.data.av2` and the official ``av2`` ``AV2SensorDataLoader``
open)::

    {root}/{split}/{log_id}/
        sensors/lidar/{timestamp_ns}.feather   x, y, z float16 (ego frame, m); intensity uint8; laser_number
        uint8;
                                                offset_ns int32
        annotations.feather                    timestamp_ns int64, track_uuid, category (string), length_m,
        width_m,
                                                height_m, qw, qx, qy, qz, tx_m, ty_m, tz_m (float64, ego
                                                frame),
                                                num_interior_pts int64
        city_SE3_egovehicle.feather            timestamp_ns int64, qw, qx, qy, qz, tx_m, ty_m, tz_m float64
        calibration/egovehicle_SE3_sensor.feather  sensor_name string (up_lidar, down_lidar), qw..qz,
        tx_m..tz_m
        map/log_map_archive_{log_id}____{CITY}_city_00000.json   vector map (lane segments, drivable areas)

Only the LiDAR-side files are written (no camera images or intrinsics).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
from numpy.typing import NDArray

from fsd.atomic import atomic_dir, atomic_path, clean_stale_temps, write_text
from fsd.structures import Frame

LIDAR_SCHEMA = pa.schema(
    [
        ("x", pa.float16()),
        ("y", pa.float16()),
        ("z", pa.float16()),
        ("intensity", pa.uint8()),
        ("laser_number", pa.uint8()),
        ("offset_ns", pa.int32()),
    ]
)
ANNOTATION_SCHEMA = pa.schema(
    [("timestamp_ns", pa.int64()), ("track_uuid", pa.string()), ("category", pa.string())]
    + [
        (n, pa.float64())
        for n in ("length_m", "width_m", "height_m", "qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
    ]
    + [("num_interior_pts", pa.int64())]
)
POSE_SCHEMA = pa.schema(
    [("timestamp_ns", pa.int64())]
    + [(n, pa.float64()) for n in ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")]
)
SENSOR_POSE_SCHEMA = pa.schema(
    [("sensor_name", pa.string())]
    + [(n, pa.float64()) for n in ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")]
)


def rotation_to_quat(R: NDArray[np.floating]) -> NDArray[np.float64]:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (qw, qx, qy, qz) with qw >= 0."""
    R = np.asarray(R, dtype=np.float64)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    # Sheppard: each of the four candidates is well conditioned where its diagonal combination is largest.
    cand = np.stack(
        [
            np.stack(
                [
                    1 + m00 + m11 + m22,
                    R[..., 2, 1] - R[..., 1, 2],
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 1, 0] - R[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 2, 1] - R[..., 1, 2],
                    1 + m00 - m11 - m22,
                    R[..., 0, 1] + R[..., 1, 0],
                    R[..., 0, 2] + R[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 0, 2] - R[..., 2, 0],
                    R[..., 0, 1] + R[..., 1, 0],
                    1 - m00 + m11 - m22,
                    R[..., 1, 2] + R[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R[..., 1, 0] - R[..., 0, 1],
                    R[..., 0, 2] + R[..., 2, 0],
                    R[..., 1, 2] + R[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        -2,
    )
    best = np.argmax(
        np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1), -1
    )
    q = np.take_along_axis(cand, best[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _pose_row(T: NDArray[np.float64]) -> list[float]:
    return [*rotation_to_quat(T[:3, :3]).tolist(), *T[:3, 3].tolist()]


def _write(table: pa.Table, path: Path) -> None:
    with atomic_path(path) as tmp:
        feather.write_feather(table, str(tmp))


def write_sweep(
    path: Path,
    frame: Frame,
    laser_number: NDArray[np.integer] | None = None,
    offset_ns: NDArray[np.integer] | None = None,
) -> None:
    """One ``sensors/lidar/{timestamp_ns}.feather``: ego-frame x/y/z as float16, intensity clipped to uint8.

    ``laser_number`` / ``offset_ns`` (N,) default to zeros when the frame does not carry them.
    """
    n = frame.num_points
    intensity = frame.channel("intensity") if "intensity" in frame.channels else np.zeros(n, np.float32)
    lasers = np.zeros(n, np.uint8) if laser_number is None else np.asarray(laser_number)
    offsets = np.zeros(n, np.int32) if offset_ns is None else np.asarray(offset_ns)
    if len(lasers) != n or len(offsets) != n:
        raise ValueError(f"{path}: laser_number/offset_ns must have one entry per point ({n})")
    bad = ~np.isfinite(frame.xyz).all(axis=1)
    if bad.any():
        raise ValueError(
            f"{path}: {int(bad.sum())} points with non-finite x/y/z (first at row {np.argmax(bad)})"
        )
    xyz = frame.xyz.astype(np.float16)
    cols = [
        pa.array(xyz[:, 0]),
        pa.array(xyz[:, 1]),
        pa.array(xyz[:, 2]),
        pa.array(np.clip(np.round(intensity), 0, 255).astype(np.uint8)),
        pa.array(lasers.astype(np.uint8)),
        pa.array(offsets.astype(np.int32)),
    ]
    _write(pa.Table.from_arrays(cols, schema=LIDAR_SCHEMA), path)


def annotations_table(frames: Iterable[Frame]) -> pa.Table:
    """All frames' GT boxes as AV2 ``annotations.feather`` rows (ego frame, gravity centre, quaternion)."""
    cols: dict[str, list[Any]] = {name: [] for name in ANNOTATION_SCHEMA.names}
    for f in frames:
        m = len(f.boxes)
        if m == 0:
            continue
        t, lwh, q = f.boxes.to_av2()
        cols["timestamp_ns"] += [int(f.timestamp_ns)] * m
        cols["track_uuid"] += [str(x) for x in f.track_ids]
        cols["category"] += [str(x) for x in f.class_names]
        for j, name in enumerate(("length_m", "width_m", "height_m")):
            cols[name] += lwh[:, j].tolist()
        for j, name in enumerate(("qw", "qx", "qy", "qz")):
            cols[name] += q[:, j].tolist()
        for j, name in enumerate(("tx_m", "ty_m", "tz_m")):
            cols[name] += t[:, j].tolist()
        cols["num_interior_pts"] += np.asarray(f.num_interior_pts, dtype=np.int64).tolist()
    return pa.Table.from_pydict(cols, schema=ANNOTATION_SCHEMA)


def poses_table(timestamps_ns: list[int], poses: list[NDArray[np.float64]]) -> pa.Table:
    rows = [_pose_row(T) for T in poses]
    data: dict[str, list[Any]] = {"timestamp_ns": [int(t) for t in timestamps_ns]}
    for j, name in enumerate(POSE_SCHEMA.names[1:]):
        data[name] = [r[j] for r in rows]
    return pa.Table.from_pydict(data, schema=POSE_SCHEMA)


def empty_vector_map() -> dict[str, Any]:
    return {"pedestrian_crossings": {}, "lane_segments": {}, "drivable_areas": {}}


def write_log(
    root: str | Path,
    split: str,
    frames: Iterable[Frame | tuple[Frame, NDArray[np.integer], NDArray[np.integer]]],
    ego_T_lidar: NDArray[np.floating] | None = None,
    vector_map: Mapping[str, Any] | None = None,
    city: str = "SYN",
    *,
    overwrite: bool = False,
) -> Path:
    """Write one log; returns its directory ``{root}/{split}/{log_id}``.

    frames:       Frames of one log (same ``log_id``, increasing timestamps), or (frame, laser_number (N,),
                  offset_ns (N,)) tuples to keep the per-point sensor fields.
    ego_T_lidar:  (4, 4) LiDAR mount in the ego frame, written for both ``up_lidar`` and ``down_lidar``
                  (identity when None).
    vector_map:   AV2 vector-map dict (``lane_segments``, ``drivable_areas``, ``pedestrian_crossings``); empty
                  when None. ``city`` is the city code in the map file name (what ``get_city_name`` returns).
    overwrite:    replace a log of the same id already there (else ``FileExistsError``, raised at the first
                  frame, before anything is written).

    The log is written into a temporary folder and renamed into place when complete
    (:func:`fsd.atomic.atomic_dir`): a reader never sees half a log, and a replaced log keeps none of the old
    one's sweeps.
    """
    items = iter(frames)
    first = next(items, None)
    if first is None:
        raise ValueError("write_log got no frames")
    frame0 = first[0] if isinstance(first, tuple) else first
    if not frame0.log_id:
        raise ValueError(
            f"frame at {frame0.timestamp_ns} has no log_id; write_log needs it for the directory"
        )
    log_id = frame0.log_id
    log_dir = Path(root) / split / log_id
    if log_dir.exists() and not overwrite:
        raise FileExistsError(f"{log_dir}: a log {log_id} is already there; pass overwrite (--overwrite)")
    clean_stale_temps(log_dir.parent)
    with atomic_dir(log_dir) as tmp_dir:
        _write_log_files(tmp_dir, log_id, itertools.chain([first], items), ego_T_lidar, vector_map, city)
    return log_dir


def _write_log_files(
    log_dir: Path,
    log_id: str,
    frames: Iterable[Frame | tuple[Frame, NDArray[np.integer], NDArray[np.integer]]],
    ego_T_lidar: NDArray[np.floating] | None,
    vector_map: Mapping[str, Any] | None,
    city: str,
) -> None:
    kept: list[Frame] = []
    for item in frames:
        frame, lasers, offsets = item if isinstance(item, tuple) else (item, None, None)
        if frame.log_id != log_id:
            raise ValueError(f"write_log got frames of two logs: {log_id!r} and {frame.log_id!r}")
        if kept and frame.timestamp_ns <= kept[-1].timestamp_ns:
            raise ValueError(
                f"log {log_id}: timestamps must increase, got {frame.timestamp_ns} after "
                f"{kept[-1].timestamp_ns}"
            )
        write_sweep(log_dir / "sensors" / "lidar" / f"{frame.timestamp_ns}.feather", frame, lasers, offsets)
        # Keep only what the log-level tables need (not the points).
        kept.append(frame.select_points(np.zeros(0, dtype=np.int64)))
    _write(annotations_table(kept), log_dir / "annotations.feather")
    _write(
        poses_table([f.timestamp_ns for f in kept], [f.city_T_ego for f in kept]),
        log_dir / "city_SE3_egovehicle.feather",
    )
    T = np.eye(4) if ego_T_lidar is None else np.asarray(ego_T_lidar, dtype=np.float64)
    row = _pose_row(T)
    sensors = {"sensor_name": ["up_lidar", "down_lidar"]}
    sensors.update({name: [row[j], row[j]] for j, name in enumerate(SENSOR_POSE_SCHEMA.names[1:])})
    _write(
        pa.Table.from_pydict(sensors, schema=SENSOR_POSE_SCHEMA),
        log_dir / "calibration" / "egovehicle_SE3_sensor.feather",
    )
    map_path = log_dir / "map" / f"log_map_archive_{log_id}____{city}_city_00000.json"
    write_text(map_path, json.dumps(dict(vector_map) if vector_map is not None else empty_vector_map()))
