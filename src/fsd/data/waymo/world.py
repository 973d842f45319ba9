"""The worlds the Waymo writer ray-casts: solids over a ground surface, an ego trajectory, labelled objects.

Two sources: :func:`random_box_world` (boxes and buildings on flat ground, an analytic ego arc) and
:func:`world_from_synthetic` (a street of the built-in synthetic world ``fsd.data.synthetic``: its actors'
parts, static scenery, height-field ground and ego track). Rays have arbitrary origins and directions (five
lidars, a rolling shutter), so casting is done here rather than with the synthetic package's single-origin
ray grid.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from fsd.data.waymo.range_image import euler_to_rotation

BOX, CYLINDER, ELLIPSOID = 0, 1, 2  # solid kinds
NO_HIT, GROUND = -1, -2  # surface ids besides solid indices

# ground(x, y) -> (z, dz/dx, dz/dy), all (N,) float64; world frame, metres
GroundFn = Callable[[NDArray[np.float64], NDArray[np.float64]], tuple[NDArray[np.float64], ...]]


@dataclass(frozen=True)
class Solids:
    """P solids in the world frame.

    kind:   (P,) int64: BOX (half = half length / width / height, rotated by ``yaw`` about z), CYLINDER
            (vertical; half = (radius, radius, half height)) or ELLIPSOID (z-aligned spheroid; half =
            (r, r, half height)).
    center: (P, 3), half: (P, 3) metres; yaw: (P,) radians; reflectivity: (P,) intensity scale.
    owner:  (P,) int64 index of the labelled object the solid belongs to, -1 for scenery.
    """

    kind: NDArray[np.int64]
    center: NDArray[np.float64]
    half: NDArray[np.float64]
    yaw: NDArray[np.float64]
    reflectivity: NDArray[np.float64]
    owner: NDArray[np.int64]


@dataclass(frozen=True)
class Labels:
    """M labelled objects at one frame, world frame: boxes (M, 7) x, y, z, l, w, h, yaw; velocity (M, 3) m/s;
    types (M,) Waymo BoxType; ids (M,) str."""

    boxes: NDArray[np.float64]
    velocity: NDArray[np.float64]
    types: NDArray[np.int64]
    ids: NDArray[np.str_]


class Trajectory(Protocol):
    def world_from_vehicle(self, t: NDArray[np.float64] | float) -> NDArray[np.float64]:
        """(..., 4, 4) pose at time(s) ``t`` seconds."""
        ...


@dataclass(frozen=True)
class World:
    """What a simulated segment sees: frame times (T,) s, the ego trajectory, and per frame the solids and
    labels.

    nlz: a world-frame rectangle (x0, y0, x1, y1) whose points get the no-label-zone flag.
    """

    times_s: NDArray[np.float64]
    trajectory: Trajectory
    solids_at: Callable[[int], Solids]
    labels_at: Callable[[int], Labels]
    ground: GroundFn
    nlz: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    ground_reflectivity: float = 0.08


@dataclass(frozen=True)
class ArcTrajectory:
    """Ego on an arc: ``speed`` m/s and ``yaw_rate`` rad/s from ``origin`` (world x, y, z) heading
    ``yaw0``, with a little pitch / roll / bounce so that per-pixel poses differ in every degree of
    freedom."""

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
class TrackTrajectory:
    """Ego following a sampled track (times (T,), xy (T, 2), yaw (T,)) on a ground surface: linear in between,
    z on the ground, pitch / roll from its slope."""

    times_s: NDArray[np.float64]
    xy: NDArray[np.float64]
    yaw: NDArray[np.float64]
    ground: GroundFn

    def world_from_vehicle(self, t: NDArray[np.float64] | float) -> NDArray[np.float64]:
        t = np.asarray(t, dtype=np.float64)
        flat = t.reshape(-1)
        if len(self.times_s) > 1:
            # extrapolate linearly beyond the ends (rolling-shutter columns reach half a sweep outside)
            i = np.clip(np.searchsorted(self.times_s, flat) - 1, 0, len(self.times_s) - 2)
            w = (flat - self.times_s[i]) / (self.times_s[i + 1] - self.times_s[i])
            x = self.xy[i, 0] + w * (self.xy[i + 1, 0] - self.xy[i, 0])
            y = self.xy[i, 1] + w * (self.xy[i + 1, 1] - self.xy[i, 1])
            uy = np.unwrap(self.yaw)
            yaw = uy[i] + w * (uy[i + 1] - uy[i])
        else:
            x, y, yaw = (np.full(flat.shape, float(v)) for v in (self.xy[0, 0], self.xy[0, 1], self.yaw[0]))
        z, gx, gy = self.ground(x, y)
        pitch = -np.arctan(gx * np.cos(yaw) + gy * np.sin(yaw))  # nose up on a rising road
        roll = np.arctan(-gx * np.sin(yaw) + gy * np.cos(yaw))
        out = np.zeros(flat.shape + (4, 4))
        out[:, :3, :3] = euler_to_rotation(roll, pitch, yaw)
        out[:, :3, 3] = np.stack([x, y, z], axis=1)
        out[:, 3, 3] = 1.0
        return out.reshape(t.shape + (4, 4))


def flat_ground(z0: float) -> GroundFn:
    def ground(x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        shape = np.broadcast(x, y).shape
        return np.full(shape, z0), np.zeros(shape), np.zeros(shape)

    return ground


# --- ray casting
# ---------------------------------------------------------------------------------------------
def _ground_hits(
    origins: NDArray[np.float64], dirs: NDArray[np.float64], ground: GroundFn, max_range: float
) -> NDArray[np.float64]:
    """(P,) distance to the ground surface along each ray (inf when none): Newton from the flat-ground guess
    (slopes of a few percent converge in a few steps)."""
    z0, _, _ = ground(origins[:, 0], origins[:, 1])
    down = dirs[:, 2] < -1e-6
    t = np.where(down, (z0 - origins[:, 2]) / np.where(down, dirs[:, 2], -1.0), np.inf)
    t = np.where(down & (t > 0) & (t < 4 * max_range), t, np.inf)
    live = np.isfinite(t)
    o, d, tl = origins[live], dirs[live], t[live]
    for _ in range(8):
        p = o + d * tl[:, None]
        z, gx, gy = ground(p[:, 0], p[:, 1])
        f = p[:, 2] - z
        df = d[:, 2] - gx * d[:, 0] - gy * d[:, 1]
        tl = tl - f / np.where(np.abs(df) > 1e-9, df, -1e-9)
    p = o + d * tl[:, None]
    ok = (np.abs(p[:, 2] - ground(p[:, 0], p[:, 1])[0]) < 1e-7) & (tl > 0) & (tl <= max_range)
    out = np.full(len(origins), np.inf)
    out[np.flatnonzero(live)[ok]] = tl[ok]
    return out


def _solid_hits(
    kind: int, o: NDArray[np.float64], d: NDArray[np.float64], half: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(n,) entry distance of rays (local frame: origin o (n, 3), dir d (n, 3)) into one solid, inf if
    none."""
    with np.errstate(divide="ignore", invalid="ignore"):
        if kind == BOX:
            dd = np.where(np.abs(d) < 1e-12, 1e-12, d)
            t_a = (-half - o) / dd
            t_b = (half - o) / dd
            t_near = np.minimum(t_a, t_b).max(1)
            t_far = np.maximum(t_a, t_b).min(1)
            return np.where((t_near <= t_far) & (t_near > 1e-6), t_near, np.inf)
        if kind == CYLINDER:
            r, hz = half[0], half[2]
            a = d[:, 0] ** 2 + d[:, 1] ** 2
            b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
            c = o[:, 0] ** 2 + o[:, 1] ** 2 - r * r
            disc = b * b - 4 * a * c
            t_side = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, 1e-18))
            z_side = o[:, 2] + t_side * d[:, 2]
            t_side = np.where(
                (disc >= 0) & (a > 1e-18) & (np.abs(z_side) <= hz) & (t_side > 1e-6), t_side, np.inf
            )
            dz = np.where(np.abs(d[:, 2]) < 1e-12, 1e-12, d[:, 2])
            t_cap = np.where(o[:, 2] > 0, (hz - o[:, 2]) / dz, (-hz - o[:, 2]) / dz)
            xc, yc = o[:, 0] + t_cap * d[:, 0], o[:, 1] + t_cap * d[:, 1]
            t_cap = np.where((xc**2 + yc**2 <= r * r) & (t_cap > 1e-6), t_cap, np.inf)
            return np.minimum(t_side, t_cap)
        scale = np.array([half[0], half[1], half[2]])
        os_, ds = o / scale, d / scale
        a = (ds * ds).sum(1)
        b = 2 * (os_ * ds).sum(1)
        c = (os_ * os_).sum(1) - 1
        disc = b * b - 4 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        return np.where((disc >= 0) & (t > 1e-6), t, np.inf)


def cast_rays(
    origins: NDArray[np.float64],
    dirs: NDArray[np.float64],
    solids: Solids,
    ground: GroundFn,
    max_range: float,
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    """First and second surfaces hit by rays (origins (P, 3), unit dirs (P, 3)) within ``max_range`` metres.

    Returns (t1 (P,), id1 (P,), t2 (P,), id2 (P,)): distances (inf when no hit) and surface ids (solid index,
    :data:`GROUND`, or :data:`NO_HIT`); the second surface is the nearest other surface behind the first. Each
    solid is tested only against the rays whose azimuth can reach it (rays sorted by azimuth once).
    """
    p = len(origins)
    t1 = np.full(p, np.inf)
    id1 = np.full(p, NO_HIT, dtype=np.int64)
    t2 = np.full(p, np.inf)
    id2 = np.full(p, NO_HIT, dtype=np.int64)

    def merge(idx: NDArray[np.int64] | slice, t_new: NDArray[np.float64], sid: int) -> None:
        a1, b1, a2, b2 = t1[idx], id1[idx], t2[idx], id2[idx]
        first = t_new < a1
        second = ~first & (t_new < a2)
        t2[idx] = np.where(first, a1, np.where(second, t_new, a2))
        id2[idx] = np.where(first, b1, np.where(second, sid, b2))
        t1[idx] = np.where(first, t_new, a1)
        id1[idx] = np.where(first, sid, b1)

    merge(slice(None), _ground_hits(origins, dirs, ground, max_range), GROUND)
    phi = np.arctan2(dirs[:, 1], dirs[:, 0])
    order = np.argsort(phi, kind="stable")
    phi_sorted = phi[order]
    centre = origins.mean(0) if p else np.zeros(3)
    spread = float(np.linalg.norm(origins - centre, axis=1).max()) if p else 0.0
    for m in range(len(solids.kind)):
        c_m, half = solids.center[m], solids.half[m]
        radius = float(np.linalg.norm(half)) + spread
        dist = float(np.hypot(*(c_m[:2] - centre[:2])))
        if dist - radius > max_range:
            continue
        if dist <= radius * 1.05:
            idx = np.arange(p)
        else:
            mid = np.arctan2(c_m[1] - centre[1], c_m[0] - centre[0])
            half_angle = np.arcsin(min(1.0, radius / dist)) + 1e-3
            parts = []
            for shift in (0.0, -2 * np.pi, 2 * np.pi):
                i0, i1 = np.searchsorted(phi_sorted, [mid - half_angle + shift, mid + half_angle + shift])
                if i1 > i0:
                    parts.append(order[i0:i1])
            if not parts:
                continue
            idx = np.concatenate(parts)
        cy, sy = np.cos(solids.yaw[m]), np.sin(solids.yaw[m])
        rel = origins[idx] - c_m
        dw = dirs[idx]
        o = np.stack([cy * rel[:, 0] + sy * rel[:, 1], -sy * rel[:, 0] + cy * rel[:, 1], rel[:, 2]], axis=1)
        d = np.stack([cy * dw[:, 0] + sy * dw[:, 1], -sy * dw[:, 0] + cy * dw[:, 1], dw[:, 2]], axis=1)
        t = _solid_hits(int(solids.kind[m]), o, d, half)
        hit = t <= max_range
        if hit.any():
            merge(idx[hit], t[hit], m)
    return t1, id1, t2, id2


# --- worlds
# --------------------------------------------------------------------------------------------------
def random_box_world(
    trajectory: ArcTrajectory, num_frames: int, seed: int = 0, num_objects: int = 40
) -> World:
    """Boxes (vehicles, pedestrians, cyclists, signs; 60 % moving at constant velocity) scattered
    around the ego path, two rows of buildings along it, flat ground 0.3 m below the ego origin, and a
    no-label zone."""
    rng = np.random.default_rng(seed)
    times = 0.1 * np.arange(num_frames, dtype=np.float64)
    centre = trajectory.world_from_vehicle(np.linspace(0, max(times[-1], 0.1), 8))[:, :3, 3]
    ground_z = trajectory.origin[2] - 0.3
    dims = {1: (4.6, 1.95, 1.65), 2: (0.85, 0.8, 1.75), 3: (0.25, 0.7, 2.3), 4: (1.8, 0.7, 1.7)}
    speeds = {1: 8.0, 2: 1.3, 3: 0.0, 4: 4.0}
    refl_of = {1: 0.6, 2: 0.25, 3: 1.4, 4: 0.35}
    rows, vel, types, refl = [], [], [], []
    for k in range(num_objects):
        t = int(rng.choice([1, 1, 1, 2, 2, 3, 4]))
        anchor = centre[rng.integers(len(centre))]
        r = rng.uniform(4.0, 12.0) if k < 8 else rng.uniform(4.0, 55.0)  # a few near, for the short lidars
        a = rng.uniform(-np.pi, np.pi)
        lwh = np.array(dims[t]) * rng.uniform(0.85, 1.15, 3)
        yaw = rng.uniform(-np.pi, np.pi)
        rows.append([anchor[0] + r * np.cos(a), anchor[1] + r * np.sin(a), ground_z + lwh[2] / 2, *lwh, yaw])
        moving = float(rng.random() < 0.6)
        vel.append([speeds[t] * np.cos(yaw) * moving, speeds[t] * np.sin(yaw) * moving, 0.0])
        types.append(t)
        refl.append(refl_of[t])
    n_obj = len(rows)
    ego_yaw = trajectory.yaw0 + trajectory.yaw_rate * float(times[-1]) / 2
    fwd = np.array([np.cos(ego_yaw), np.sin(ego_yaw), 0.0])
    left = np.array([-np.sin(ego_yaw), np.cos(ego_yaw), 0.0])
    for side in (-1, 1):  # building rows 22 m either side of the mean heading
        for k in range(-3, 4):
            c = centre.mean(0) + 30.0 * k * fwd + side * 22.0 * left
            h = rng.uniform(6.0, 15.0)
            rows.append([c[0], c[1], ground_z + h / 2, 24.0, 8.0, h, ego_yaw])
            vel.append([0.0, 0.0, 0.0])
            refl.append(0.15)
    boxes0, velocity = np.array(rows), np.array(vel)
    ids = np.array([f"obj_{i:03d}" for i in range(n_obj)])
    type_arr = np.array(types, dtype=np.int64)
    owner = np.concatenate([np.arange(n_obj), np.full(len(rows) - n_obj, -1)]).astype(np.int64)
    refl_arr = np.array(refl)

    def boxes_at(k: int) -> NDArray[np.float64]:
        b = boxes0.copy()
        b[:, :3] += velocity * times[k]
        return b

    def solids_at(k: int) -> Solids:
        b = boxes_at(k)
        return Solids(np.zeros(len(b), dtype=np.int64), b[:, :3], b[:, 3:6] / 2, b[:, 6], refl_arr, owner)

    def labels_at(k: int) -> Labels:
        return Labels(boxes_at(k)[:n_obj], velocity[:n_obj], type_arr, ids)

    nlz_c = centre[0] + 15.0 * np.array([np.cos(trajectory.yaw0 + 0.5), np.sin(trajectory.yaw0 + 0.5), 0.0])
    nlz = (nlz_c[0] - 4, nlz_c[1] - 4, nlz_c[0] + 4, nlz_c[1] + 4)
    return World(
        np.asarray(times, dtype=np.float64), trajectory, solids_at, labels_at, flat_ground(ground_z), nlz
    )


#: AV2 categories of the synthetic world -> Waymo BoxType (parked bicycles are not labelled on Waymo).
SYNTHETIC_TYPES = {
    "REGULAR_VEHICLE": 1,
    "LARGE_VEHICLE": 1,
    "BUS": 1,
    "BOX_TRUCK": 1,
    "TRUCK": 1,
    "ARTICULATED_BUS": 1,
    "PEDESTRIAN": 2,
    "BICYCLIST": 4,
    "MOTORCYCLIST": 4,
}


def world_from_synthetic(log: object, recentre: bool = True) -> World:
    """A :class:`World` from a ``fsd.data.synthetic.SyntheticLog`` (``make_log(config, seed, n)``).

    Actors keep their parts (boxes, cylinders, spheroids) and GT boxes; categories map to Waymo types by
    :data:`SYNTHETIC_TYPES` (others become unlabelled scenery). ``recentre`` shifts the world so that the ego
    starts at the origin (the synthetic streets lie up to 2 km out; a rigid shift changes no geometry).
    """
    from fsd.data.synthetic.simulate import actor_primitives

    scene = log.scene  # type: ignore[attr-defined]
    shift = np.zeros(3)
    if recentre:
        shift[:2] = scene.ego_xy[0]
    hf = scene.ground

    def ground(x: NDArray[np.float64], y: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        # only the height field's public height(); the slope (central differences) just steers Newton
        xs = np.asarray(x, dtype=np.float64) + shift[0]
        ys = np.asarray(y, dtype=np.float64) + shift[1]
        e = 0.05
        z = np.asarray(hf.height(xs, ys), dtype=np.float64)
        gx = (np.asarray(hf.height(xs + e, ys)) - np.asarray(hf.height(xs - e, ys))) / (2 * e)
        gy = (np.asarray(hf.height(xs, ys + e)) - np.asarray(hf.height(xs, ys - e))) / (2 * e)
        return z, gx, gy

    static = scene.static
    actors = scene.actors
    types = np.array([SYNTHETIC_TYPES.get(a.category, -1) for a in actors], dtype=np.int64)
    labelled = np.flatnonzero(types >= 0)
    label_of_actor = np.full(len(actors), -1, dtype=np.int64)
    label_of_actor[labelled] = np.arange(len(labelled))

    def solids_at(k: int) -> Solids:
        dyn = actor_primitives(scene, k)
        owner = np.where(dyn.owner >= 0, label_of_actor[np.maximum(dyn.owner, 0)], -1)
        return Solids(
            np.concatenate([static.kind, dyn.kind]).astype(np.int64),
            np.concatenate([static.center, dyn.center]) - shift,
            np.concatenate([static.half, dyn.half]),
            np.concatenate([static.yaw, dyn.yaw]),
            np.concatenate([static.reflectivity, dyn.reflectivity]),
            np.concatenate([np.full(len(static.kind), -1), owner]).astype(np.int64),
        )

    def labels_at(k: int) -> Labels:
        rows, vel = [], []
        for i in labelled:
            a = actors[i]
            x, y = a.xy[k] - shift[:2]
            z = float(ground(np.array([x]), np.array([y]))[0][0]) + a.shape.dims[2] / 2
            rows.append([x, y, z, *a.shape.dims, float(a.yaw[k])])
            vel.append([a.velocity[k][0], a.velocity[k][1], 0.0])
        return Labels(
            np.array(rows).reshape(-1, 7),
            np.array(vel).reshape(-1, 3),
            types[labelled],
            np.array([actors[i].track_id for i in labelled], dtype=str),
        )

    traj = TrackTrajectory(scene.times_s, scene.ego_xy - shift[:2], scene.ego_yaw, ground)
    start = scene.ego_xy[0] - shift[:2]
    yaw0 = float(scene.ego_yaw[0])
    nlz_c = start + 20.0 * np.array([np.cos(yaw0 + 0.6), np.sin(yaw0 + 0.6)])
    return World(
        scene.times_s,
        traj,
        solids_at,
        labels_at,
        ground,
        (nlz_c[0] - 3, nlz_c[1] - 3, nlz_c[0] + 3, nlz_c[1] + 3),
    )
