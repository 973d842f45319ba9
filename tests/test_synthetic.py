"""The synthetic LiDAR world: ray casting vs brute force, LiDAR-like consequences (range fall-off, empty box
centres, occlusion), scene validity, determinism, and the AV2-layout files (pyarrow and, when installed,
av2)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.feather as feather
import pytest
from shapely.geometry import Polygon

from fsd.data.av2_writer import ANNOTATION_SCHEMA, LIDAR_SCHEMA, POSE_SCHEMA, rotation_to_quat
from fsd.data.synthetic import (
    SceneConfig,
    SensorConfig,
    WorldConfig,
    count_points_in_boxes,
    make_log,
    simulate_log,
    simulate_sweep,
    write_dataset,
)
from fsd.data.synthetic.actors import LARGE_CATEGORIES, SIZES, pedestrian_shape, vehicle_shape
from fsd.data.synthetic.ground import HeightField
from fsd.data.synthetic.raycast import (
    BOX,
    CYLINDER,
    FACADE,
    GLASS,
    MESH,
    NO_HIT,
    RETRO,
    SOLID,
    VEGETATION,
    Primitives,
    RayGrid,
    _box_hits,
    _cylinder_hits,
    _ellipsoid_hits,
    cast,
)
from fsd.data.synthetic.road import Road
from fsd.data.synthetic.scene import Actor, Scene
from fsd.structures import Boxes3D

LIGHT = WorldConfig.cpu_demo()
# A small sensor for the constructed scenes: 48 beams, 0.25 deg, no dropout so counts are deterministic in
# shape.
TEST_SENSOR = SensorConfig(
    beams=48, azimuth_resolution_deg=0.25, dropout=0.0, far_dropout=0.0, range_noise_m=0.01
)


# --- constructed worlds
# ---------------------------------------------------------------------------------------
def _scene(actors: list[tuple[object, float, float, float]], static: Primitives | None = None) -> Scene:
    """A one-frame world on flat ground with the ego at the origin facing +x: actors = (shape, x, y, yaw)."""
    road = Road(np.zeros(2), 0.0, 0.0)
    built = tuple(
        Actor(shape, np.array([[x, y]]), np.array([yaw]), np.zeros((1, 2)), f"track-{i}")  # type: ignore[arg-type]
        for i, (shape, x, y, yaw) in enumerate(actors)
    )
    return Scene(
        road,
        HeightField.flat(0.0),
        static if static is not None else Primitives.empty(),
        built,
        np.zeros(1),
        np.zeros((1, 2)),
        np.zeros(1),
        None,
        (-100.0, 100.0),
    )


def _sweep(scene: Scene, sensor: SensorConfig = TEST_SENSOR, seed: int = 0):  # type: ignore[no-untyped-def]
    return simulate_sweep(scene, sensor, 0, np.random.default_rng(seed))


def _wall(x: float, y: float, length: float, height: float, yaw: float = 0.0) -> Primitives:
    return Primitives(
        np.array([BOX]),
        np.array([[x, y, height / 2]]),
        np.array([[length / 2, 0.15, height / 2]]),
        np.array([yaw]),
        np.array([0.3]),
        np.array([-1]),
    )


# --- ray casting --------------------------------------------------------------------------------------------
def test_box_hit_closed_form() -> None:
    """A ray along +x meets an axis-aligned box spanning x in [9, 11] at t = 9 with normal incidence."""
    t, cos = _box_hits(
        np.ones((1, 1)),
        np.zeros((1, 1)),
        np.zeros((1, 1)),
        np.array([10.0, 0, 0]),
        np.array([1.0, 1.0, 1.0]),
        0.0,
    )
    assert t[0, 0] == pytest.approx(9.0) and cos[0, 0] == pytest.approx(1.0)
    # Rotated by 45 deg the near corner is at 10 - sqrt(2).
    t, _ = _box_hits(
        np.ones((1, 1)),
        np.zeros((1, 1)),
        np.zeros((1, 1)),
        np.array([10.0, 0, 0]),
        np.array([1.0, 1.0, 1.0]),
        np.pi / 4,
    )
    assert t[0, 0] == pytest.approx(10 - np.sqrt(2))


def test_cylinder_and_ellipsoid_closed_form() -> None:
    t, _ = _cylinder_hits(
        np.ones((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.array([10.0, 0, 0]), np.array([0.5, 0.5, 2.0])
    )
    assert t[0, 0] == pytest.approx(9.5)
    # Straight down onto the top cap of a cylinder whose top is 1 m below the sensor.
    t, cos = _cylinder_hits(
        np.zeros((1, 1)),
        -np.ones((1, 1)),
        np.zeros((1, 1)),
        np.array([0.0, 0, -2.0]),
        np.array([0.5, 0.5, 1.0]),
    )
    assert t[0, 0] == pytest.approx(1.0) and cos[0, 0] == pytest.approx(1.0)
    # A spheroid with semi-axes (2, 2, 1) centred 10 m below: hit at its top, 9 m down.
    t, _ = _ellipsoid_hits(
        np.zeros((1, 1)),
        -np.ones((1, 1)),
        np.zeros((1, 1)),
        np.array([0.0, 0, -10.0]),
        np.array([2.0, 2.0, 1.0]),
    )
    assert t[0, 0] == pytest.approx(9.0)


def test_windowed_cast_equals_brute_force() -> None:
    """The z-buffer caster finds the nearest hit of a dense all-rays x all-primitives pass."""
    rng = np.random.default_rng(3)
    p = 60
    kind = rng.integers(0, 3, p)
    dist = rng.uniform(2, 40, p)
    ang = rng.uniform(-np.pi, np.pi, p)
    center = np.stack([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(-2, 1, p)], 1)
    half = rng.uniform(0.2, 3, (p, 3))
    half[kind != BOX, 1] = half[kind != BOX, 0]
    prims = Primitives(
        kind, center, half, rng.uniform(-np.pi, np.pi, p), np.full(p, 0.3), -np.ones(p, np.int64)
    )
    grid = RayGrid.make(24, 5.0, -25.0, 360, 0.37)
    hits = cast(grid, prims, max_range=100.0)
    ce = np.cos(grid.elevation)[:, None]
    se = np.sin(grid.elevation)[:, None]
    az = grid.azimuth[None, :]
    best = np.full(grid.shape, np.inf)
    best_id = np.full(grid.shape, NO_HIT)
    for i in range(p):
        if kind[i] == BOX:
            t, _ = _box_hits(ce, se, az, center[i], half[i], float(prims.yaw[i]))
        elif kind[i] == CYLINDER:
            t, _ = _cylinder_hits(ce, se, az, center[i], half[i])
        else:
            t, _ = _ellipsoid_hits(ce, se, az, center[i], half[i])
        better = t < best
        best = np.where(better, t, best)
        best_id = np.where(better, i, best_id)
    assert np.isfinite(best).sum() > 500
    np.testing.assert_array_equal(hits.prim, best_id)
    np.testing.assert_allclose(hits.t[np.isfinite(best)], best[np.isfinite(best)])


def test_ground_intersection() -> None:
    """Flat ground: t = h / sin(depression). Rolling ground: every hit lies on the surface within 1 cm."""
    grid = RayGrid.make(16, -2.0, -25.0, 90)
    dirs = grid.directions()
    t, cos = HeightField.flat(0.0).intersect(np.array([0.0, 0.0, 2.0]), dirs, 200.0)
    expect = 2.0 / -np.sin(grid.elevation)
    np.testing.assert_allclose(t, np.where(expect[:, None] <= 200, expect[:, None], np.inf) + 0 * t)
    np.testing.assert_allclose(
        cos[np.isfinite(t)], np.broadcast_to(-np.sin(grid.elevation)[:, None], t.shape)[np.isfinite(t)]
    )
    field = HeightField.random(np.random.default_rng(0), 0.5)
    origin = np.array([30.0, -20.0, float(field.height(np.array(30.0), np.array(-20.0))) + 1.9])
    t, _ = field.intersect(origin, dirs, 100.0)
    ok = np.isfinite(t)
    assert ok.mean() > 0.8
    hit = origin + t[ok][:, None] * dirs[ok]
    np.testing.assert_allclose(hit[:, 2], field.height(hit[:, 0], hit[:, 1]), atol=0.01)


# --- LiDAR-like consequences --------------------------------------------------------------------------------
def test_points_per_object_fall_with_range() -> None:
    """The same car, broadside, at 8 .. 60 m (own azimuths, no occlusion): fewer points farther away."""
    shape = vehicle_shape(np.random.default_rng(1))
    ranges = [8.0, 15.0, 25.0, 40.0, 60.0]
    actors = [
        (shape, r * np.cos(a), r * np.sin(a), a + np.pi / 2) for r, a in zip(ranges, np.linspace(0, 5, 5))
    ]
    frame = _sweep(_scene(actors)).frame
    counts = frame.num_interior_pts
    assert counts[0] > 300 and counts[-1] > 0
    assert (np.diff(counts) < 0).all(), counts


def test_only_visible_faces_are_hit() -> None:
    """Points come from the surfaces facing the sensor: the 3D core of a car and the BEV centre of a bus
    (taller
    than the sensor, so its roof is invisible) hold no points, and nothing lands on the far half."""
    car = vehicle_shape(np.random.default_rng(2))
    bus = vehicle_shape(np.random.default_rng(3), "BUS")
    frame = _sweep(_scene([(car, 12.0, 3.0, 0.3), (bus, -4.0, -18.0, 0.1)])).frame
    boxes = frame.boxes.tensor
    xyz = frame.xyz.astype(np.float64)
    assert (frame.num_interior_pts > 200).all()
    core = boxes.copy()
    core[:, 3:6] *= 0.5
    assert count_points_in_boxes(xyz, core[:, :7]).tolist() == [0, 0]
    bev_core = boxes.copy()
    bev_core[:, 3:5] *= 0.5
    bev_core[:, 5] = 50.0
    # (The ground under the bus, seen between its wheels, is not the bus's centre feature.)
    assert count_points_in_boxes(xyz[frame.point_labels == 1], bev_core[1:2, :7])[0] == 0
    # Every point of the bus body lies on a face whose outward normal points to the sensor (back faces are
    # never
    # hit); its wheels (the bottom 0.45 m) are left out because they sit inside the box, not on a face.
    box = boxes[1]
    own = xyz[frame.point_labels == 1]
    own = own[own[:, 2] > box[2] - box[5] / 2 + 0.45]
    c, s = np.cos(box[6]), np.sin(box[6])
    rot = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    local = (own - box[:3]) @ rot.T
    sensor = (np.array([0.0, 0.0, TEST_SENSOR.mount_height_m]) - box[:3]) @ rot.T
    half = box[3:6] / 2
    gaps = np.concatenate(
        [half - local, local + half], axis=1
    )  # distance to the +x, +y, +z, -x, -y, -z faces
    face = np.argmin(gaps, axis=1)
    normal = np.zeros_like(local)
    normal[np.arange(len(face)), face % 3] = np.where(face < 3, 1.0, -1.0)
    assert len(own) > 200
    assert (np.sum((sensor - local) * normal, axis=1) > 0).all()


def test_occluded_vehicle_gets_no_points() -> None:
    """A car behind a wall gets no points; without the wall it gets many; behind a bus only a few (rays
    through
    the gap under the bus reach its wheels)."""
    car = vehicle_shape(np.random.default_rng(4))
    truck = vehicle_shape(np.random.default_rng(5), "BUS")
    open_view = _sweep(_scene([(car, 25.0, 0.0, np.pi / 2)])).frame
    walled = _sweep(_scene([(car, 25.0, 0.0, np.pi / 2)], _wall(15.0, 0.0, 14.0, 3.0, np.pi / 2))).frame
    behind_truck = _sweep(_scene([(car, 25.0, 0.0, np.pi / 2), (truck, 14.0, 0.0, np.pi / 2)])).frame
    assert open_view.num_interior_pts[0] > 150
    assert walled.num_interior_pts[0] == 0
    assert behind_truck.num_interior_pts[0] < 0.25 * open_view.num_interior_pts[0], (
        behind_truck.num_interior_pts
    )
    assert behind_truck.num_interior_pts[1] > 300


def test_ground_rings_and_shadows() -> None:
    """Ground returns lie on the laser cones (ring structure), and an object casts a shadow on the ground."""
    car = vehicle_shape(np.random.default_rng(6))
    frame = _sweep(_scene([(car, 10.0, 0.0, np.pi / 2)])).frame
    ground = frame.xyz[frame.point_labels < 0].astype(np.float64)
    rel = ground - np.array([0.0, 0.0, TEST_SENSOR.mount_height_m])
    elev = np.degrees(np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1])))
    beams = np.linspace(TEST_SENSOR.fov_down_deg, TEST_SENSOR.fov_up_deg, TEST_SENSOR.beams)
    assert (
        np.abs(elev[:, None] - beams[None]).min(1).max() < 0.05
    )  # float16 storage moves points by < 0.05 deg
    r = np.hypot(ground[:, 0], ground[:, 1])
    az = np.degrees(np.arctan2(ground[:, 1], ground[:, 0]))
    behind = (np.abs(az) < 5) & (r > 13) & (r < 30)
    beside = (np.abs(az - 90) < 5) & (r > 13) & (r < 30)
    assert behind.sum() == 0 and beside.sum() > 50


# --- generated logs -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def light_log() -> list:
    return list(simulate_log(LIGHT, seed=7, num_frames=6))


def test_log_frames_are_consistent(light_log: list) -> None:
    ids = {f.log_id for f in light_log}
    assert len(ids) == 1
    ts = np.array([f.timestamp_ns for f in light_log])
    np.testing.assert_array_equal(np.diff(ts), 100_000_000)
    for f in light_log:
        assert f.channels == ("x", "y", "z", "intensity") and f.points.dtype == np.float32
        assert 20_000 < f.num_points < 60_000
        assert np.isfinite(f.points).all()
        r = np.linalg.norm(f.xyz - np.array([0, 0, LIGHT.sensor.mount_height_m], np.float32), axis=1)
        assert r.max() <= LIGHT.sensor.max_range_m + 0.1
        assert (f.points[:, 3] >= 0).all() and (f.points[:, 3] <= 255).all()
        np.testing.assert_array_equal(f.num_interior_pts, count_points_in_boxes(f.xyz, f.boxes.tensor))
        labelled = f.point_labels >= 0
        inside = np.array(
            [
                count_points_in_boxes(f.xyz[f.point_labels == m], f.boxes.tensor[m : m + 1])[0]
                for m in range(len(f.boxes))
            ]
        )
        assert inside.sum() >= 0.99 * labelled.sum()
        assert set(f.class_names) <= set(SIZES)
    # Track ids are stable: a parked or slow actor keeps its id across frames.
    first, last = light_log[0], light_log[-1]
    assert len(set(first.track_ids) & set(last.track_ids)) >= 0.7 * len(first.track_ids)
    # Poses: the ego moves forward along its heading, 0.4 .. 1.2 m per frame.
    step = np.linalg.norm(last.city_T_ego[:3, 3] - first.city_T_ego[:3, 3]) / (len(light_log) - 1)
    assert 0.39 <= step <= 1.21


def test_determinism_for_a_seed() -> None:
    cfg = replace(LIGHT, sensor=replace(LIGHT.sensor, beams=16))
    a = list(simulate_log(cfg, seed=3, num_frames=2))
    b = list(simulate_log(cfg, seed=3, num_frames=2))
    c = list(simulate_log(cfg, seed=4, num_frames=2))
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.points, fb.points)
        np.testing.assert_array_equal(fa.boxes.tensor, fb.boxes.tensor)
        assert fa.track_ids.tolist() == fb.track_ids.tolist() and fa.log_id == fb.log_id
        assert fa.timestamp_ns == fb.timestamp_ns
    assert a[0].log_id != c[0].log_id and a[0].num_points != c[0].num_points
    # Log index is part of the seed: log 1 of seed 3 differs from log 0.
    other = next(iter(simulate_log(cfg, seed=3, num_frames=1, log_index=1)))
    assert other.log_id != a[0].log_id


def test_scene_actors_never_overlap_and_move_plausibly() -> None:
    """Shapely as the reference: no two actor footprints (nor the ego) intersect at any frame; sizes per
    class;
    some actors parked, some moving straight, some turning; velocities match the trajectory."""
    config = replace(LIGHT, scene=replace(LIGHT.scene, num_vehicles=40, turning_fraction=0.5))
    scene = make_log(config, seed=11, num_frames=30, log_index=0).scene
    actors = scene.actors
    assert len(actors) >= 50

    def poly(x: float, y: float, l: float, w: float, yaw: float) -> Polygon:
        corners = Boxes3D(np.array([[x, y, 0, l, w, 1, yaw]])).bev_corners()[0]
        return Polygon(corners)

    for k in range(0, 30, 3):
        polys = [poly(*a.xy[k], *a.shape.dims[:2], a.yaw[k]) for a in actors]
        polys.append(poly(*scene.ego_xy[k], 4.9, 2.0, scene.ego_yaw[k]))
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                assert polys[i].intersection(polys[j]).area < 1e-9, (k, i, j)
    for a in actors:
        (l0, l1), (w0, w1), (h0, h1) = SIZES[a.category]
        assert l0 <= a.shape.dims[0] <= l1 and w0 <= a.shape.dims[1] <= w1 and h0 <= a.shape.dims[2] <= h1
    speed = np.array([np.linalg.norm(a.velocity, axis=1).max() for a in actors])
    turn = np.array([np.abs(np.angle(np.exp(1j * (a.yaw[-1] - a.yaw[0])))) for a in actors])
    assert (speed == 0).sum() >= 5 and (speed > 2).sum() >= 5
    assert (turn > 0.5).sum() >= 1
    for a in actors:
        fd = np.diff(a.xy, axis=0) * 10.0  # 10 Hz
        mid = (a.velocity[1:] + a.velocity[:-1]) / 2
        assert np.abs(fd - mid).max() < 0.5
        moving = np.linalg.norm(a.velocity, axis=1) > 0.5
        heading = np.arctan2(a.velocity[moving, 1], a.velocity[moving, 0])
        assert (
            np.abs(np.angle(np.exp(1j * (heading - a.yaw[moving])))).max(initial=0.0) < 0.05
        )  # drives forward


def test_large_vehicles_rich_config() -> None:
    rich = WorldConfig.large_vehicles_rich(LIGHT)
    scene = make_log(rich, seed=0, num_frames=2).scene
    cats = [a.category for a in scene.actors]
    n_large = sum(c in LARGE_CATEGORIES for c in cats)
    n_cars = cats.count("REGULAR_VEHICLE")
    assert n_large >= 0.3 * (n_large + n_cars)
    lengths = [a.shape.dims[0] for a in scene.actors if a.category in LARGE_CATEGORIES]
    assert min(lengths) >= 8.0 and max(lengths) <= 18.0


def test_hdl64_beam_layout() -> None:
    """Explicit elevations: the two-block layout is used as given and laser_number 0 is the top beam."""
    sensor = replace(SensorConfig.hdl64(), azimuth_resolution_deg=1.0)
    assert sensor.fov_up_deg == 2.0 and sensor.fov_down_deg == pytest.approx(-24.33)
    car = vehicle_shape(np.random.default_rng(0))
    sweep = _sweep(
        _scene([(car, 10.0, 0.0, 0.0)]), replace(sensor, range_noise_m=0.0, quantize_float16=False)
    )
    rel = sweep.frame.xyz.astype(np.float64) - np.array([0.0, 0.0, sensor.mount_height_m])
    elev = np.degrees(np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1])))
    expect = np.array(sensor.elevations())[::-1][sweep.laser_number]
    np.testing.assert_allclose(elev, expect, atol=1e-6)


def test_pedestrian_parts_fit_in_box() -> None:
    for seed in range(5):
        for shape in (
            pedestrian_shape(np.random.default_rng(seed)),
            vehicle_shape(np.random.default_rng(seed), "TRUCK"),
        ):
            p = shape.parts
            reach = np.abs(p.center) + p.half
            assert (reach[:, 0] <= shape.dims[0] / 2 + 1e-9).all()
            assert (reach[:, 1] <= shape.dims[1] / 2 + 1e-9).all()
            assert (reach[:, 2] <= shape.dims[2] / 2 + 1e-9).all()


def test_empty_world_gives_ground_only() -> None:
    """No actors, no scenery: a valid sweep of ground returns with empty (0, 9) boxes."""
    empty = SceneConfig(
        num_vehicles=0,
        num_pedestrians=0,
        num_cyclists=0,
        num_parked_bicycles=0,
        num_bollards=0,
        num_cone_groups=0,
        clutter_density=0,
        building_density=0,
        junction=False,
    )
    cfg = WorldConfig(sensor=SensorConfig(beams=8, azimuth_resolution_deg=2.0), scene=empty)
    frame = next(iter(simulate_log(cfg, 0, 1)))
    assert frame.num_points > 500 and frame.boxes.tensor.shape == (0, 9)
    assert (frame.point_labels == -1).all() and frame.num_interior_pts.shape == (0,)


def test_bad_config_errors() -> None:
    with pytest.raises(ValueError, match="beams"):
        SensorConfig(beams=0)
    with pytest.raises(ValueError, match="fov_down_deg"):
        SensorConfig(fov_up_deg=-30)
    with pytest.raises(ValueError, match="large_vehicle_fraction"):
        SceneConfig(large_vehicle_fraction=1.5)
    with pytest.raises(ValueError, match="elevations_deg"):
        SensorConfig(beams=4, elevations_deg=(1.0, 0.0, -1.0))
    with pytest.raises(ValueError, match="num_frames"):
        simulate_log(LIGHT, 0, 0)


# --- on disk: AV2 layout ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    root = tmp_path_factory.mktemp("synth")
    cfg = replace(LIGHT, sensor=replace(LIGHT.sensor, beams=16))
    write_dataset(root, "train", num_logs=1, num_frames=3, seed=5, config=cfg, progress=None)
    frames = list(simulate_log(cfg, seed=5, num_frames=3))
    return root, frames


def test_written_log_reads_back(written: tuple[Path, list]) -> None:
    root, frames = written
    log_dir = root / "train" / frames[0].log_id
    lidar = sorted((log_dir / "sensors" / "lidar").glob("*.feather"))
    assert [int(p.stem) for p in lidar] == [f.timestamp_ns for f in frames]
    for path, f in zip(lidar, frames):
        table = feather.read_table(path)
        assert table.schema.equals(LIDAR_SCHEMA)
        xyz = np.stack([table[c].to_numpy().astype(np.float32) for c in "xyz"], 1)
        np.testing.assert_array_equal(xyz, f.xyz)  # quantised to float16 already in memory
        np.testing.assert_array_equal(table["intensity"].to_numpy(), f.points[:, 3].astype(np.uint8))
        assert table["laser_number"].to_numpy().max() < 16
        assert 0 <= table["offset_ns"].to_numpy().min() and table["offset_ns"].to_numpy().max() < 100_000_000
    ann = feather.read_table(log_dir / "annotations.feather")
    assert ann.schema.equals(ANNOTATION_SCHEMA)
    assert ann.num_rows == sum(len(f.boxes) for f in frames)
    first = ann.filter(ann["timestamp_ns"].to_numpy() == frames[0].timestamp_ns)
    boxes = Boxes3D.from_av2(
        np.stack([first[c].to_numpy() for c in ("tx_m", "ty_m", "tz_m")], 1),
        np.stack([first[c].to_numpy() for c in ("length_m", "width_m", "height_m")], 1),
        np.stack([first[c].to_numpy() for c in ("qw", "qx", "qy", "qz")], 1),
    )
    np.testing.assert_allclose(boxes.tensor, frames[0].boxes.tensor[:, :7], atol=1e-9)
    np.testing.assert_array_equal(first["num_interior_pts"].to_numpy(), frames[0].num_interior_pts)
    assert first["category"].to_pylist() == frames[0].class_names.tolist()
    poses = feather.read_table(log_dir / "city_SE3_egovehicle.feather")
    assert poses.schema.equals(POSE_SCHEMA) and poses.num_rows == 3
    q = np.stack([poses[c].to_numpy() for c in ("qw", "qx", "qy", "qz")], 1)
    np.testing.assert_allclose(
        q, rotation_to_quat(np.stack([f.city_T_ego[:3, :3] for f in frames])), atol=1e-12
    )
    assert len(list((log_dir / "map").glob("log_map_archive_*____SYN_city_*.json"))) == 1


def test_written_schema_matches_real_av2(written: tuple[Path, list], av2_log: Path) -> None:
    """Column names and dtypes are those of the real Argoverse 2 files."""
    root, frames = written
    log_dir = root / "train" / frames[0].log_id
    real_sweep = next(iter(sorted((av2_log / "sensors" / "lidar").glob("*.feather"))))
    for real, ours in [
        (real_sweep, next(iter((log_dir / "sensors" / "lidar").glob("*.feather")))),
        (av2_log / "annotations.feather", log_dir / "annotations.feather"),
        (av2_log / "city_SE3_egovehicle.feather", log_dir / "city_SE3_egovehicle.feather"),
        (
            av2_log / "calibration" / "egovehicle_SE3_sensor.feather",
            log_dir / "calibration" / "egovehicle_SE3_sensor.feather",
        ),
    ]:
        assert feather.read_table(ours).schema.equals(feather.read_table(real).schema.remove_metadata()), (
            ours.name
        )


def test_write_log_bad_input(tmp_path: Path) -> None:
    from fsd.data.av2_writer import write_log
    from fsd.structures import Frame

    pts = np.zeros((3, 4), np.float32)
    with pytest.raises(ValueError, match="log_id"):
        write_log(tmp_path, "x", [Frame(pts, 1, channels=("x", "y", "z", "intensity"))])
    with pytest.raises(ValueError, match="two logs"):
        write_log(tmp_path, "x", [Frame(pts[:, :3], 1, log_id="a"), Frame(pts[:, :3], 2, log_id="b")])
    with pytest.raises(ValueError, match="increase"):
        write_log(tmp_path, "x", [Frame(pts[:, :3], 2, log_id="a"), Frame(pts[:, :3], 1, log_id="a")])
    nan = pts[:, :3].copy()
    nan[1, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite x/y/z"):
        write_log(tmp_path, "x", [Frame(nan, 1, log_id="c")])
    with pytest.raises(ValueError, match="no frames"):
        write_log(tmp_path, "x", [])
    # An empty sweep is written as an empty table with the AV2 schema.
    log_dir = write_log(tmp_path, "ok", [Frame(np.zeros((0, 3), np.float32), 5, log_id="d")])
    assert feather.read_table(log_dir / "sensors" / "lidar" / "5.feather").schema.equals(LIDAR_SCHEMA)


def test_rotation_to_quat_round_trip() -> None:
    from fsd.structures.se3 import quat_to_rotation

    q = np.random.default_rng(0).normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    np.testing.assert_allclose(rotation_to_quat(quat_to_rotation(q)), q, atol=1e-12)


def test_official_av2_loader_opens_written_log(written: tuple[Path, list]) -> None:
    pytest.importorskip(
        "av2.datasets.sensor.av2_sensor_dataloader", reason="the official av2 package is absent"
    )
    from av2.datasets.sensor.av2_sensor_dataloader import AV2SensorDataLoader
    from av2.map.map_api import ArgoverseStaticMap
    from av2.structures.sweep import Sweep

    root, frames = written
    split = root / "train"
    loader = AV2SensorDataLoader(split, split)
    log_id = frames[0].log_id
    assert loader.get_log_ids() == [log_id]
    assert loader.get_city_name(log_id) == "SYN"
    ts = loader.get_ordered_log_lidar_timestamps(log_id)
    assert ts == [f.timestamp_ns for f in frames]
    sweep = Sweep.from_feather(loader.get_lidar_fpath(log_id, ts[1]))
    np.testing.assert_allclose(sweep.xyz, frames[1].xyz, atol=1e-6)
    pose = loader.get_city_SE3_ego(log_id, ts[1])
    np.testing.assert_allclose(pose.transform_matrix, frames[1].city_T_ego, atol=1e-9)
    cuboids = loader.get_labels_at_lidar_timestamp(log_id, ts[1])
    assert len(cuboids.cuboids) == len(frames[1].boxes)
    av2_counts = [int(c.compute_interior_points(sweep.xyz)[1].sum()) for c in cuboids.cuboids]
    assert np.abs(np.array(av2_counts) - frames[1].num_interior_pts).max() <= 1
    static_map = ArgoverseStaticMap.from_map_dir(loader.get_log_map_dirpath(log_id), build_raster=False)
    assert len(static_map.vector_lane_segments) == 4 and len(static_map.vector_drivable_areas) == 1


def test_cli_synth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fsd.cli import main

    rc = main(
        [
            "synth",
            "--out",
            str(tmp_path),
            "--split",
            "val",
            "--logs",
            "1",
            "--frames",
            "2",
            "--seed",
            "1",
            "--beams",
            "8",
            "--azimuth-res",
            "1.0",
            "--range",
            "50",
            "--large-vehicles-rich",
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "[1/1] val/" in out and "wrote 1 logs" in out
    logs = list((tmp_path / "val").iterdir())
    assert len(logs) == 1 and len(list((logs[0] / "sensors" / "lidar").glob("*.feather"))) == 2
    assert main(["synth", "--out", str(tmp_path), "--logs", "0"]) == 2


def test_parallel_writing_gives_the_same_files(tmp_path: Path) -> None:
    cfg = replace(LIGHT, sensor=replace(LIGHT.sensor, beams=8, azimuth_resolution_deg=1.0))
    serial = write_dataset(tmp_path / "a", "train", 2, 2, seed=9, config=cfg, progress=None)
    parallel = write_dataset(tmp_path / "b", "train", 2, 2, seed=9, config=cfg, progress=None, workers=2)
    assert [p.name for p in serial] == [p.name for p in parallel]
    for a, b in zip(serial, parallel):
        files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
        assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
        for rel in files:
            assert feather_or_text(a / rel) == feather_or_text(b / rel), rel


def feather_or_text(path: Path) -> object:
    return feather.read_table(path).to_pydict() if path.suffix == ".feather" else path.read_text()


# --- heading cues, urban clutter, sensor presets ------------------------------------------------------------
def _box_frame(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(N, 3) points in a GT box's frame (x forward along its yaw)."""
    c, s = np.cos(box[6]), np.sin(box[6])
    d = points[:, :3] - box[:3]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_car_front_and_rear_differ_in_the_points(seed: int) -> None:
    """A car seen broadside at 8 m: its hood (front quarter) is lower than its roof whichever way it faces;
    seen from behind it shows many more bright returns (plate, tail-light strip) than from the front:
    heading is visible in one sweep."""
    shape = vehicle_shape(np.random.default_rng(seed))
    for yaw in (0.0, np.pi):
        f = _sweep(_scene([(shape, 0.0, 8.0, yaw)]), seed=seed).frame
        local = _box_frame(f.points[f.point_labels == 0], f.boxes.tensor[0])
        half = f.boxes.tensor[0, 3] / 2
        front = local[local[:, 0] > half / 2, 2].max()
        middle = local[np.abs(local[:, 0]) < half / 4, 2].max()
        assert front < middle - 0.25, (yaw, front, middle)
    bright = {}
    for name, yaw in (("rear", 0.0), ("front", np.pi)):  # at +x facing away from / towards the sensor
        f = _sweep(_scene([(shape, 10.0, 0.0, yaw)]), seed=seed).frame
        bright[name] = int((f.points[f.point_labels == 0, 3] > 140).sum())
    assert bright["rear"] > 1.5 * bright["front"] + 5, bright


@pytest.mark.parametrize("seed", [0, 1])
def test_augmentations_keep_the_hood_at_the_box_front(seed: int) -> None:
    """Flips in x and y, a rotation, a scaling and their composition move a car's points and its box together:
    in the transformed box's frame the hood (front quarter) is still lower than the roof, and the front / rear
    mean height difference is unchanged (the heading the model learns from stays where the label says)."""
    from fsd.data.transforms import flip, rotate, scale

    shape = vehicle_shape(np.random.default_rng(seed))
    f = _sweep(_scene([(shape, 3.0, 8.0, 0.7)]), seed=seed).frame

    def profile(frame: object) -> tuple[float, float]:
        pts = frame.points[frame.point_labels == 0]  # type: ignore[attr-defined]
        box = frame.boxes.tensor[0]  # type: ignore[attr-defined]
        local = _box_frame(pts, box)
        half = box[3] / 2
        front = local[local[:, 0] > half / 2, 2].max()
        middle = local[np.abs(local[:, 0]) < half / 4, 2].max()
        return float(front), float(middle)

    ref = profile(f)
    assert ref[0] < ref[1] - 0.25
    for t in (
        lambda g: flip(g, "x"),
        lambda g: flip(g, "y"),
        lambda g: rotate(g, 2.5),
        lambda g: scale(g, 1.0),
        lambda g: rotate(flip(flip(g, "x"), "y"), -1.2),
    ):
        got = profile(t(f))
        np.testing.assert_allclose(got, ref, atol=2e-3)


def test_vehicle_shapes_have_their_heading_cues() -> None:
    """Parts in the box frame: a car's glass steps rise from the hood back to the roof (the windshield
    slopes), its retro-reflective rear lights span the rear face; a truck's cab is ahead of and lower than its
    cargo box; every part stays inside the GT box."""
    rng = np.random.default_rng(4)
    for _ in range(10):
        car = vehicle_shape(rng)
        p = car.parts
        top, front_edge = p.center[:, 2] + p.half[:, 2], p.center[:, 0] + p.half[:, 0]
        glass = np.flatnonzero(p.material == GLASS)
        assert len(glass) == 3
        assert np.all(np.diff(top[glass]) > 0) and np.all(np.diff(front_edge[glass]) < 0)
        retro = p.material == RETRO
        assert (p.center[retro, 0] < 0).sum() == 2 and (p.center[retro, 0] > 0).sum() == 1
    for cat in ("TRUCK", "BOX_TRUCK"):
        truck = vehicle_shape(rng, cat)
        p = truck.parts
        solid_big = np.flatnonzero((p.half[:, 0] > 1.0) & (p.material == SOLID))
        cab, cargo = (
            solid_big[np.argmax(p.center[solid_big, 0])],
            solid_big[np.argmin(p.center[solid_big, 0])],
        )
        assert p.center[cab, 0] > 0 > p.center[cargo, 0]
        assert p.center[cab, 2] + p.half[cab, 2] < p.center[cargo, 2] + p.half[cargo, 2]
    for cat in ("REGULAR_VEHICLE", *LARGE_CATEGORIES):
        s = vehicle_shape(rng, cat)
        lo, hi = s.parts.center - s.parts.half, s.parts.center + s.parts.half
        assert np.all(hi[:, :2] <= s.dims[:2] / 2 + 1e-9) and np.all(lo[:, :2] >= -s.dims[:2] / 2 - 1e-9)


def test_sensor_presets_follow_the_published_geometry() -> None:
    """AV2: two VLP-32C (the manual's 32 elevations, -25..+15 deg; the lower one inverted), 10 Hz, 200 m,
    laser numbers 0-63; Waymo top: 64 beams over -17.6..+2.4 deg, 2650 columns; KITTI-like: HDL-64E layout,
    4000 columns, 1.73 m."""
    av2 = WorldConfig.av2()
    up, down = av2.lidars
    assert up.beams == down.beams == 32 and up.rate_hz == down.rate_hz == 10.0
    assert up.max_range_m == down.max_range_m == 200.0 and up.columns == 1800
    assert up.elevations()[0] == -25.0 and up.elevations()[-1] == 15.0
    assert down.elevations() == tuple(sorted(-e for e in up.elevations()))
    assert np.diff(up.elevations()).min() == pytest.approx(1 / 3, abs=1e-3)
    waymo = SensorConfig.waymo_top()
    assert waymo.beams == 64 and waymo.columns == 2650
    assert waymo.fov_down_deg == pytest.approx(-17.6) and waymo.fov_up_deg == pytest.approx(2.4)
    assert np.diff(waymo.elevations())[-1] < np.diff(waymo.elevations())[0]  # denser at the horizon
    kitti = SensorConfig.kitti()
    assert kitti.elevations() == SensorConfig.hdl64().elevations() and kitti.columns == 4000
    with pytest.raises(ValueError, match="rate_hz"):
        WorldConfig(extra_sensors=(SensorConfig(rate_hz=20.0),))
    # A rig's sweep merges both lidars: laser numbers 0-31 from the upper one, 32-63 from the lower one.
    rig = replace(
        av2,
        sensor=replace(up, azimuth_resolution_deg=2.0, max_range_m=40.0),
        extra_sensors=(replace(down, azimuth_resolution_deg=2.0, max_range_m=40.0),),
        scene=replace(LIGHT.scene, num_vehicles=4, num_pedestrians=0),
    )
    sweep = next(make_log(rig, 0, 1).sweeps())
    assert sweep.laser_number.min() == 0 and sweep.laser_number.max() == 63
    assert (sweep.laser_number < 32).sum() > 100 and (sweep.laser_number >= 32).sum() > 100
    assert len(sweep.frame.point_labels) == sweep.frame.num_points == len(sweep.offset_ns)


def test_kerb_step_raises_sidewalks_and_what_stands_on_them() -> None:
    """Ground returns beyond the kerb line are ``kerb_height_m`` above the carriageway's, the kerb face
    returns points between the two heights, and a pedestrian on the sidewalk stands on the raised surface."""
    ped = pedestrian_shape(np.random.default_rng(0))
    scene = replace(_scene([(ped, 5.0, 11.0, 0.0)]), kerb_height_m=0.15)
    f = _sweep(scene, sensor=replace(TEST_SENSOR, range_noise_m=0.0)).frame
    ground = f.points[f.point_labels < 0]
    lat = np.abs(ground[:, 1])
    road = ground[(lat < 8.5) & (np.hypot(ground[:, 0], ground[:, 1]) < 30)]
    walk = ground[(lat > 10.5) & (lat < 13) & (np.abs(ground[:, 0]) < 30)]
    assert np.abs(road[:, 2]).max() < 0.02
    assert np.abs(walk[:, 2] - 0.15).max() < 0.02
    face = ground[np.abs(lat - 9.4) < 0.05]
    assert len(face) > 0 and np.all((face[:, 2] > -0.01) & (face[:, 2] < 0.16))
    box = f.boxes.tensor[0]
    assert box[2] - box[5] / 2 == pytest.approx(0.15, abs=1e-6)


def test_materials_scatter_pass_and_drop_returns() -> None:
    """The same box as SOLID, VEGETATION, MESH and GLASS at 10 m: foliage returns spread into the volume and
    let some rays through, a chain-link fence passes most rays, glass drops about half of them."""

    def hits_of(material: int) -> tuple[int, np.ndarray]:
        wall = _wall(10.0, 0.0, 4.0, 3.0)
        wall = replace(wall, half=np.array([[0.5, 2.0, 1.5]]), material=np.array([material]))
        f = _sweep(_scene([], static=wall), sensor=replace(TEST_SENSOR, range_noise_m=0.0)).frame
        on = f.points[(np.abs(f.points[:, 1]) < 1.8) & (f.points[:, 2] > 0.2)]
        return len(on), on[:, 0]

    n_solid, x_solid = hits_of(SOLID)
    n_leaf, x_leaf = hits_of(VEGETATION)
    n_mesh, _ = hits_of(MESH)
    n_glass, _ = hits_of(GLASS)
    assert np.abs(x_solid - 9.5).max() < 0.02
    assert 0.55 * n_solid < n_leaf < 0.85 * n_solid and x_leaf.mean() > 9.7
    assert n_mesh < 0.5 * n_solid and 0.35 * n_solid < n_glass < 0.65 * n_solid


def test_facades_have_window_openings() -> None:
    """A FACADE wall returns fewer points than the same SOLID wall, from holes in a regular grid (the window
    returns that are left come from behind the wall's face)."""

    def xs(material: int) -> np.ndarray:
        wall = _wall(12.0, 0.0, 30.0, 12.0, yaw=np.pi / 2)
        wall = replace(wall, half=np.array([[15.0, 0.5, 6.0]]), material=np.array([material]))
        upward = replace(TEST_SENSOR, range_noise_m=0.0, fov_up_deg=30.0, fov_down_deg=-10.0)
        f = _sweep(_scene([], static=wall), sensor=upward).frame
        return f.points[f.points[:, 2] > 2.5, 0]

    solid, facade = xs(SOLID), xs(FACADE)
    assert np.abs(solid - 11.5).max() < 0.02
    assert 0.8 * len(solid) < len(facade) < 0.97 * len(solid)
    assert (facade > 11.6).sum() > 0.02 * len(facade)


def test_intensity_falls_with_range_and_rises_with_reflectivity() -> None:
    """One material at 10 and 40 m: the far wall is dimmer by about the fall-off (1 + r / intensity_range_m);
    a retro-reflective plate is brighter than paint at the same range."""
    sensor = replace(TEST_SENSOR, range_noise_m=0.0, intensity_noise=0.0)

    def median_intensity(x: float, refl: float) -> float:
        wall = replace(_wall(x, 0.0, 6.0, 3.0, yaw=np.pi / 2), reflectivity=np.array([refl]))
        f = _sweep(_scene([], static=wall), sensor=sensor).frame
        on = f.points[(np.abs(f.points[:, 0] - (x - 0.15)) < 0.05) & (np.abs(f.points[:, 1]) < 0.3)]
        return float(np.median(on[:, 3]))

    near, far = median_intensity(10.0, 0.4), median_intensity(40.0, 0.4)
    expected = (1 + 10 / sensor.intensity_range_m) / (1 + 40 / sensor.intensity_range_m)
    assert far / near == pytest.approx(expected, rel=0.1)
    assert median_intensity(10.0, 1.6) > 3 * near


def test_urban_layouts_vary_by_seed_and_clutter_is_unlabelled() -> None:
    """Logs draw their street type by seed; every layout has facades, vegetation and signs (and fences or
    hedges somewhere); static scenery is never a labelled object, and ground returns on the sidewalks sit on
    the kerb step."""
    scene_cfg = replace(LIGHT.scene, num_vehicles=6, num_pedestrians=2, num_cyclists=1)
    cfg = replace(LIGHT, scene=scene_cfg)
    layouts, materials = set(), set()
    for i in range(8):
        scene = make_log(cfg, 5, 1, i).scene
        layouts.add(scene.layout)
        materials |= set(scene.static.material.tolist())
        assert np.all(scene.static.owner == -1)
        assert {FACADE, VEGETATION, RETRO} <= set(scene.static.material.tolist())
    assert len(layouts) >= 2 and MESH in materials
    f = next(make_log(cfg, 5, 1, 0).sweeps()).frame
    assert set(f.class_names.tolist()) <= set(SIZES)
    assert (f.point_labels == -1).sum() > 0.5 * f.num_points


def test_cli_synth_presets(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`fsd synth --preset av2` writes both lidars' points (laser numbers 0-63) in AV2's ego frame (ground
    about 0.38 m below the origin); a preset refuses sensor flags that would change it."""
    from fsd.cli import main

    args = ["synth", "--out", str(tmp_path), "--split", "val", "--logs", "1", "--frames", "1", "--quiet"]
    assert main([*args, "--preset", "av2", "--range", "25"]) == 0
    (sweep,) = (tmp_path / "val").glob("*/sensors/lidar/*.feather")
    table = feather.read_table(sweep).to_pandas()
    assert table.laser_number.min() == 0 and table.laser_number.max() == 63
    near = np.hypot(table.x - 1.35, table.y).between(4, 8)
    assert np.percentile(table.z[near].astype(float), 20) == pytest.approx(-0.38, abs=0.15)
    capsys.readouterr()
    assert main([*args, "--preset", "waymo", "--beams", "8"]) == 2
    assert "--preset waymo fixes the sensor: drop --beams" in capsys.readouterr().err


def test_demo_report_states_each_direction_loss_against_its_chance() -> None:
    from fsd.cli.demo import direction_loss_summary

    history = [{"loss_dir": 0.14, "loss_gc_dir": 0.69}, {"loss": 1.0}]
    history.append({"loss_dir": 0.13, "loss_gc_dir": 0.45})
    got = direction_loss_summary(history, {"loss_dir": 0.2, "loss_gc_dir": 1.0})
    assert got == [
        "stage-1 direction loss 0.1400 -> 0.1300 (chance 0.2 ln 2 = 0.1386)",
        "group-correction direction loss 0.6900 -> 0.4500 (chance 1 ln 2 = 0.6931)",
    ]
    assert direction_loss_summary([{"loss": 1.0}], {"loss_dir": 0.2}) == []
