"""Readers against real AV2 / KITTI data and hand-written logs; bad input names the file and the field."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pytest
import shapely

from fsd.data import detect_layout, open_av2_log, open_dataset, open_kitti, open_log
from fsd.data.av2 import read_annotations, read_poses, read_sweep
from fsd.data.kitti import read_kitti_calib, read_kitti_labels, read_kitti_velodyne
from fsd.data.loading import layouts
from fsd.structures import Boxes3D, make_se3
from fsd.structures.classes import (
    AV2_CATEGORIES,
    AV2_CLASS_GROUPS,
    AV2_COMPETITION_CLASSES,
    class_indices,
    group_indices,
)

AV2_SWEEPS = {315966265259836000: 99_229, 315966265360032000: 99_466}
KITTI_COUNTS = [[376], [70, 9, 18], [1351, 67], [680], [77, 26], [70]]


# ------------------------------------------------------------------------------------------ reference helpers
def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """(M, 4) wxyz -> (M, 3, 3), written out independently of fsd.structures."""
    w, x, y, z = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            np.stack([1 - 2 * (y**2 + z**2), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x**2 + z**2), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x**2 + y**2)], -1),
        ],
        axis=1,
    )


def _x_window(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points sorted by x, so that each box only looks at the slice of points within its reach in x."""
    order = np.argsort(xyz[:, 0], kind="stable")
    return order, xyz[order, 0]


def _near(order: np.ndarray, xs: np.ndarray, cx: float, reach: float) -> np.ndarray:
    lo = int(np.searchsorted(xs, cx - reach, side="left"))
    hi = int(np.searchsorted(xs, cx + reach, side="right"))
    return order[lo:hi]


def _shapely_counts(xyz: np.ndarray, boxes: Boxes3D) -> list[int]:
    """Points in each box by a shapely BEV polygon test plus a z interval (boundary inclusive)."""
    order, xs = _x_window(xyz)
    out = []
    for corners, (z, h) in zip(boxes.bev_corners(), boxes.tensor[:, [2, 5]]):
        poly = shapely.Polygon(corners)
        cand = _near(order, xs, float(corners[:, 0].mean()), float(np.ptp(corners[:, 0])))
        sel = cand[np.abs(xyz[cand, 2] - z) <= h / 2]
        out.append(int(shapely.intersects_xy(poly, xyz[sel, 0], xyz[sel, 1]).sum()))
    return out


def write_av2_log(
    log_dir: Path,
    sweeps: dict[int, np.ndarray],
    boxes: dict[int, np.ndarray] | None = None,
    poses: dict[int, np.ndarray] | None = None,
) -> Path:
    """A minimal AV2-layout log: sweeps {ts: (N, 4) x/y/z/intensity}, boxes {ts: (M, 7)} as AV2 rows."""
    lidar = log_dir / "sensors" / "lidar"
    lidar.mkdir(parents=True)
    for ts, pts in sweeps.items():
        table = pa.table(
            {
                "x": pts[:, 0].astype(np.float16),
                "y": pts[:, 1].astype(np.float16),
                "z": pts[:, 2].astype(np.float16),
                "intensity": pts[:, 3].astype(np.uint8),
                "laser_number": np.arange(len(pts), dtype=np.uint8) % 64,
                "offset_ns": np.arange(len(pts), dtype=np.int32) * 1000,
            }
        )
        feather.write_feather(table, lidar / f"{ts}.feather")
    poses = poses or {ts: make_se3(np.eye(3), np.array([float(i), 0.0, 0.0])) for i, ts in enumerate(sweeps)}
    quat = [_rot_to_quat(T[:3, :3]) for T in poses.values()]
    feather.write_feather(
        pa.table(
            {
                "timestamp_ns": np.array(list(poses), dtype=np.int64),
                **{k: np.array([q[i] for q in quat]) for i, k in enumerate(("qw", "qx", "qy", "qz"))},
                **{
                    k: np.array([T[i, 3] for T in poses.values()])
                    for i, k in enumerate(("tx_m", "ty_m", "tz_m"))
                },
            }
        ),
        log_dir / "city_SE3_egovehicle.feather",
    )
    if boxes is not None:
        rows: dict[str, list[object]] = {k: [] for k in ("timestamp_ns", "track_uuid", "category")}
        cols = ("tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m", "qw", "qx", "qy", "qz")
        num = {c: [] for c in cols}  # type: dict[str, list[float]]
        for ts, b in boxes.items():
            for k, box in enumerate(b):
                rows["timestamp_ns"].append(ts)
                rows["track_uuid"].append(f"track{k}")
                rows["category"].append("REGULAR_VEHICLE" if k % 2 == 0 else "PEDESTRIAN")
                values = [*box[:6], np.cos(box[6] / 2), 0.0, 0.0, np.sin(box[6] / 2)]
                for c, v in zip(cols, values):
                    num[c].append(float(v))
        feather.write_feather(
            pa.table({**rows, **num, "num_interior_pts": np.zeros(len(rows["category"]), np.int64)}),
            log_dir / "annotations.feather",
        )
    return log_dir


def _rot_to_quat(R: np.ndarray) -> np.ndarray:
    yaw = np.arctan2(R[1, 0], R[0, 0])  # the test poses only rotate about z
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _tiny_sweeps(n: int = 50, seed: int = 0) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for ts in (1_000_000_000, 1_100_000_000):
        pts = np.concatenate([rng.uniform(-20, 20, (n, 3)), rng.integers(0, 255, (n, 1))], axis=1)
        # Exactly representable after the float16 round trip of the writer.
        out[ts] = pts.astype(np.float16).astype(np.float64)
    return out


# --------------------------------------------------------------------------------------------- AV2, real data
def test_av2_real_log_counts_boxes_and_ego_motion(av2_log: Path) -> None:
    seq = open_av2_log(av2_log)
    assert seq.log_id == av2_log.name
    assert list(seq.timestamps_ns) == list(AV2_SWEEPS)
    table = feather.read_table(av2_log / "annotations.feather")
    ann = {k: table.column(k).to_numpy(zero_copy_only=False) for k in table.column_names}
    ann_ts = np.asarray(ann["timestamp_ns"])
    for frame in seq:
        assert frame.num_points == AV2_SWEEPS[frame.timestamp_ns]
        assert frame.channels == ("x", "y", "z", "intensity") and frame.points.dtype == np.float32
        assert len(frame.boxes) == 81 and len(frame.class_names) == 81
        assert set(frame.class_names) <= set(AV2_CATEGORIES)
        # Reference: each box's full rotation from the raw quaternion columns, points in the box frame.
        rows = np.flatnonzero(ann_ts == frame.timestamp_ns)
        q = np.stack([np.asarray(ann[k])[rows] for k in ("qw", "qx", "qy", "qz")], 1)
        t = np.stack([np.asarray(ann[k])[rows] for k in ("tx_m", "ty_m", "tz_m")], 1)
        half = np.stack([np.asarray(ann[k])[rows] for k in ("length_m", "width_m", "height_m")], 1) / 2
        R = _quat_matrix(q)
        by_track = {tr: i for i, tr in enumerate(np.asarray(ann["track_uuid"])[rows])}
        xyz = frame.xyz.astype(np.float64)
        order, xs = _x_window(xyz)
        stored = np.asarray(ann["num_interior_pts"])[rows]
        for k, track in enumerate(frame.track_ids):
            i = by_track[track]
            near = _near(order, xs, float(t[i, 0]), float(np.linalg.norm(half[i])))  # bounding sphere in x
            local = (xyz[near] - t[i]) @ R[i]
            ref = int((np.abs(local) <= half[i]).all(axis=1).sum())
            assert ref == frame.num_interior_pts[k] == stored[i]
        # And the same counts from the read (internal-convention) boxes with an independent shapely test.
        assert _shapely_counts(xyz, frame.boxes) == list(frame.num_interior_pts)
    t0, t1 = seq.timestamps_ns
    ego_motion = np.load(av2_log / "ego_motion.npz")["ego_motion"].reshape(4, 4)
    rel = seq.relative_pose(int(t1), int(t0))
    # ego_motion.npz was computed in float32 from city coordinates of ~5 km: its own error is ~0.5 mm.
    assert np.abs(rel[:3, 3] - ego_motion[:3, 3]).max() < 1e-3
    assert np.abs(rel[:3, :3] - ego_motion[:3, :3]).max() < 1e-5


def test_av2_optional_channels_and_dataset_detection(av2_log: Path) -> None:
    seq = open_av2_log(av2_log, channels=("x", "y", "z", "intensity", "laser_number", "offset_ns"))
    frame = seq[0]
    assert frame.points.shape == (99_229, 6)
    lasers = frame.channel("laser_number")
    assert lasers.min() >= 0 and lasers.max() <= 63
    root = av2_log.parent.parent
    assert detect_layout(root) == detect_layout(av2_log.parent) == detect_layout(av2_log) == "av2"
    assert [s.log_id for s in open_dataset(root)] == [av2_log.name]
    assert open_log(av2_log).log_id == av2_log.name


# --------------------------------------------------------------------------------------- AV2, hand-made logs
def test_av2_tiny_log_round_trip(tmp_path: Path) -> None:
    sweeps = _tiny_sweeps()
    boxes = {
        ts: np.array([[1.0, 2.0, 0.5, 4.0, 2.0, 1.5, 0.3], [-5.0, 3.0, 0.9, 0.8, 0.6, 1.8, -2.0]])
        for ts in sweeps
    }
    yaw = 0.2
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    poses = {
        ts: make_se3(np.linalg.matrix_power(R, i), np.array([10.0 * i, 5.0, 0.0]))
        for i, ts in enumerate(sweeps)
    }
    log = write_av2_log(tmp_path / "train" / "log_a", sweeps, boxes, poses)
    seq = open_av2_log(log)
    assert len(seq) == 2 and seq.log_id == "log_a"
    for frame, (ts, pts) in zip(seq, sweeps.items()):
        assert frame.timestamp_ns == ts
        np.testing.assert_array_equal(frame.points, pts.astype(np.float32))
        np.testing.assert_allclose(frame.boxes.tensor, boxes[ts], atol=1e-12)
        assert list(frame.class_names) == ["REGULAR_VEHICLE", "PEDESTRIAN"]
        assert list(frame.track_ids) == ["track0", "track1"]
        np.testing.assert_allclose(frame.city_T_ego, poses[ts], atol=1e-12)
    ts0, ts1 = sweeps
    np.testing.assert_allclose(
        seq.relative_pose(ts1, ts0), np.linalg.inv(poses[ts1]) @ poses[ts0], atol=1e-12
    )
    # Unlabelled logs (no annotations.feather) read with empty boxes.
    bare = write_av2_log(tmp_path / "test" / "log_b", sweeps)
    frame = open_av2_log(bare)[1]
    assert len(frame.boxes) == 0 and frame.boxes.tensor.shape == (0, 7) and frame.num_points == 50
    # A root with two splits lists both logs; open_log needs a log id then.
    assert sorted(s.log_id for s in open_dataset(tmp_path)) == ["log_a", "log_b"]
    with pytest.raises(ValueError, match="2 logs"):
        open_log(tmp_path)
    assert open_log(tmp_path, "log_b").log_id == "log_b"
    with pytest.raises(KeyError, match="log_c"):
        open_log(tmp_path, "log_c")


def test_av2_box_velocities_compensate_ego_motion(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    stamps = [1_000_000_000, 1_100_000_000, 1_200_000_000]
    sweeps = {ts: np.c_[rng.uniform(-5, 5, (10, 3)), np.zeros(10)] for ts in stamps}
    v_city = np.array([3.0, -1.0, 0.0])
    poses, boxes = {}, {}
    for k, ts in enumerate(stamps):
        yaw = 0.1 * k
        R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        poses[ts] = make_se3(R, np.array([2.0 * k, 1.0 * k, 0.0]))
        ego_T_city = np.linalg.inv(poses[ts])
        moving = ego_T_city[:3, :3] @ (np.array([10.0, 5.0, 0.5]) + v_city * 0.1 * k) + ego_T_city[:3, 3]
        static = ego_T_city[:3, :3] @ np.array([-4.0, 2.0, 0.5]) + ego_T_city[:3, 3]
        boxes[ts] = np.array([[*moving, 4.0, 2.0, 1.5, 0.0], [*static, 0.5, 0.5, 1.0, 0.0]])
    seq = open_av2_log(write_av2_log(tmp_path / "log", sweeps, boxes, poses), with_velocity=True)
    for k, frame in enumerate(seq):
        R = poses[stamps[k]][:3, :3]
        assert frame.boxes.tensor.shape == (2, 9)
        np.testing.assert_allclose(frame.boxes.velocity[0], (R.T @ v_city)[:2], atol=1e-6)
        np.testing.assert_allclose(frame.boxes.velocity[1], [0.0, 0.0], atol=1e-6)


def test_av2_real_static_objects_do_not_move(av2_log: Path) -> None:
    frame = open_av2_log(av2_log, with_velocity=True)[0]
    speed = np.hypot(*frame.boxes.velocity.T)
    static = np.isin(frame.class_names, ["BOLLARD", "CONSTRUCTION_CONE"])
    assert static.sum() >= 5 and speed[static].max() < 0.1  # the ego itself moves at ~0.6 m/s


def test_av2_reads_synthetic_logs_unchanged(tmp_path: Path) -> None:
    synth = pytest.importorskip("fsd.data.synthetic", reason="the synthetic world is not in this checkout")
    config = synth.WorldConfig(sensor=synth.SensorConfig(beams=16, azimuth_resolution_deg=0.8))
    synth.write_dataset(tmp_path, split="val", num_logs=1, num_frames=2, seed=3, config=config, progress=None)
    assert detect_layout(tmp_path) == "av2"
    (seq,) = open_dataset(tmp_path)
    assert len(seq) == 2
    for frame in seq:
        assert frame.channels == ("x", "y", "z", "intensity") and frame.num_points > 1000
        assert len(frame.boxes) > 0 and set(frame.class_names) <= set(AV2_CATEGORIES)
        # The stored counts are reproduced on the points as read back (float16 on disk).
        assert _shapely_counts(frame.xyz.astype(np.float64), frame.boxes) == list(frame.num_interior_pts)
    rel = seq.relative_pose(int(seq.timestamps_ns[1]), int(seq.timestamps_ns[0]))
    np.testing.assert_allclose(rel[:3, :3] @ rel[:3, :3].T, np.eye(3), atol=1e-9)


# ------------------------------------------------------------------------------------------ AV2, bad input
def _one_sweep(tmp_path: Path, **columns: np.ndarray | pa.Array) -> Path:
    path = tmp_path / "123.feather"
    feather.write_feather(pa.table(columns), path)
    return path


def test_av2_bad_input_names_file_and_field(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    xyz = {k: np.arange(4, dtype=np.float32) for k in "xyz"}
    with pytest.raises(FileNotFoundError, match="missing.feather"):
        read_sweep(tmp_path / "missing.feather")
    path = _one_sweep(tmp_path, **xyz)
    with pytest.raises(ValueError, match=r"123\.feather.*missing column 'intensity'"):
        read_sweep(path)
    path = _one_sweep(tmp_path, x=np.array(["a", "b"]), y=np.zeros(2), z=np.zeros(2), intensity=np.zeros(2))
    with pytest.raises(ValueError, match=r"123\.feather.*column 'x' has type string"):
        read_sweep(path)
    nan_x = np.array([0.0, np.nan, 2.0, np.inf], dtype=np.float32)
    path = _one_sweep(tmp_path, x=nan_x, y=np.zeros(4), z=np.zeros(4), intensity=np.arange(4, dtype=np.uint8))
    with caplog.at_level(logging.WARNING, logger="fsd.data.av2"):
        pts = read_sweep(path)
    assert pts.shape == (2, 4) and list(pts[:, 0]) == [0.0, 2.0] and list(pts[:, 3]) == [0.0, 2.0]
    assert "dropped 2 of 4 points" in caplog.text and "123.feather" in caplog.text
    # Nulls count as missing coordinates too, whatever the column type.
    x_null = pa.array([1.0, None, 3.0], pa.float16())
    y_null = pa.array([1, 2, None], pa.int32())
    path = _one_sweep(tmp_path, x=x_null, y=y_null, z=np.zeros(3), intensity=np.arange(3, dtype=np.uint8))
    np.testing.assert_array_equal(read_sweep(path), [[1.0, 1.0, 0.0, 0.0]])
    empty = {k: np.zeros(0, np.float32) for k in ("x", "y", "z", "intensity")}
    path = _one_sweep(tmp_path, **empty)
    with pytest.raises(ValueError, match=r"123\.feather: the sweep has no points"):
        read_sweep(path)
    assert read_sweep(path, allow_empty=True).shape == (0, 4)
    (tmp_path / "junk.feather").write_bytes(b"not arrow at all")
    with pytest.raises(ValueError, match="junk.feather.*not a readable feather"):
        read_sweep(tmp_path / "junk.feather")


def test_av2_bad_log_files(tmp_path: Path) -> None:
    sweeps = _tiny_sweeps()
    log = write_av2_log(tmp_path / "log", sweeps, {ts: np.array([[0, 0, 0, 1, 1, 1, 0.0]]) for ts in sweeps})
    # Non-finite box field.
    table = feather.read_table(log / "annotations.feather")
    bad = table.set_column(table.schema.get_field_index("width_m"), "width_m", pa.array([1.0, np.nan]))
    feather.write_feather(bad, log / "annotations.feather")
    with pytest.raises(ValueError, match=r"annotations\.feather.*'width_m'.*row 1"):
        read_annotations(log / "annotations.feather")
    feather.write_feather(table.drop_columns(["category"]), log / "annotations.feather")
    with pytest.raises(ValueError, match=r"annotations\.feather.*missing column 'category'"):
        open_av2_log(log)[0]
    # A pose missing at a sweep timestamp.
    poses = feather.read_table(log / "city_SE3_egovehicle.feather")
    feather.write_feather(poses.slice(0, 1), log / "city_SE3_egovehicle.feather")
    with pytest.raises(
        ValueError, match=r"city_SE3_egovehicle\.feather.*no pose at sweep timestamp_ns 1100000000"
    ):
        open_av2_log(log)
    (log / "city_SE3_egovehicle.feather").unlink()
    with pytest.raises(FileNotFoundError, match="city_SE3_egovehicle.feather"):
        open_av2_log(log)
    feather.write_feather(poses.drop_columns(["qz"]), log / "city_SE3_egovehicle.feather")
    with pytest.raises(ValueError, match="missing column 'qz'"):
        read_poses(log / "city_SE3_egovehicle.feather")
    (log / "sensors" / "lidar" / "notatime.feather").write_bytes(b"")
    with pytest.raises(ValueError, match="notatime"):
        open_av2_log(log)
    with pytest.raises(FileNotFoundError, match="nowhere"):
        open_av2_log(tmp_path / "nowhere")


# ------------------------------------------------------------------------------------------ KITTI, real data
def test_kitti_real_counts_and_conventions(kitti_root: Path) -> None:
    seq = open_kitti(kitti_root)
    assert list(seq.timestamps_ns) == [0, 1, 2, 3, 4, 5]
    assert detect_layout(kitti_root) == "kitti"
    for frame, expected in zip(seq, KITTI_COUNTS):
        sid = f"{frame.timestamp_ns:06d}"
        labels = read_kitti_labels(kitti_root / "training" / "label_2" / f"{sid}.txt")
        keep = labels.types != "DontCare"
        assert list(frame.class_names) == list(labels.types[keep])
        assert frame.channels == ("x", "y", "z", "intensity") and 113_000 < frame.num_points < 128_000
        counts = _shapely_counts(frame.xyz.astype(np.float64), frame.boxes)
        assert counts == list(frame.num_interior_pts)
        # Reference counts agree within 2 % (boundary points; see docs/data.md for the per-box values).
        for got, ref in zip(counts, expected):
            assert abs(got - ref) <= 0.02 * ref, (sid, counts, expected)
        # Back in the rectified camera frame the boxes give the label's bottom centre, size and rotation_y.
        calib = read_kitti_calib(kitti_root / "training" / "calib" / f"{sid}.txt")
        loc, hwl, ry = frame.boxes.to_kitti_camera(calib.rect_T_lidar)
        np.testing.assert_allclose(loc, labels.location[keep], atol=1e-6)
        np.testing.assert_allclose(hwl, labels.dims_hwl[keep], atol=1e-9)
        np.testing.assert_allclose(np.cos(ry - labels.rotation_y[keep]), 1.0, atol=1e-9)
    total = sum(int(f.num_interior_pts.sum()) for f in seq)
    assert abs(total - sum(map(sum, KITTI_COUNTS))) <= 0.01 * sum(map(sum, KITTI_COUNTS))


def test_kitti_bad_input(tmp_path: Path) -> None:
    split = tmp_path / "training"
    for d in ("velodyne", "label_2", "calib"):
        (split / d).mkdir(parents=True)
    np.arange(10, dtype=np.float32).tofile(split / "velodyne" / "000000.bin")
    with pytest.raises(ValueError, match=r"000000\.bin.*not a multiple of 4"):
        read_kitti_velodyne(split / "velodyne" / "000000.bin")
    pts = np.array([[1, 2, 3, 0.5], [np.nan, 0, 0, 0], [4, 5, 6, 0.1]], dtype=np.float32)
    pts.tofile(split / "velodyne" / "000000.bin")
    assert read_kitti_velodyne(split / "velodyne" / "000000.bin").shape == (2, 4)
    (split / "label_2" / "000000.txt").write_text("Car 0.0 0 0.1 1 2 3 4 1.5 1.6 4.0 1.0 1.5 10.0\n")
    with pytest.raises(ValueError, match=r"000000\.txt:1: expected 15 or 16 fields, got 14"):
        read_kitti_labels(split / "label_2" / "000000.txt")
    (split / "label_2" / "000000.txt").write_text("Car 0.0 0 0.1 1 2 3 4 1.5 1.6 four 1.0 1.5 10.0 0.1\n")
    with pytest.raises(ValueError, match=r"000000\.txt:1: field 'l' is not a number"):
        read_kitti_labels(split / "label_2" / "000000.txt")
    (split / "label_2" / "000000.txt").write_text(
        "Car 0.0 0 0.1 1 2 3 4 1.5 1.6 4.0 1.0 1.5 10.0 0.1\n"
        "DontCare -1 -1 -10 1 2 3 4 -1 -1 -1 -1000 -1000 -1000 -10\n"
    )
    (split / "calib" / "000000.txt").write_text(
        "P2: " + " ".join(["1"] * 12) + "\nR0_rect: 1 0 0 0 1 0 0 0 1\n"
    )
    with pytest.raises(ValueError, match=r"000000\.txt: missing calibration key 'Tr_velo_to_cam'"):
        open_kitti(tmp_path)[0]
    tr = "0 -1 0 0 0 0 -1 0 1 0 0 0"
    (split / "calib" / "000000.txt").write_text(
        "P2: " + " ".join(["1"] * 12) + f"\nR0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: {tr}\n"
    )
    frame = open_kitti(tmp_path)[0]
    assert list(frame.class_names) == ["Car"]  # DontCare dropped
    np.testing.assert_allclose(
        frame.boxes.tensor[0], [10.0, -1.0, -1.5 + 0.75, 4.0, 1.6, 1.5, -np.pi / 2 - 0.1]
    )
    with pytest.raises(FileNotFoundError, match="000001.bin"):
        read_kitti_velodyne(split / "velodyne" / "000001.bin")


def test_waymo_layout_is_tried_first(tmp_path: Path) -> None:
    """The Waymo v2 reader is imported plainly and its layout is tried before AV2 and KITTI."""
    from fsd.data.waymo import reader

    first = layouts()[0]
    assert first.name == "waymo" and first.detect is reader.is_waymo_root
    assert [layout.name for layout in layouts()] == ["waymo", "av2", "kitti", "custom"]
    (tmp_path / "not_waymo").mkdir()
    assert not first.detect(tmp_path / "not_waymo")


def test_unknown_layouts_are_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does_not_exist"):
        open_dataset(tmp_path / "does_not_exist")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a known dataset layout"):
        detect_layout(tmp_path / "empty")


# --------------------------------------------------------------------------------------------------- classes
def test_class_lists_and_groups() -> None:
    assert len(AV2_CATEGORIES) == 30 == len(set(AV2_CATEGORIES))
    assert len(AV2_COMPETITION_CLASSES) == 26 == len(set(AV2_COMPETITION_CLASSES))
    assert set(AV2_CATEGORIES) - set(AV2_COMPETITION_CLASSES) == {
        "RAILED_VEHICLE",
        "OFFICIAL_SIGNALER",
        "TRAFFIC_LIGHT_TRAILER",
        "ANIMAL",
    }
    assert [len(g) for g in AV2_CLASS_GROUPS] == [1, 4, 6, 9, 5, 1]
    names = np.array(["BUS", "DOG", "ANIMAL", "REGULAR_VEHICLE", "STROLLER"])
    assert list(group_indices(names, AV2_CLASS_GROUPS)) == [3, 5, -1, 0, 4]
    assert list(class_indices(names, AV2_COMPETITION_CLASSES)) == [
        AV2_COMPETITION_CLASSES.index("BUS"),
        25,
        -1,
        0,
        AV2_COMPETITION_CLASSES.index("STROLLER"),
    ]
    with pytest.raises(ValueError, match="'BUS' is in group 0 and group 1"):
        group_indices(names, [("BUS",), ("BUS", "DOG")])


def test_av2_config_uses_the_competition_classes_in_group_order() -> None:
    yaml = pytest.importorskip("yaml")
    path = Path(__file__).resolve().parents[1] / "src" / "fsd" / "configs" / "av2.yaml"
    if not path.exists():
        pytest.skip(f"{path} is not in this checkout")
    names = yaml.safe_load(path.read_text())["model"]["class_names"]
    assert tuple(names) == AV2_COMPETITION_CLASSES
