"""Typed knobs of the synthetic world: the spinning sensor, the scene's contents, and both together."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

# Range at which a VLP-32C detects a 0.3-echo return with probability 1/e (tuned so that the AV2 preset's
# density by range matches the real AV2 sample's: benchmarks/synthetic_density.py).
VLP32C_DETECTION_RANGE_M = 200.0
# AV2's ego frame: origin at the rear axle, 1.35 m behind the lidars, 0.38 m above the ground (sample log).
AV2_EGO_ORIGIN_M = (-1.35, 0.38)
LAYOUTS = ("downtown", "residential", "arterial")
# AV2's six cities are mostly dense urban streets: its preset draws downtown for 3 logs in 5.
AV2_LAYOUTS = ("downtown", "downtown", "downtown", "residential", "arterial")

# Velodyne VLP-32C vertical angles (degrees), the table of its user manual, sorted ascending.
VLP32C_ELEVATIONS_DEG = (
    -25.0, -15.639, -11.31, -8.843, -7.254, -6.148, -5.333, -4.667, -4.0, -3.667, -3.333, -3.0, -2.667,
    -2.333, -2.0, -1.667, -1.333, -1.0, -0.667, -0.333, 0.0, 0.333, 0.667, 1.0, 1.333, 1.667, 2.333, 3.333,
    4.667, 7.0, 10.333, 15.0,
)  # fmt: skip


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
    intensity_range_m:  range at which a return's intensity has fallen to half of its near value (the
                        received power falls with range; 0 = no fall-off).
    detection_range_m:  range at which a return of echo 0.3 (reflectivity x (0.25 + 0.75 cos incidence))
                        is detected with probability 1/e, scaling with sqrt(echo): dark or grazing surfaces
                        (the ground far away) fade first, as in real lidars (0 = off, the default).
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
    intensity_range_m: float = 80.0
    detection_range_m: float = 0.0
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
        if min(self.range_noise_m, self.intensity_noise, self.intensity_range_m, self.detection_range_m) < 0:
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

    @staticmethod
    def vlp32c(
        inverted: bool = False, mount_height_m: float = 1.97, max_range_m: float = 200.0
    ) -> SensorConfig:
        """One Velodyne VLP-32C (the published laser table: 32 elevations from -25 to +15 deg, densest at
        1/3 deg around the horizon; 0.2 deg azimuth at 10 Hz, 200 m range). ``inverted``: mounted upside down
        (elevations negated), as AV2's lower lidar."""
        table = tuple(-e for e in VLP32C_ELEVATIONS_DEG) if inverted else VLP32C_ELEVATIONS_DEG
        return SensorConfig(
            beams=32,
            elevations_deg=table,
            azimuth_resolution_deg=0.2,
            max_range_m=max_range_m,
            mount_height_m=mount_height_m,
            detection_range_m=VLP32C_DETECTION_RANGE_M,
        )

    @staticmethod
    def waymo_top(max_range_m: float = 75.0) -> SensorConfig:
        """Waymo's top lidar as the Waymo Open Dataset describes it: 64 beams over -17.6..+2.4 deg, 75 m,
        2650 firings per revolution at 10 Hz. The per-beam inclinations are not published as a fixed table
        (each segment carries its own); the spacing here tightens quadratically towards the horizon."""
        u = np.linspace(0.0, 1.0, 64)
        elev = 2.4 - 20.0 * (0.45 * u + 0.55 * u * u)
        return SensorConfig(
            beams=64,
            elevations_deg=tuple(float(e) for e in elev),
            azimuth_resolution_deg=360.0 / 2650,
            max_range_m=max_range_m,
            mount_height_m=2.2,
        )

    @staticmethod
    def kitti(max_range_m: float = 120.0) -> SensorConfig:
        """KITTI-like: the HDL-64E two-block layout (:meth:`hdl64`) at KITTI's mount (1.73 m) and 10 Hz with
        about 4000 firings per revolution (0.09 deg)."""
        return replace(SensorConfig.hdl64(max_range_m), azimuth_resolution_deg=0.09, mount_height_m=1.73)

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
    kerb_height_m:         step from the carriageway up to the sidewalks and everything beyond them.
    num_signs:             traffic signs (a post and a retro-reflective plate) along the kerbs, per log.
    kerbside_parking:      multiplier on the street type's kerbside occupancy: parked vehicles added on top of
                           num_vehicles until that share of the kerbs' parking slots is taken (downtown 60 %,
                           residential 35 %, arterial 20 %); 0 (the default) keeps num_vehicles exact, the
                           AV2 / Waymo / KITTI presets and the demo world use 1.
    layouts:               the street types a log's layout is drawn from, uniformly by its seed:
                           "downtown" (continuous tall facades near the kerb, parked rows, few trees),
                           "residential" (low houses set back behind hedges and fences, many trees),
                           "arterial" (sparse wide low buildings, fences, parking lots' rows, poles).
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
    kerb_height_m: float = 0.15
    num_signs: int = 6
    kerbside_parking: float = 0.0
    layouts: tuple[str, ...] = LAYOUTS

    def __post_init__(self) -> None:
        if not self.layouts or any(lay not in LAYOUTS for lay in self.layouts):
            raise ValueError(
                f"SceneConfig.layouts must be a non-empty subset of {LAYOUTS}, got {self.layouts}"
            )
        if not 0 <= self.kerb_height_m <= 0.4:
            raise ValueError(f"SceneConfig.kerb_height_m must be in [0, 0.4], got {self.kerb_height_m}")
        for name in (
            "num_vehicles",
            "num_pedestrians",
            "num_cyclists",
            "num_parked_bicycles",
            "num_bollards",
            "num_cone_groups",
            "num_signs",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"SceneConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("large_vehicle_fraction", "parked_fraction", "turning_fraction", "building_density"):
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"SceneConfig.{name} must be in [0, 1], got {v}")
        if self.clutter_density < 0 or self.relief_m < 0 or self.kerbside_parking < 0:
            raise ValueError("SceneConfig.clutter_density, relief_m and kerbside_parking must be >= 0")
        lo, hi = self.ego_speed_range
        if not 0 <= lo <= hi:
            raise ValueError(
                f"SceneConfig.ego_speed_range must be (min, max) with 0 <= min <= max, got {lo, hi}"
            )


@dataclass(frozen=True)
class WorldConfig:
    """Sensor plus scene: everything :func:`fsd.data.synthetic.simulate_log` needs besides the seed.

    sensor:        the (first) lidar; its rate and range also set the log's frame rate and the scene's extent.
    extra_sensors: further lidars of the rig (same rate), e.g. AV2's inverted lower VLP-32C; their points are
                   merged into one sweep, laser numbers continuing after the previous lidar's.
    ego_origin_m:  (forward offset from the ego vehicle's centre, height above the ground) of the ego frame's
                   origin, metres: (0, 0) puts it on the ground under the centre; AV2's is its rear axle,
                   (-1.35, 0.38) (the sample log: lidar 1.35 m ahead of it, ground 0.38 m below it). Lidar
                   mounts stay given from the vehicle centre and the ground.
    """

    sensor: SensorConfig = field(default_factory=SensorConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    extra_sensors: tuple[SensorConfig, ...] = ()
    ego_origin_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for i, extra in enumerate(self.extra_sensors):
            if extra.rate_hz != self.sensor.rate_hz:
                raise ValueError(
                    f"WorldConfig.extra_sensors[{i}].rate_hz is {extra.rate_hz}, the first lidar's "
                    f"{self.sensor.rate_hz}: a rig's lidars sweep together"
                )

    @property
    def lidars(self) -> tuple[SensorConfig, ...]:
        """Every lidar of the rig, the first one first."""
        return (self.sensor, *self.extra_sensors)

    @staticmethod
    def av2(max_range_m: float = 200.0, scene: SceneConfig | None = None) -> WorldConfig:
        """Argoverse 2's rig and ego frame: two VLP-32C stacked on the roof, the upper one upright (2.02 m
        above the ground), the lower one upside down (1.91 m), both at 10 Hz with 200 m range, and the ego
        frame's origin at the rear axle (``AV2_EGO_ORIGIN_M``; heights from the AV2 sample log's calibration,
        1.64 / 1.53 m above that origin, plus its 0.38 m above the ground). The default scene has its
        counts scaled to the longer road and downtown streets for 3 logs in 5 (``AV2_LAYOUTS``)."""
        if scene is None:
            # Counts are per log and spread over the road the sensor sees: scale them with the range so that
            # a 200 m log is as busy near the ego as a 75 m one.
            k = (2 * max_range_m + 30) / (2 * 75.0 + 30)
            base = SceneConfig()
            scene = replace(
                base,
                num_vehicles=int(round(base.num_vehicles * k)),
                num_pedestrians=int(round(base.num_pedestrians * k)),
                num_cyclists=int(round(base.num_cyclists * k)),
                num_parked_bicycles=int(round(base.num_parked_bicycles * k)),
                num_signs=int(round(base.num_signs * k)),
                layouts=AV2_LAYOUTS,
                kerbside_parking=1.0,
            )
        return WorldConfig(
            sensor=SensorConfig.vlp32c(False, 2.02, max_range_m),
            scene=scene,
            extra_sensors=(SensorConfig.vlp32c(True, 1.91, max_range_m),),
            ego_origin_m=AV2_EGO_ORIGIN_M,
        )

    @staticmethod
    def av2_light(max_range_m: float = 75.0) -> WorldConfig:
        """AV2's rig and ego frame (:meth:`av2`) at half its azimuth resolution (0.4 deg): the real sensor's
        beam layout at a CPU demo's point count (~33k points per sweep at 40 m), over the default scene with
        kerbside parking."""
        rig = WorldConfig.av2(max_range_m, scene=SceneConfig(kerbside_parking=1.0))
        return replace(
            rig,
            sensor=replace(rig.sensor, azimuth_resolution_deg=0.4),
            extra_sensors=tuple(replace(s, azimuth_resolution_deg=0.4) for s in rig.extra_sensors),
        )

    @staticmethod
    def waymo(max_range_m: float = 75.0) -> WorldConfig:
        """Waymo's top lidar (:meth:`SensorConfig.waymo_top`) over the default scene with kerbside parking."""
        return WorldConfig(
            sensor=SensorConfig.waymo_top(max_range_m), scene=SceneConfig(kerbside_parking=1.0)
        )

    @staticmethod
    def kitti(max_range_m: float = 120.0) -> WorldConfig:
        """A KITTI-like HDL-64E (:meth:`SensorConfig.kitti`) over the default scene with kerbside parking."""
        return WorldConfig(sensor=SensorConfig.kitti(max_range_m), scene=SceneConfig(kerbside_parking=1.0))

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
        base = base or WorldConfig()
        return replace(base, scene=replace(base.scene, large_vehicle_fraction=0.5, parked_fraction=0.35))
