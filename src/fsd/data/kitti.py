"""KITTI object-detection reader (``{root}/{split}/velodyne|label_2|calib``), boxes in the LiDAR frame.

``velodyne/{id}.bin``: float32 (N, 4) x, y, z (metres, velodyne frame: x forward, y left, z up), reflectance
in [0, 1]. ``label_2/{id}.txt``: one object per line, ``type truncated occluded alpha x1 y1 x2 y2 h w l x y
z rotation_y [score]`` in the rectified camera frame with the bottom centre as location. ``calib/{id}.txt``:
``P0..P3``, ``R0_rect`` (3x3), ``Tr_velo_to_cam`` (3x4). Boxes go to the LiDAR frame with
:meth:`Boxes3D.from_kitti_camera` and ``lidar_T_cam = inv(R0_rect @ Tr_velo_to_cam)``; ``DontCare`` rows are
dropped.

KITTI frames are independent samples, not a sequence: :func:`open_kitti` returns a :class:`Sequence` whose
"timestamps" are the integer sample ids (000123 -> 123) and whose poses are identity.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from fsd.ops.points_in_boxes import count_points_in_boxes as count_in_boxes
from fsd.structures.boxes import Boxes3D
from fsd.structures.classes import KITTI_DONT_CARE
from fsd.structures.frame import Frame, Sequence
from fsd.structures.se3 import inverse_se3

logger = logging.getLogger(__name__)

KITTI_CHANNELS: tuple[str, ...] = ("x", "y", "z", "intensity")
SPLIT_DIRS: tuple[str, ...] = ("training", "testing")


# ----------------------------------------------------------------------------------------------- calibration
@dataclass(frozen=True)
class KittiCalib:
    """One sample's calibration: P2 (3, 4) left colour camera projection, R0_rect (3, 3), Tr_velo_to_cam
    (3, 4)."""

    P2: NDArray[np.float64]
    R0_rect: NDArray[np.float64]
    Tr_velo_to_cam: NDArray[np.float64]

    @property
    def rect_T_lidar(self) -> NDArray[np.float64]:
        """(4, 4) LiDAR -> rectified camera frame: R0_rect @ Tr_velo_to_cam (both padded to 4x4)."""
        r0 = np.eye(4)
        r0[:3, :3] = self.R0_rect
        tr = np.eye(4)
        tr[:3, :4] = self.Tr_velo_to_cam
        return r0 @ tr

    @property
    def lidar_T_rect(self) -> NDArray[np.float64]:
        """(4, 4) rectified camera -> LiDAR frame (Tr_velo_to_cam is rigid and R0_rect a rotation)."""
        return inverse_se3(self.rect_T_lidar)


def read_kitti_calib(path: Path | str) -> KittiCalib:
    """Parse ``calib/{id}.txt``; ValueError naming the file and the key on a missing or malformed entry."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"KITTI calibration file not found: {path}")
    entries: dict[str, NDArray[np.float64]] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        if not sep:
            raise ValueError(f"{path}:{lineno}: expected 'KEY: v1 v2 ...', got {line[:40]!r}")
        try:
            entries[key.strip()] = np.array(rest.split(), dtype=np.float64)
        except ValueError:
            raise ValueError(f"{path}:{lineno}: non-numeric value in {key.strip()!r}") from None
    # Some KITTI variants call the extrinsic "Tr_velo_cam" / the rectification "R_rect".
    aliases = {
        "R0_rect": ("R0_rect", "R_rect"),
        "Tr_velo_to_cam": ("Tr_velo_to_cam", "Tr_velo_cam"),
        "P2": ("P2",),
    }
    sizes = {"R0_rect": 9, "Tr_velo_to_cam": 12, "P2": 12}
    found: dict[str, NDArray[np.float64]] = {}
    for key, names in aliases.items():
        value = next((entries[n] for n in names if n in entries), None)
        if value is None:
            raise ValueError(f"{path}: missing calibration key {key!r} (keys: {sorted(entries)})")
        if value.size != sizes[key]:
            raise ValueError(f"{path}: {key!r} has {value.size} values, expected {sizes[key]}")
        if not np.isfinite(value).all():
            raise ValueError(f"{path}: {key!r} has a non-finite value")
        found[key] = value
    return KittiCalib(
        P2=found["P2"].reshape(3, 4),
        R0_rect=found["R0_rect"].reshape(3, 3),
        Tr_velo_to_cam=found["Tr_velo_to_cam"].reshape(3, 4),
    )


# ---------------------------------------------------------------------------------------------------- labels
@dataclass(frozen=True)
class KittiLabels:
    """All rows of a ``label_2`` file (DontCare included), fields as in the KITTI devkit.

    types (M,) str; truncated (M,) float in [0, 1]; occluded (M,) int64 0..3; alpha (M,) rad; bbox (M, 4)
    pixels x1, y1, x2, y2; dims_hwl (M, 3) m; location (M, 3) m, bottom centre in the rectified camera frame;
    rotation_y (M,) rad; score (M,) or None (only in result files).
    """

    types: NDArray[np.str_]
    truncated: NDArray[np.float64]
    occluded: NDArray[np.int64]
    alpha: NDArray[np.float64]
    bbox: NDArray[np.float64]
    dims_hwl: NDArray[np.float64]
    location: NDArray[np.float64]
    rotation_y: NDArray[np.float64]
    score: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return int(len(self.types))

    def select(self, mask: NDArray[np.bool_]) -> KittiLabels:
        return KittiLabels(
            self.types[mask],
            self.truncated[mask],
            self.occluded[mask],
            self.alpha[mask],
            self.bbox[mask],
            self.dims_hwl[mask],
            self.location[mask],
            self.rotation_y[mask],
            None if self.score is None else self.score[mask],
        )

    def boxes_lidar(self, calib: KittiCalib) -> Boxes3D:
        """(M, 7) boxes in the LiDAR frame, internal convention."""
        return Boxes3D.from_kitti_camera(self.location, self.dims_hwl, self.rotation_y, calib.lidar_T_rect)


_LABEL_FIELDS = (
    "truncated",
    "occluded",
    "alpha",
    "x1",
    "y1",
    "x2",
    "y2",
    "h",
    "w",
    "l",
    "x",
    "y",
    "z",
    "rotation_y",
)


def read_kitti_labels(path: Path | str) -> KittiLabels:
    """Parse ``label_2/{id}.txt`` (15 fields per line, 16 with a score). Empty file -> zero rows."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"KITTI label file not found: {path}")
    types: list[str] = []
    rows: list[list[float]] = []
    scores: list[float] = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) not in (15, 16):
            raise ValueError(f"{path}:{lineno}: expected 15 or 16 fields, got {len(fields)}")
        values = []
        for name, text in zip(_LABEL_FIELDS, fields[1:15]):
            try:
                values.append(float(text))
            except ValueError:
                raise ValueError(f"{path}:{lineno}: field {name!r} is not a number: {text!r}") from None
        if fields[0] != KITTI_DONT_CARE and not np.isfinite(values).all():
            raise ValueError(f"{path}:{lineno}: non-finite value in a {fields[0]} label")
        types.append(fields[0])
        rows.append(values)
        if len(fields) == 16:
            scores.append(float(fields[15]))
    if scores and len(scores) != len(types):
        raise ValueError(f"{path}: some lines have a score field and some do not")
    a = np.asarray(rows, dtype=np.float64).reshape(-1, 14)
    return KittiLabels(
        types=np.asarray(types, dtype=str),
        truncated=a[:, 0],
        occluded=a[:, 1].astype(np.int64),
        alpha=a[:, 2],
        bbox=a[:, 3:7],
        dims_hwl=a[:, 7:10],
        location=a[:, 10:13],
        rotation_y=a[:, 13],
        score=np.asarray(scores, dtype=np.float64) if scores else None,
    )


# ---------------------------------------------------------------------------------------------------- points
def read_kitti_velodyne(path: Path | str, *, allow_empty: bool = False) -> NDArray[np.float32]:
    """``velodyne/{id}.bin`` -> (N, 4) float32 x, y, z, reflectance; non-finite rows dropped and counted."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"KITTI velodyne file not found: {path}")
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % 4:
        raise ValueError(f"{path}: {raw.size} float32 values is not a multiple of 4 (x, y, z, reflectance)")
    points = raw.reshape(-1, 4)
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        logger.warning(
            "%s: dropped %d of %d points with non-finite x/y/z/reflectance",
            path,
            int((~finite).sum()),
            len(points),
        )
        points = points[finite]
    if len(points) == 0 and not allow_empty:
        raise ValueError(f"{path}: the sweep has no points (field 'x' is empty)")
    return np.ascontiguousarray(points)


def count_points_in_boxes(xyz: NDArray[np.floating], boxes: Boxes3D) -> NDArray[np.int64]:
    """(M,) int64 number of the (N, 3) points inside each box (boundary inclusive), float64."""
    return count_in_boxes(
        torch.from_numpy(np.asarray(xyz, dtype=np.float64)), torch.from_numpy(boxes.tensor[:, :7])
    ).numpy()


# -------------------------------------------------------------------------------------------------- datasets
def kitti_split_dir(path: Path | str, split: str = "training") -> Path:
    """The split directory (holding ``velodyne/``) of a KITTI root, or ``path`` itself when it is one."""
    path = Path(path)
    if (path / "velodyne").is_dir():
        return path
    if (path / split / "velodyne").is_dir():
        return path / split
    raise FileNotFoundError(
        f"no KITTI velodyne directory at {path / 'velodyne'} or {path / split / 'velodyne'}"
    )


def is_kitti_root(path: Path | str) -> bool:
    """True for a KITTI object root (``training/velodyne`` or ``testing/velodyne``) or a split directory."""
    path = Path(path)
    if (path / "velodyne").is_dir() and not (path / "sensors").exists():
        return True
    return any((path / s / "velodyne").is_dir() for s in SPLIT_DIRS)


def kitti_sample_ids(split_dir: Path) -> list[str]:
    """Sorted sample ids (file stems of ``velodyne/*.bin``); each must be an integer."""
    ids = sorted(f.stem for f in (split_dir / "velodyne").glob("*.bin"))
    for i in ids:
        if not i.isdigit():
            raise ValueError(
                f"{split_dir / 'velodyne' / (i + '.bin')}: sample id must be an integer, got {i!r}"
            )
    return ids


def read_kitti_frame(split_dir: Path | str, sample_id: str, *, allow_empty: bool = False) -> Frame:
    """One sample as a :class:`Frame`: points (N, 4) x/y/z/intensity, LiDAR-frame boxes without DontCare.

    ``num_interior_pts`` is counted here (KITTI does not store it). Samples of a split without a ``label_2``
    folder (``testing``) are unlabelled; in a split with one, a missing label file is a FileNotFoundError.
    """
    split_dir = Path(split_dir)
    points = read_kitti_velodyne(split_dir / "velodyne" / f"{sample_id}.bin", allow_empty=allow_empty)
    label_path = split_dir / "label_2" / f"{sample_id}.txt"
    log_id = f"kitti_{split_dir.name}"
    if not label_path.is_file():
        if (split_dir / "label_2").is_dir():
            # A labelled split missing one file: reading it as "no objects" would train on wrong negatives.
            raise FileNotFoundError(f"KITTI label file not found: {label_path} (the split has label_2/)")
        return Frame(points=points, timestamp_ns=int(sample_id), channels=KITTI_CHANNELS, log_id=log_id)
    labels = read_kitti_labels(label_path)
    labels = labels.select(labels.types != KITTI_DONT_CARE)
    calib = read_kitti_calib(split_dir / "calib" / f"{sample_id}.txt")
    boxes = labels.boxes_lidar(calib)
    return Frame(
        points=points,
        timestamp_ns=int(sample_id),
        channels=KITTI_CHANNELS,
        boxes=boxes,
        class_names=labels.types,
        track_ids=np.asarray([f"{sample_id}_{k}" for k in range(len(labels))], dtype=str),
        num_interior_pts=count_points_in_boxes(points[:, :3], boxes),
        log_id=log_id,
    )


def open_kitti(
    path: Path | str, split: str = "training", ids: list[str] | None = None, *, allow_empty: bool = False
) -> Sequence:
    """A KITTI split as a lazy :class:`Sequence` (timestamps = integer sample ids, identity poses)."""
    split_dir = kitti_split_dir(path, split)
    sample_ids = kitti_sample_ids(split_dir) if ids is None else sorted(ids)
    by_number = {int(i): i for i in sample_ids}
    stamps = np.asarray(sorted(by_number), dtype=np.int64)

    def load(timestamp_ns: int) -> Frame:
        if timestamp_ns not in by_number:
            raise KeyError(f"KITTI {split_dir} has no sample {timestamp_ns:06d}")
        return read_kitti_frame(split_dir, by_number[timestamp_ns], allow_empty=allow_empty)

    return Sequence(
        log_id=f"kitti_{split_dir.name}",
        timestamps_ns=stamps,
        poses=np.tile(np.eye(4), (len(stamps), 1, 1)),
        loader=load,
        timed=False,
    )
