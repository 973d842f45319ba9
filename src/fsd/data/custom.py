"""The custom layout of OpenPCDet / mmdetection3d: reader and writer.

Layout of a root::

    points/{id}.npy | {id}.bin      float32 (N, 4) x, y, z (metres, sensor/ego frame), intensity
    labels/{id}.txt                 one box per line: x y z dx dy dz heading class  (optional per sample)
    ImageSets/train.txt, val.txt    sample ids, one per line (optional)
    classes.txt                     fsd extension, optional: the dataset's class names, one per line
    frames.txt                      fsd extension, optional: "id log_id timestamp_ns" + the 12 values of the
                                    3x4 city_T_ego, one line per sample (what a sequence needs; absent, all
                                    samples are one log with identity poses)

Boxes are the library's convention as they are: (x, y, z) the box centre, (dx, dy, dz) length / width /
height, heading counter-clockwise from +x. Without ``frames.txt`` the "timestamps" are the integer ids
(``000123`` -> 123) when every id is a number, else the sample's index in id order. Class names must be one
of ``classes.txt`` when it exists, else a name of a supported dataset (AV2, KITTI, Waymo). Bad input is one
ValueError naming the file, the line and the field.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fsd.data.kitti import count_points_in_boxes
from fsd.data.point_files import read_points
from fsd.structures.boxes import Boxes3D
from fsd.structures.classes import AV2_CATEGORIES, KITTI_TYPES, WAYMO_TYPE_NAMES
from fsd.structures.frame import Frame, Sequence

POINTS_DIR = "points"
LABELS_DIR = "labels"
IMAGESETS_DIR = "ImageSets"
CLASSES_FILE = "classes.txt"
FRAMES_FILE = "frames.txt"
CHANNELS: tuple[str, ...] = ("x", "y", "z", "intensity")
LABEL_FIELDS: tuple[str, ...] = ("x", "y", "z", "dx", "dy", "dz", "heading", "class")
KNOWN_CLASSES: frozenset[str] = (
    frozenset(AV2_CATEGORIES) | frozenset(KITTI_TYPES) | frozenset(WAYMO_TYPE_NAMES.values())
)


def is_custom_root(path: Path | str) -> bool:
    """True for a folder with ``points/`` holding ``.npy`` or ``.bin`` sweeps (and no AV2 ``sensors/``)."""
    points = Path(path) / POINTS_DIR
    if not points.is_dir() or (Path(path) / "sensors").exists():
        return False
    return any(f.suffix in (".npy", ".bin") for f in points.iterdir())


def known_classes(root: Path) -> frozenset[str]:
    """The class names a label may use: ``classes.txt`` of the root, else every supported dataset's."""
    path = root / CLASSES_FILE
    if not path.is_file():
        return KNOWN_CLASSES
    names = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    if not names:
        raise ValueError(f"{path}: no class names")
    return frozenset(names)


@dataclass(frozen=True)
class CustomLabels:
    """One ``labels/{id}.txt``: boxes (M, 7) in the library convention, class names (M,)."""

    boxes: Boxes3D
    class_names: NDArray[np.str_]


def read_custom_labels(path: Path | str, classes: frozenset[str] = KNOWN_CLASSES) -> CustomLabels:
    """Parse ``x y z dx dy dz heading class`` lines; ValueError naming the file, line and field."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"label file not found: {path}")
    rows: list[list[float]] = []
    names: list[str] = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != len(LABEL_FIELDS):
            missing = (
                f", field {LABEL_FIELDS[len(fields)]!r} missing" if len(fields) < len(LABEL_FIELDS) else ""
            )
            raise ValueError(
                f"{path}:{lineno}: {len(fields)} fields, expected 8 (x y z dx dy dz heading class){missing}"
            )
        values = []
        for name, text in zip(LABEL_FIELDS, fields[:7]):
            try:
                v = float(text)
            except ValueError:
                raise ValueError(f"{path}:{lineno}: field {name!r} is not a number: {text!r}") from None
            if not np.isfinite(v) or (name in ("dx", "dy", "dz") and v < 0):
                raise ValueError(f"{path}:{lineno}: field {name!r} has the invalid value {text!r}")
            values.append(v)
        if fields[7] not in classes:
            hint = (
                "list it in classes.txt of the dataset root"
                if classes is KNOWN_CLASSES
                else "see classes.txt"
            )
            raise ValueError(
                f"{path}:{lineno}: field 'class' has the unknown class name {fields[7]!r} ({hint})"
            )
        rows.append(values)
        names.append(fields[7])
    return CustomLabels(
        Boxes3D(np.asarray(rows, dtype=np.float64).reshape(-1, 7)), np.asarray(names, dtype=str)
    )


@dataclass(frozen=True)
class _FrameInfo:
    log_id: str
    timestamp_ns: int
    city_T_ego: NDArray[np.float64]


def _read_frames_file(path: Path) -> dict[str, _FrameInfo]:
    out: dict[str, _FrameInfo] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != 15:
            raise ValueError(
                f"{path}:{lineno}: {len(fields)} fields, expected 15 (id log_id timestamp_ns, 12 pose values)"
            )
        if not fields[2].lstrip("-").isdigit():
            raise ValueError(f"{path}:{lineno}: field 'timestamp_ns' is not an integer: {fields[2]!r}")
        try:
            pose = np.eye(4)
            pose[:3, :4] = np.asarray([float(v) for v in fields[3:]]).reshape(3, 4)
        except ValueError:
            raise ValueError(f"{path}:{lineno}: field 'city_T_ego' has a non-numeric value") from None
        out[fields[0]] = _FrameInfo(fields[1], int(fields[2]), pose)
    return out


def _sample_files(root: Path) -> dict[str, Path]:
    files: dict[str, Path] = {}
    for f in sorted((root / POINTS_DIR).iterdir()):
        if f.suffix not in (".npy", ".bin"):
            continue
        if f.stem in files:
            raise ValueError(f"{f}: sample {f.stem!r} exists as both {files[f.stem].name} and {f.name}")
        files[f.stem] = f
    return files


def split_ids(root: Path | str, split: str) -> list[str]:
    """Sample ids listed in ``ImageSets/{split}.txt``."""
    path = Path(root) / IMAGESETS_DIR / f"{split}.txt"
    if not path.is_file():
        raise FileNotFoundError(f"split file not found: {path}")
    return [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]


def open_custom(root: Path | str, split: str | None = None) -> list[Sequence]:
    """The samples of a custom root (or of one ``ImageSets`` split) as lazy sequences, one per log."""
    root = Path(root)
    files = _sample_files(root)
    ids = sorted(files) if split is None else split_ids(root, split)
    for i in ids:
        if i not in files:
            raise ValueError(
                f"{root / IMAGESETS_DIR / f'{split}.txt'}: sample {i!r} has no points/{i}.npy|.bin"
            )
    classes = known_classes(root)
    frames_path = root / FRAMES_FILE
    if frames_path.is_file():
        info = _read_frames_file(frames_path)
        missing = [i for i in ids if i not in info]
        if missing:
            raise ValueError(f"{frames_path}: no line for sample {missing[0]!r} ({len(missing)} missing)")
    else:
        numeric = all(i.isdigit() for i in ids)
        info = {
            i: _FrameInfo(root.name, int(i) if numeric else k, np.eye(4))
            for k, i in enumerate(sorted(ids, key=int) if numeric else ids)
        }
    by_log: dict[str, list[str]] = {}
    for i in ids:
        by_log.setdefault(info[i].log_id, []).append(i)
    sequences = []
    for log_id, log_ids in sorted(by_log.items()):
        log_ids.sort(key=lambda i: info[i].timestamp_ns)
        by_stamp = {info[i].timestamp_ns: i for i in log_ids}
        if len(by_stamp) != len(log_ids):
            raise ValueError(f"{root}: log {log_id!r} has two samples with one timestamp")

        def load(timestamp_ns: int, by_stamp: dict[int, str] = by_stamp, log_id: str = log_id) -> Frame:
            if timestamp_ns not in by_stamp:
                raise KeyError(f"custom log {log_id} has no sample at {timestamp_ns}")
            sample = by_stamp[timestamp_ns]
            return read_custom_frame(root, sample, files[sample], info[sample], classes)

        sequences.append(
            Sequence(
                log_id=log_id,
                timestamps_ns=np.asarray([info[i].timestamp_ns for i in log_ids], dtype=np.int64),
                poses=np.stack([info[i].city_T_ego for i in log_ids]) if log_ids else np.zeros((0, 4, 4)),
                loader=load,
            )
        )
    return sequences


def read_custom_frame(
    root: Path, sample_id: str, points_path: Path, info: _FrameInfo, classes: frozenset[str]
) -> Frame:
    points, channels = read_points(points_path, CHANNELS)
    label_path = root / LABELS_DIR / f"{sample_id}.txt"
    base = Frame(points=points, timestamp_ns=info.timestamp_ns, city_T_ego=info.city_T_ego,
                 channels=channels, log_id=info.log_id)  # fmt: skip
    if not label_path.is_file():
        return base
    labels = read_custom_labels(label_path, classes)
    return Frame(
        points=points,
        timestamp_ns=info.timestamp_ns,
        city_T_ego=info.city_T_ego,
        channels=channels,
        boxes=labels.boxes,
        class_names=labels.class_names,
        track_ids=np.asarray([f"{sample_id}_{k}" for k in range(len(labels.boxes))], dtype=str),
        num_interior_pts=count_points_in_boxes(points[:, :3], labels.boxes),
        log_id=info.log_id,
    )


# ---------------------------------------------------------------------------------------------------- writer
def _number(v: float) -> str:
    # repr is the shortest text that reads back as the same float64: the round trip stays exact.
    return repr(float(v))


def write_custom(splits: Mapping[str, Iterable[Frame]], root: Path | str) -> int:
    """Write the frames of each split (each with its ``log_id``) to the custom layout under ``root`` (which
    must not exist), listing them in ``ImageSets/{split}.txt``.

    Sample ids are 6-digit counters over all splits; ``frames.txt`` keeps each sample's log, timestamp and
    pose, so reading the root back gives the same sequences. Boxes lose velocity (the layout has none).
    Returns the sample count.
    """
    root = Path(root)
    for d in (POINTS_DIR, LABELS_DIR, IMAGESETS_DIR):
        (root / d).mkdir(parents=True, exist_ok=False)
    frame_lines: list[str] = []
    ids: list[str] = []
    classes: set[str] = set()
    split_ids: dict[str, list[str]] = {}
    for split, frames in splits.items():
        split_ids[split] = _write_samples(root, frames, ids, frame_lines, classes)
    if not ids:
        raise ValueError(f"{root}: no sweeps to write")
    for split, listed in split_ids.items():
        (root / IMAGESETS_DIR / f"{split}.txt").write_text("".join(i + "\n" for i in listed))
    (root / FRAMES_FILE).write_text(
        "# id log_id timestamp_ns city_T_ego (3x4, row-major)\n" + "".join(frame_lines)
    )
    if classes - KNOWN_CLASSES:  # names no supported dataset has: the root says which it uses
        (root / CLASSES_FILE).write_text("".join(c + "\n" for c in sorted(classes)))
    return len(ids)


def _write_samples(
    root: Path, frames: Iterable[Frame], ids: list[str], frame_lines: list[str], classes: set[str]
) -> list[str]:
    """Write the points and labels of ``frames`` (ids continue ``ids``); returns the ids written."""
    start = len(ids)
    for frame in frames:
        sample = f"{len(ids):06d}"
        if "intensity" not in frame.channels:
            raise ValueError(f"log {frame.log_id}/{frame.timestamp_ns}: no intensity channel to write")
        pts = frame.points[:, [0, 1, 2, frame.channels.index("intensity")]].astype(np.float32)
        np.save(root / POINTS_DIR / f"{sample}.npy", pts)
        lines = [
            " ".join(_number(v) for v in box[:7]) + f" {name}"
            for box, name in zip(frame.boxes.tensor, frame.class_names)
        ]
        for name in frame.class_names:
            if not name or any(c.isspace() for c in str(name)):
                raise ValueError(
                    f"log {frame.log_id}/{frame.timestamp_ns}: class name {name!r} is not one word"
                )
        classes.update(str(n) for n in frame.class_names)
        (root / LABELS_DIR / f"{sample}.txt").write_text("".join(ln + "\n" for ln in lines))
        if not frame.log_id or any(c.isspace() for c in frame.log_id):
            raise ValueError(
                f"frame at {frame.timestamp_ns}: log_id {frame.log_id!r} is empty or not one word"
            )
        pose = " ".join(_number(v) for v in frame.city_T_ego[:3, :4].reshape(-1))
        frame_lines.append(f"{sample} {frame.log_id} {frame.timestamp_ns} {pose}\n")
        ids.append(sample)
    return ids[start:]
