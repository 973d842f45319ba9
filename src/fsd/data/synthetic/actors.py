"""Actor templates: AV2 category, realistic size distribution, and a shape made of a few solid primitives.

Parts are in the actor's box frame: origin at the gravity centre of its GT box, x forward, z up; every part
lies
inside the (length, width, height) box so that the GT box is tight around what the sensor can hit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fsd.data.synthetic.raycast import BOX, CYLINDER, ELLIPSOID, GLASS, RETRO, SOLID, Primitives

REGULAR_VEHICLE = "REGULAR_VEHICLE"
LARGE_CATEGORIES = ("BOX_TRUCK", "TRUCK", "BUS", "ARTICULATED_BUS", "LARGE_VEHICLE")
LARGE_WEIGHTS = (0.25, 0.2, 0.25, 0.1, 0.2)
PEDESTRIAN = "PEDESTRIAN"
BICYCLIST = "BICYCLIST"
BICYCLE = "BICYCLE"

# (length range, width range, height range) in metres, per category.
SIZES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    REGULAR_VEHICLE: ((3.6, 5.4), (1.7, 2.05), (1.4, 1.95)),
    "BOX_TRUCK": ((8.0, 10.0), (2.4, 2.6), (3.2, 3.8)),
    "TRUCK": ((12.0, 18.0), (2.45, 2.6), (3.4, 4.0)),
    "BUS": ((10.5, 13.0), (2.5, 2.6), (3.0, 3.4)),
    "ARTICULATED_BUS": ((17.0, 18.0), (2.5, 2.6), (3.0, 3.4)),
    "LARGE_VEHICLE": ((8.0, 12.0), (2.3, 2.6), (2.8, 3.6)),
    PEDESTRIAN: ((0.45, 0.9), (0.55, 0.75), (1.5, 1.95)),
    BICYCLIST: ((1.7, 1.9), (0.6, 0.8), (1.6, 1.9)),
    BICYCLE: ((1.6, 1.8), (0.55, 0.65), (1.0, 1.1)),
    "BOLLARD": ((0.2, 0.35), (0.2, 0.35), (0.8, 1.1)),
    "CONSTRUCTION_CONE": ((0.35, 0.45), (0.35, 0.45), (0.7, 0.8)),
}


@dataclass(frozen=True)
class ActorShape:
    """A category, its GT box dims (3,) l/w/h in metres, its parts (``Primitives``, box frame)."""

    category: str
    dims: NDArray[np.float64]
    parts: Primitives


# The parts are built for a body MARGIN smaller than the GT box on every side but the bottom, so that range
# noise
# (a few cm) does not push surface points out of their own box; AV2's labelled boxes are similarly a little
# loose.
MARGIN = 0.05


def _inner(length: float, width: float, height: float) -> tuple[float, float, float]:
    return length - 2 * MARGIN, width - 2 * MARGIN, height - MARGIN


def _parts(rows: list[tuple]) -> Primitives:
    """Rows of (kind, cx, cy, cz, hx, hy, hz, reflectivity[, material]) around the inner body -> Primitives
    (material SOLID when left out)."""
    a = np.asarray([(*r, SOLID) if len(r) == 8 else r for r in rows], dtype=np.float64).reshape(-1, 9)
    a[:, 3] -= MARGIN / 2  # inner body centre sits MARGIN / 2 below the GT centre: both bottoms on the ground
    n = len(a)
    return Primitives(
        a[:, 0].astype(np.int64),
        a[:, 1:4].copy(),
        a[:, 4:7].copy(),
        np.zeros(n),
        a[:, 7].copy(),
        np.full(n, -1, dtype=np.int64),
        a[:, 8].astype(np.int64),
    )


def _span(
    x0: float, x1: float, z0: float, z1: float, half_y: float, refl: float, material: int = SOLID
) -> tuple:
    """A box row spanning x in [x0, x1] and z in [z0, z1] (box frame), half width ``half_y``."""
    return (BOX, (x0 + x1) / 2, 0.0, (z0 + z1) / 2, (x1 - x0) / 2, half_y, (z1 - z0) / 2, refl, material)


def _wheels(length: float, width: float, bottom: float, radius: float, axles_x: list[float]) -> list[tuple]:
    tyre = 0.05
    half_w = min(0.13, width * 0.07)
    rows = []
    for x in axles_x:
        for side in (-1, 1):
            rows.append((BOX, x, side * (width / 2 - half_w), bottom + radius, radius, half_w, radius, tyre))
    return rows


# Car body styles (share of REGULAR_VEHICLE): the profile that tells the front from the rear.
CAR_STYLES = ("sedan", "hatchback", "suv")
CAR_STYLE_WEIGHTS = (0.45, 0.25, 0.3)
# Retro-reflective licence plates and tail-light strips: reflectivity above 1 (brighter than any paint).
PLATE_REFLECTIVITY = 1.6
TAIL_LIGHT_REFLECTIVITY = 1.1
GLASS_REFLECTIVITY = 0.06


def _car_rows(
    rng: np.random.Generator, length: float, width: float, height: float, paint: float
) -> list[tuple]:
    """A car profile in the box frame (x forward): a long low hood, a windshield sloping back to the roof
    (stair-stepped glass boxes), a roof, a rear that is a trunk deck (sedan), a steep hatch or an upright SUV
    tail; a dark grille and a plate in front, a bright tail-light strip and plate at the rear."""
    style = str(rng.choice(CAR_STYLES, p=CAR_STYLE_WEIGHTS))
    b = -height / 2
    front, rear = length / 2, -length / 2
    skin = 0.02  # plates and lights stand this far proud of the body faces
    suv = style == "suv"
    clearance = float(rng.uniform(0.24, 0.32) if suv else rng.uniform(0.16, 0.24))
    hood = height * float(rng.uniform(0.6, 0.68) if suv else rng.uniform(0.54, 0.62))
    hood_len = length * float(rng.uniform(0.2, 0.25) if suv else rng.uniform(0.25, 0.31))
    rise = height - hood
    ws_run = rise * float(rng.uniform(0.9, 1.2) if suv else rng.uniform(1.4, 1.9))  # windshield run, metres
    ws_base = front - hood_len
    roof_front = ws_base - ws_run
    if style == "sedan":
        trunk = length * float(rng.uniform(0.14, 0.19))
        deck = hood + float(rng.uniform(0.06, 0.14))
        rw_base, rw_run = rear + trunk, rise * float(rng.uniform(1.0, 1.4))
    elif style == "hatchback":
        deck, rw_base, rw_run = hood, rear + 0.12, rise * float(rng.uniform(0.5, 0.8))
    else:
        deck, rw_base, rw_run = hood, rear + 0.05, rise * float(rng.uniform(0.15, 0.3))
    roof_rear = min(rw_base + rw_run, roof_front - 0.4)
    rw_run = roof_rear - rw_base
    body_x0, body_x1 = rear + skin, front - skin
    rows = [_span(body_x0, body_x1, b + clearance, b + hood, width / 2, paint)]
    if deck > hood:
        rows.append(_span(body_x0, rw_base, b + hood, b + deck, width / 2, paint))
    # Greenhouse: glass stairs from the windshield base back to the rear window, then the roof panel.
    cabin_w = width * 0.44
    steps = 3
    for i in range(1, steps + 1):
        z_top = hood + i * rise / steps
        x_f = ws_base - (i - 0.5) * ws_run / steps
        x_r = rw_base + (i - 0.5) * rw_run / steps
        rows.append(
            _span(x_r, x_f, b + hood, b + min(z_top, height - 0.06), cabin_w, GLASS_REFLECTIVITY, GLASS)
        )
    rows.append(_span(roof_rear, roof_front, b + height - 0.06, b + height, cabin_w, paint))
    plate_z = b + clearance + 0.22
    rows.append(_span(front - skin, front, plate_z - 0.06, plate_z + 0.06, 0.26, PLATE_REFLECTIVITY, RETRO))
    rows.append(_span(front - skin, front, b + hood - 0.3, b + hood - 0.08, width * 0.3, 0.04))  # grille
    rear_plate_z = b + hood - 0.3
    rows.append(
        _span(rear, rear + skin, rear_plate_z - 0.06, rear_plate_z + 0.06, 0.26, PLATE_REFLECTIVITY, RETRO)
    )
    rows.append(
        _span(
            rear,
            rear + skin,
            b + hood - 0.14,
            b + hood - 0.04,
            width / 2 - 0.04,
            TAIL_LIGHT_REFLECTIVITY,
            RETRO,
        )
    )
    axle = length / 2 - max(0.75, 0.18 * length)
    rows += _wheels(length, width, b, 0.32, [axle, -axle + 0.1])
    return rows


def vehicle_shape(rng: np.random.Generator, category: str = REGULAR_VEHICLE) -> ActorShape:
    """A car (REGULAR_VEHICLE) or a large vehicle (``LARGE_CATEGORIES``), front at +x: the shape cues of real
    ones (a car's hood lower than its roof and a sloped windshield; a truck's cab ahead of its taller cargo; a
    bus's glass front) and a rear that differs from the front (bright plate and tail lights)."""
    (l0, l1), (w0, w1), (h0, h1) = SIZES[category]
    dims = np.array([rng.uniform(l0, l1), rng.uniform(w0, w1), rng.uniform(h0, h1)])
    length, width, height = _inner(*dims)
    paint = float(rng.uniform(0.05, 0.6))
    b = -height / 2  # box bottom in the box frame
    front, rear, skin = length / 2, -length / 2, 0.02
    rows: list[tuple] = []
    if category == REGULAR_VEHICLE:
        return ActorShape(category, dims, _parts(_car_rows(rng, length, width, height, paint)))
    if category == "TRUCK" or category == "BOX_TRUCK":
        r = 0.5
        cab_len = 2.4 if category == "BOX_TRUCK" else 3.0
        cab_h = min(height - 0.3, 3.0 if category == "TRUCK" else 2.7)
        rows.append(_span(front - cab_len, front - skin, b + 0.5, b + cab_h, width / 2, paint))
        rows.append(_span(front - skin, front, b + cab_h - 1.0, b + cab_h - 0.15, width * 0.42, 0.05, GLASS))
        cargo_len = length - cab_len - 0.4
        cargo_bottom = 1.1
        rows.append(
            _span(
                rear + skin,
                rear + skin + cargo_len,
                b + cargo_bottom,
                b + height,
                width / 2,
                float(rng.uniform(0.2, 0.6)),
            )
        )
        rows.append(
            _span(
                rear,
                rear + skin,
                b + cargo_bottom + 0.1,
                b + cargo_bottom + 0.25,
                width / 2 - 0.05,
                TAIL_LIGHT_REFLECTIVITY,
                RETRO,
            )
        )
        axles = [length / 2 - 1.2, -length / 2 + 1.2, -length / 2 + 2.4]
        rows += _wheels(length, width, b, r, axles)
    elif category == "ARTICULATED_BUS":
        r = 0.5
        seg = (length - 0.6) / 2
        rows.append(_span(front - seg, front - skin, b + 0.35, b + height, width / 2, paint))
        rows.append(_span(rear + skin, rear + seg, b + 0.35, b + height, width / 2, paint))
        rows.append((BOX, 0.0, 0.0, b + (0.5 + height - 0.2) / 2, 0.3, width * 0.4, (height - 0.7) / 2, 0.1))
        rows.append(_span(front - skin, front, b + 1.0, b + height - 0.2, width / 2 - 0.1, 0.05, GLASS))
        rows.append(
            _span(rear, rear + skin, b + 0.8, b + 1.0, width / 2 - 0.05, TAIL_LIGHT_REFLECTIVITY, RETRO)
        )
        rows += _wheels(length, width, b, r, [length / 2 - 2.5, 0.8, -length / 2 + 2.2])
    else:  # BUS, LARGE_VEHICLE: one tall body, a glass front and a lit rear
        r = 0.5
        rows.append(_span(rear + skin, front - skin, b + 0.4, b + height, width / 2, paint))
        rows.append(_span(front - skin, front, b + 1.0, b + height - 0.2, width / 2 - 0.1, 0.05, GLASS))
        rows.append(
            _span(rear, rear + skin, b + 0.8, b + 1.0, width / 2 - 0.05, TAIL_LIGHT_REFLECTIVITY, RETRO)
        )
        rows += _wheels(length, width, b, r, [length / 2 - 2.3, -length / 2 + 2.6])
    return ActorShape(category, dims, _parts(rows))


def pedestrian_shape(rng: np.random.Generator) -> ActorShape:
    """Legs, torso and head; the box is longer than the body when walking (stride)."""
    (l0, l1), (w0, w1), (h0, h1) = SIZES[PEDESTRIAN]
    dims = np.array([rng.uniform(l0, l1), rng.uniform(w0, w1), rng.uniform(h0, h1)])
    length, width, height = _inner(*dims)
    cloth = float(rng.uniform(0.1, 0.35))
    b = -height / 2
    hip, shoulder = 0.5 * height, 0.82 * height
    head_r, head_h = 0.1, 0.12
    stride = length / 2 - 0.02
    rows = [
        (BOX, 0.0, 0.0, b + hip / 2, min(stride, 0.3), 0.17, hip / 2, cloth),
        (BOX, 0.0, 0.0, b + (hip + shoulder) / 2, 0.14, min(width / 2, 0.25), (shoulder - hip) / 2, cloth),
        (ELLIPSOID, 0.0, 0.0, b + height - head_h, head_r, head_r, head_h, 0.2),
    ]
    return ActorShape(PEDESTRIAN, dims, _parts(rows))


def bollard_shape(rng: np.random.Generator) -> ActorShape:
    """A BOLLARD: one post (vertical cylinder) with a bright band's worth of reflectivity."""
    (l0, l1), _, (h0, h1) = SIZES["BOLLARD"]
    side = rng.uniform(l0, l1)
    dims = np.array([side, side, rng.uniform(h0, h1)])
    length, _, height = _inner(*dims)
    rows = [(CYLINDER, 0.0, 0.0, 0.0, length / 2, length / 2, height / 2, float(rng.uniform(0.3, 0.8)))]
    return ActorShape("BOLLARD", dims, _parts(rows))


def cone_shape(rng: np.random.Generator) -> ActorShape:
    """A CONSTRUCTION_CONE: square base plate, tapering body (two stacked cylinders), retro-reflective."""
    (l0, l1), _, (h0, h1) = SIZES["CONSTRUCTION_CONE"]
    side = rng.uniform(l0, l1)
    dims = np.array([side, side, rng.uniform(h0, h1)])
    length, _, height = _inner(*dims)
    b = -height / 2
    body = height - 0.04
    rows = [
        (BOX, 0.0, 0.0, b + 0.02, length / 2, length / 2, 0.02, 0.5),
        (CYLINDER, 0.0, 0.0, b + 0.04 + body / 4, 0.13, 0.13, body / 4, 0.9),
        (CYLINDER, 0.0, 0.0, b + 0.04 + 3 * body / 4, 0.07, 0.07, body / 4, 0.7),
    ]
    return ActorShape("CONSTRUCTION_CONE", dims, _parts(rows))


def bicycle_shape(rng: np.random.Generator, with_rider: bool) -> ActorShape:
    """A bicycle (thin frame + handlebar) and, for BICYCLIST, a rider on top."""
    cat = BICYCLIST if with_rider else BICYCLE
    (l0, l1), (w0, w1), (h0, h1) = SIZES[cat]
    dims = np.array([rng.uniform(l0, l1), rng.uniform(w0, w1), rng.uniform(h0, h1)])
    length, width, height = _inner(*dims)
    b = -height / 2
    frame_h = 1.0
    rows: list[tuple] = [
        (BOX, 0.0, 0.0, b + frame_h / 2, length / 2, 0.05, frame_h / 2, 0.3),
        (BOX, length / 2 - 0.35, 0.0, b + frame_h - 0.03, 0.05, width / 2 - 0.02, 0.03, 0.4),
    ]
    if with_rider:
        cloth = float(rng.uniform(0.1, 0.35))
        # Rider: torso over the saddle (behind the centre), head forward, arms reaching the handlebar at the
        # front; the rear wheel carries a reflector: the front and rear of a bicyclist differ.
        rows.append(
            (
                BOX,
                -0.15,
                0.0,
                b + (0.8 + height - 0.25) / 2,
                0.2,
                min(width / 2 - 0.05, 0.23),
                (height - 0.25 - 0.8) / 2,
                cloth,
            )
        )
        rows.append((ELLIPSOID, 0.1, 0.0, b + height - 0.12, 0.1, 0.1, 0.12, 0.2))
        bar_x = length / 2 - 0.35
        rows.append(
            _span(0.0, bar_x, b + frame_h + 0.05, b + frame_h + 0.2, min(width / 2 - 0.05, 0.2), cloth)
        )
    rows.append(_span(-length / 2, -length / 2 + 0.03, b + 0.55, b + 0.65, 0.04, PLATE_REFLECTIVITY, RETRO))
    return ActorShape(cat, dims, _parts(rows))


def static_cylinder(x: float, y: float, z_bottom: float, radius: float, height: float, refl: float) -> tuple:
    return (CYLINDER, x, y, z_bottom + height / 2, radius, radius, height / 2, refl)


__all__ = [
    "BICYCLE",
    "BICYCLIST",
    "LARGE_CATEGORIES",
    "LARGE_WEIGHTS",
    "PEDESTRIAN",
    "REGULAR_VEHICLE",
    "SIZES",
    "ActorShape",
    "bicycle_shape",
    "bollard_shape",
    "cone_shape",
    "pedestrian_shape",
    "static_cylinder",
    "vehicle_shape",
]
