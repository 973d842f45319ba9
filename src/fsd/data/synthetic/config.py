"""Typed knobs of the synthetic world: the spinning sensor, the scene's contents, and both together."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class SensorConfig:
    """A spinning multi-beam LiDAR (one sweep per revolution, motion-compensated like AV2's sweeps).

    beams:              number of lasers, spread uniformly in elevation over [fov_down_deg, fov_up_deg].
    fov_up_deg / fov_down_deg: elevation of the top / bottom beam, degrees (HDL-64-like default +2 .. -24.8).
    azimuth_resolution_deg: angle between two firings of one laser, degrees (0.2 deg -> 1800 columns).
    max_range_m / min_range_m: returns outside [min, max] are dropped; 200 m+ works for long-range studies.
    mount_height_m:     sensor height above the ground under the ego origin; mount_x_m its forward offset.
    range_noise_m:      std of Gaussian range noise, metres.
    dropout:            probability that a return is lost regardless of range.
    far_dropout:        extra loss probability at max range, growing with (range / max_range) ** 2.
    intensity_noise:    std of the log-normal multiplicative noise on intensity.
    rate_hz:            rotation rate: sweeps per second (the log's frame rate).
    elevations_deg:     explicit laser elevations in degrees (any order), overriding the uniform spread; its
                        length must equal ``beams`` and its extremes are the fov (see :meth:`hdl64`).
    quantize_float16:   round x, y, z to float16 as AV2 stores them, so a written and re-read log equals the
    frames.
    """

    beams: int = 64
    fov_up_deg: float = 2.0
    fov_down_deg: float = -24.8
    azimuth_resolution_deg: float = 0.2
    max_range_m: float = 75.0
    min_range_m: float = 1.0
    mount_height_m: float = 1.9
    mount_x_m: float = 0.0
    range_noise_m: float = 0.02
    dropout: float = 0.01
    far_dropout: float = 0.15
    intensity_noise: float = 0.2
    rate_hz: float = 10.0
    quantize_float16: bool = True
    elevations_deg: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.elevations_deg is not None:
            if len(self.elevations_deg) != self.beams:
                raise ValueError(
                    f"SensorConfig.elevations_deg has {len(self.elevations_deg)} entries "
                    f"but beams={self.beams}"
                )
            if len(set(self.elevations_deg)) != len(self.elevations_deg):
                raise ValueError("SensorConfig.elevations_deg has repeated elevations")
            object.__setattr__(self, "elevations_deg", tuple(float(e) for e in sorted(self.elevations_deg)))
            object.__setattr__(self, "fov_down_deg", self.elevations_deg[0])
            object.__setattr__(self, "fov_up_deg", self.elevations_deg[-1])
        if self.beams < 1:
            raise ValueError(f"SensorConfig.beams must be >= 1, got {self.beams}")
        if not self.fov_down_deg < self.fov_up_deg:
            raise ValueError(
                f"SensorConfig.fov_down_deg ({self.fov_down_deg}) must be below fov_up_deg "
                f"({self.fov_up_deg})"
            )
        if not 0.01 <= self.azimuth_resolution_deg <= 10:
            raise ValueError(
                "SensorConfig.azimuth_resolution_deg must be in [0.01, 10], "
                f"got {self.azimuth_resolution_deg}"
            )
        if not 0 < self.min_range_m < self.max_range_m:
            raise ValueError(
                f"SensorConfig ranges must satisfy 0 < min_range_m < max_range_m, "
                f"got {self.min_range_m}, {self.max_range_m}"
            )
        for name in ("dropout", "far_dropout"):
            v = getattr(self, name)
            if not 0 <= v < 1:
                raise ValueError(f"SensorConfig.{name} must be in [0, 1), got {v}")
        if self.range_noise_m < 0 or self.intensity_noise < 0:
            raise ValueError("SensorConfig noise levels must be >= 0")
        if self.rate_hz <= 0:
            raise ValueError(f"SensorConfig.rate_hz must be > 0, got {self.rate_hz}")

    @staticmethod
    def hdl64(max_range_m: float = 75.0) -> SensorConfig:
        """HDL-64E-like two-block layout: 32 lasers from +2 to -8.33 deg at 1/3 deg, 32 from -8.83 to
        -24.33 deg at 1/2 deg (denser near the horizon: more points on distant objects than the uniform
        default)."""
        upper = [2.0 - i / 3 for i in range(32)]
        lower = [-8.83 - 0.5 * i for i in range(32)]
        return SensorConfig(beams=64, elevations_deg=tuple(upper + lower), max_range_m=max_range_m)

    def elevations(self) -> tuple[float, ...]:
        """Laser elevations in degrees, ascending."""
        if self.elevations_deg is not None:
            return self.elevations_deg
        if self.beams == 1:
            return (self.fov_up_deg,)
        step = (self.fov_up_deg - self.fov_down_deg) / (self.beams - 1)
        return tuple(self.fov_down_deg + i * step for i in range(self.beams))

    @property
    def columns(self) -> int:
        """Firings per laser per revolution."""
        return int(round(360.0 / self.azimuth_resolution_deg))

    @property
    def num_rays(self) -> int:
        return self.beams * self.columns


@dataclass(frozen=True)
class SceneConfig:
    """What populates a log: counts are per log, spread along the stretch of road the sensor can see.

    num_vehicles:          motor vehicles (regular + large); a ``large_vehicle_fraction`` of them are
    trucks/buses
                           (8-18 m), the rest REGULAR_VEHICLE (3.5-5.5 m).
    parked_fraction:       share of vehicles parked at the kerb (the rest drive in lanes or turn at the
    junction).
    turning_fraction:      share of moving vehicles that come out of the cross street and turn onto the road.
    num_pedestrians / num_cyclists / num_parked_bicycles: vulnerable road users (sidewalks, kerb lanes).
    num_bollards / num_cone_groups: small static objects (BOLLARD on the kerb near the junction,
                           CONSTRUCTION_CONE lines of 2-5 in the parking lane).
    clutter_density:       multiplier on trees, bushes, bins and poles (0 = bare street).
    building_density:      probability that a frontage slot holds a building rather than a gap or a wall.
    relief_m:              amplitude scale of the gentle ground height field, metres.
    ego_speed_range:       (min, max) ego speed, m/s.
    junction:              add a cross street (a gap in the frontage) for turning traffic.
    """

    num_vehicles: int = 28
    large_vehicle_fraction: float = 0.12
    parked_fraction: float = 0.45
    turning_fraction: float = 0.2
    num_pedestrians: int = 14
    num_cyclists: int = 4
    num_parked_bicycles: int = 2
    num_bollards: int = 4
    num_cone_groups: int = 1
    clutter_density: float = 1.0
    building_density: float = 0.75
    relief_m: float = 0.3
    ego_speed_range: tuple[float, float] = (4.0, 12.0)
    junction: bool = True

    def __post_init__(self) -> None:
        for name in (
            "num_vehicles",
            "num_pedestrians",
            "num_cyclists",
            "num_parked_bicycles",
            "num_bollards",
            "num_cone_groups",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"SceneConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("large_vehicle_fraction", "parked_fraction", "turning_fraction", "building_density"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"SceneConfig.{name} must be in [0, 1], got {v}")
        if self.clutter_density < 0 or self.relief_m < 0:
            raise ValueError("SceneConfig.clutter_density and relief_m must be >= 0")
        lo, hi = self.ego_speed_range
        if not 0 <= lo <= hi:
            raise ValueError(
                f"SceneConfig.ego_speed_range must be (min, max) with 0 <= min <= max, got {lo, hi}"
            )


@dataclass(frozen=True)
class WorldConfig:
    """Sensor plus scene: everything :func:`fsd.data.synthetic.simulate_log` needs besides the seed."""

    sensor: SensorConfig = field(default_factory=SensorConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)

    @staticmethod
    def cpu_demo(max_range_m: float = 75.0) -> WorldConfig:
        """A light sensor for CPU demos: 32 beams at 0.3 deg (~25-35k points per sweep)."""
        return WorldConfig(
            sensor=SensorConfig(
                beams=32,
                fov_up_deg=2.0,
                fov_down_deg=-24.0,
                azimuth_resolution_deg=0.3,
                max_range_m=max_range_m,
            ),
        )

    @staticmethod
    def large_vehicles_rich(base: WorldConfig | None = None) -> WorldConfig:
        """``base`` (default world) with about half of the vehicles 8-18 m long and fewer parked."""
        from dataclasses import replace

        base = base or WorldConfig()
        return replace(base, scene=replace(base.scene, large_vehicle_fraction=0.5, parked_fraction=0.35))
