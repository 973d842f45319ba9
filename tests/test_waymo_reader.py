"""Waymo v2 reader: round trip through the synthetic writer, a scalar reference of the geometry, the official
conversion (when its environment exists), submission encoding, and bad input."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from fsd.data.waymo import (
    WaymoSegment,
    find_waymo_segments,
    is_waymo_root,
    open_waymo_segment,
    open_waymo_sequences,
    write_waymo_submission,
)
from fsd.data.waymo import schema as S
from fsd.data.waymo.range_image import (
    euler_to_rotation,
    range_image_to_points,
    rotation_to_euler,
    row_inclinations,
)
from fsd.data.waymo.repack import main as repack_main
from fsd.data.waymo.repack import repack_segment
from fsd.data.waymo.submission import decode_objects, encode_objects
from fsd.data.waymo.world import ArcTrajectory, world_from_synthetic
from fsd.data.waymo.writer import (
    SimulatedFrame,
    simulate_segment,
    waymo_lidar_specs,
    write_segment,
)

REPO = Path(__file__).resolve().parents[1]
SEGMENT = "1234567890_synthetic_000_020_000"


def _waymo_python() -> str | None:
    env = os.environ.get("FSD_WAYMO_PYTHON")
    if env:
        return env if Path(env).exists() else None
    default = REPO / ".venv-waymo" / "bin" / "python"
    return str(default) if default.exists() else None


@pytest.fixture(scope="module")
def segment(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[SimulatedFrame]]:
    """Two frames of a street of the synthetic world (fsd.data.synthetic) seen by the five Waymo lidars with
    the real image sizes (TOP 64 x 2650, others 200 x 600)."""
    from fsd.data.synthetic import WorldConfig, make_log

    root = tmp_path_factory.mktemp("waymo")
    world = world_from_synthetic(make_log(WorldConfig(), seed=3, num_frames=2))
    frames, specs = simulate_segment(num_frames=2, seed=3, world=world)
    write_segment(root / "validation", SEGMENT, frames, specs)
    return root, frames


@pytest.fixture(scope="module")
def small_segment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A cheap segment (narrow images) for the bad-input tests; returns its split folder."""
    specs = {
        k: dataclasses.replace(v, width=v.width // 10, height=v.height if k == S.TOP else 20)
        for k, v in waymo_lidar_specs().items()
    }
    # far from the world origin (as real logs are), where float32 arithmetic loses millimetres
    far = ArcTrajectory(origin=(4100.0, -2900.0, 95.0))
    frames, specs = simulate_segment(num_frames=3, seed=5, specs=specs, trajectory=far)
    split = tmp_path_factory.mktemp("waymo_small") / "training"
    write_segment(split, "small_seg", frames, specs)
    return split


def _copy(split: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "training"
    shutil.copytree(split, dst)
    return dst


# --- round trip ------------------------------------------------------------------------------------------
def test_points_round_trip_every_lidar_and_return(segment: tuple[Path, list[SimulatedFrame]]) -> None:
    root, frames = segment
    seg = WaymoSegment(root / "validation", SEGMENT)
    for f in frames:
        frame = seg.frame(f.timestamp_micros)
        assert frame.channels == ("x", "y", "z", "intensity", "elongation", "nlz", "laser", "return")
        total = 0
        for (laser, ret), truth in f.truth_points.items():
            sel = (frame.channel("laser") == laser) & (frame.channel("return") == ret - 1)
            got = frame.xyz[sel]
            assert got.shape == truth.shape, (laser, ret)
            assert np.abs(got - truth).max() < 1e-4, (laser, ret)
            # features are the range image's channels at the same pixels
            img = f.images[laser].returns[ret - 1]
            valid = img[..., 0] > 0
            np.testing.assert_array_equal(frame.channel("intensity")[sel], img[valid][:, 1])
            np.testing.assert_array_equal(
                frame.channel("nlz")[sel], (img[valid][:, 3] > 0).astype(np.float32)
            )
            total += len(truth)
        assert frame.num_points == total
        assert 0 < frame.channel("nlz").sum() < total  # the world has a no-label zone
    # both returns and all five lidars contribute
    assert all(len(v) > 0 for v in frames[0].truth_points.values())


def test_boxes_poses_and_sequence_round_trip(segment: tuple[Path, list[SimulatedFrame]]) -> None:
    root, frames = segment
    seq = open_waymo_segment(root / "validation", SEGMENT)
    assert len(seq) == 2 and seq.log_id == SEGMENT
    np.testing.assert_array_equal(seq.timestamps_ns, [f.timestamp_micros * 1000 for f in frames])
    for i, f in enumerate(frames):
        frame = seq[i]
        np.testing.assert_allclose(frame.city_T_ego, f.world_from_vehicle, atol=0)
        assert frame.timestamp_ns == f.timestamp_micros * 1000
        np.testing.assert_allclose(frame.boxes.tensor[:, :7], f.boxes, atol=1e-12)
        np.testing.assert_allclose(frame.boxes.velocity, f.speed[:, :2], atol=1e-12)
        np.testing.assert_array_equal(frame.class_names, [S.CLASS_NAMES[int(t)] for t in f.types])
        np.testing.assert_array_equal(frame.track_ids, f.ids)
        np.testing.assert_array_equal(frame.num_interior_pts, f.num_points)
        assert frame.difficulty is not None
        np.testing.assert_array_equal(frame.difficulty, f.difficulty)
        assert {"Vehicle", "Pedestrian", "Cyclist"} <= set(frame.class_names.tolist())
    rel = seq.relative_pose(seq.timestamps_ns[0], seq.timestamps_ns[1])
    np.testing.assert_allclose(
        rel, np.linalg.inv(frames[0].world_from_vehicle) @ frames[1].world_from_vehicle
    )
    proto = WaymoSegment(
        root / "validation", SEGMENT, class_names="proto", channels=("intensity",), lasers=(1,), returns=(1,)
    )
    fr = proto.frame(frames[0].timestamp_micros)
    assert set(fr.class_names.tolist()) <= set(S.TYPE_NAMES.values())
    assert fr.channels == ("x", "y", "z", "intensity") and fr.num_points == len(
        frames[0].truth_points[(1, 1)]
    )
    assert proto.stats[frames[0].timestamp_micros]["weather"] == "sunny"


def test_discovery(segment: tuple[Path, list[SimulatedFrame]], tmp_path: Path) -> None:
    root, _ = segment
    split = root / "validation"
    assert (
        is_waymo_root(root) and is_waymo_root(split) and is_waymo_root(split / "lidar" / f"{SEGMENT}.parquet")
    )
    assert find_waymo_segments(root) == [(split, SEGMENT)]
    assert not is_waymo_root(tmp_path)
    assert [s.log_id for s in open_waymo_sequences(root)] == [SEGMENT]
    with pytest.raises(FileNotFoundError, match="no Waymo v2 segments"):
        open_waymo_sequences(tmp_path)


# --- geometry against a scalar reference -----------------------------------------------------------------
def _reference_point(
    r: float,
    i: int,
    j: int,
    h: int,
    w: int,
    ext: np.ndarray,
    incl_asc: np.ndarray,
    pose: np.ndarray | None,
    frame_pose: np.ndarray,
) -> np.ndarray:
    """One pixel, written out from the v2 documentation's conventions with plain floats and 4x4 matrices."""
    inc = float(incl_asc[h - 1 - i])  # row 0 is the highest beam
    az = ((w - j - 0.5) / w * 2.0 - 1.0) * math.pi - math.atan2(ext[1, 0], ext[0, 0])
    p = np.array([r * math.cos(az) * math.cos(inc), r * math.sin(az) * math.cos(inc), r * math.sin(inc), 1.0])
    p = ext @ p
    if pose is not None:
        roll, pitch, yaw, x, y, z = (float(v) for v in pose)
        rx = np.array([[1, 0, 0], [0, math.cos(roll), -math.sin(roll)], [0, math.sin(roll), math.cos(roll)]])
        ry = np.array(
            [[math.cos(pitch), 0, math.sin(pitch)], [0, 1, 0], [-math.sin(pitch), 0, math.cos(pitch)]]
        )
        rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        world_from_pixel = np.eye(4)
        world_from_pixel[:3, :3] = rz @ ry @ rx
        world_from_pixel[:3, 3] = (x, y, z)
        p = np.linalg.inv(frame_pose) @ world_from_pixel @ p
    return p[:3]


@pytest.mark.parametrize("laser,random_extrinsic", [(1, False), (3, False), (1, True), (5, True)])
def test_conversion_matches_scalar_reference(laser: int, random_extrinsic: bool) -> None:
    rng = np.random.default_rng(laser)
    spec = waymo_lidar_specs()[laser]
    if random_extrinsic:  # any mounting, tilted in every axis
        ext = np.eye(4)
        ext[:3, :3] = euler_to_rotation(
            *(np.array(v) for v in rng.uniform(-0.3, 0.3, 2).tolist() + [rng.uniform(-3, 3)])
        )
        ext[:3, 3] = rng.uniform(-3, 3, 3)
        spec = dataclasses.replace(spec, calibration=dataclasses.replace(spec.calibration, extrinsic=ext))
    h, w = spec.height, spec.width
    img = np.zeros((h, w, 4), dtype=np.float32)
    img[..., 0] = rng.uniform(-1, 70, (h, w))
    img[..., 1:] = rng.normal(size=(h, w, 3))
    frame_pose = np.eye(4)
    frame_pose[:3, :3] = euler_to_rotation(np.array(0.01), np.array(-0.02), np.array(2.0))
    frame_pose[:3, 3] = (1520.25, -880.5, 12.0)
    pose = None
    if laser == S.TOP:
        pose = np.zeros((h, w, 6), dtype=np.float32)
        pose[..., :3] = rng.normal(scale=[0.01, 0.01, 0.05], size=(h, w, 3)) + [0.01, -0.02, 2.0]
        pose[..., 3:] = frame_pose[:3, 3] + rng.normal(scale=0.5, size=(h, w, 3))
    incl_asc = row_inclinations(
        h,
        spec.calibration.inclination_values,
        spec.calibration.inclination_min,
        spec.calibration.inclination_max,
    )[::-1]
    if laser != S.TOP:  # uniform bin centres between min and max
        k = np.arange(h)
        lo, hi = spec.calibration.inclination_min, spec.calibration.inclination_max
        np.testing.assert_allclose(incl_asc, lo + (k + 0.5) / h * (hi - lo))
    incl = spec.calibration.row_inclinations(h)
    pts, feats, rows, cols = range_image_to_points(img, spec.calibration.extrinsic, incl, pose, frame_pose)
    valid = img[..., 0] > 0
    assert len(pts) == valid.sum()
    np.testing.assert_array_equal(np.stack([rows, cols], 1), np.argwhere(valid))  # row-major, like tf.where
    np.testing.assert_array_equal(feats, img[valid][:, 1:])
    for n in rng.choice(len(pts), 200, replace=False):
        i, j = int(rows[n]), int(cols[n])
        ref = _reference_point(
            float(img[i, j, 0]),
            i,
            j,
            h,
            w,
            spec.calibration.extrinsic,
            incl_asc,
            None if pose is None else pose[i, j],
            frame_pose,
        )
        np.testing.assert_allclose(pts[n], ref, atol=1e-9)


def test_euler_round_trip_and_empty_image() -> None:
    rng = np.random.default_rng(0)
    rpy = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], (100, 3))
    R = euler_to_rotation(rpy[:, 0], rpy[:, 1], rpy[:, 2])
    np.testing.assert_allclose(
        np.einsum("nij,nkj->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )
    np.testing.assert_allclose(rotation_to_euler(R), rpy, atol=1e-9)
    spec = waymo_lidar_specs()[2]
    empty = np.full((200, 600, 4), -1.0, dtype=np.float32)
    pts, feats, rows, _ = range_image_to_points(
        empty, spec.calibration.extrinsic, spec.calibration.row_inclinations(200)
    )
    assert pts.shape == (0, 3) and feats.shape == (0, 3) and rows.shape == (0,)


# --- the official conversion -----------------------------------------------------------------------------
def _official_errors(python: str, split: Path, segment: str, out: Path) -> tuple[float, float]:
    """(max |ours - official float32| over Frame points, max |ours float64 - official pipeline in
    float64|)."""
    subprocess.run(
        [python, str(REPO / "tools" / "waymo_convert_reference.py"), str(split), segment, str(out)],
        check=True,
        capture_output=True,
        timeout=600,
    )
    ref = np.load(out)
    seg = WaymoSegment(split, segment)
    worst32 = worst64 = 0.0
    for ts in seg.timestamps_micros.tolist():
        frame = seg.frame(ts)
        for laser, im in seg.range_images(ts).items():
            calib = seg.calibrations[laser]
            for ret in (1, 2):
                key = f"{ts}_{laser}_{ret}"
                official = ref[f"f32_{key}"]
                sel = (frame.channel("laser") == laser) & (frame.channel("return") == ret - 1)
                assert official.shape == (sel.sum(), 6), key
                worst32 = max(worst32, float(np.abs(frame.xyz[sel] - official[:, 3:6]).max()))
                np.testing.assert_array_equal(frame.channel("intensity")[sel], official[:, 1])
                np.testing.assert_array_equal(frame.channel("elongation")[sel], official[:, 2])
                pts64, *_ = range_image_to_points(
                    im.returns[ret - 1],
                    calib.extrinsic,
                    calib.row_inclinations(im.returns[0].shape[0]),
                    im.pixel_pose,
                    seg.pose(ts),
                )
                worst64 = max(worst64, float(np.abs(pts64 - ref[f"f64_{key}"]).max()))
    return worst32, worst64


def test_matches_official_convert_range_image_to_point_cloud(
    segment: tuple[Path, list[SimulatedFrame]], small_segment: Path, tmp_path: Path
) -> None:
    python = _waymo_python()
    if python is None:
        pytest.skip("official Waymo environment absent (make waymo-env, or set FSD_WAYMO_PYTHON)")
    root, _ = segment
    # Vehicle near the world origin: the official float32 function itself is accurate to ~1e-5 m.
    worst32, worst64 = _official_errors(python, root / "validation", SEGMENT, tmp_path / "near.npz")
    assert worst32 < 1e-4, worst32
    assert worst64 < 1e-7, worst64  # the same official pipeline run in float64: identical geometry
    # 5 km from the origin the official float32 arithmetic drifts by ~1 mm on the TOP lidar (per-pixel poses
    # are
    # applied in world coordinates); in float64 the two still agree.
    far32, far64 = _official_errors(python, small_segment, "small_seg", tmp_path / "far.npz")
    assert far64 < 1e-7, far64
    assert far32 < 5e-3, far32


# --- submission ------------------------------------------------------------------------------------------
def _records(n: int = 5) -> dict[str, object]:
    rng = np.random.default_rng(1)
    return {
        "context_name": np.array([f"ctx_{i % 2}" for i in range(n)]),
        "timestamp_micros": np.arange(n, dtype=np.int64) + 1_557_000_000_000_000,
        "x": rng.normal(size=n) * 30,
        "y": rng.normal(size=n) * 30,
        "z": rng.normal(size=n),
        "length": rng.uniform(1, 5, n),
        "width": rng.uniform(0.5, 2, n),
        "height": rng.uniform(1, 2, n),
        "heading": rng.uniform(-3, 3, n),
        "type": np.array(["Vehicle", "Pedestrian", 4, "TYPE_SIGN", 1], dtype=object)[:n],
        "score": rng.uniform(0, 1, n).astype(np.float32),
    }


def test_submission_encoding_round_trip(tmp_path: Path) -> None:
    recs = _records()
    path = write_waymo_submission(tmp_path / "sub" / "preds.bin", recs)
    back = decode_objects(path.read_bytes())
    for c in ("x", "y", "z", "length", "width", "height", "heading"):
        np.testing.assert_array_equal(back[c], recs[c])
    np.testing.assert_array_equal(back["score"], recs["score"])
    np.testing.assert_array_equal(back["type"], [1, 2, 4, 3, 1])
    np.testing.assert_array_equal(back["context_name"], recs["context_name"])
    np.testing.assert_array_equal(back["timestamp_micros"], recs["timestamp_micros"])
    # hand-checked bytes of one minimal object: box zeros, type 1, score 0.5, context "a", timestamp 1
    one = {k: [0.0] for k in ("x", "y", "z", "length", "width", "height", "heading")}
    one |= {"context_name": ["a"], "timestamp_micros": [1], "type": [1], "score": [0.5]}
    box = b"".join(bytes([t]) + b"\x00" * 8 for t in (0x09, 0x11, 0x19, 0x21, 0x29, 0x31, 0x39))
    label = b"\x0a\x3f" + box + b"\x18\x01"
    obj = b"\x0a" + bytes([len(label)]) + label + b"\x15\x00\x00\x00\x3f" + b"\x22\x01a" + b"\x28\x01"
    assert encode_objects(one) == b"\x0a" + bytes([len(obj)]) + obj
    assert encode_objects({k: [] for k in one}) == b""
    with pytest.raises(KeyError, match="score"):
        encode_objects({k: v for k, v in one.items() if k != "score"})
    with pytest.raises(ValueError, match="unknown type"):
        encode_objects(one | {"type": ["Truck"]})
    with pytest.raises(ValueError, match="non-finite 'x'"):
        encode_objects(one | {"x": [float("nan")]})


def test_submission_parses_with_official_metrics_pb2(tmp_path: Path) -> None:
    python = _waymo_python()
    if python is None:
        pytest.skip("official Waymo environment absent (make waymo-env, or set FSD_WAYMO_PYTHON)")
    recs = _records()
    path = write_waymo_submission(
        tmp_path / "preds.bin", recs | {"overlap_with_nlz": np.array([0, 1, 0, 0, 1])}
    )
    code = (
        "import json, sys\n"
        "from waymo_open_dataset.protos import metrics_pb2\n"
        "o = metrics_pb2.Objects(); o.ParseFromString(open(sys.argv[1], 'rb').read())\n"
        "print(json.dumps([[x.context_name, x.frame_timestamp_micros, x.score, x.overlap_with_nlz,"
        " x.object.type, x.object.box.center_x, x.object.box.center_y, x.object.box.center_z,"
        " x.object.box.length, x.object.box.width, x.object.box.height, x.object.box.heading]"
        " for x in o.objects]))\n"
    )
    res = subprocess.run(
        [python, "-c", code, str(path)],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"},
    )
    rows = json.loads(res.stdout.strip().splitlines()[-1])
    assert len(rows) == 5
    for i, r in enumerate(rows):
        assert r[0] == recs["context_name"][i] and r[1] == recs["timestamp_micros"][i]
        assert r[2] == pytest.approx(float(recs["score"][i]), abs=0) and r[3] == bool(i in (1, 4))
        assert r[4] == [1, 2, 4, 3, 1][i]
        for k, c in enumerate(("x", "y", "z", "length", "width", "height", "heading")):
            assert r[5 + k] == recs[c][i]


# --- bad input -------------------------------------------------------------------------------------------
def test_missing_component(small_segment: Path, tmp_path: Path) -> None:
    split = _copy(small_segment, tmp_path)
    (split / "lidar_pose" / "small_seg.parquet").unlink()
    with pytest.raises(FileNotFoundError, match=r"small_seg.*'lidar_pose'"):
        WaymoSegment(split, "small_seg")
    (split / "lidar_box" / "small_seg.parquet").unlink()
    test_split = split.rename(tmp_path / "testing")  # labels are optional on the test split only
    shutil.copy(small_segment / "lidar_pose" / "small_seg.parquet", test_split / "lidar_pose")
    frame = WaymoSegment(test_split, "small_seg").sequence()[0]
    assert len(frame.boxes) == 0 and frame.num_points > 0


def _rewrite(path: Path, fn) -> None:  # type: ignore[no-untyped-def]
    table = pq.read_table(path)
    pq.write_table(fn(table), path)


def test_components_disagree_on_timestamps(small_segment: Path, tmp_path: Path) -> None:
    split = _copy(small_segment, tmp_path)
    vp = split / "vehicle_pose" / "small_seg.parquet"
    ts = pq.read_table(vp).column(S.KEY_TIMESTAMP).to_pylist()
    _rewrite(vp, lambda t: t.slice(0, 2))
    with pytest.raises(
        ValueError, match=rf"small_seg.*'lidar' has timestamp {ts[2]}, 'vehicle_pose' does not"
    ):
        WaymoSegment(split, "small_seg")
    shutil.copy(small_segment / "vehicle_pose" / "small_seg.parquet", vp)
    box = split / "lidar_box" / "small_seg.parquet"
    _rewrite(
        box,
        lambda t: t.set_column(
            t.schema.get_field_index(S.KEY_TIMESTAMP),
            S.KEY_TIMESTAMP,
            pa.array(np.full(t.num_rows, 77, dtype=np.int64)),
        ),
    )
    with pytest.raises(ValueError, match=r"small_seg.*'lidar_box' has timestamp 77"):
        WaymoSegment(split, "small_seg")


def test_range_image_of_wrong_shape(small_segment: Path, tmp_path: Path) -> None:
    split = _copy(small_segment, tmp_path)
    lidar = split / "lidar" / "small_seg.parquet"
    table = pq.read_table(lidar)
    ts = table.column(S.KEY_TIMESTAMP).to_pylist()
    shapes = table.column(S.RI1_SHAPE).to_pylist()
    shapes[1] = [shapes[1][0], shapes[1][1], 3]  # row 1 = first frame, laser FRONT
    col = pa.FixedSizeListArray.from_arrays(pa.array(np.ravel(shapes), type=pa.int32()), 3)
    pq.write_table(table.set_column(table.schema.get_field_index(S.RI1_SHAPE), S.RI1_SHAPE, col), lidar)
    seg = WaymoSegment(split, "small_seg")
    with pytest.raises(ValueError, match=rf"small_seg.*'lidar', timestamp {ts[1]}, laser FRONT.*shape"):
        seg.frame(ts[1])
    seg.frame(ts[5])  # other frames still read
    # a TOP image whose row count disagrees with the listed beam inclinations
    shapes = table.column(S.RI1_SHAPE).to_pylist()
    values = table.column(S.RI1_VALUES).to_pylist()
    h, w, c = shapes[0]
    shapes[0], values[0] = [h - 1, w, c], values[0][: (h - 1) * w * c]
    table = table.set_column(
        table.schema.get_field_index(S.RI1_SHAPE),
        S.RI1_SHAPE,
        pa.FixedSizeListArray.from_arrays(pa.array(np.ravel(shapes), type=pa.int32()), 3),
    )
    table = table.set_column(
        table.schema.get_field_index(S.RI1_VALUES),
        S.RI1_VALUES,
        pa.array(values, type=pa.list_(pa.float32())),
    )
    pq.write_table(table, lidar)
    with pytest.raises(ValueError, match=rf"small_seg.*'lidar', timestamp {ts[0]}, laser TOP.*63 rows.*64"):
        WaymoSegment(split, "small_seg", returns=(1,)).frame(ts[0])


def test_other_bad_input(small_segment: Path, tmp_path: Path) -> None:
    split = _copy(small_segment, tmp_path)
    with pytest.raises(ValueError, match="unknown Waymo point channels"):
        WaymoSegment(split, "small_seg", channels=("rgb",))
    with pytest.raises(ValueError, match="unknown LaserName values"):
        WaymoSegment(split, "small_seg", lasers=(7,))
    lidar = split / "lidar" / "small_seg.parquet"
    ts = pq.read_table(lidar).column(S.KEY_TIMESTAMP).to_pylist()
    _rewrite(lidar, lambda t: t.filter(pa.array(np.arange(t.num_rows) != 3)))
    with pytest.raises(ValueError, match=rf"small_seg.*'lidar', timestamp {ts[3]}: lasers \[4\] missing"):
        WaymoSegment(split, "small_seg")
    with pytest.raises(KeyError, match="no frame at timestamp 5"):
        WaymoSegment(small_segment, "small_seg").frame(5)


def test_unsorted_single_row_group_and_repack(small_segment: Path, tmp_path: Path) -> None:
    """Released files have a few large row groups with rows in no particular order; frames must not change,
    and repacking into small groups keeps every frame identical."""
    split = _copy(small_segment, tmp_path)
    lidar = split / "lidar" / "small_seg.parquet"
    table = pq.read_table(lidar)
    perm = np.random.default_rng(0).permutation(table.num_rows)
    pq.write_table(table.take(pa.array(perm)), lidar, row_group_size=None)
    assert pq.ParquetFile(lidar).num_row_groups == 1
    ref = WaymoSegment(small_segment, "small_seg")
    shuffled = WaymoSegment(split, "small_seg")
    out = repack_segment(split, "small_seg", tmp_path / "repacked" / "training", rows_per_group=2)
    assert set(out) == set(S.COMPONENTS)
    assert pq.ParquetFile(out["lidar"]).num_row_groups == (table.num_rows + 1) // 2
    repacked = WaymoSegment(out["lidar"].parent.parent, "small_seg")
    for ts in ref.timestamps_micros.tolist():
        a = ref.frame(ts)
        for other in (shuffled, repacked):
            b = other.frame(ts)
            np.testing.assert_array_equal(a.points, b.points)
            np.testing.assert_array_equal(a.boxes.tensor, b.boxes.tensor)
    with pytest.raises(ValueError, match="different output folder"):
        repack_segment(split, "small_seg", split)
    # the command-line form mirrors every split of a root
    assert repack_main([str(tmp_path / "repacked"), str(tmp_path / "again"), "--rows-per-group", "3"]) == 0
    again = WaymoSegment(tmp_path / "again" / "training", "small_seg")
    np.testing.assert_array_equal(again.frame(ts).points, ref.frame(ts).points)
    assert pq.ParquetFile(tmp_path / "again" / "training" / "lidar" / "small_seg.parquet").num_row_groups == 5


def _frame_points_in_child(seg: WaymoSegment, ts: int, queue: object) -> None:
    queue.put(seg.frame(ts).points)  # type: ignore[attr-defined]


def test_segment_opened_before_fork_reads_in_worker(small_segment: Path) -> None:
    """DataLoader workers fork after the dataset opened its segments: they reopen files, read the same."""
    import multiprocessing as mp

    seg = WaymoSegment(small_segment, "small_seg")
    ts = int(seg.timestamps_micros[1])
    expected = seg.frame(ts).points
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    proc = ctx.Process(target=_frame_points_in_child, args=(seg, ts, queue))
    proc.start()
    got = queue.get(timeout=120)
    proc.join(timeout=60)
    assert proc.exitcode == 0
    np.testing.assert_array_equal(got, expected)
