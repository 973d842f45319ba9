"""Synthetic Waymo v2 segments: realistic lidar calibrations, ray casting of a world, the parquet writer.

Used by the tests and the benchmark (no real Waymo sample can be shipped), and by anyone who wants a
v2-shaped log to try the pipeline on. The geometry is the inverse of :mod:`fsd.data.waymo.range_image`:
every pixel's ray is built from the same row inclination / column azimuth / extrinsic / per-pixel pose and
cast into the world (:mod:`fsd.data.waymo.world`), so the range written is the distance to the surface, and
the generating points are kept for round-trip checks.

The TOP lidar is a rolling shutter: column ``j`` is captured at ``t_frame + ((j + 0.5) / W - 0.5) * sweep_s``
with the vehicle pose of that instant, recorded per pixel in the ``lidar_pose`` component.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from fsd.atomic import atomic_path
from fsd.data.waymo import schema as S
from fsd.data.waymo.range_image import (
    column_azimuths,
    euler_to_rotation,
    rotation_to_euler,
    sensor_directions,
)
from fsd.data.waymo.reader import LaserImages, LidarCalibration, component_path
from fsd.data.waymo.world import ArcTrajectory, World, cast_rays, random_box_world


@dataclass(frozen=True)
class LidarSpec:
    """A lidar as simulated: its calibration, range-image size and maximum range (m)."""

    calibration: LidarCalibration
    height: int
    width: int
    max_range: float


def _extrinsic(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    e = np.eye(4)
    e[:3, :3] = euler_to_rotation(np.array(roll), np.array(pitch), np.array(yaw))
    e[:3, 3] = (x, y, z)
    return e


def top_inclinations() -> NDArray[np.float64]:
    """(64,) ascending TOP beam inclinations (rad), +2.4 to -17.6 deg: denser near the horizon as on
    the real sensor, with a small deterministic jitter so that no formula reproduces them."""
    u = np.linspace(0.0, 1.0, 64)
    deg = 2.4 - 20.0 * (0.55 * u + 0.45 * u**2)
    deg = deg + 0.013 * np.sin(np.arange(64) * 2.3)
    return np.sort(np.deg2rad(deg))


def waymo_lidar_specs() -> dict[int, LidarSpec]:
    """The five Waymo lidars with realistic mounting, image sizes (TOP 64 x 2650, others 200 x 600) and
    ranges."""
    top_incl = top_inclinations()
    top = LidarCalibration(
        1,
        _extrinsic(1.43, 0.0, 2.184, 0.0021, -0.0035, -0.0171),
        float(top_incl[0]),
        float(top_incl[-1]),
        top_incl,
    )
    short = {  # LaserName: (x, y, z, roll, pitch, yaw); FOV -90 .. +30 deg
        2: (4.07, 0.0, 0.691, 0.004, 0.0021, 0.0152),
        3: (3.245, 1.025, 0.981, -0.0032, 0.0056, np.pi / 2 + 0.0093),
        4: (3.245, -1.025, 0.981, 0.0051, -0.0027, -np.pi / 2 - 0.0071),
        5: (-1.154, 0.0, 0.466, 0.0018, 0.0043, np.pi - 0.0112),
    }
    specs = {1: LidarSpec(top, 64, 2650, 75.0)}
    for laser, pose in short.items():
        calib = LidarCalibration(laser, _extrinsic(*pose), -np.pi / 2, np.deg2rad(30.0), None)
        specs[laser] = LidarSpec(calib, 200, 600, 20.0)
    return specs


@dataclass
class SimulatedFrame:
    """One simulated frame: what the writer stores plus the truth for round-trip checks.

    images:       LaserName -> LaserImages (float32 range images, TOP pixel pose).
    truth_points: (LaserName, return 1|2) -> (N, 3) float64 vehicle-frame points of that image's valid pixels
    in
                  row-major pixel order (the generating surface points).
    boxes:        (K, 7) vehicle-frame label boxes; speed (K, 3) m/s vehicle frame; types (K,), ids (K,),
                  num_points (K,), num_top_points (K,), difficulty (K,).
    """

    timestamp_micros: int
    world_from_vehicle: NDArray[np.float64]
    images: dict[int, LaserImages]
    truth_points: dict[tuple[int, int], NDArray[np.float64]]
    boxes: NDArray[np.float64]
    speed: NDArray[np.float64]
    types: NDArray[np.int64]
    ids: NDArray[np.str_]
    num_points: NDArray[np.int64]
    num_top_points: NDArray[np.int64]
    difficulty: NDArray[np.int64]
    extra: dict[str, object] = field(default_factory=dict)


def simulate_frame(
    world: World,
    k: int,
    timestamp_micros: int,
    specs: dict[int, LidarSpec],
    rng: np.random.Generator,
    sweep_s: float = 0.1,
) -> SimulatedFrame:
    """Ray-cast every lidar of ``specs`` at frame ``k`` of ``world``; see the module docstring."""
    t_s = float(world.times_s[k])
    frame_pose = world.trajectory.world_from_vehicle(t_s)
    vehicle_from_world = np.linalg.inv(frame_pose)
    solids = world.solids_at(k)
    labels = world.labels_at(k)
    images: dict[int, LaserImages] = {}
    truth: dict[tuple[int, int], NDArray[np.float64]] = {}
    hits_per_label = np.zeros((len(labels.types), 2), dtype=np.int64)  # all lidars, TOP only
    for laser, spec in specs.items():
        h, w = spec.height, spec.width
        calib = spec.calibration
        incl = calib.row_inclinations(h)
        az = column_azimuths(w, calib.extrinsic)
        rows, cols = (a.ravel() for a in np.meshgrid(np.arange(h), np.arange(w), indexing="ij"))
        dirs_v = sensor_directions(rows, cols, incl, az) @ calib.extrinsic[:3, :3].T
        origin_v = calib.extrinsic[:3, 3]
        if laser == S.TOP:
            col_t = t_s + ((np.arange(w) + 0.5) / w - 0.5) * sweep_s
            col_pose = world.trajectory.world_from_vehicle(col_t)
            rpyxyz = np.concatenate([rotation_to_euler(col_pose[:, :3, :3]), col_pose[:, :3, 3]], axis=1)
            pose_img = np.broadcast_to(rpyxyz.astype(np.float32)[None], (h, w, 6)).copy()
            # cast with the stored (float32) pose so that the file is self-consistent
            p64 = pose_img[0].astype(np.float64)  # (W, 6): the pose is per column
            rot = euler_to_rotation(p64[:, 0], p64[:, 1], p64[:, 2])
            origins = (np.einsum("wij,j->wi", rot, origin_v) + p64[:, 3:6])[cols]
            dirs_w = np.einsum("wij,hwj->hwi", rot, dirs_v.reshape(h, w, 3)).reshape(-1, 3)
        else:
            pose_img = None
            origins = np.broadcast_to(frame_pose[:3, :3] @ origin_v + frame_pose[:3, 3], dirs_v.shape)
            dirs_w = dirs_v @ frame_pose[:3, :3].T
        t1, id1, t2, id2 = cast_rays(
            np.ascontiguousarray(origins), dirs_w, solids, world.ground, spec.max_range
        )
        valid1 = np.isfinite(t1)
        if laser != S.TOP:  # the body blocks the short-range lidars looking back across the car
            sensor_yaw = np.arctan2(calib.extrinsic[1, 0], calib.extrinsic[0, 0])
            rel = np.angle(np.exp(1j * (np.arctan2(dirs_v[:, 1], dirs_v[:, 0]) - sensor_yaw)))
            valid1 &= np.abs(rel) < np.deg2rad(60)
        dropped = valid1 & (rng.random(len(t1)) < 0.01)  # range 0: a return the sensor filtered
        valid1 &= ~dropped
        # second returns: often behind object edges, rarely elsewhere
        valid2 = valid1 & np.isfinite(t2) & (rng.random(len(t1)) < np.where(id1 >= 0, 0.3, 0.02))
        ret_images = []
        for ret, (tt, ii, valid) in enumerate(((t1, id1, valid1), (t2, id2, valid2)), start=1):
            img = np.zeros((h * w, 4), dtype=np.float32)
            img[:, 0] = np.where(valid, tt, -1.0)
            if ret == 1:
                img[dropped, 0] = 0.0
            t_ok = np.where(valid, tt, 0.0)
            hit_w = origins + dirs_w * t_ok[:, None]
            refl = np.where(ii >= 0, solids.reflectivity[np.maximum(ii, 0)], world.ground_reflectivity)
            img[:, 1] = np.where(valid, refl * (0.8 + 0.4 * rng.random(len(tt))) / (1 + 0.02 * t_ok), 0.0)
            img[:, 2] = np.where(valid, rng.random(len(tt)) * (0.3 if ret == 1 else 0.8), 0.0)
            x0, y0, x1, y1 = world.nlz
            in_nlz = (hit_w[:, 0] >= x0) & (hit_w[:, 0] <= x1) & (hit_w[:, 1] >= y0) & (hit_w[:, 1] <= y1)
            img[:, 3] = np.where(valid & in_nlz, 1.0, -1.0)
            keep = img[:, 0] > 0  # row-major order, as the reader emits
            truth[(laser, ret)] = hit_w[keep] @ vehicle_from_world[:3, :3].T + vehicle_from_world[:3, 3]
            hit_solid = ii[keep]
            owners = solids.owner[hit_solid[hit_solid >= 0]]
            owners = owners[owners >= 0]
            np.add.at(hits_per_label[:, 0], owners, 1)
            if laser == S.TOP:
                np.add.at(hits_per_label[:, 1], owners, 1)
            ret_images.append(img.reshape(h, w, 4))
        images[laser] = LaserImages(laser, (ret_images[0], ret_images[1]), pose_img)

    keep_label = hits_per_label[:, 0] > 0  # as on Waymo, only objects with points are labelled
    b = labels.boxes[keep_label].copy()
    b[:, :3] = b[:, :3] @ vehicle_from_world[:3, :3].T + vehicle_from_world[:3, 3]
    vehicle_yaw = np.arctan2(frame_pose[1, 0], frame_pose[0, 0])
    b[:, 6] = np.angle(np.exp(1j * (b[:, 6] - vehicle_yaw)))
    npts = hits_per_label[keep_label, 0]
    return SimulatedFrame(
        timestamp_micros=timestamp_micros,
        world_from_vehicle=frame_pose,
        images=images,
        truth_points=truth,
        boxes=b,
        speed=labels.velocity[keep_label] @ vehicle_from_world[:3, :3].T,
        types=labels.types[keep_label],
        ids=labels.ids[keep_label],
        num_points=npts,
        num_top_points=hits_per_label[keep_label, 1],
        difficulty=np.where(npts <= 5, 2, 1).astype(np.int64),
    )


def simulate_segment(
    num_frames: int = 2,
    seed: int = 0,
    trajectory: ArcTrajectory | None = None,
    specs: dict[int, LidarSpec] | None = None,
    start_micros: int = 1_550_000_000_000_000,
    world: World | None = None,
) -> tuple[list[SimulatedFrame], dict[int, LidarSpec]]:
    """Frames at 10 Hz of ``world`` (default: :func:`random_box_world` along ``trajectory``); returns
    (frames, specs). With a world, ``num_frames`` frames from its first are simulated."""
    specs = specs or waymo_lidar_specs()
    world = world or random_box_world(trajectory or ArcTrajectory(), num_frames, seed)
    if num_frames > len(world.times_s):
        raise ValueError(f"the world has {len(world.times_s)} frames, {num_frames} requested")
    rng = np.random.default_rng(seed + 1)
    frames = [
        simulate_frame(world, k, start_micros + int(round(world.times_s[k] * 1e6)), specs, rng)
        for k in range(num_frames)
    ]
    return frames, specs


# --- parquet -----------------------------------------------------------------------------------------------
def _list_array(arrays: list[NDArray[Any]], value_type: pa.DataType) -> pa.Array:
    offsets = np.concatenate([[0], np.cumsum([a.size for a in arrays])]).astype(np.int32)
    flat = np.concatenate([a.ravel() for a in arrays]) if arrays else np.zeros(0)
    return pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat, type=value_type))


def _fixed_list(rows: list[Any] | NDArray[Any], value_type: pa.DataType, size: int) -> pa.Array:
    flat = np.asarray(rows).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat, type=value_type), size)


def _image_columns(images: list[NDArray[np.float32] | None]) -> tuple[pa.Array, pa.Array]:
    present = [im for im in images if im is not None]
    values = _list_array([im for im in present], pa.float32())
    shapes = _fixed_list([list(im.shape) for im in present], pa.int32(), 3)
    if len(present) == len(images):
        return values, shapes
    # nulls where a return is absent
    mask = pa.array([im is None for im in images])
    idx = np.cumsum([im is not None for im in images]) - 1
    take = pa.array(np.maximum(idx, 0))
    return (
        pa.compute.if_else(mask, pa.scalar(None, values.type), values.take(take)),
        pa.compute.if_else(mask, pa.scalar(None, shapes.type), shapes.take(take)),
    )


def write_segment(
    split_dir: str | Path,
    segment: str,
    frames: list[SimulatedFrame],
    specs: dict[int, LidarSpec],
    components: tuple[str, ...] = S.COMPONENTS,
    lidar_rows_per_group: int | None = 5,
) -> dict[str, Path]:
    """Write ``frames`` as a v2 segment ``{split_dir}/{component}/{segment}.parquet``; returns component ->
    path.

    The lidar component gets row groups of ``lidar_rows_per_group`` rows (5 = one frame); None writes one row
    group, as the released files have few large ones.
    """
    split_dir = Path(split_dir)
    out: dict[str, Path] = {}

    def put(component: str, table: pa.Table, row_group_size: int | None = None) -> None:
        if component not in components:
            return
        path = component_path(split_dir, component, segment)
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp, row_group_size=row_group_size)
        out[component] = path

    lasers = sorted(specs)
    calib = [specs[x].calibration for x in lasers]
    put(
        S.LIDAR_CALIBRATION,
        pa.table(
            {
                S.KEY_SEGMENT: pa.array([segment] * len(lasers)),
                S.KEY_LASER: pa.array(lasers, type=pa.int8()),
                S.CALIB_EXTRINSIC: _fixed_list([c.extrinsic.ravel() for c in calib], pa.float64(), 16),
                S.CALIB_INCL_MIN: pa.array([c.inclination_min for c in calib], type=pa.float64()),
                S.CALIB_INCL_MAX: pa.array([c.inclination_max for c in calib], type=pa.float64()),
                S.CALIB_INCL_VALUES: pa.array(
                    [None if c.inclination_values is None else c.inclination_values.tolist() for c in calib],
                    type=pa.list_(pa.float64()),
                ),
            }
        ),
    )

    seg_col = []
    ts_col = []
    laser_col = []
    r1: list[NDArray[np.float32] | None] = []
    r2: list[NDArray[np.float32] | None] = []
    pose_rows: list[tuple[int, int, NDArray[np.float32]]] = []
    for f in frames:
        for laser in lasers:
            im = f.images[laser]
            seg_col.append(segment)
            ts_col.append(f.timestamp_micros)
            laser_col.append(laser)
            r1.append(im.returns[0])
            r2.append(im.returns[1])
            if im.pixel_pose is not None:
                pose_rows.append((f.timestamp_micros, laser, im.pixel_pose))
    v1, s1 = _image_columns(r1)
    v2, s2 = _image_columns(r2)
    put(
        S.LIDAR,
        pa.table(
            {
                S.KEY_SEGMENT: pa.array(seg_col),
                S.KEY_TIMESTAMP: pa.array(ts_col, type=pa.int64()),
                S.KEY_LASER: pa.array(laser_col, type=pa.int8()),
                S.RI1_VALUES: v1,
                S.RI1_SHAPE: s1,
                S.RI2_VALUES: v2,
                S.RI2_SHAPE: s2,
            }
        ),
        row_group_size=lidar_rows_per_group,
    )
    put(
        S.LIDAR_POSE,
        pa.table(
            {
                S.KEY_SEGMENT: pa.array([segment] * len(pose_rows)),
                S.KEY_TIMESTAMP: pa.array([p[0] for p in pose_rows], type=pa.int64()),
                S.KEY_LASER: pa.array([p[1] for p in pose_rows], type=pa.int8()),
                S.POSE_VALUES: _list_array([p[2] for p in pose_rows], pa.float32()),
                S.POSE_SHAPE: _fixed_list([list(p[2].shape) for p in pose_rows], pa.int32(), 3),
            }
        ),
    )
    put(
        S.VEHICLE_POSE,
        pa.table(
            {
                S.KEY_SEGMENT: pa.array([segment] * len(frames)),
                S.KEY_TIMESTAMP: pa.array([f.timestamp_micros for f in frames], type=pa.int64()),
                S.VEHICLE_POSE_TRANSFORM: _fixed_list(
                    [f.world_from_vehicle.ravel() for f in frames], pa.float64(), 16
                ),
            }
        ),
    )

    box_cols: dict[str, list[object]] = {
        c: []
        for c in (
            S.KEY_SEGMENT,
            S.KEY_TIMESTAMP,
            S.KEY_OBJECT,
            *S.BOX_CENTER,
            *S.BOX_SIZE,
            S.BOX_HEADING,
            S.BOX_TYPE,
            S.BOX_NUM_POINTS,
            S.BOX_NUM_TOP_POINTS,
            *S.BOX_SPEED,
            *S.BOX_ACCEL,
            S.BOX_DIFFICULTY,
            S.BOX_TRACKING_DIFFICULTY,
        )
    }
    for f in frames:
        k = len(f.boxes)
        box_cols[S.KEY_SEGMENT] += [segment] * k
        box_cols[S.KEY_TIMESTAMP] += [f.timestamp_micros] * k
        box_cols[S.KEY_OBJECT] += f.ids.tolist()
        for j, c in enumerate((*S.BOX_CENTER, *S.BOX_SIZE, S.BOX_HEADING)):
            box_cols[c] += f.boxes[:, j].tolist()
        box_cols[S.BOX_TYPE] += f.types.tolist()
        box_cols[S.BOX_NUM_POINTS] += f.num_points.tolist()
        box_cols[S.BOX_NUM_TOP_POINTS] += f.num_top_points.tolist()
        for j, c in enumerate(S.BOX_SPEED):
            box_cols[c] += f.speed[:, j].tolist()
        for c in S.BOX_ACCEL:
            box_cols[c] += [0.0] * k
        box_cols[S.BOX_DIFFICULTY] += f.difficulty.tolist()
        box_cols[S.BOX_TRACKING_DIFFICULTY] += f.difficulty.tolist()
    types = {
        S.KEY_SEGMENT: pa.string(),
        S.KEY_TIMESTAMP: pa.int64(),
        S.KEY_OBJECT: pa.string(),
        S.BOX_TYPE: pa.int8(),
        S.BOX_NUM_POINTS: pa.int64(),
        S.BOX_NUM_TOP_POINTS: pa.int64(),
        S.BOX_DIFFICULTY: pa.int8(),
        S.BOX_TRACKING_DIFFICULTY: pa.int8(),
    }
    put(S.LIDAR_BOX, pa.table({c: pa.array(v, type=types.get(c, pa.float64())) for c, v in box_cols.items()}))

    counts = []
    for f in frames:
        t, n = np.unique(f.types, return_counts=True)
        counts.append((t.tolist(), n.tolist()))
    put(
        S.STATS,
        pa.table(
            {
                S.KEY_SEGMENT: pa.array([segment] * len(frames)),
                S.KEY_TIMESTAMP: pa.array([f.timestamp_micros for f in frames], type=pa.int64()),
                S.STATS_TIME_OF_DAY: pa.array(["Day"] * len(frames)),
                S.STATS_LOCATION: pa.array(["location_synthetic"] * len(frames)),
                S.STATS_WEATHER: pa.array(["sunny"] * len(frames)),
                "[StatsComponent].lidar_object_counts.types": pa.array(
                    [c[0] for c in counts], type=pa.list_(pa.int8())
                ),
                "[StatsComponent].lidar_object_counts.counts": pa.array(
                    [c[1] for c in counts], type=pa.list_(pa.int32())
                ),
            }
        ),
    )
    return out
