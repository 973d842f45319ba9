"""The custom (OpenPCDet) layout, single-sweep files and `fsd convert`: round trips and one-line errors."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
import pytest

from fsd.cli import main
from fsd.data import detect_layout, open_dataset
from fsd.data.av2 import open_av2_log
from fsd.data.convert import convert_dataset
from fsd.data.custom import read_custom_labels
from fsd.data.point_files import read_points
from fsd.engine.data import open_split

RNG = np.random.default_rng(0)
POINTS = RNG.normal(0, 10, (50, 4)).astype(np.float32)


# --------------------------------------------------------------------------------------- single-sweep files
def _write_pcd(path: Path, points: np.ndarray, data: str, n_header: int | None = None) -> None:
    n = len(points) if n_header is None else n_header
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
    if data == "ascii":
        body = "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in points).encode()
    else:
        body = points.astype("<f4").tobytes()
    path.write_bytes(header.encode() + body)


def _write_ply(path: Path, points: np.ndarray, fmt: str) -> None:
    header = (
        f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {len(points)}\nproperty float x\n"
        "property float y\nproperty float z\nproperty float intensity\nend_header\n"
    )
    if fmt == "ascii":
        body = "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in points).encode()
    else:
        body = points.astype("<f4" if fmt == "binary_little_endian" else ">f4").tobytes()
    path.write_bytes(header.encode() + body)


@pytest.mark.parametrize("kind", ["bin", "npy", "pcd-ascii", "pcd-binary", "ply-ascii", "ply-le", "ply-be",
                                  "feather", "parquet"])  # fmt: skip
def test_every_point_format_reads_the_same_points(tmp_path: Path, kind: str) -> None:
    path = tmp_path / f"sweep.{kind.split('-')[0]}"
    if kind == "bin":
        POINTS.astype("<f4").tofile(path)
    elif kind == "npy":
        np.save(path, POINTS)
    elif kind.startswith("pcd"):
        _write_pcd(path, POINTS, kind.split("-")[1])
    elif kind.startswith("ply"):
        fmt = {"ascii": "ascii", "le": "binary_little_endian", "be": "binary_big_endian"}[kind.split("-")[1]]
        _write_ply(path, POINTS, fmt)
    else:
        table = pa.table({n: POINTS[:, i] for i, n in enumerate(("x", "y", "z", "intensity"))})
        (feather.write_feather if kind == "feather" else pq.write_table)(table, str(path))
    points, channels = read_points(path, ("x", "y", "z", "intensity"))
    assert channels == ("x", "y", "z", "intensity")
    np.testing.assert_array_equal(points, POINTS)


def test_real_av2_sweep_reads_as_a_point_table(av2_log: Path) -> None:
    sweep = sorted((av2_log / "sensors" / "lidar").glob("*.feather"))[0]
    points, channels = read_points(sweep)
    assert channels[:4] == ("x", "y", "z", "intensity") and len(points) == 99_229


def test_pcd_fields_follow_the_header(tmp_path: Path) -> None:
    # extra fields, another order, a uint16 field: the header decides what each column is.
    path = tmp_path / "a.pcd"
    rows = [(1.5, 2.0, 3.0, 7, 0.25), (4.0, 5.0, 6.0, 9, 0.5)]
    header = (
        "VERSION 0.7\nFIELDS rgb y x ring z\nSIZE 4 4 4 2 4\nTYPE F F F U F\nCOUNT 1 1 1 1 1\nWIDTH 2\n"
        "HEIGHT 1\nPOINTS 2\nDATA binary\n"
    )
    body = b"".join(struct.pack("<fffHf", 0.0, y, x, ring, z) for x, y, z, ring, _ in rows)
    path.write_bytes(header.encode() + body)
    points, channels = read_points(path)
    assert channels == ("x", "y", "z", "rgb", "ring")
    np.testing.assert_array_equal(points[:, :3], [[1.5, 2.0, 3.0], [4.0, 5.0, 6.0]])
    np.testing.assert_array_equal(points[:, 4], [7, 9])
    with pytest.raises(ValueError, match=r"a\.pcd: no field 'intensity' \(fields: rgb, y, x, ring, z\)"):
        read_points(path, ("x", "y", "z", "intensity"))


def test_bad_point_files_name_the_file_and_field(tmp_path: Path) -> None:
    bin_path = tmp_path / "odd.bin"
    bin_path.write_bytes(b"\0" * 20)
    with pytest.raises(ValueError, match=r"odd\.bin: size 20 bytes is not a multiple of 16"):
        read_points(bin_path)
    pcd = tmp_path / "short.pcd"
    _write_pcd(pcd, POINTS[:3], "binary", n_header=4)
    with pytest.raises(
        ValueError, match=r"short\.pcd: header says 4 points of 16 bytes \(64\) but the data has 48"
    ):
        read_points(pcd)
    pcd_ascii = tmp_path / "lines.pcd"
    _write_pcd(pcd_ascii, POINTS[:3], "ascii", n_header=4)
    with pytest.raises(ValueError, match=r"lines\.pcd: header POINTS 4 but the data has 3 lines"):
        read_points(pcd_ascii)
    text = pcd_ascii.read_text().replace("POINTS 4", "POINTS 3").replace("WIDTH 4", "WIDTH 3").splitlines()
    text[-1] = text[-1] + " 5.0"
    pcd_ascii.write_text("\n".join(text) + "\n")
    with pytest.raises(ValueError, match=r"lines\.pcd:14: 5 values, the header's FIELDS/COUNT give 4"):
        read_points(pcd_ascii)
    with pytest.raises(ValueError, match=r"x\.las: unknown point file type '\.las'"):
        (tmp_path / "x.las").write_text("")
        read_points(tmp_path / "x.las")


# ------------------------------------------------------------------------------------------- custom layout
def _custom_root(tmp_path: Path) -> Path:
    root = tmp_path / "custom"
    (root / "points").mkdir(parents=True)
    (root / "labels").mkdir()
    (root / "ImageSets").mkdir()
    for i in range(3):
        np.save(root / "points" / f"{i:06d}.npy", POINTS + i)
    POINTS.astype("<f4").tofile(root / "points" / "000003.bin")
    (root / "labels" / "000000.txt").write_text(
        "1 2 0.5 4 2 1.5 0.3 Car\n-3 1 0.2 0.8 0.6 1.7 -1.0 Pedestrian\n"
    )
    (root / "labels" / "000001.txt").write_text("")
    (root / "ImageSets" / "train.txt").write_text("000000\n000001\n")
    (root / "ImageSets" / "val.txt").write_text("000002\n000003\n")
    return root


def test_custom_layout_reads_like_the_others(tmp_path: Path) -> None:
    root = _custom_root(tmp_path)
    assert detect_layout(root) == "custom"
    (log,) = open_dataset(root)
    assert list(log.timestamps_ns) == [0, 1, 2, 3] and log.log_id == "custom"
    frame = log[0]
    np.testing.assert_array_equal(frame.points, POINTS)
    np.testing.assert_array_equal(
        frame.boxes.tensor, [[1, 2, 0.5, 4, 2, 1.5, 0.3], [-3, 1, 0.2, 0.8, 0.6, 1.7, -1.0]]
    )
    assert list(frame.class_names) == ["Car", "Pedestrian"]
    assert len(log[1].boxes) == 0 and len(log[2].boxes) == 0  # empty file / no label file: unlabelled
    np.testing.assert_array_equal(log[3].points, POINTS)  # the .bin sample
    (train,) = open_split(root, "train")
    (val,) = open_split(root, "val")
    assert list(train.timestamps_ns) == [0, 1] and list(val.timestamps_ns) == [2, 3]


def test_bad_custom_labels_name_file_line_and_field(tmp_path: Path) -> None:
    path = tmp_path / "000000.txt"
    path.write_text("1 2 0.5 4 2 1.5 0.3 Car\n1 2 0.5 4 2 1.5 Car\n")
    with pytest.raises(ValueError, match=r"000000\.txt:2: 7 fields, expected 8 .*field 'class' missing"):
        read_custom_labels(path)
    path.write_text("1 2 0.5 4 2 1.5 0.3 Spaceship\n")
    with pytest.raises(
        ValueError, match=r"000000\.txt:1: field 'class' has the unknown class name 'Spaceship'"
    ):
        read_custom_labels(path)
    path.write_text("1 2 zero 4 2 1.5 0.3 Car\n")
    with pytest.raises(ValueError, match=r"000000\.txt:1: field 'z' is not a number: 'zero'"):
        read_custom_labels(path)
    root = _custom_root(tmp_path / "r")
    (root / "labels" / "000001.txt").write_text("1 2 0.5 4 2 1.5 0.3 Spaceship\n")
    (root / "classes.txt").write_text("Car\nPedestrian\nSpaceship\n")
    assert list(open_dataset(root)[0][1].class_names) == ["Spaceship"]


# ------------------------------------------------------------------------------------------------- convert
def test_av2_to_custom_to_av2_is_exact_on_the_real_log(av2_log: Path, tmp_path: Path) -> None:
    rc = main(["convert", str(av2_log), "--to", "custom", "--out", str(tmp_path / "custom")])
    assert rc == 0 and detect_layout(tmp_path / "custom") == "custom"
    assert (tmp_path / "custom" / "ImageSets" / "val.txt").read_text().split() == ["000000", "000001"]
    report = convert_dataset(tmp_path / "custom", "av2", tmp_path / "av2")
    assert (report.logs, report.sweeps, report.boxes) == (1, 2, 162) and report.max_xyz_rounding_m == 0.0
    original = open_av2_log(av2_log)
    (back,) = open_dataset(tmp_path / "av2")
    assert back.log_id == original.log_id
    np.testing.assert_array_equal(back.timestamps_ns, original.timestamps_ns)
    np.testing.assert_allclose(back.poses, original.poses, rtol=0, atol=1e-12)
    for a, b in zip(original, back):
        np.testing.assert_array_equal(b.points, a.points)
        np.testing.assert_array_equal(b.class_names, a.class_names)
        np.testing.assert_allclose(b.boxes.tensor, a.boxes.tensor, rtol=0, atol=1e-12)
    # nothing is overwritten: a second conversion onto the same folder is one line, exit code 2
    assert main(["convert", str(av2_log), "--to", "custom", "--out", str(tmp_path / "custom")]) == 2


def test_kitti_to_custom_keeps_points_and_boxes(kitti_root: Path, tmp_path: Path) -> None:
    convert_dataset(kitti_root, "custom", tmp_path / "k")
    (src,) = open_dataset(kitti_root)
    (dst,) = open_dataset(tmp_path / "k")
    assert len(dst) == len(src)
    a, b = src[0], dst[0]
    np.testing.assert_array_equal(b.points, a.points)
    np.testing.assert_array_equal(b.class_names, a.class_names)
    np.testing.assert_array_equal(b.boxes.tensor, a.boxes.tensor)
    np.testing.assert_array_equal(b.num_interior_pts, a.num_interior_pts)
    # KITTI's 0..1 intensity would round to 0 / 1 in AV2's uint8: refused by name, not written lossily
    with pytest.raises(ValueError, match=r"field 'intensity' has values in \[0, 0\.99\].*--intensity-scale"):
        convert_dataset(kitti_root, "av2", tmp_path / "kav2")
    assert not (tmp_path / "kav2").exists() and not list(tmp_path.glob(".kav2.*"))


def test_convert_keeps_the_splits_of_a_root(tmp_path: Path) -> None:
    from fsd.data.synthetic import SceneConfig, SensorConfig, WorldConfig, write_dataset

    world = WorldConfig(
        sensor=SensorConfig(beams=8, azimuth_resolution_deg=2.0, max_range_m=20.0),
        scene=SceneConfig(num_vehicles=3, num_pedestrians=1, num_cyclists=1),
    )
    write_dataset(tmp_path / "syn", "train", num_logs=2, num_frames=2, seed=0, config=world, progress=None)
    write_dataset(tmp_path / "syn", "val", num_logs=1, num_frames=2, seed=1, config=world, progress=None)
    convert_dataset(tmp_path / "syn", "custom", tmp_path / "custom")
    assert sorted(p.name for p in (tmp_path / "custom" / "ImageSets").iterdir()) == ["train.txt", "val.txt"]
    assert [len(s) for s in open_split(tmp_path / "custom", "train")] == [2, 2]
    report = convert_dataset(tmp_path / "custom", "av2", tmp_path / "back")
    assert (report.logs, report.sweeps) == (3, 6)
    for split in ("train", "val"):
        src, dst = open_dataset(tmp_path / "syn" / split), open_dataset(tmp_path / "back" / split)
        assert [s.log_id for s in dst] == [s.log_id for s in src]
        for a, b in zip(src, dst):
            np.testing.assert_array_equal(b.timestamps_ns, a.timestamps_ns)
            for fa, fb in zip(a, b):
                np.testing.assert_array_equal(fb.points, fa.points)
                np.testing.assert_allclose(fb.boxes.tensor, fa.boxes.tensor, rtol=0, atol=1e-12)
