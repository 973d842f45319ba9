"""Gently rolling ground: a smooth height field (a few long sine waves) and exact-enough ray intersection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class HeightField:
    """z = base + sum_k amplitude_k * sin(wave_k . (x, y) + phase_k), city frame, metres.

    wave: (K, 2) float64 wave vectors, rad/m; amplitude: (K,) metres; phase: (K,) radians.
    Slopes stay below a few percent so that the first root along a LiDAR ray is found by Newton from the
    flat-ground guess.
    """

    wave: NDArray[np.float64]
    amplitude: NDArray[np.float64]
    phase: NDArray[np.float64]
    base: float = 0.0

    @staticmethod
    def random(rng: np.random.Generator, relief_m: float) -> HeightField:
        """Two long swells (120-300 m) and one short ripple (35-60 m), amplitudes scaled by ``relief_m``."""
        wavelengths = np.array([rng.uniform(120, 300), rng.uniform(120, 300), rng.uniform(35, 60)])
        amps = relief_m * np.array([1.0, 0.6, 0.15]) * rng.uniform(0.6, 1.0, 3)
        theta = rng.uniform(0, 2 * np.pi, 3)
        wave = (2 * np.pi / wavelengths)[:, None] * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        return HeightField(wave, amps, rng.uniform(0, 2 * np.pi, 3), float(rng.uniform(-5, 5)))

    @staticmethod
    def flat(height: float = 0.0) -> HeightField:
        return HeightField(np.zeros((0, 2)), np.zeros(0), np.zeros(0), height)

    def height(self, x: NDArray[np.floating], y: NDArray[np.floating]) -> NDArray[np.float64]:
        """Ground z at city (x, y) (any equal shapes), metres."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        z = np.full(np.broadcast(x, y).shape, self.base)
        for (kx, ky), amp, ph in zip(self.wave, self.amplitude, self.phase, strict=True):
            z = z + amp * np.sin(kx * x + ky * y + ph)
        return z

    def intersect(
        self, origin: NDArray[np.float64], directions: NDArray[np.float64], max_t: float, iterations: int = 4
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """First hit of rays from ``origin`` (3,) along unit ``directions`` (..., 3), city frame.

        Returns (t (...,) metres, inf where the ray misses within ``max_t`` or does not converge;
        cos (...,) |cos| of the incidence angle on the surface). Newton on f(t) = z(t) - ground(x(t), y(t)),
        started at the hit with the horizontal plane through the ground under the sensor; along a ray each
        wave's phase is affine in t, so an iteration costs one sin and one cos per wave and ray.
        """
        shape = directions.shape[:-1]
        d = directions.reshape(-1, 3)
        ox, oy, oz = (float(v) for v in origin)
        h0 = float(self.height(np.array(ox), np.array(oy)))
        t_out = np.full(len(d), np.inf)
        cos_out = np.zeros(len(d))
        # Only rays that reach the plane through the local ground within 1.6x range can hit the gentle relief.
        with np.errstate(divide="ignore"):
            t_flat = np.where(d[:, 2] < -1e-6, (oz - h0) / -d[:, 2], np.inf)
        idx = np.flatnonzero(t_flat < 1.6 * max_t)
        if len(idx) == 0:
            return t_out.reshape(shape), cos_out.reshape(shape)
        # float32 inside the iteration (phases reduced modulo 2 pi first): half the cost of float64 trig, and
        # errors far below the 1 cm acceptance.
        f32 = np.float32
        dx, dy, dz = (d[idx, j].astype(f32) for j in range(3))
        t = t_flat[idx].astype(f32)
        a0 = ((self.wave @ np.array([ox, oy]) + self.phase) % (2 * np.pi)).astype(f32)[:, None]
        a1 = self.wave[:, 0:1].astype(f32) * dx[None] + self.wave[:, 1:2].astype(f32) * dy[None]  # (K, R)
        amp = self.amplitude.astype(f32)[:, None]
        amp_a1 = amp * a1
        base = f32(oz - self.base)
        t_max = f32(2 * max_t)
        step = np.zeros_like(t)
        for _ in range(iterations + 1):
            arg = a0 + t[None] * a1
            f = base + t * dz - (amp * np.sin(arg)).sum(0)
            fp = dz - (amp_a1 * np.cos(arg)).sum(0)
            step = np.where(fp < -1e-6, f / np.where(fp < -1e-6, fp, f32(-1.0)), f32(0.0))
            t = np.clip(t - step, f32(0.0), t_max)
            if np.abs(step).max() < 1e-4:  # converged everywhere (gentle relief: usually after 3-4 steps)
                break
        dx, dy, dz = d[idx, 0], d[idx, 1], d[idx, 2]
        t = t.astype(np.float64)
        ok = (np.abs(step) < 0.01) & (t > 0) & (t <= max_t)
        arg = a0.astype(np.float64) + t[None] * a1.astype(np.float64)
        c = self.amplitude[:, None] * np.cos(arg)
        gx = (c * self.wave[:, 0:1]).sum(0)
        gy = (c * self.wave[:, 1:2]).sum(0)
        cos = np.abs(dz - gx * dx - gy * dy) / np.sqrt(1 + gx * gx + gy * gy)
        t_out[idx] = np.where(ok, t, np.inf)
        cos_out[idx] = np.where(ok, cos, 0.0)
        return t_out.reshape(shape), cos_out.reshape(shape)
