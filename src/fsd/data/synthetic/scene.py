"""Lay out one log's world: road, buildings, walls, poles, vegetation, and actors with overlap-free
trajectories.

Everything static is built once in the city frame. Every actor gets a trajectory sampled at the log's frame
times;
a candidate is accepted only if its footprint (slightly inflated) overlaps neither static obstacles nor any
accepted
actor (nor the ego) at any frame, so the world never contains interpenetrating objects.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from fsd.data.synthetic import road as rd
from fsd.data.synthetic.actors import (
    LARGE_CATEGORIES,
    LARGE_WEIGHTS,
    REGULAR_VEHICLE,
    ActorShape,
    bicycle_shape,
    bollard_shape,
    cone_shape,
    pedestrian_shape,
    vehicle_shape,
)
from fsd.data.synthetic.config import SceneConfig
from fsd.data.synthetic.geometry import rectangles_overlap
from fsd.data.synthetic.ground import HeightField
from fsd.data.synthetic.raycast import (
    BOX,
    CYLINDER,
    ELLIPSOID,
    FACADE,
    MESH,
    RETRO,
    SOLID,
    VEGETATION,
    Primitives,
)
from fsd.data.synthetic.road import Road

log = logging.getLogger(__name__)

EGO_DIMS = (4.9, 2.0, 1.7)


@dataclass(frozen=True)
class LayoutParams:
    """How a street type fills its frontage: (low, high) ranges in metres and multipliers on the counts."""

    building_scale: float  # x SceneConfig.building_density: share of frontage slots that hold a building
    building_length: tuple[float, float]
    building_depth: tuple[float, float]
    building_height: tuple[float, float]
    setback: tuple[float, float]  # behind the frontage line (14 m from the centreline)
    building_gap: tuple[float, float]
    gap_wall: float  # share of the other slots with a wall or fence
    fence_share: float  # of those, chain-link fences (see-through) rather than walls
    front_boundary: float  # hedge or fence in front of set-back buildings
    tree_scale: float
    bush_scale: float
    pole_spacing: tuple[float, float]
    parked_row_gap: tuple[float, float]  # bumper-to-bumper gap in a row of parked cars
    parked_occupancy: float  # share of the kerbs' parking slots (PARKING_SLOT_M) taken by parked cars


PARKING_SLOT_M = 6.5  # kerb length per parked car (a car and its gaps)
LAYOUT_PARAMS = {
    "downtown": LayoutParams(
        1.4, (12, 35), (10, 20), (8, 30), (0, 0.3), (0, 1), 0.8, 0.2, 0.0, 0.4, 0.3, (18, 28), (0.6, 2.0), 0.6
    ),
    "residential": LayoutParams(
        1.0, (8, 16), (8, 14), (4, 10), (1.5, 5), (2, 6), 0.8, 0.5, 1.0, 1.6, 1.6, (25, 40), (1.0, 6.0), 0.35
    ),
    "arterial": LayoutParams(
        0.6, (20, 50), (15, 30), (4, 9), (3, 10), (4, 15), 0.9, 0.6, 0.8, 0.7, 0.8, (15, 25), (1.0, 4.0), 0.2
    ),
}

# (s(t), l(t), psi(t)) of a motion: psi is the heading relative to the road direction +s.
Motion = Callable[[NDArray[np.float64]], tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]


@dataclass(frozen=True)
class Actor:
    """One object of the world over the whole log.

    shape:    category, GT dims and parts (box frame).
    xy:       (T, 2) city-frame centre at each frame, metres; yaw (T,) radians; velocity (T, 2) m/s.
    track_id: stable uuid-like string.
    """

    shape: ActorShape
    xy: NDArray[np.float64]
    yaw: NDArray[np.float64]
    velocity: NDArray[np.float64]
    track_id: str

    @property
    def category(self) -> str:
        return self.shape.category


@dataclass(frozen=True)
class Scene:
    """A log's world. times_s (T,) frame times; ego_xy (T, 2), ego_yaw (T,), static primitives: city frame."""

    road: Road
    ground: HeightField
    static: Primitives
    actors: tuple[Actor, ...]
    times_s: NDArray[np.float64]
    ego_xy: NDArray[np.float64]
    ego_yaw: NDArray[np.float64]
    junction_s: float | None
    s_range: tuple[float, float]
    kerb_height_m: float = 0.0
    layout: str = "street"

    def surface_height(self, xy: NDArray[np.floating]) -> NDArray[np.float64]:
        """(...,) height of what an actor at city ``xy`` (..., 2) stands on: the ground, plus the kerb step on
        the sidewalks and beyond them (not across the cross street)."""
        xy = np.asarray(xy, dtype=np.float64)
        z = self.ground.height(xy[..., 0], xy[..., 1])
        if self.kerb_height_m > 0:
            z = z + self.kerb_height_m * self.raised(xy)
        return z

    def raised(self, xy: NDArray[np.floating]) -> NDArray[np.bool_]:
        """(...,) True where city ``xy`` (..., 2) lies above the kerb step."""
        s, lat = self.road.coordinates(xy)
        up = np.abs(lat) >= rd.KERB_L
        if self.junction_s is not None:
            up &= np.abs(s - self.junction_s) >= rd.JUNCTION_HALF_WIDTH
        return up

    @cached_property
    def actor_parts(self) -> Primitives:
        """All actors' parts in their box frames, concatenated; ``owner`` = actor index."""
        parts = [
            replace(a.shape.parts, owner=np.full(len(a.shape.parts), i, dtype=np.int64))
            for i, a in enumerate(self.actors)
        ]
        return Primitives.concat(parts)


def _lane_motion(s0: float, lateral: float, direction: int, speed: float) -> Motion:
    def motion(
        t: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        s = s0 + direction * speed * t
        return s, np.full_like(t, lateral), np.full_like(t, 0.0 if direction > 0 else np.pi)

    return motion


def _turn_motion(
    start: tuple[float, float], psi0: float, d_pre: float, radius: float, turn: float, speed: float
) -> Motion:
    """Straight for ``d_pre`` metres, an arc of ``radius`` turning by ``turn`` rad (+ = left), straight."""

    def motion(
        t: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        p = speed * t
        sigma = np.sign(turn)
        arc_len = radius * abs(turn)
        s1 = start[0] + d_pre * np.cos(psi0)
        l1 = start[1] + d_pre * np.sin(psi0)
        psi2 = psi0 + turn
        s2 = s1 + radius * sigma * (np.sin(psi2) - np.sin(psi0))
        l2 = l1 - radius * sigma * (np.cos(psi2) - np.cos(psi0))
        phi = np.clip((p - d_pre) / radius, 0, abs(turn))
        psi_arc = psi0 + sigma * phi
        s_arc = s1 + radius * sigma * (np.sin(psi_arc) - np.sin(psi0))
        l_arc = l1 - radius * sigma * (np.cos(psi_arc) - np.cos(psi0))
        after = p - d_pre - arc_len
        s = np.where(
            p < d_pre, start[0] + p * np.cos(psi0), np.where(after <= 0, s_arc, s2 + after * np.cos(psi2))
        )
        lat = np.where(
            p < d_pre, start[1] + p * np.sin(psi0), np.where(after <= 0, l_arc, l2 + after * np.sin(psi2))
        )
        psi = np.where(p < d_pre, psi0, np.where(after <= 0, psi_arc, psi2))
        return s, lat, psi

    return motion


def _static_motion(s0: float, lateral: float, psi: float) -> Motion:
    def motion(
        t: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        return np.full_like(t, s0), np.full_like(t, lateral), np.full_like(t, psi)

    return motion


def _city_track(road: Road, motion: Motion, times: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
    """(xy (T, 2), yaw (T,), velocity (T, 2)) of a motion in the city frame."""
    dt = 1e-3
    s, lat, psi = motion(times)
    s2, l2, _ = motion(times + dt)
    xy = road.point(s, lat)
    xy2 = road.point(s2, l2)
    yaw = (road.heading(s) + psi + np.pi) % (2 * np.pi) - np.pi
    return xy, yaw, (xy2 - xy) / dt


class _Occupancy:
    """Accepted footprints: static (S, 5) and dynamic (K, T, 5) rectangles (x, y, length, width, yaw)."""

    def __init__(self, num_times: int) -> None:
        self.static: list[NDArray[np.float64]] = []
        self.dynamic: list[NDArray[np.float64]] = []
        self.num_times = num_times

    def free(self, track: NDArray[np.float64]) -> bool:
        """``track`` (T, 5): True when it overlaps nothing accepted at any frame."""
        centre = track[:, :2].mean(0)
        reach = np.hypot(track[:, 2], track[:, 3]).max() / 2 + np.abs(track[:, :2] - centre).max()
        if self.static:
            st = np.stack(self.static)
            near = np.hypot(*(st[:, :2] - centre).T) <= reach + np.hypot(st[:, 2], st[:, 3]) / 2
            if near.any() and rectangles_overlap(track[None, :, :], st[near][:, None, :]).any():
                return False
        if self.dynamic:
            dyn = np.stack(self.dynamic)  # (K, T, 5)
            # Only (actor, time) pairs whose bounding circles meet need the exact test.
            gap = np.hypot(dyn[..., 0] - track[None, :, 0], dyn[..., 1] - track[None, :, 1])
            near = gap <= (np.hypot(dyn[..., 2], dyn[..., 3]) + np.hypot(track[:, 2], track[:, 3])[None]) / 2
            if near.any():
                k, t = np.nonzero(near)
                if rectangles_overlap(track[t], dyn[k, t]).any():
                    return False
        return True


def _footprint(xy: NDArray, yaw: NDArray, dims: NDArray, margin: float) -> NDArray[np.float64]:
    t = len(yaw)
    return np.concatenate(
        [xy, np.full((t, 1), dims[0] + 2 * margin), np.full((t, 1), dims[1] + 2 * margin), yaw[:, None]],
        axis=1,
    )


def _uuid(rng: np.random.Generator) -> str:
    return str(uuid.UUID(bytes=rng.bytes(16), version=4))


def build_scene(
    rng: np.random.Generator, config: SceneConfig, num_frames: int, rate_hz: float, view_range: float
) -> Scene:
    """Generate the world of one log: ``num_frames`` frames at ``rate_hz``, contents out to ``view_range``
    metres
    around the ego path."""
    times = np.arange(num_frames, dtype=np.float64) / rate_hz
    duration = float(times[-1]) if num_frames else 0.0
    road = Road(
        origin=rng.uniform(-2000, 2000, 2),
        heading0=float(rng.uniform(-np.pi, np.pi)),
        curvature=float(rng.choice([0.0, 1.0]) * rng.uniform(-1 / 250, 1 / 250)),
    )
    ground = HeightField.random(rng, config.relief_m)
    ego_speed = float(rng.uniform(*config.ego_speed_range))
    s_end = ego_speed * duration
    s_lo, s_hi = -view_range - 15.0, s_end + view_range + 15.0
    junction_s = float(rng.uniform(s_end / 2 - 25, s_end / 2 + 25)) if config.junction else None

    def in_junction(s: float, pad: float = 0.0) -> bool:
        return junction_s is not None and abs(s - junction_s) < rd.JUNCTION_HALF_WIDTH + pad

    occ = _Occupancy(num_frames)
    static_rows: list[tuple[float, ...]] = []

    def add_static(
        kind: int,
        s: float,
        lat: float,
        z_bottom: float,
        half: tuple[float, float, float],
        yaw_rel: float,
        refl: float,
        footprint: tuple[float, float] | None,
        material: int = SOLID,
    ) -> None:
        xy = road.point(s, lat)
        z0 = float(ground.height(xy[0], xy[1])) + z_bottom
        if abs(lat) >= rd.KERB_L and not in_junction(s):
            z0 += config.kerb_height_m  # on the sidewalk or beyond: above the kerb step
        yaw = float(road.heading(s)) + yaw_rel
        static_rows.append((kind, float(xy[0]), float(xy[1]), z0 + half[2], *half, yaw, refl, material))
        if footprint is not None:
            occ.static.append(np.array([xy[0], xy[1], footprint[0], footprint[1], yaw]))

    layout = str(rng.choice(config.layouts))
    lay = LAYOUT_PARAMS[layout]
    density = config.clutter_density
    building_p = min(1.0, config.building_density * lay.building_scale)
    for side in (-1, 1):
        # Frontage: buildings (facades with windows), walls, fences and hedges in slots along the road.
        s = s_lo + rng.uniform(0, 10)
        while s < s_hi:
            length = rng.uniform(*lay.building_length)
            if in_junction(s + length / 2, length / 2 + 3):
                s = float(junction_s) + rd.JUNCTION_HALF_WIDTH + 3  # type: ignore[arg-type]
                continue
            u = rng.uniform()
            setback = rng.uniform(*lay.setback)
            if u < building_p:
                depth, height = rng.uniform(*lay.building_depth), rng.uniform(*lay.building_height)
                lat = side * (rd.FRONTAGE_L + setback + depth / 2)
                add_static(
                    BOX,
                    s + length / 2,
                    lat,
                    -0.5,
                    (length / 2, depth / 2, height / 2 + 0.25),
                    0.0,
                    float(rng.uniform(0.12, 0.4)),
                    (length, depth),
                    FACADE,
                )
                # In front of a set-back building: a hedge or a fence along the property line.
                if setback > 1.4 and rng.uniform() < lay.front_boundary:
                    hedge = rng.uniform() < 0.5
                    h = rng.uniform(0.8, 1.8) if hedge else rng.uniform(1.0, 2.0)
                    half_d = rng.uniform(0.3, 0.6) if hedge else 0.03
                    add_static(
                        BOX,
                        s + length / 2,
                        side * (rd.FRONTAGE_L + 0.5 + half_d),
                        -0.1,
                        (length / 2 - 0.5, half_d, h / 2 + 0.05),
                        0.0,
                        float(rng.uniform(0.2, 0.4)),
                        None,
                        VEGETATION if hedge else MESH,
                    )
            elif u < building_p + (1 - building_p) * lay.gap_wall:
                # A wall (solid) or a chain-link fence (mostly see-through) at the back of the sidewalk.
                fence = rng.uniform() < lay.fence_share
                height = rng.uniform(1.5, 2.4) if fence else rng.uniform(1.2, 2.6)
                add_static(
                    BOX,
                    s + length / 2,
                    side * (rd.SIDEWALK_OUTER_L + 0.3),
                    -0.3,
                    (length / 2, 0.03 if fence else 0.15, height / 2 + 0.15),
                    0.0,
                    float(rng.uniform(0.15, 0.35)),
                    (length, 0.3),
                    MESH if fence else SOLID,
                )
            s += length + rng.uniform(*lay.building_gap)
        # Street lights along the kerb.
        s = s_lo + rng.uniform(0, 20)
        while s < s_hi and density > 0:
            if not in_junction(s, 1.0):
                h = rng.uniform(5, 9)
                add_static(
                    CYLINDER,
                    s,
                    side * (rd.KERB_L + 0.45),
                    -0.2,
                    (0.12, 0.12, h / 2 + 0.1),
                    0.0,
                    0.35,
                    (0.3, 0.3),
                )
            s += rng.uniform(*lay.pole_spacing) / density
        # Trees at the back of the sidewalk: trunk + canopy kept above 2.3 m (clear of people and cars); the
        # canopy scatters returns through its volume.
        for _ in range(rng.poisson(density * lay.tree_scale * (s_hi - s_lo) / 14)):
            s = rng.uniform(s_lo, s_hi)
            if in_junction(s, 2.0):
                continue
            lat = side * rng.uniform(12.3, 13.2)
            a, c = rng.uniform(1.2, 2.6), rng.uniform(1.0, 2.0)
            trunk = 2.3 + c / 2 + rng.uniform(0, 1.2)
            r = rng.uniform(0.12, 0.25)
            add_static(
                CYLINDER,
                s,
                lat,
                -0.2,
                (r, r, trunk / 2 + 0.1),
                0.0,
                float(rng.uniform(0.15, 0.3)),
                (2 * r + 0.1, 2 * r + 0.1),
            )
            add_static(
                ELLIPSOID,
                s,
                lat,
                trunk + c / 2 - c,
                (a, a, c),
                0.0,
                float(rng.uniform(0.25, 0.45)),
                None,
                VEGETATION,
            )
        # Bushes between sidewalk and buildings, partly sunk into the ground.
        for _ in range(rng.poisson(density * lay.bush_scale * (s_hi - s_lo) / 10)):
            s = rng.uniform(s_lo, s_hi)
            if in_junction(s, 1.5):
                continue
            a, c = rng.uniform(0.4, 1.4), rng.uniform(0.35, 0.9)
            add_static(
                ELLIPSOID,
                s,
                side * rng.uniform(rd.SIDEWALK_OUTER_L + 0.5, 17.0),
                -0.4 * c,
                (a, a, c),
                0.0,
                float(rng.uniform(0.2, 0.45)),
                None,
                VEGETATION,
            )
        # Bins / boxes on the sidewalk near the kerb.
        for _ in range(rng.poisson(density * (s_hi - s_lo) / 45)):
            s = rng.uniform(s_lo, s_hi)
            if in_junction(s, 1.0):
                continue
            w = rng.uniform(0.5, 0.9)
            h = rng.uniform(0.8, 1.3)
            add_static(
                BOX,
                s,
                side * rng.uniform(9.65, 9.95),
                -0.05,
                (w / 2, w / 2, h / 2 + 0.05),
                float(rng.uniform(-0.3, 0.3)),
                float(rng.uniform(0.1, 0.6)),
                (w, w),
            )
    # Traffic signs on the kerbs: a post and a retro-reflective plate facing the traffic; stop signs at the
    # junction's corners.
    sign_s = [float(rng.uniform(s_lo, s_hi)) for _ in range(config.num_signs)]
    if junction_s is not None:
        sign_s += [junction_s - rd.JUNCTION_HALF_WIDTH - 1.0, junction_s + rd.JUNCTION_HALF_WIDTH + 1.0]
    for s in sign_s:
        if in_junction(s, 0.5):
            continue
        side = int(rng.choice([-1, 1]))
        post = rng.uniform(2.0, 2.6)
        plate_w, plate_h = rng.uniform(0.5, 0.9), rng.uniform(0.5, 0.9)
        lat = side * (rd.KERB_L + 0.35)
        add_static(CYLINDER, s, lat, -0.1, (0.04, 0.04, post / 2 + 0.05), 0.0, 0.3, (0.15, 0.15))
        add_static(
            BOX,
            s,
            lat,
            post,
            (0.02, plate_w / 2, plate_h / 2),
            0.0,
            float(rng.uniform(1.0, 1.8)),
            None,
            RETRO,
        )

    if static_rows:
        table = np.asarray(static_rows, dtype=np.float64)
        static = Primitives(
            table[:, 0].astype(np.int64),
            table[:, 1:4],
            table[:, 4:7],
            table[:, 7],
            table[:, 8],
            np.full(len(table), -1, dtype=np.int64),
            table[:, 9].astype(np.int64),
        )
    else:
        static = Primitives.empty()

    # Ego: either forward lane (by seed) at constant speed; its footprint is reserved so that no actor
    # overlaps it.
    ego_lane = float(rng.choice(rd.LANES_FORWARD))
    ego_xy, ego_yaw, _ = _city_track(road, _lane_motion(0.0, ego_lane, 1, ego_speed), times)
    occ.dynamic.append(_footprint(ego_xy, ego_yaw, np.array(EGO_DIMS), 0.5))

    lane_speed = {ego_lane: ego_speed}
    for lane in (*rd.LANES_FORWARD, *rd.LANES_BACKWARD):
        if lane == ego_lane:
            continue
        lane_speed[lane] = 0.0 if rng.uniform() < 0.1 else float(rng.uniform(3, 14))

    actors: list[Actor] = []
    dropped = 0

    def try_place(
        shape: ActorShape, sample_motion: Callable[[], Motion], margin: float, tries: int = 25
    ) -> None:
        nonlocal dropped
        for _ in range(tries):
            motion = sample_motion()
            xy, yaw, vel = _city_track(road, motion, times)
            track = _footprint(xy, yaw, shape.dims, margin)
            if occ.free(track):
                occ.dynamic.append(track)
                vel = np.where(np.abs(vel) < 1e-6, 0.0, vel)
                actors.append(Actor(shape, xy, yaw, vel, _uuid(rng)))
                return
        dropped += 1

    row_end = {side: s_lo + float(rng.uniform(0, 30)) for side in (-1, 1)}
    row_tries = {-1: 0, 1: 0}
    parked_count = [0]

    def place_parked(shape: ActorShape) -> None:
        side = int(rng.choice([-1, 1]))
        length = float(shape.dims[0])

        def parked(side: int = side, length: float = length) -> Motion:
            # Parked rows: the next car a short gap behind the last one of its side's row; where that is
            # taken the row goes on a few metres further (wrapping to the start of the street).
            gap = float(rng.uniform(*lay.parked_row_gap))
            s0 = row_end[side] + gap + length / 2
            if s0 + length / 2 > s_hi:
                s0 = s_lo + float(rng.uniform(0, 10)) + length / 2
            row_end[side] = s0 + length / 2 + (0.0 if not row_tries[side] else float(rng.uniform(2, 12)))
            row_tries[side] += 1
            return _static_motion(
                s0, side * rd.PARKING_L, (0.0 if side < 0 else np.pi) + float(rng.normal(0, 0.03))
            )

        row_tries[side] = 0
        before = len(actors)
        try_place(shape, parked, 0.3)
        parked_count[0] += len(actors) - before

    num_large = int(round(config.num_vehicles * config.large_vehicle_fraction))
    kinds = [True] * num_large + [False] * (config.num_vehicles - num_large)
    # Large vehicles first: they are the hardest to fit.
    for large in kinds:
        category = str(rng.choice(LARGE_CATEGORIES, p=LARGE_WEIGHTS)) if large else REGULAR_VEHICLE
        shape = vehicle_shape(rng, category)
        u = rng.uniform()
        if u < config.parked_fraction:
            place_parked(shape)
        elif junction_s is not None and not large and rng.uniform() < config.turning_fraction:
            try_place(shape, lambda: _sample_turn(rng, float(junction_s), duration), 0.3)
        else:
            lane = float(rng.choice([*rd.LANES_FORWARD, *rd.LANES_BACKWARD]))
            direction = 1 if lane < 0 else -1

            def driving(lane: float = lane, direction: int = direction) -> Motion:
                # Drivers keep their own line within the lane (a few dm off its centre).
                offset = float(np.clip(rng.normal(0, 0.15), -0.35, 0.35))
                return _lane_motion(
                    float(rng.uniform(s_lo, s_hi)), lane + offset, direction, lane_speed[lane]
                )

            try_place(shape, driving, 0.4)

    # The street type's kerbside occupancy (x SceneConfig.kerbside_parking): parked vehicles on top of the
    # configured ones until that share of both kerbs' parking slots is taken (downtown kerbs are lined with
    # cars); large ones in the configured share.
    slots = 2 * (s_hi - s_lo) / PARKING_SLOT_M
    for _ in range(int(max(0.0, lay.parked_occupancy * slots * config.kerbside_parking - parked_count[0]))):
        large = rng.uniform() < config.large_vehicle_fraction
        category = str(rng.choice(LARGE_CATEGORIES, p=LARGE_WEIGHTS)) if large else REGULAR_VEHICLE
        place_parked(vehicle_shape(rng, category))

    for _ in range(config.num_cyclists):
        shape = bicycle_shape(rng, with_rider=True)
        side = int(rng.choice([-1, 1]))
        speed = float(rng.uniform(3, 7))

        def cycling(side: int = side, speed: float = speed) -> Motion:
            return _lane_motion(float(rng.uniform(s_lo, s_hi)), side * rd.BIKE_L, -side, speed)

        try_place(shape, cycling, 0.2)

    for _ in range(config.num_parked_bicycles):
        shape = bicycle_shape(rng, with_rider=False)

        def leaning() -> Motion:
            side = int(rng.choice([-1, 1]))
            return _static_motion(
                float(rng.uniform(s_lo, s_hi)),
                side * rng.uniform(9.8, 10.1),
                float(rng.choice([0.0, np.pi])) + float(rng.normal(0, 0.1)),
            )

        try_place(shape, leaning, 0.1)

    for _ in range(config.num_pedestrians):
        shape = pedestrian_shape(rng)
        walking = rng.uniform() < 0.65

        def pedestrian(walking: bool = walking) -> Motion:
            side = int(rng.choice([-1, 1]))
            s0, lat = float(rng.uniform(s_lo, s_hi)), side * float(rng.uniform(10.0, 11.8))
            if walking:
                direction = int(rng.choice([-1, 1]))
                return _lane_motion(s0, lat, direction, float(rng.uniform(0.8, 1.7)))
            return _static_motion(s0, lat, float(rng.uniform(-np.pi, np.pi)))

        try_place(shape, pedestrian, 0.1)

    for _ in range(config.num_bollards):
        shape = bollard_shape(rng)

        def bollard() -> Motion:
            # On the kerb line, mostly around the junction's corners where bollards guard the sidewalk.
            side = int(rng.choice([-1, 1]))
            centre = junction_s if junction_s is not None and rng.uniform() < 0.7 else rng.uniform(s_lo, s_hi)
            s0 = float(centre) + float(rng.choice([-1, 1])) * float(rng.uniform(rd.JUNCTION_HALF_WIDTH, 16.0))
            return _static_motion(s0, side * (rd.KERB_L + 0.2), 0.0)

        try_place(shape, bollard, 0.05)

    for _ in range(config.num_cone_groups):
        # A short work zone: 2-5 cones in a line along the parking lane; the whole line must fit.
        cones = [cone_shape(rng) for _ in range(int(rng.integers(2, 6)))]
        for _attempt in range(15):
            side = int(rng.choice([-1, 1]))
            s0, lat = float(rng.uniform(s_lo, s_hi)), side * float(rng.uniform(7.4, 8.6))
            tracks = []
            for j, shape in enumerate(cones):
                xy, yaw, vel = _city_track(road, _static_motion(s0 + 2.5 * j, lat, 0.0), times)
                tracks.append((shape, xy, yaw, _footprint(xy, yaw, shape.dims, 0.05)))
            if all(occ.free(fp) for _, _, _, fp in tracks):
                for shape, xy, yaw, fp in tracks:
                    occ.dynamic.append(fp)
                    actors.append(Actor(shape, xy, yaw, np.zeros_like(xy), _uuid(rng)))
                break
        else:
            dropped += len(cones)

    if dropped:
        log.debug("scene: %d actors could not be placed without overlap and were dropped", dropped)
    return Scene(
        road,
        ground,
        static,
        tuple(actors),
        times,
        ego_xy,
        ego_yaw,
        junction_s,
        (s_lo, s_hi),
        config.kerb_height_m,
        layout,
    )


def _sample_turn(rng: np.random.Generator, s_j: float, duration: float) -> Motion:
    """A vehicle turning between the cross street at ``s_j`` and the road, timed to turn during the log."""
    speed = float(rng.uniform(3.5, 7.0))
    d_pre = float(rng.uniform(0, max(speed * duration * 0.7, 1.0)))
    case = int(rng.integers(0, 4))
    if case == 0:  # from the right cross street, right turn onto +s
        radius, target = float(rng.uniform(5, 8)), float(rng.choice(rd.LANES_FORWARD))
        start, psi0, turn = (s_j + 1.75, target - radius - d_pre), np.pi / 2, -np.pi / 2
    elif case == 1:  # from the left cross street, right turn onto -s
        radius, target = float(rng.uniform(5, 8)), float(rng.choice(rd.LANES_BACKWARD))
        start, psi0, turn = (s_j - 1.75, target + radius + d_pre), -np.pi / 2, -np.pi / 2
    elif case == 2:  # from the outer +s lane, right turn into the right cross street
        radius = float(rng.uniform(5, 7))
        start, psi0, turn = (s_j - 1.75 - radius - d_pre, rd.LANES_FORWARD[1]), 0.0, -np.pi / 2
    else:  # from the left cross street, left turn onto +s (crossing the oncoming lanes)
        radius, target = float(rng.uniform(9, 12)), rd.LANES_FORWARD[0]
        start, psi0, turn = (s_j - 1.75, target + radius + d_pre), -np.pi / 2, np.pi / 2
    return _turn_motion(start, psi0, d_pre, radius, turn, speed)
