"""Simulate LiDAR sweeps of a synthetic world: ray casting, sensor effects, GT boxes and per-point labels."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fsd.data.synthetic import road as rd
from fsd.data.synthetic.config import SensorConfig, WorldConfig
from fsd.data.synthetic.geometry import points_in_box_mask
from fsd.data.synthetic.raycast import (
    BOX,
    FACADE,
    GLASS,
    GROUND,
    MESH,
    NO_HIT,
    SELF,
    VEGETATION,
    Hits,
    Primitives,
    RayGrid,
    cast,
)
from fsd.data.synthetic.scene import Scene, build_scene
from fsd.structures import Boxes3D, Frame, make_se3

CHANNELS = ("x", "y", "z", "intensity")
# First timestamp of synthetic logs (ns); logs are spaced far apart so that timestamps never collide.
BASE_TIMESTAMP_NS = 315_900_000_000_000_000
INTENSITY_GAIN = 150.0
# The ego vehicle's body (length, width, height), metres: a mid-size sedan, as AV2's (its lidars sit about
# 0.5 m above its roof).
EGO_BODY_M = (4.9, 1.9, 1.5)
# The echo (reflectivity x (0.25 + 0.75 cos incidence)) that SensorConfig.detection_range_m refers to.
DETECTION_REFERENCE_ECHO = 0.3


@dataclass(frozen=True)
class Sweep:
    """One simulated sweep: the :class:`Frame` plus the raw per-point sensor fields AV2 stores.

    laser_number: (N,) uint8 laser index (0 = top beam); offset_ns: (N,) int32 firing time from the sweep
    start.
    """

    frame: Frame
    laser_number: NDArray[np.uint8]
    offset_ns: NDArray[np.int32]


def _rz(yaw: float) -> NDArray[np.float64]:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def actor_primitives(scene: Scene, k: int) -> Primitives:
    """City-frame primitives of every actor at frame ``k``; ``owner`` = actor index."""
    parts = scene.actor_parts
    if len(parts) == 0:
        return parts
    xy = np.stack([a.xy[k] for a in scene.actors])  # (K, 2)
    yaw = np.array([a.yaw[k] for a in scene.actors])
    zc = scene.surface_height(xy) + np.array([a.shape.dims[2] / 2 for a in scene.actors])
    o = parts.owner
    c, s = np.cos(yaw)[o], np.sin(yaw)[o]
    centre = np.stack(
        [
            xy[o, 0] + c * parts.center[:, 0] - s * parts.center[:, 1],
            xy[o, 1] + s * parts.center[:, 0] + c * parts.center[:, 1],
            zc[o] + parts.center[:, 2],
        ],
        axis=1,
    )
    return Primitives(
        parts.kind, centre, parts.half, parts.yaw + yaw[o], parts.reflectivity, o, parts.material
    )


def ego_body(scene: Scene, k: int) -> Primitives:
    """The ego vehicle's body at frame ``k`` (city frame): a box of ``EGO_BODY_M`` that shadows the ground
    around the ego (the lowest beams hit its roof) and whose own returns are removed."""
    length, width, height = EGO_BODY_M
    x, y = scene.ego_xy[k]
    z = float(scene.ground.height(np.array(x), np.array(y))) + height / 2
    return Primitives(
        np.array([BOX]),
        np.array([[x, y, z]]),
        np.array([[length / 2, width / 2, height / 2]]),
        np.array([float(scene.ego_yaw[k])]),
        np.array([0.0]),
        np.array([-1]),
        np.array([SELF]),
    )


def ground_reflectivity(scene: Scene, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N,) reflectivity of the ground at city ``xy`` (N, 2): asphalt, painted lane lines, concrete, grass."""
    s, lat = scene.road.coordinates(xy)
    a = np.abs(lat)
    refl = np.where(a < rd.KERB_L, 0.1, np.where(a < rd.SIDEWALK_OUTER_L, 0.2, 0.25))
    edge = np.abs(a - rd.ROAD_HALF_WIDTH) < 0.08
    centre = a < 0.12
    dashed = (np.abs(a - rd.LANE_WIDTH) < 0.07) & ((s % 12.0) < 4.0)
    refl = np.where(edge | centre | dashed, 0.9, refl)
    if scene.junction_s is not None:
        # The cross street: asphalt through the frontage, no painted lines across it.
        cross = np.abs(s - scene.junction_s) < rd.JUNCTION_HALF_WIDTH
        refl = np.where(cross & (a >= rd.ROAD_HALF_WIDTH - 0.2), 0.07, refl)
    return refl


# Sensor-model constants of the materials (see raycast's material codes).
GLASS_DROP = 0.5  # share of rays that a window returns nothing for
VEGETATION_PASS = 0.3  # share of rays that pass through foliage to what lies behind (ground here)
VEGETATION_DEPTH_M = 0.35  # mean depth of a foliage return behind the canopy's outer surface
WINDOW_DROP = 0.25  # share of windows with no return; the others return from the room, 0.2-1.5 m deeper
MESH_PASS = 0.65  # share of a chain-link fence's 10 cm cells that rays pass through


def lidar_in_ego(sensor: SensorConfig, ego_origin: tuple[float, float] = (0.0, 0.0)) -> NDArray[np.float64]:
    """(3,) the lidar's optical centre in the ego frame with origin ``ego_origin`` (see simulate_sweep)."""
    return np.array([sensor.mount_x_m - ego_origin[0], 0.0, sensor.mount_height_m - ego_origin[1]])


def _kerb_step(
    scene: Scene,
    origin: NDArray[np.float64],
    dirs: NDArray[np.float64],
    t: NDArray[np.float64],
    cos: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Ground hits (B, A) with the kerb step: the sidewalks and beyond are ``scene.kerb_height_m`` higher, so
    a ray meets them earlier, or meets the kerb's vertical face when it drops below the raised surface before
    crossing the kerb line. ``origin`` (3,) and ``dirs`` (B, A, 3) in the city frame."""
    h = scene.kerb_height_m
    flat = np.flatnonzero(np.isfinite(t).ravel())
    if h <= 0 or len(flat) == 0:
        return t, cos
    d = dirs.reshape(-1, 3)[flat]
    tt = t.ravel()[flat]
    p = origin + tt[:, None] * d
    ok = scene.raised(p[:, :2]) & (d[:, 2] < -1e-3)
    if not ok.any():
        return t, cos
    flat, d, tt, p = flat[ok], d[ok], tt[ok], p[ok]
    t_up = np.maximum(tt - h / -d[:, 2], 0.0)
    # Where the ray is already below the raised surface when it reaches the raised area, it meets the step's
    # vertical face (the kerb, or the sidewalk's edge along the cross street): found by bisection on
    # ``raised`` between t_up (not raised) and the flat-ground hit (raised).
    face = ~scene.raised((origin + t_up[:, None] * d)[:, :2])
    lo, hi = t_up[face], tt[face]
    df = d[face]
    for _ in range(7):
        mid = (lo + hi) / 2
        up = scene.raised((origin + mid[:, None] * df)[:, :2])
        lo, hi = np.where(up, lo, mid), np.where(up, mid, hi)
    t_hit = t_up.copy()
    t_hit[face] = hi
    t_out, cos_out = t.copy().ravel(), cos.copy().ravel()
    t_out[flat] = t_hit
    cos_out[flat] = np.where(face, np.hypot(d[:, 0], d[:, 1]), cos_out[flat])
    return t_out.reshape(t.shape), cos_out.reshape(cos.shape)


def _hash01(*keys: NDArray[np.int64]) -> NDArray[np.float64]:
    """A fixed pseudo-random number in [0, 1) per tuple of integer keys (same shapes): static surfaces get
    the same window / mesh pattern in every sweep."""
    h = np.zeros(np.broadcast(*keys).shape, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for k, mult in zip(keys, (73856093, 19349663, 83492791, 2654435761)):
            h = (h ^ (np.asarray(k).astype(np.int64).astype(np.uint64) * np.uint64(mult))) * np.uint64(
                0x9E3779B97F4A7C15
            )
            h ^= h >> np.uint64(29)
    return (h >> np.uint64(11)).astype(np.float64) / float(2**53)


def _local(
    t: NDArray[np.float64],
    el: NDArray[np.float64],
    az: NDArray[np.float64],
    prims: Primitives,
    i: NDArray[np.int64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Hit points at range ``t`` along rays (elevation, azimuth) in the frame of primitive ``i`` (x, y, z)."""
    ce = np.cos(el)
    p = t[:, None] * np.stack([ce * np.cos(az), ce * np.sin(az), np.sin(el)], axis=1) - prims.center[i]
    cy, sy = np.cos(prims.yaw[i]), np.sin(prims.yaw[i])
    return cy * p[:, 0] + sy * p[:, 1], -sy * p[:, 0] + cy * p[:, 1], p[:, 2]


def apply_materials(
    hits: Hits, ground: Hits, prims: Primitives, grid: RayGrid, rng: np.random.Generator
) -> tuple[Hits, NDArray[np.float64]]:
    """The nearest hits with what their materials do to a return, and a (B, A) reflectivity factor.

    SELF: the ego's body blocks the ray and its return is removed. GLASS: some rays return nothing.
    VEGETATION: some rays pass through to the ground behind, the rest return from inside the foliage
    (exponential depth), with varied brightness (foliage flickers from sweep to sweep). MESH: most rays pass
    through the holes of a fixed 10 cm pattern. FACADE: windows in a grid of floors and bays (per primitive);
    each window either returns nothing or a dim return from the room behind at its own depth. Static
    primitives keep their index from sweep to sweep (they come first), so their patterns are fixed.
    Everything in the sensor frame, as ``cast``.
    """
    t, prim, cos = hits.t.copy(), hits.prim.copy(), hits.cos_inc.copy()
    scale = np.ones_like(t)
    rows, cols = np.nonzero(prim >= 0)
    if len(rows) == 0:
        return hits, scale
    idx = prim[rows, cols]
    mat = prims.material[idx]
    u = rng.uniform(size=len(rows))

    def to_ground(sel: NDArray[np.bool_]) -> None:
        r, c = rows[sel], cols[sel]
        t[r, c], prim[r, c], cos[r, c] = ground.t[r, c], ground.prim[r, c], ground.cos_inc[r, c]

    def drop(sel: NDArray[np.bool_]) -> None:
        r, c = rows[sel], cols[sel]
        t[r, c], prim[r, c], cos[r, c] = np.inf, NO_HIT, 0.0

    drop(((mat == GLASS) & (u < GLASS_DROP)) | (mat == SELF))
    mesh = np.flatnonzero(mat == MESH)
    if len(mesh):
        i = idx[mesh]
        lx, ly, lz = _local(t[rows[mesh], cols[mesh]], grid.elevation[rows[mesh]], grid.azimuth[cols[mesh]],
                            prims, i)  # fmt: skip
        along = np.where(prims.half[i, 0] >= prims.half[i, 1], lx, ly)
        hole = _hash01(i, np.floor(along / 0.1).astype(np.int64), np.floor(lz / 0.1).astype(np.int64))
        u[mesh] = hole  # passes where the fixed pattern has a hole
    to_ground(((mat == VEGETATION) & (u < VEGETATION_PASS)) | ((mat == MESH) & (u < MESH_PASS)))
    leaf = (mat == VEGETATION) & (u >= VEGETATION_PASS)
    if leaf.any():
        r, c = rows[leaf], cols[leaf]
        depth = np.minimum(rng.exponential(VEGETATION_DEPTH_M, leaf.sum()), prims.half[idx[leaf], 0])
        t[r, c] += depth
        scale[r, c] = rng.uniform(0.4, 1.3, leaf.sum())
    wall = mat == FACADE
    if wall.any():
        r, c, i = rows[wall], cols[wall], idx[wall]
        lx, ly, lz = _local(t[r, c], grid.elevation[r], grid.azimuth[c], prims, i)
        half = prims.half[i]
        side = np.abs(lz - half[:, 2]) > 0.05  # not the roof
        along = np.where(np.abs(np.abs(lx) - half[:, 0]) < np.abs(np.abs(ly) - half[:, 1]), ly, lx)
        # Per-building grid: floor height 3-3.8 m, bay 2.4-4 m.
        key = _hash01(i)
        floor, bay = 3.0 + 0.8 * key, 2.4 + 1.6 * ((key * 7.0) % 1.0)
        zb = lz + half[:, 2] - 1.5  # above the ground floor's sill (the box is sunk 0.5 m)
        a = along + half[:, 0] + half[:, 1] + key * bay
        in_window = (
            side
            & (zb > 0)
            & ((zb % floor) > 0.9)
            & ((zb % floor) < floor - 0.6)
            & ((a % bay) > 0.5)
            & ((a % bay) < bay - 0.6)
        )
        window = _hash01(i, np.floor(zb / floor).astype(np.int64), np.floor(a / bay).astype(np.int64))
        gone = in_window & (window < WINDOW_DROP)
        room = in_window & ~gone
        t[r[gone], c[gone]], prim[r[gone], c[gone]], cos[r[gone], c[gone]] = np.inf, NO_HIT, 0.0
        t[r[room], c[room]] += 0.2 + 1.3 * ((window[room] * 13.0) % 1.0)
        scale[r[room], c[room]] = 0.3
    return Hits(t, prim, cos), scale


@dataclass(frozen=True)
class _Returns:
    """One lidar's points of a sweep: xyz (N, 3) ego frame, intensity (N,), primitive index or GROUND (N,),
    ray rows / columns (N,) of its grid, and the grid and sensor position (ego frame) they came from."""

    xyz: NDArray[np.float64]
    intensity: NDArray[np.float64]
    prim: NDArray[np.int64]
    rows: NDArray[np.int64]
    cols: NDArray[np.int64]
    grid: RayGrid
    sensor_ego: NDArray[np.float64]


def _scan(
    scene: Scene,
    sensor: SensorConfig,
    city_T_ego: NDArray[np.float64],
    eyaw: float,
    prims_city: Primitives,
    rng: np.random.Generator,
    ego_origin: tuple[float, float],
) -> tuple[_Returns, Primitives]:
    """Ray-cast one lidar of the rig through the scene at one frame: hits, materials, sensor model."""
    sensor_ego = lidar_in_ego(sensor, ego_origin)
    sensor_city = city_T_ego[:3, :3] @ sensor_ego + city_T_ego[:3, 3]
    grid = RayGrid.from_elevations(sensor.elevations(), sensor.columns, float(rng.uniform()))
    dirs = grid.directions()  # (B, A, 3) sensor frame == ego axes
    dirs_city = dirs @ _rz(eyaw).T
    t_ground, cos_ground = scene.ground.intersect(sensor_city, dirs_city, sensor.max_range_m * 1.05)
    t_ground, cos_ground = _kerb_step(scene, sensor_city, dirs_city, t_ground, cos_ground)
    ground = Hits(t_ground, np.where(np.isfinite(t_ground), GROUND, NO_HIT), cos_ground)

    prims = prims_city.moved(sensor_city[0], sensor_city[1], sensor_city[2], -eyaw)
    hits, refl_scale = apply_materials(
        cast(grid, prims, sensor.max_range_m, ground), ground, prims, grid, rng
    )

    # Reflectivity (material) and incidence of every hit ray: they set both the intensity and, with
    # ``detection_range_m``, whether a faint return is detected at all.
    rows, cols = np.nonzero(hits.prim != NO_HIT)
    t_true = hits.t[rows, cols]
    prim = hits.prim[rows, cols]
    refl = np.empty(len(prim))
    on_ground = prim == GROUND
    refl[~on_ground] = prims.reflectivity[prim[~on_ground]]
    if on_ground.any():
        gxy = sensor_city[:2] + (t_true[on_ground, None] * dirs_city[rows[on_ground], cols[on_ground]])[:, :2]
        refl[on_ground] = ground_reflectivity(scene, gxy)
    refl *= refl_scale[rows, cols]
    echo = refl * (0.25 + 0.75 * hits.cos_inc[rows, cols])

    # Sensor model: range noise, range limits, random and range-dependent dropout (drawn for hit rays only).
    t = t_true + rng.normal(0.0, sensor.range_noise_m, len(t_true)) if sensor.range_noise_m > 0 else t_true
    keep_p = (1 - sensor.dropout) * (1 - sensor.far_dropout * np.clip(t_true / sensor.max_range_m, 0, 1) ** 2)
    if sensor.detection_range_m > 0:
        reach = sensor.detection_range_m * np.sqrt(np.maximum(echo, 1e-6) / DETECTION_REFERENCE_ECHO)
        keep_p = keep_p * np.exp(-((t_true / reach) ** 2))
    valid = (t >= sensor.min_range_m) & (t <= sensor.max_range_m) & (rng.uniform(size=len(t)) < keep_p)
    rows, cols, tv, prim, echo = rows[valid], cols[valid], t[valid], prim[valid], echo[valid]
    xyz = sensor_ego + tv[:, None] * dirs[rows, cols]
    if sensor.quantize_float16:
        xyz = xyz.astype(np.float16).astype(np.float64)

    # Intensity: reflectivity x (ambient + Lambertian) x range fall-off, with log-normal speckle, in AV2's
    # 0-255 scale; the gain puts the quartiles near a real AV2 sweep's (about 5 / 12 / 30).
    speckle = (
        np.exp(rng.normal(0.0, sensor.intensity_noise, len(prim))) if sensor.intensity_noise > 0 else 1.0
    )
    falloff = 1.0 / (1.0 + tv / sensor.intensity_range_m) if sensor.intensity_range_m > 0 else 1.0
    intensity = np.clip(np.round(INTENSITY_GAIN * echo * falloff * speckle), 0, 255)
    return _Returns(xyz, intensity, prim, rows, cols, grid, sensor_ego), prims


def simulate_sweep(
    scene: Scene,
    sensor: SensorConfig | tuple[SensorConfig, ...],
    k: int,
    rng: np.random.Generator,
    log_id: str = "",
    timestamp_ns: int = 0,
    ego_origin: tuple[float, float] = (0.0, 0.0),
) -> Sweep:
    """Simulate frame ``k`` of ``scene`` with one lidar or a rig of them (``WorldConfig.lidars``): points
    (merged, laser numbers continuing from one lidar to the next), GT boxes with velocity (ego frame), labels.
    GT boxes are those of actors within the first lidar's range. ``ego_origin``: where the ego frame's origin
    is, (forward offset from the ego vehicle's centre, height above the ground) in metres
    (``WorldConfig.ego_origin_m``); lidar mounts are given from the vehicle centre and the ground."""
    lidars = (sensor,) if isinstance(sensor, SensorConfig) else tuple(sensor)
    if not lidars:
        raise ValueError("simulate_sweep needs at least one SensorConfig")
    first = lidars[0]
    eyaw = float(scene.ego_yaw[k])
    ex, ey = scene.ego_xy[k] + ego_origin[0] * np.array([np.cos(eyaw), np.sin(eyaw)])
    ez = float(scene.ground.height(np.array(ex), np.array(ey))) + ego_origin[1]
    city_T_ego = make_se3(_rz(eyaw), np.array([ex, ey, ez]))
    prims_city = Primitives.concat([scene.static, actor_primitives(scene, k), ego_body(scene, k)])

    # Ground truth: actors whose centre is within range, in the ego frame.
    ego_R = _rz(-eyaw)
    boxes: list[list[float]] = []
    names: list[str] = []
    tracks: list[str] = []
    label_of_actor = np.full(len(scene.actors), -1, dtype=np.int64)
    for i, actor in enumerate(scene.actors):
        d = actor.xy[k] - np.array([ex, ey])
        if np.hypot(*d) > first.max_range_m:
            continue
        zc = float(scene.surface_height(actor.xy[k])) + actor.shape.dims[2] / 2
        centre = ego_R @ np.array([d[0], d[1], zc - ez])
        vel = ego_R[:2, :2] @ actor.velocity[k]
        yaw = (actor.yaw[k] - eyaw + np.pi) % (2 * np.pi) - np.pi
        label_of_actor[i] = len(boxes)
        boxes.append([*centre, *actor.shape.dims, yaw, *vel])
        names.append(actor.category)
        tracks.append(actor.track_id)
    box_arr = np.asarray(boxes, dtype=np.float64).reshape(-1, 9)

    period_ns = 1e9 / first.rate_hz
    counts = np.zeros(len(box_arr), dtype=np.int64)
    pts, lasers, offsets, labels = [], [], [], []
    laser_base = 0
    for lidar in lidars:
        ret, prims = _scan(scene, lidar, city_T_ego, eyaw, prims_city, rng, ego_origin)
        # Lookups with a trailing -1 so that ground hits (and empty tables) map to -1 without special cases.
        owner = np.append(prims.owner, -1)[np.where(ret.prim == GROUND, -1, ret.prim)]
        labels.append(np.append(label_of_actor, -1)[owner])
        counts += _count_interior(ret.grid, ret.xyz, ret.rows, ret.cols, box_arr, ret.sensor_ego)
        # Firing time within the revolution and laser index (0 = top beam), as AV2 stores them.
        offsets.append(np.round(ret.cols / ret.grid.shape[1] * period_ns).astype(np.int32))
        lasers.append((laser_base + ret.grid.shape[0] - 1 - ret.rows).astype(np.uint8))
        laser_base += ret.grid.shape[0]
        pts.append(np.concatenate([ret.xyz, ret.intensity[:, None]], axis=1))
    offset_ns = np.concatenate(offsets)
    order = np.argsort(offset_ns, kind="stable")
    points = np.concatenate(pts)[order].astype(np.float32)
    frame = Frame(
        points=points,
        timestamp_ns=int(timestamp_ns),
        city_T_ego=city_T_ego,
        channels=CHANNELS,
        boxes=Boxes3D(box_arr),
        class_names=np.array(names, dtype=str),
        track_ids=np.array(tracks, dtype=str),
        num_interior_pts=counts,
        log_id=log_id,
        point_labels=np.concatenate(labels)[order].astype(np.int64),
    )
    return Sweep(frame, np.concatenate(lasers)[order], offset_ns[order])


def _count_interior(
    grid: RayGrid,
    xyz: NDArray[np.float64],
    rows: NDArray[np.int64],
    cols: NDArray[np.int64],
    boxes: NDArray[np.float64],
    sensor_ego: NDArray[np.float64],
) -> NDArray[np.int64]:
    """(M,) points inside each box, testing only the points on rays of the box's angular window.

    A point inside a convex box lies on a ray that passes through the box, so the window (the same one the
    caster
    uses, with a margin) holds every candidate; the exact test is the plain rotated-box check.
    """
    index = np.full(grid.shape, -1, dtype=np.int64)
    index[rows, cols] = np.arange(len(rows))
    out = np.zeros(len(boxes), dtype=np.int64)
    for m, box in enumerate(boxes):
        c = box[:3] - sensor_ego
        win = grid.window(
            (float(c[0]), float(c[1])),
            float(np.hypot(box[3], box[4]) / 2 + 0.05),
            float(c[2] - box[5] / 2 - 0.05),
            float(c[2] + box[5] / 2 + 0.05),
            margin=2,
        )
        if win is None:
            continue
        cand = index[win[0], win[1]].ravel()
        cand = cand[cand >= 0]
        if len(cand):
            out[m] = int(points_in_box_mask(xyz[cand], box[:7]).sum())
    return out


def log_rng(seed: int, log_index: int) -> np.random.Generator:
    """The generator of one log: seeded by (seed, log index) so logs are independent and reproducible."""
    return np.random.default_rng([int(seed), int(log_index)])


@dataclass(frozen=True)
class SyntheticLog:
    """One log's world, ready to be swept: ``log_id`` (uuid), :class:`Scene`, first timestamp (ns)."""

    config: WorldConfig
    seed: int
    log_index: int
    log_id: str
    scene: Scene
    first_timestamp_ns: int

    @property
    def num_frames(self) -> int:
        return int(len(self.scene.times_s))

    def timestamps_ns(self) -> NDArray[np.int64]:
        step_ns = int(round(1e9 / self.config.sensor.rate_hz))
        return self.first_timestamp_ns + np.arange(self.num_frames, dtype=np.int64) * step_ns

    def sweeps(self) -> Iterator[Sweep]:
        """The log's sweeps in time order (sensor noise seeded by (seed, log_index, 1))."""
        sensor_rng = np.random.default_rng([int(self.seed), int(self.log_index), 1])
        for k, ts in enumerate(self.timestamps_ns()):
            yield simulate_sweep(
                self.scene, self.config.lidars, k, sensor_rng, self.log_id, int(ts), self.config.ego_origin_m
            )


def _draw_log_id(rng: np.random.Generator) -> str:
    return str(uuid.UUID(bytes=rng.bytes(16), version=4))


def synthetic_log_id(seed: int, log_index: int) -> str:
    """The log id :func:`make_log` gives log ``log_index`` of ``seed`` (without building the world)."""
    return _draw_log_id(log_rng(seed, log_index))


def make_log(config: WorldConfig, seed: int, num_frames: int, log_index: int = 0) -> SyntheticLog:
    """Build the world of log ``log_index`` for ``seed`` (numpy Generator seeded by (seed, log_index))."""
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    rng = log_rng(seed, log_index)
    log_id = _draw_log_id(rng)
    t0 = BASE_TIMESTAMP_NS + int(log_index) * 10**12 + int(rng.integers(0, 10**9))
    scene = build_scene(rng, config.scene, num_frames, config.sensor.rate_hz, config.sensor.max_range_m)
    return SyntheticLog(config, int(seed), int(log_index), log_id, scene, t0)


def simulate_sweeps(config: WorldConfig, seed: int, num_frames: int, log_index: int = 0) -> Iterator[Sweep]:
    """Sweeps of log ``log_index`` of the world seeded by ``seed`` (see :func:`simulate_log`)."""
    return make_log(config, seed, num_frames, log_index).sweeps()


def simulate_log(
    config: WorldConfig | None = None, seed: int = 0, num_frames: int = 20, log_index: int = 0
) -> Iterator[Frame]:
    """Frames of one synthetic log at the sensor rate (10 Hz by default), lazily.

    Each :class:`~fsd.structures.Frame` has points (N, 4) float32 x/y/z/intensity in the ego frame,
    city_T_ego,
    boxes (M, 9) in the ego frame with velocity (m/s), AV2 category names, stable track ids, num_interior_pts
    counted from the simulated points, and point_labels (N,) = index of the box whose actor a point hit (-1
    for
    ground, scenery, or actors beyond the labelled range). Deterministic for (config, seed, log_index,
    num_frames).
    """
    sweeps = simulate_sweeps(config or WorldConfig(), seed, num_frames, log_index)
    return (sweep.frame for sweep in sweeps)
