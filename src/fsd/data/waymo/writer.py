"""Synthetic Waymo v2 segments: realistic lidar calibrations, ray casting of a box world, and the parquet
writer.

Used by the tests and the benchmark (no real Waymo sample can be shipped), and by anyone who wants a
v2-shaped log
to try the pipeline on. The geometry is the inverse of :mod:`fsd.data.waymo.range_image`: every pixel's ray is
built from the same row inclination / column azimuth / extrinsic / per-pixel pose and cast into the world, so
the
range written is the distance to the surface, and the generating points are kept for round-trip checks.

World: a ground plane plus boxes (labelled objects that may move, and unlabelled buildings); the ego vehicle
drives
an arc with a little pitch and roll. The TOP lidar is a rolling shutter: column ``j`` is captured at
``t_frame + ((j + 0.5) / W - 0.5) * sweep_s`` with the vehicle pose of that instant, recorded per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from fsd.data.waymo import schema as S
from fsd.data.waymo.range_image import (
    column_azimuths,
    euler_to_rotation,
    rotation_to_euler,
    sensor_directions,
)
from fsd.data.waymo.reader import LaserImages, LidarCalibration, component_path

GROUND = -2  # surface id of the ground plane; -1 = nothing hit; >= 0 box index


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
    """(64,) ascending TOP beam inclinations (rad): +2.4 deg to -17.6 deg, denser near the horizon as on the
    real
    sensor (spacing grows with depression), with a small deterministic jitter so no formula reproduces
    them."""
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


@dataclass(frozen=True)
class Trajectory:
    """Ego motion: an arc at ``speed`` m/s and ``yaw_rate`` rad/s from ``origin`` (world x, y, z) and
    ``yaw0``, with
    pitch / roll wobble. ``world_from_vehicle(t)`` gives the (4, 4) pose at time ``t`` seconds."""

    origin: tuple[float, float, float] = (35.0, -20.0, 0.3)
    yaw0: float = 0.4
    speed: float = 10.0
    yaw_rate: float = 0.15
    wobble: float = 0.01

    def world_from_vehicle(self, t: NDArray[np.float64] | float) -> NDArray[np.float64]:
        t = np.asarray(t, dtype=np.float64)
        yaw = self.yaw0 + self.yaw_rate * t
        if abs(self.yaw_rate) > 1e-9:
            x = self.speed / self.yaw_rate * (np.sin(yaw) - np.sin(self.yaw0))
            y = -self.speed / self.yaw_rate * (np.cos(yaw) - np.cos(self.yaw0))
        else:
            x, y = self.speed * t * np.cos(self.yaw0), self.speed * t * np.sin(self.yaw0)
        pitch = self.wobble * np.sin(2 * np.pi * t / 1.3)
        roll = 0.5 * self.wobble * np.sin(2 * np.pi * t / 0.9)
        out = np.zeros(t.shape + (4, 4))
        out[..., :3, :3] = euler_to_rotation(roll, pitch, yaw)
        out[..., 0, 3] = self.origin[0] + x
        out[..., 1, 3] = self.origin[1] + y
        out[..., 2, 3] = self.origin[2] + 0.02 * np.sin(2 * np.pi * t / 0.7)
        out[..., 3, 3] = 1.0
        return out


@dataclass(frozen=True)
class BoxWorld:
    """Boxes in the world frame at t = 0 and a ground plane.

    boxes:      (M, 7) x, y, z, length, width, height, yaw (world frame, m / rad).
    velocity:   (M, 3) m/s in the world frame.
    types:      (M,) int64 Waymo BoxType, -1 for unlabelled structure (buildings).
    ids:        (M,) str object ids.
    reflectivity: (M,) intensity scale.
    """

    boxes: NDArray[np.float64]
    velocity: NDArray[np.float64]
    types: NDArray[np.int64]
    ids: NDArray[np.str_]
    reflectivity: NDArray[np.float64]
    ground_z: float = 0.0
    nlz: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # world x0, y0, x1, y1 no-label zone

    def boxes_at(self, t: float) -> NDArray[np.float64]:
        b = self.boxes.copy()
        b[:, :3] += self.velocity * t
        return b


def random_box_world(
    trajectory: Trajectory, duration_s: float, seed: int = 0, num_objects: int = 40
) -> BoxWorld:
    """Objects scattered around the ego path (vehicles, pedestrians, cyclists, signs) plus buildings along
    it."""
    rng = np.random.default_rng(seed)
    centre = trajectory.world_from_vehicle(np.linspace(0, duration_s, 8))[:, :3, 3]
    ground = trajectory.origin[2] - 0.3
    dims = {1: (4.6, 1.95, 1.65), 2: (0.85, 0.8, 1.75), 3: (0.25, 0.7, 2.3), 4: (1.8, 0.7, 1.7)}
    speeds = {1: 8.0, 2: 1.3, 3: 0.0, 4: 4.0}
    rows, vel, types, refl = [], [], [], []
    for k in range(num_objects):
        t = int(rng.choice([1, 1, 1, 2, 2, 3, 4]))
        anchor = centre[rng.integers(len(centre))]
        r, a = rng.uniform(4.0, 55.0), rng.uniform(-np.pi, np.pi)
        if k < 8:  # a few near the ego so the short-range lidars see objects too
            r = rng.uniform(4.0, 12.0)
        lwh = np.array(dims[t]) * rng.uniform(0.85, 1.15, 3)
        yaw = rng.uniform(-np.pi, np.pi)
        rows.append([anchor[0] + r * np.cos(a), anchor[1] + r * np.sin(a), ground + lwh[2] / 2, *lwh, yaw])
        moving = rng.random() < 0.6
        vel.append([speeds[t] * np.cos(yaw) * moving, speeds[t] * np.sin(yaw) * moving, 0.0])
        types.append(t)
        refl.append({1: 0.6, 2: 0.25, 3: 1.4, 4: 0.35}[t])
    ego_yaw = trajectory.yaw0 + trajectory.yaw_rate * duration_s / 2
    for side in (-1, 1):  # two building rows parallel to the mean heading, 22 m either side
        for k in range(-3, 4):
            along = 30.0 * k
            c = centre.mean(0) + along * np.array([np.cos(ego_yaw), np.sin(ego_yaw), 0.0])
            c += side * 22.0 * np.array([-np.sin(ego_yaw), np.cos(ego_yaw), 0.0])
            h = rng.uniform(6.0, 15.0)
            rows.append([c[0], c[1], ground + h / 2, 24.0, 8.0, h, ego_yaw])
            vel.append([0.0, 0.0, 0.0])
            types.append(-1)
            refl.append(0.15)
    n = len(rows)
    ids = np.array([f"obj_{i:03d}" if types[i] >= 0 else f"building_{i:03d}" for i in range(n)])
    nlz_c = centre[0] + 15.0 * np.array([np.cos(trajectory.yaw0 + 0.5), np.sin(trajectory.yaw0 + 0.5), 0.0])
    return BoxWorld(
        np.array(rows),
        np.array(vel),
        np.array(types, dtype=np.int64),
        ids,
        np.array(refl),
        ground,
        (nlz_c[0] - 4, nlz_c[1] - 4, nlz_c[0] + 4, nlz_c[1] + 4),
    )


def cast_rays(
    origins: NDArray[np.float64],
    dirs: NDArray[np.float64],
    boxes: NDArray[np.float64],
    ground_z: float,
    max_range: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    """First and second surfaces hit by rays (origins (P, 3), unit dirs (P, 3)) within ``max_range``.

    boxes (M, 7) world boxes. Returns (t1 (P,), id1 (P,), t2 (P,), id2 (P,)): distances (inf when no hit) and
    surface ids (box index, :data:`GROUND`, or -1). The second surface is the nearest other surface behind
    the first.
    Each box is only tested against the rays whose azimuth can reach it (rays sorted by azimuth once).
    """
    p = len(origins)
    t1 = np.full(p, np.inf)
    id1 = np.full(p, -1, dtype=np.int64)
    t2 = np.full(p, np.inf)
    id2 = np.full(p, -1, dtype=np.int64)

    def merge(idx: NDArray[np.int64] | slice, t_new: NDArray[np.float64], sid: int) -> None:
        a1, b1, a2, b2 = t1[idx], id1[idx], t2[idx], id2[idx]
        first = t_new < a1
        second = ~first & (t_new < a2)
        t2[idx] = np.where(first, a1, np.where(second, t_new, a2))
        id2[idx] = np.where(first, b1, np.where(second, sid, b2))
        t1[idx] = np.where(first, t_new, a1)
        id1[idx] = np.where(first, sid, b1)

    with np.errstate(divide="ignore", invalid="ignore"):
        t_g = (ground_z - origins[:, 2]) / dirs[:, 2]
    merge(slice(None), np.where((dirs[:, 2] < 0) & (t_g > 0) & (t_g <= max_range), t_g, np.inf), GROUND)

    phi = np.arctan2(dirs[:, 1], dirs[:, 0])
    order = np.argsort(phi, kind="stable")
    phi_sorted = phi[order]
    centre = origins.mean(0)
    spread = float(np.linalg.norm(origins - centre, axis=1).max()) if p else 0.0
    for m, b in enumerate(boxes):
        radius = float(np.linalg.norm(b[3:6])) / 2 + spread
        dist = float(np.linalg.norm(b[:2] - centre[:2]))
        if dist - radius > max_range:
            continue
        if dist <= radius * 1.05:
            idx = np.arange(p)
        else:
            mid = np.arctan2(b[1] - centre[1], b[0] - centre[0])
            half = np.arcsin(min(1.0, radius / dist)) + 1e-3
            lo, hi = mid - half, mid + half
            parts = []
            for a0, a1_ in ((lo, hi), (lo - 2 * np.pi, hi - 2 * np.pi), (lo + 2 * np.pi, hi + 2 * np.pi)):
                i0, i1 = np.searchsorted(phi_sorted, [a0, a1_])
                if i1 > i0:
                    parts.append(order[i0:i1])
            if not parts:
                continue
            idx = np.concatenate(parts)
        c, s = np.cos(b[6]), np.sin(b[6])
        o_w, d_w = origins[idx], dirs[idx]
        rel = o_w - b[:3]
        o = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], axis=1)
        d = np.stack([c * d_w[:, 0] + s * d_w[:, 1], -s * d_w[:, 0] + c * d_w[:, 1], d_w[:, 2]], axis=1)
        d = np.where(np.abs(d) < 1e-12, 1e-12, d)
        half_size = b[3:6] / 2
        t_a = (-half_size - o) / d
        t_b = (half_size - o) / d
        t_near = np.minimum(t_a, t_b).max(1)
        t_far = np.maximum(t_a, t_b).min(1)
        hit = (t_near <= t_far) & (t_near > 1e-6) & (t_near <= max_range)
        if hit.any():
            merge(idx[hit], t_near[hit], m)
    return t1, id1, t2, id2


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
    world: BoxWorld,
    trajectory: Trajectory,
    t_s: float,
    timestamp_micros: int,
    specs: dict[int, LidarSpec],
    rng: np.random.Generator,
    sweep_s: float = 0.1,
) -> SimulatedFrame:
    """Ray-cast every lidar of ``specs`` at time ``t_s`` (s) into ``world``; see the module docstring."""
    frame_pose = trajectory.world_from_vehicle(t_s)
    vehicle_from_world = np.linalg.inv(frame_pose)
    boxes_w = world.boxes_at(t_s)
    images: dict[int, LaserImages] = {}
    truth: dict[tuple[int, int], NDArray[np.float64]] = {}
    hits_per_box = np.zeros((len(boxes_w), 2), dtype=np.int64)  # all lidars, TOP only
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
            col_pose = trajectory.world_from_vehicle(col_t)
            rpyxyz = np.concatenate([rotation_to_euler(col_pose[:, :3, :3]), col_pose[:, :3, 3]], axis=1)
            pose_img = np.broadcast_to(rpyxyz.astype(np.float32)[None], (h, w, 6)).copy()
            # cast with the stored (float32) pose so the file is self-consistent
            p64 = pose_img[0].astype(np.float64)  # (W, 6): the pose is per column
            rot = euler_to_rotation(p64[:, 0], p64[:, 1], p64[:, 2])
            origins = (np.einsum("wij,j->wi", rot, origin_v) + p64[:, 3:6])[cols]
            dirs_w = np.einsum("wij,hwj->hwi", rot, dirs_v.reshape(h, w, 3)).reshape(-1, 3)
        else:
            pose_img = None
            origins = np.broadcast_to(frame_pose[:3, :3] @ origin_v + frame_pose[:3, 3], dirs_v.shape)
            dirs_w = dirs_v @ frame_pose[:3, :3].T
        t1, id1, t2, id2 = cast_rays(
            np.ascontiguousarray(origins), dirs_w, boxes_w, world.ground_z, spec.max_range
        )
        valid1 = np.isfinite(t1)
        if laser != S.TOP:  # the body blocks short-range lidars looking back across the car
            rel = np.abs(
                np.angle(
                    np.exp(
                        1j
                        * (
                            np.arctan2(dirs_v[:, 1], dirs_v[:, 0])
                            - np.arctan2(calib.extrinsic[1, 0], calib.extrinsic[0, 0])
                        )
                    )
                )
            )
            valid1 &= rel < np.deg2rad(60)
        dropped = valid1 & (rng.random(len(t1)) < 0.01)  # range 0: a return filtered by the sensor
        valid1 &= ~dropped
        # second returns: often behind object edges and signs, rarely elsewhere
        p2 = np.where(id1 >= 0, 0.3, 0.02)
        valid2 = valid1 & np.isfinite(t2) & (rng.random(len(t1)) < p2)
        ret_images = []
        for ret, (tt, ii, valid) in enumerate(((t1, id1, valid1), (t2, id2, valid2)), start=1):
            img = np.zeros((h * w, 4), dtype=np.float32)
            img[:, 0] = np.where(valid, tt, -1.0)
            img[dropped if ret == 1 else np.zeros(len(tt), bool), 0] = 0.0
            hit_w = origins + dirs_w * np.where(valid, tt, 0.0)[:, None]
            refl = np.where(ii >= 0, world.reflectivity[np.maximum(ii, 0)], 0.08)
            img[:, 1] = np.where(
                valid, refl * (0.8 + 0.4 * rng.random(len(tt))) / (1 + 0.02 * np.where(valid, tt, 0)), 0.0
            )
            img[:, 2] = np.where(valid, rng.random(len(tt)) * (0.3 if ret == 1 else 0.8), 0.0)
            x0, y0, x1, y1 = world.nlz
            in_nlz = (hit_w[:, 0] >= x0) & (hit_w[:, 0] <= x1) & (hit_w[:, 1] >= y0) & (hit_w[:, 1] <= y1)
            img[:, 3] = np.where(valid, np.where(in_nlz, 1.0, -1.0), -1.0)
            keep = img[:, 0] > 0  # row-major order, as the reader emits
            truth[(laser, ret)] = hit_w[keep] @ vehicle_from_world[:3, :3].T + vehicle_from_world[:3, 3]
            boxes_hit = ii[keep]
            boxes_hit = boxes_hit[boxes_hit >= 0]
            np.add.at(hits_per_box[:, 0], boxes_hit, 1)
            if laser == S.TOP:
                np.add.at(hits_per_box[:, 1], boxes_hit, 1)
            ret_images.append(img.reshape(h, w, 4))
        images[laser] = LaserImages(laser, (ret_images[0], ret_images[1]), pose_img)

    labelled = (world.types >= 0) & (
        hits_per_box[:, 0] > 0
    )  # as in Waymo, only boxes with points are labelled
    b = boxes_w[labelled].copy()
    b[:, :3] = b[:, :3] @ vehicle_from_world[:3, :3].T + vehicle_from_world[:3, 3]
    vehicle_yaw = np.arctan2(frame_pose[1, 0], frame_pose[0, 0])
    b[:, 6] = np.angle(np.exp(1j * (b[:, 6] - vehicle_yaw)))
    speed = world.velocity[labelled] @ vehicle_from_world[:3, :3].T
    npts = hits_per_box[labelled, 0]
    return SimulatedFrame(
        timestamp_micros=timestamp_micros,
        world_from_vehicle=frame_pose,
        images=images,
        truth_points=truth,
        boxes=b,
        speed=speed,
        types=world.types[labelled],
        ids=world.ids[labelled],
        num_points=npts,
        num_top_points=hits_per_box[labelled, 1],
        difficulty=np.where(npts <= 5, 2, 1).astype(np.int64),
    )


def simulate_segment(
    num_frames: int = 2,
    seed: int = 0,
    trajectory: Trajectory | None = None,
    specs: dict[int, LidarSpec] | None = None,
    start_micros: int = 1_550_000_000_000_000,
) -> tuple[list[SimulatedFrame], dict[int, LidarSpec]]:
    """``num_frames`` frames at 10 Hz of a random box world; returns (frames, specs)."""
    trajectory = trajectory or Trajectory()
    specs = specs or waymo_lidar_specs()
    world = random_box_world(trajectory, 0.1 * num_frames, seed)
    rng = np.random.default_rng(seed + 1)
    frames = [
        simulate_frame(world, trajectory, 0.1 * k, start_micros + 100_000 * k, specs, rng)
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
) -> dict[str, Path]:
    """Write ``frames`` as a v2 segment ``{split_dir}/{component}/{segment}.parquet``; returns component ->
    path.

    The lidar component gets one row group per frame, as the reader must handle multi-group files.
    """
    split_dir = Path(split_dir)
    out: dict[str, Path] = {}

    def put(component: str, table: pa.Table, row_group_size: int | None = None) -> None:
        if component not in components:
            return
        path = component_path(split_dir, component, segment)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path, row_group_size=row_group_size)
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
        row_group_size=len(lasers),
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
