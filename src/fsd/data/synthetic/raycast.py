"""Vectorised ray casting of a spinning LiDAR's ray grid against solid primitives, with true occlusion.

The rays of one sweep form a (B, A) grid: B lasers (rows, ascending elevation) times A firing azimuths
(columns).
Every primitive covers a small angular window of that grid seen from the sensor, so instead of testing all
rays x all primitives the caster works like a z-buffer rasteriser: per primitive it selects the rows and
columns of
its bounding cylinder's angular window, intersects only those rays (numpy, vectorised), and keeps per ray the
nearest hit over everything drawn so far. The result is exact nearest-hit occlusion at a cost that grows with
the
angular area covered rather than with rays x primitives.

Frames: everything here is in the *sensor frame* (origin at the optical centre, x forward, z up); ranges in
metres,
angles in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

BOX = 0  # oriented box: half = (half length, half width, half height), rotated by yaw about z
CYLINDER = 1  # vertical cylinder: half = (radius, radius, half height)
ELLIPSOID = 2  # z-aligned spheroid: half = (radius, radius, half height)

NO_HIT = -1
GROUND = -2

# Surface materials: how the sensor model treats a return (see fsd.data.synthetic.simulate.apply_materials).
SOLID = 0  # paint, concrete, metal: one return at the surface
GLASS = 1  # windows: often no return, else a dark one
FACADE = 2  # building walls with window openings (glass in a per-building grid of floors and bays)
VEGETATION = 3  # canopies, bushes, hedges: returns scattered inside the volume, some rays pass through
MESH = 4  # chain-link fences: many rays pass through to what lies behind
RETRO = 5  # retro-reflective plates (licence plates, tail lights, signs): bright
SELF = 6  # the ego vehicle's own body: blocks rays, its returns are removed (as datasets remove them)


@dataclass(frozen=True)
class Primitives:
    """P solid primitives.

    kind:         (P,) int64, BOX / CYLINDER / ELLIPSOID.
    center:       (P, 3) float64, metres.
    half:         (P, 3) float64 half extents (see the kind constants), metres.
    yaw:          (P,) float64, radians CCW from +x (boxes only; round shapes ignore it).
    reflectivity: (P,) float64 in [0, 1], drives the intensity channel.
    owner:        (P,) int64 actor index the primitive belongs to, -1 for static scenery.
    material:     (P,) int64 SOLID / GLASS / FACADE / VEGETATION / MESH / RETRO / SELF (default all SOLID).
    """

    kind: NDArray[np.int64]
    center: NDArray[np.float64]
    half: NDArray[np.float64]
    yaw: NDArray[np.float64]
    reflectivity: NDArray[np.float64]
    owner: NDArray[np.int64]
    material: NDArray[np.int64] = None  # type: ignore[assignment]  # None -> all SOLID in __post_init__

    def __post_init__(self) -> None:
        p = len(self.kind)
        if self.material is None:
            object.__setattr__(self, "material", np.zeros(p, dtype=np.int64))
        for name in ("center", "half"):
            if getattr(self, name).shape != (p, 3):
                raise ValueError(f"Primitives.{name} must be ({p}, 3), got {getattr(self, name).shape}")
        for name in ("yaw", "reflectivity", "owner", "material"):
            if getattr(self, name).shape != (p,):
                raise ValueError(f"Primitives.{name} must be ({p},), got {getattr(self, name).shape}")

    def __len__(self) -> int:
        return int(len(self.kind))

    @staticmethod
    def empty() -> Primitives:
        return Primitives(
            np.zeros(0, np.int64),
            np.zeros((0, 3)),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros(0),
            np.zeros(0, np.int64),
        )

    @staticmethod
    def concat(parts: list[Primitives]) -> Primitives:
        if not parts:
            return Primitives.empty()
        return Primitives(
            np.concatenate([p.kind for p in parts]),
            np.concatenate([p.center for p in parts]),
            np.concatenate([p.half for p in parts]),
            np.concatenate([p.yaw for p in parts]),
            np.concatenate([p.reflectivity for p in parts]),
            np.concatenate([p.owner for p in parts]),
            np.concatenate([p.material for p in parts]),
        )

    def select(self, mask: NDArray[np.bool_] | NDArray[np.integer]) -> Primitives:
        return Primitives(
            self.kind[mask],
            self.center[mask],
            self.half[mask],
            self.yaw[mask],
            self.reflectivity[mask],
            self.owner[mask],
            self.material[mask],
        )

    def bev_radius(self) -> NDArray[np.float64]:
        """(P,) radius of the vertical cylinder that bounds each primitive, metres."""
        return np.where(self.kind == BOX, np.hypot(self.half[:, 0], self.half[:, 1]), self.half[:, 0])

    def moved(self, dx: float, dy: float, dz: float, yaw: float) -> Primitives:
        """Primitives expressed in a frame translated by (dx, dy, dz) then rotated by ``yaw`` about z.

        That is ``p_new = Rz(yaw) @ (p - (dx, dy, dz))``: with (dx, dy, dz) the sensor position and ``yaw`` =
        -sensor
        heading this maps city-frame primitives into the sensor frame.
        """
        c, s = np.cos(yaw), np.sin(yaw)
        x = self.center[:, 0] - dx
        y = self.center[:, 1] - dy
        center = np.stack([c * x - s * y, s * x + c * y, self.center[:, 2] - dz], axis=1)
        return Primitives(
            self.kind, center, self.half, self.yaw + yaw, self.reflectivity, self.owner, self.material
        )


@dataclass(frozen=True)
class RayGrid:
    """Directions of one revolution: row r = laser with elevation ``elevation[r]``, column j = azimuth[j].

    elevation: (B,) float64 ascending, radians; azimuth: (A,) float64 ascending, evenly spaced by ``step``
    starting at ``azimuth[0]`` in [-pi, -pi + step).
    """

    elevation: NDArray[np.float64]
    azimuth: NDArray[np.float64]

    @staticmethod
    def make(
        beams: int, fov_up_deg: float, fov_down_deg: float, columns: int, azimuth_offset: float = 0.0
    ) -> RayGrid:
        """Uniform elevations fov_down..fov_up; ``columns`` azimuths shifted by ``azimuth_offset`` steps."""
        elev = np.linspace(fov_down_deg, fov_up_deg, beams) if beams > 1 else np.array([fov_up_deg])
        return RayGrid.from_elevations(elev, columns, azimuth_offset)

    @staticmethod
    def from_elevations(
        elevations_deg: NDArray[np.floating] | tuple[float, ...], columns: int, azimuth_offset: float = 0.0
    ) -> RayGrid:
        """Laser elevations (degrees, any order); ``columns`` azimuths shifted by ``azimuth_offset`` steps."""
        elev = np.sort(np.deg2rad(np.asarray(elevations_deg, dtype=np.float64)))
        step = 2 * np.pi / columns
        az = -np.pi + (np.arange(columns) + azimuth_offset) * step
        return RayGrid(elev, np.asarray(az, dtype=np.float64))

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.elevation), len(self.azimuth))

    @property
    def step(self) -> float:
        return float(2 * np.pi / len(self.azimuth))

    def directions(self) -> NDArray[np.float64]:
        """(B, A, 3) unit ray directions."""
        ce, se = np.cos(self.elevation)[:, None], np.sin(self.elevation)[:, None]
        ca, sa = np.cos(self.azimuth)[None, :], np.sin(self.azimuth)[None, :]
        return np.stack(np.broadcast_arrays(ce * ca, ce * sa, se + 0 * ca), axis=-1)

    def window(
        self, center_xy: tuple[float, float], radius: float, z_lo: float, z_hi: float, margin: int = 1
    ) -> tuple[slice, NDArray[np.int64]] | None:
        """Rows (a slice) and columns (indices, may wrap) of rays that can meet a vertical cylinder.

        The cylinder has axis through ``center_xy``, ``radius`` and spans z in [z_lo, z_hi] (sensor frame).
        ``margin`` extra columns/rows on each side absorb rounding. None when no ray can reach it.
        """
        cx, cy = center_xy
        d = float(np.hypot(cx, cy))
        b, a = self.shape
        if d <= radius + 1e-3:
            return slice(0, b), np.arange(a)
        half_width = float(np.arcsin(min(1.0, radius / d)))
        azc = float(np.arctan2(cy, cx))
        step = self.step
        j0 = int(np.floor((azc - half_width - self.azimuth[0]) / step)) - margin
        j1 = int(np.floor((azc + half_width - self.azimuth[0]) / step)) + margin
        cols = np.arange(j0, j1 + 1) % a if j1 - j0 + 1 < a else np.arange(a)
        near, far = d - radius, d + radius
        e_hi = np.arctan2(z_hi, near if z_hi > 0 else far)
        e_lo = np.arctan2(z_lo, near if z_lo < 0 else far)
        r0 = max(0, int(np.searchsorted(self.elevation, e_lo, "left")) - margin)
        r1 = min(b, int(np.searchsorted(self.elevation, e_hi, "right")) + margin)
        if r0 >= r1:
            return None
        return slice(r0, r1), cols

    def windows(
        self,
        center_xy: NDArray[np.float64],
        radius: NDArray[np.float64],
        z_lo: NDArray[np.float64],
        z_hi: NDArray[np.float64],
        margin: int = 1,
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """:meth:`window` for P cylinders at once -> (r0, r1, j0, j1) (P,) each; rows r0:r1, columns j0..j1
        (inclusive, to be taken modulo A; j1 - j0 + 1 >= A means all columns). r0 >= r1 means no ray."""
        b, a = self.shape
        d = np.hypot(center_xy[:, 0], center_xy[:, 1])
        inside = d <= radius + 1e-3
        dd = np.maximum(d, 1e-9)
        half_width = np.arcsin(np.minimum(1.0, radius / dd))
        azc = np.arctan2(center_xy[:, 1], center_xy[:, 0])
        step = self.step
        j0 = np.floor((azc - half_width - self.azimuth[0]) / step).astype(np.int64) - margin
        j1 = np.floor((azc + half_width - self.azimuth[0]) / step).astype(np.int64) + margin
        near, far = np.maximum(d - radius, 1e-9), d + radius
        e_hi = np.arctan2(z_hi, np.where(z_hi > 0, near, far))
        e_lo = np.arctan2(z_lo, np.where(z_lo < 0, near, far))
        r0 = np.maximum(0, np.searchsorted(self.elevation, e_lo, "left") - margin)
        r1 = np.minimum(b, np.searchsorted(self.elevation, e_hi, "right") + margin)
        r0 = np.where(inside, 0, r0)
        r1 = np.where(inside, b, r1)
        j0 = np.where(inside, 0, j0)
        j1 = np.where(inside, a - 1, j1)
        return r0.astype(np.int64), r1.astype(np.int64), j0, j1


@dataclass(frozen=True)
class Hits:
    """Nearest hit per ray of a (B, A) grid.

    t:        (B, A) float64 range along the ray, metres (inf where nothing was hit).
    prim:     (B, A) int64 index of the primitive hit, GROUND for the ground, NO_HIT for none.
    cos_inc:  (B, A) float64 |cos| of the incidence angle (ray vs surface normal), 0 where nothing was hit.
    """

    t: NDArray[np.float64]
    prim: NDArray[np.int64]
    cos_inc: NDArray[np.float64]


def _box_hits(
    ce: NDArray[np.float64],
    se: NDArray[np.float64],
    az: NDArray[np.float64],
    center: NDArray[np.float64],
    half: NDArray[np.float64],
    yaw: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Slab test of the (b, 1) x (1, a) sub-grid against one oriented box -> (t (b, a); cos)."""
    c, s = np.cos(yaw), np.sin(yaw)
    # Ray origin (the sensor) in the box frame.
    ox = -(c * center[0] + s * center[1])
    oy = -(-s * center[0] + c * center[1])
    oz = -center[2]
    ang = az - yaw
    dx = ce * np.cos(ang)
    dy = ce * np.sin(ang)
    dz = se
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half[0] - ox) / dx
        t2 = (half[0] - ox) / dx
        txn, txf = np.minimum(t1, t2), np.maximum(t1, t2)
        t1 = (-half[1] - oy) / dy
        t2 = (half[1] - oy) / dy
        tyn, tyf = np.minimum(t1, t2), np.maximum(t1, t2)
        t1 = (-half[2] - oz) / dz
        t2 = (half[2] - oz) / dz
        tzn, tzf = np.minimum(t1, t2), np.maximum(t1, t2)
    tn = np.maximum(np.maximum(txn, tyn), tzn)
    tf = np.minimum(np.minimum(txf, tyf), tzf)
    hit = (tf >= tn) & (tn > 0)
    t = np.where(hit, tn, np.inf)
    cos = np.where(tn == txn, np.abs(dx), np.where(tn == tyn, np.abs(dy), np.abs(dz) + 0 * dx))
    return t, cos


def _cylinder_hits(
    ce: NDArray[np.float64],
    se: NDArray[np.float64],
    az: NDArray[np.float64],
    center: NDArray[np.float64],
    half: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Side and top cap of one vertical cylinder -> (t (b, a), cos (b, a))."""
    r, hz = half[0], half[2]
    ox, oy, oz = -center[0], -center[1], -center[2]
    dx = ce * np.cos(az)
    dy = ce * np.sin(az)
    dz = se + 0 * dx
    qa = ce * ce
    qb = 2 * (ox * dx + oy * dy)
    qc = ox * ox + oy * oy - r * r
    disc = qb * qb - 4 * qa * qc
    with np.errstate(invalid="ignore", divide="ignore"):
        ts = (-qb - np.sqrt(disc)) / (2 * qa)
        zs = oz + ts * dz
        side = (disc >= 0) & (ts > 0) & (np.abs(zs) <= hz)
        tt = (hz - oz) / dz
        px, py = ox + tt * dx, oy + tt * dy
        top = (dz < 0) & (tt > 0) & (px * px + py * py <= r * r)
    t_side = np.where(side, ts, np.inf)
    t_top = np.where(top, tt, np.inf)
    use_top = t_top < t_side
    t = np.minimum(t_side, t_top)
    with np.errstate(invalid="ignore"):
        cos_side = np.abs((ox + ts * dx) * dx + (oy + ts * dy) * dy) / r
    cos = np.where(use_top, np.abs(dz), cos_side)
    return t, np.nan_to_num(cos)


def _ellipsoid_hits(
    ce: NDArray[np.float64],
    se: NDArray[np.float64],
    az: NDArray[np.float64],
    center: NDArray[np.float64],
    half: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One z-aligned spheroid (radii a, a, c) -> (t (b, a), cos); a sphere in z-scaled space."""
    a, cz = half[0], half[2]
    k = a / cz
    ox, oy, oz = -center[0], -center[1], -center[2]
    dx = ce * np.cos(az)
    dy = ce * np.sin(az)
    dz = se + 0 * dx
    qa = dx * dx + dy * dy + (dz * k) ** 2
    qb = 2 * (ox * dx + oy * dy + oz * k * k * dz)
    qc = ox * ox + oy * oy + (oz * k) ** 2 - a * a
    disc = qb * qb - 4 * qa * qc
    with np.errstate(invalid="ignore"):
        t = (-qb - np.sqrt(disc)) / (2 * qa)
    ok = (disc >= 0) & (t > 0)
    t = np.where(ok, t, np.inf)
    with np.errstate(invalid="ignore"):
        px, py, pz = ox + t * dx, oy + t * dy, oz + t * dz
        nx, ny, nz = px / (a * a), py / (a * a), pz / (cz * cz)
        cos = np.abs(nx * dx + ny * dy + nz * dz) / np.sqrt(nx * nx + ny * ny + nz * nz)
    return t, np.nan_to_num(cos)


def cast(grid: RayGrid, prims: Primitives, max_range: float, ground: Hits | None = None) -> Hits:
    """Nearest hit of every ray of ``grid`` over ``prims`` (sensor frame), optionally on top of ground hits.

    Primitives whose bounding cylinder lies beyond ``max_range`` are skipped; hits beyond it are kept (the
    sensor
    model drops them). ``ground`` (same grid shape) seeds the buffer so that objects occlude the ground and
    vice
    versa.
    """
    b, a = grid.shape
    if ground is None:
        t_buf = np.full((b, a), np.inf)
        id_buf = np.full((b, a), NO_HIT, dtype=np.int64)
        cos_buf = np.zeros((b, a))
    else:
        t_buf, id_buf, cos_buf = ground.t.copy(), ground.prim.copy(), ground.cos_inc.copy()
    ce_all = np.cos(grid.elevation)[:, None]
    se_all = np.sin(grid.elevation)[:, None]
    radius = prims.bev_radius()
    dist = np.hypot(prims.center[:, 0], prims.center[:, 1])
    z_lo = prims.center[:, 2] - prims.half[:, 2]
    z_hi = prims.center[:, 2] + prims.half[:, 2]
    r0s, r1s, j0s, j1s = grid.windows(prims.center[:, :2], radius, z_lo, z_hi)
    cols_all = np.arange(a)
    for i in np.flatnonzero((dist - radius <= max_range) & (r0s < r1s)):
        c = prims.center[i]
        h = prims.half[i]
        rows = slice(int(r0s[i]), int(r1s[i]))
        j0, j1 = int(j0s[i]), int(j1s[i])
        if j1 - j0 + 1 >= a:
            cols = cols_all
        elif j0 >= 0 and j1 < a:
            cols = cols_all[j0 : j1 + 1]
        else:
            cols = np.arange(j0, j1 + 1) % a
        ce, se = ce_all[rows], se_all[rows]
        az = grid.azimuth[cols][None, :]
        kind = prims.kind[i]
        if kind == BOX:
            t, cos = _box_hits(ce, se, az, c, h, float(prims.yaw[i]))
        elif kind == CYLINDER:
            t, cos = _cylinder_hits(ce, se, az, c, h)
        else:
            t, cos = _ellipsoid_hits(ce, se, az, c, h)
        cur = t_buf[rows, cols]
        better = t < cur
        if not better.any():
            continue
        t_buf[rows, cols] = np.where(better, t, cur)
        id_buf[rows, cols] = np.where(better, i, id_buf[rows, cols])
        cos_buf[rows, cols] = np.where(better, cos, cos_buf[rows, cols])
    return Hits(t_buf, id_buf, cos_buf)
