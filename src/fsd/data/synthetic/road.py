"""The street a log is driven on: a constant-curvature centreline with (s, l) road coordinates and lane
layout.

s is arc length along the centreline (metres), l the signed lateral offset (metres, positive to the left of
the +s
direction). Right-hand traffic: lanes with l < 0 drive towards +s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

LANE_WIDTH = 3.5
LANES_FORWARD = (-1.75, -5.25)  # drive towards +s (the ego's direction)
LANES_BACKWARD = (1.75, 5.25)  # drive towards -s
ROAD_HALF_WIDTH = 7.0  # edge lines
PARKING_L = 8.2  # centre of the kerb-side parking lane
KERB_L = 9.4
SIDEWALK_OUTER_L = 13.4
FRONTAGE_L = 14.0  # nearest building front
BIKE_L = 6.4  # cyclists ride at the outer edge of the outer lane
JUNCTION_HALF_WIDTH = 9.0  # half width of the cross street's clear zone along s


@dataclass(frozen=True)
class Road:
    """Centreline p(s) = arc of ``curvature`` (1/m, 0: straight) from ``origin`` (2,), heading0."""

    origin: NDArray[np.float64]
    heading0: float
    curvature: float

    def heading(self, s: NDArray[np.floating] | float) -> NDArray[np.float64]:
        """(...,) centreline heading at arc length ``s``, radians."""
        return np.asarray(self.heading0 + self.curvature * np.asarray(s, dtype=np.float64))

    def point(
        self, s: NDArray[np.floating] | float, lateral: NDArray[np.floating] | float
    ) -> NDArray[np.float64]:
        """(..., 2) city xy of road coordinates (s, l)."""
        s = np.asarray(s, dtype=np.float64)
        lat = np.asarray(lateral, dtype=np.float64)
        th = self.heading(s)
        k = self.curvature
        if abs(k) < 1e-9:
            cx = self.origin[0] + s * np.cos(self.heading0)
            cy = self.origin[1] + s * np.sin(self.heading0)
        else:
            cx = self.origin[0] + (np.sin(th) - np.sin(self.heading0)) / k
            cy = self.origin[1] - (np.cos(th) - np.cos(self.heading0)) / k
        return np.stack(np.broadcast_arrays(cx - lat * np.sin(th), cy + lat * np.cos(th)), axis=-1)

    def coordinates(self, xy: NDArray[np.floating]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Inverse of :meth:`point`: (s (...,), l (...,)) of city points ``xy`` (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        k = self.curvature
        n0 = np.array([-np.sin(self.heading0), np.cos(self.heading0)])
        if abs(k) < 1e-9:
            t0 = np.array([np.cos(self.heading0), np.sin(self.heading0)])
            d = xy - self.origin
            return d @ t0, d @ n0
        centre = self.origin + n0 / k
        d = xy - centre
        rho = np.hypot(d[..., 0], d[..., 1])
        lat = 1 / k - np.sign(k) * rho
        # q - C = -(1/k - l) n(s)  ->  n(s) = -(q - C) / (1/k - l); heading = atan2(-n_x, n_y).
        scale = -1.0 / (1 / k - lat)
        nx, ny = d[..., 0] * scale, d[..., 1] * scale
        th = np.arctan2(-nx, ny)
        ds = (th - self.heading0 + np.pi) % (2 * np.pi) - np.pi
        return ds / k, lat
