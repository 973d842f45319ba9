"""Argoverse 2 sensor-dataset reader (pyarrow only; the ``av2`` package is not needed).

Layout of one log (``{root}/{split}/{log_id}/``)::

    sensors/lidar/{timestamp_ns}.feather  x, y, z (float16/32, metres, ego frame), intensity (uint8), ...
    annotations.feather                   one row per box: timestamp_ns, track_uuid, category, *_m, qw..qz
    city_SE3_egovehicle.feather           city_T_ego poses: timestamp_ns, qw, qx, qy, qz, tx_m, ty_m, tz_m

Boxes are ego_T_object at the sweep time (centre, length/width/height, quaternion wxyz) and become the
internal convention through :meth:`Boxes3D.from_av2`. ``annotations.feather`` is optional (test logs have
none). Every error names the file and the field; rows with non-finite point coordinates are dropped and
counted in the log.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
from numpy.typing import NDArray

from fsd.structures.boxes import Boxes3D
from fsd.structures.frame import Frame, Sequence
from fsd.structures.se3 import quat_to_rotation

logger = logging.getLogger(__name__)

LIDAR_DIR = Path("sensors") / "lidar"
ANNOTATIONS_FILE = "annotations.feather"
POSES_FILE = "city_SE3_egovehicle.feather"

DEFAULT_CHANNELS: tuple[str, ...] = ("x", "y", "z", "intensity")
OPTIONAL_CHANNELS: tuple[str, ...] = ("laser_number", "offset_ns")

_BOX_FLOAT_COLUMNS = ("tx_m", "ty_m", "tz_m", "length_m", "width_m", "height_m", "qw", "qx", "qy", "qz")
_POSE_FLOAT_COLUMNS = ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")


# ---------------------------------------------------------------------------------------------- table access
def feather_columns(path: Path) -> list[str]:
    """Column names of a feather file, from its schema only (no data read)."""
    try:
        with pa.memory_map(str(path)) as source:
            return list(pa.ipc.open_file(source).schema.names)
    except (pa.ArrowInvalid, OSError):
        pass
    try:  # feather v1 files are not Arrow IPC files: read them whole
        return list(feather.read_table(path).schema.names)
    except (pa.ArrowInvalid, OSError) as e:
        raise ValueError(f"{path}: not a readable feather (Arrow IPC) file: {e}") from None


def read_feather(
    path: Path | str, columns: tuple[str, ...], what: str, optional: tuple[str, ...] = ()
) -> pa.Table:
    """Read ``columns`` (and those of ``optional`` that exist) of a feather file.

    FileNotFoundError when the file is absent; ValueError naming the file and the first missing column.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} file not found: {path}")
    names = feather_columns(path)
    missing = [c for c in columns if c not in names]
    if missing:
        raise ValueError(f"{path}: missing column {missing[0]!r} in the {what} (columns: {names})")
    wanted = list(columns) + [c for c in optional if c in names and c not in columns]
    try:
        return feather.read_table(path, columns=wanted, memory_map=True)
    except (pa.ArrowInvalid, OSError) as e:
        raise ValueError(f"{path}: cannot read columns {wanted} of the {what}: {e}") from None


def numeric_column(table: pa.Table, name: str, path: Path, dtype: type = np.float64) -> NDArray[np.generic]:
    """Column ``name`` as a numpy array of ``dtype``; nulls become NaN (floats); ValueError if not numeric."""
    col = table.column(name)
    t = col.type
    if not (pa.types.is_floating(t) or pa.types.is_integer(t)):
        raise ValueError(f"{path}: column {name!r} has type {t}, expected a number")
    if np.issubdtype(dtype, np.integer):
        if col.null_count:
            raise ValueError(f"{path}: column {name!r} has {col.null_count} null values")
        return np.asarray(col.to_numpy(), dtype=dtype)
    arr = (
        col.to_numpy(zero_copy_only=False)
        if col.null_count == 0
        else col.cast(pa.float64()).to_numpy(zero_copy_only=False)
    )
    return np.asarray(arr, dtype=dtype)


def string_column(table: pa.Table, name: str, path: Path) -> NDArray[np.str_]:
    col = table.column(name)
    if not (
        pa.types.is_string(col.type) or pa.types.is_large_string(col.type) or pa.types.is_dictionary(col.type)
    ):
        raise ValueError(f"{path}: column {name!r} has type {col.type}, expected a string")
    if col.null_count:
        raise ValueError(f"{path}: column {name!r} has {col.null_count} null values")
    if pa.types.is_dictionary(col.type):
        col = col.cast(pa.string())
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=str)


def _require_finite(values: NDArray[np.floating], name: str, path: Path) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise ValueError(
            f"{path}: column {name!r} has a non-finite value at row {row} ({int(bad.sum())} in all)"
        )


# ---------------------------------------------------------------------------------------------------- sweeps
def read_sweep(
    path: Path | str, channels: tuple[str, ...] = DEFAULT_CHANNELS, *, allow_empty: bool = False
) -> NDArray[np.float32]:
    """One LiDAR sweep as (N, len(channels)) float32; ``channels`` must start with x, y, z.

    Points with a non-finite value in any requested channel are dropped (count logged at WARNING). A sweep
    with no points left raises ValueError unless ``allow_empty`` (then a (0, C) array is returned).
    """
    path = Path(path)
    if tuple(channels[:3]) != ("x", "y", "z"):
        raise ValueError(f"channels must start with x, y, z, got {channels}")
    table = read_feather(path, channels, "AV2 lidar sweep")
    cols = [numeric_column(table, name, path, np.float32) for name in channels]
    points = np.stack(cols, axis=1) if cols else np.zeros((0, len(channels)), np.float32)
    points = points.reshape(-1, len(channels))
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        logger.warning(
            "%s: dropped %d of %d points with non-finite %s",
            path,
            int((~finite).sum()),
            len(points),
            "/".join(channels),
        )
        points = points[finite]
    if len(points) == 0 and not allow_empty:
        raise ValueError(
            f"{path}: the sweep has no points (column 'x' is empty after dropping non-finite rows)"
        )
    return np.ascontiguousarray(points, dtype=np.float32)


def sweep_timestamps(log_dir: Path | str) -> NDArray[np.int64]:
    """(T,) int64 sorted timestamps of the sweeps in ``{log_dir}/sensors/lidar``."""
    lidar = Path(log_dir) / LIDAR_DIR
    if not lidar.is_dir():
        raise FileNotFoundError(f"AV2 lidar directory not found: {lidar}")
    stamps = []
    for f in lidar.glob("*.feather"):
        if not f.stem.isdigit():
            raise ValueError(f"{f}: sweep file name must be the integer timestamp_ns, got {f.stem!r}")
        stamps.append(int(f.stem))
    return np.sort(np.asarray(stamps, dtype=np.int64))


# ----------------------------------------------------------------------------------------------------- poses
def read_poses(path: Path | str) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """``city_SE3_egovehicle.feather`` -> (timestamps (T,) int64 sorted, city_T_ego (T, 4, 4) float64)."""
    path = Path(path)
    table = read_feather(path, ("timestamp_ns", *_POSE_FLOAT_COLUMNS), "AV2 ego pose")
    ts = numeric_column(table, "timestamp_ns", path, np.int64).astype(np.int64)
    vals = {c: numeric_column(table, c, path).astype(np.float64) for c in _POSE_FLOAT_COLUMNS}
    for c, v in vals.items():
        _require_finite(v, c, path)
    quat = np.stack([vals["qw"], vals["qx"], vals["qy"], vals["qz"]], axis=1)
    norm = np.linalg.norm(quat, axis=1)
    if (norm < 1e-6).any():
        raise ValueError(f"{path}: quaternion qw/qx/qy/qz is zero at row {int(np.argmax(norm < 1e-6))}")
    poses = np.tile(np.eye(4), (len(ts), 1, 1))
    poses[:, :3, :3] = quat_to_rotation(quat)
    poses[:, :3, 3] = np.stack([vals["tx_m"], vals["ty_m"], vals["tz_m"]], axis=1)
    order = np.argsort(ts, kind="stable")
    return ts[order], poses[order]


def poses_at(
    timestamps_ns: NDArray[np.int64], pose_ts: NDArray[np.int64], poses: NDArray[np.float64], path: Path
) -> NDArray[np.float64]:
    """(T, 4, 4) poses at exactly the sweep timestamps (AV2 logs a pose at every sweep time)."""
    idx = np.searchsorted(pose_ts, timestamps_ns)
    idx_c = np.clip(idx, 0, max(len(pose_ts) - 1, 0))
    ok = (
        (idx < len(pose_ts)) & (pose_ts[idx_c] == timestamps_ns) if len(pose_ts) else np.zeros(len(idx), bool)
    )
    if not ok.all():
        missing = int(timestamps_ns[np.argmin(ok)])
        raise ValueError(
            f"{path}: no pose at sweep timestamp_ns {missing} ({int((~ok).sum())} sweeps lack one)"
        )
    return poses[idx_c]


# ----------------------------------------------------------------------------------------------- annotations
@dataclass(frozen=True)
class AV2Annotations:
    """All boxes of a log, sorted by timestamp.

    timestamps_ns (M,) int64; boxes (M, 7) in the ego frame at their timestamp; categories / track_ids (M,)
    str; num_interior_pts (M,) int64 (-1 when the file has no such column).
    """

    timestamps_ns: NDArray[np.int64]
    boxes: Boxes3D
    categories: NDArray[np.str_]
    track_ids: NDArray[np.str_]
    num_interior_pts: NDArray[np.int64]

    def __len__(self) -> int:
        return int(len(self.timestamps_ns))

    def rows_at(self, timestamp_ns: int) -> slice:
        lo = int(np.searchsorted(self.timestamps_ns, timestamp_ns, side="left"))
        hi = int(np.searchsorted(self.timestamps_ns, timestamp_ns, side="right"))
        return slice(lo, hi)

    @staticmethod
    def empty() -> AV2Annotations:
        return AV2Annotations(
            np.zeros(0, np.int64),
            Boxes3D.empty(),
            np.zeros(0, str),
            np.zeros(0, str),
            np.zeros(0, np.int64),
        )


def read_annotations(path: Path | str) -> AV2Annotations:
    """``annotations.feather`` -> :class:`AV2Annotations`; ValueError naming the file/column on bad values."""
    path = Path(path)
    required = ("timestamp_ns", "track_uuid", "category", *_BOX_FLOAT_COLUMNS)
    table = read_feather(path, required, "AV2 annotations", optional=("num_interior_pts",))
    ts = numeric_column(table, "timestamp_ns", path, np.int64).astype(np.int64)
    vals = {c: numeric_column(table, c, path).astype(np.float64) for c in _BOX_FLOAT_COLUMNS}
    for c, v in vals.items():
        _require_finite(v, c, path)
    for c in ("length_m", "width_m", "height_m"):
        if (vals[c] < 0).any():
            raise ValueError(f"{path}: column {c!r} is negative at row {int(np.argmax(vals[c] < 0))}")
    quat = np.stack([vals["qw"], vals["qx"], vals["qy"], vals["qz"]], axis=1)
    boxes = Boxes3D.from_av2(
        np.stack([vals["tx_m"], vals["ty_m"], vals["tz_m"]], axis=1),
        np.stack([vals["length_m"], vals["width_m"], vals["height_m"]], axis=1),
        quat,
    )
    categories = string_column(table, "category", path)
    tracks = string_column(table, "track_uuid", path)
    if "num_interior_pts" in table.column_names:
        counts = numeric_column(table, "num_interior_pts", path, np.int64).astype(np.int64)
    else:
        counts = np.full(len(ts), -1, dtype=np.int64)
    order = np.argsort(ts, kind="stable")
    return AV2Annotations(ts[order], boxes[order], categories[order], tracks[order], counts[order])


def box_velocities(
    ann: AV2Annotations, pose_ts: NDArray[np.int64], poses: NDArray[np.float64], pose_path: Path
) -> NDArray[np.float64]:
    """(M, 2) vx, vy in m/s of every annotation row, in the ego frame at the row's timestamp.

    Each track's centre is moved to the city frame with the ego pose at its timestamp and differentiated:
    central differences inside a track, one-sided at its ends, zero for a track seen once. AV2 does not store
    velocity; this is the usual finite-difference estimate (10 Hz annotations).
    """
    m = len(ann)
    if m == 0:
        return np.zeros((0, 2))
    stamps, inverse = np.unique(ann.timestamps_ns, return_inverse=True)
    city_T_ego = poses_at(stamps, pose_ts, poses, pose_path)[inverse]  # (M, 4, 4)
    centre = np.einsum("mij,mj->mi", city_T_ego[:, :3, :3], ann.boxes.center) + city_T_ego[:, :3, 3]
    order = np.lexsort((ann.timestamps_ns, ann.track_ids))
    tracks = ann.track_ids[order]
    same_prev = np.r_[False, tracks[1:] == tracks[:-1]]
    same_next = np.r_[tracks[:-1] == tracks[1:], False]
    k = np.arange(m)
    prev = order[np.where(same_prev, k - 1, k)]
    nxt = order[np.where(same_next, k + 1, k)]
    dt = (ann.timestamps_ns[nxt] - ann.timestamps_ns[prev]).astype(np.float64) * 1e-9
    v_city = np.zeros((m, 3))
    moving = dt > 0
    v_city[moving] = (centre[nxt[moving]] - centre[prev[moving]]) / dt[moving, None]
    v = np.zeros((m, 3))
    v[order] = v_city
    # Into the ego frame at each row's own timestamp: R^T v.
    v_ego = np.einsum("mji,mj->mi", city_T_ego[:, :3, :3], v)
    return v_ego[:, :2]


# ------------------------------------------------------------------------------------------------------ logs
def is_av2_log(path: Path | str) -> bool:
    """True when ``path`` is one AV2 log directory (it has ``sensors/lidar``)."""
    return (Path(path) / LIDAR_DIR).is_dir()


def list_av2_logs(path: Path | str) -> list[Path]:
    """AV2 log directories under ``path``: the log itself, a split directory, or a root with splits."""
    path = Path(path)
    if is_av2_log(path):
        return [path]
    if not path.is_dir():
        return []
    logs = [p for p in sorted(path.iterdir()) if is_av2_log(p)]
    if logs:
        return logs
    return [
        log
        for split in sorted(path.iterdir())
        if split.is_dir()
        for log in sorted(split.iterdir())
        if is_av2_log(log)
    ]


def is_av2_root(path: Path | str) -> bool:
    """True when ``path`` holds at least one AV2 log (itself, a split directory, or a root with splits)."""
    return bool(list_av2_logs(path))


class _LazyAnnotations:
    """Reads ``annotations.feather`` on first use, so opening many logs (``fsd info``) stays cheap."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._value: AV2Annotations | None = None

    def get(self) -> AV2Annotations:
        if self._value is None:
            if self.path.is_file():
                self._value = read_annotations(self.path)
            else:
                logger.debug("%s absent: sweeps of this log are unlabelled", self.path)
                self._value = AV2Annotations.empty()
        return self._value


def open_av2_log(
    log_dir: Path | str,
    channels: tuple[str, ...] = DEFAULT_CHANNELS,
    *,
    allow_empty: bool = False,
    with_velocity: bool = False,
) -> Sequence:
    """An AV2 log as a lazily loaded :class:`Sequence` of :class:`Frame`s.

    ``channels``: point columns to read, starting with x, y, z (add ``laser_number`` / ``offset_ns`` if
    needed); all become float32. Frames carry boxes, categories, track ids and ``num_interior_pts`` at their
    timestamp. ``with_velocity``: boxes are (M, 9) with vx, vy from :func:`box_velocities`.
    """
    log_dir = Path(log_dir)
    if not log_dir.is_dir():
        raise FileNotFoundError(f"AV2 log directory not found: {log_dir}")
    stamps = sweep_timestamps(log_dir)
    pose_path = log_dir / POSES_FILE
    pose_ts, all_poses = read_poses(pose_path)
    poses = poses_at(stamps, pose_ts, all_poses, pose_path)
    annotations = _LazyAnnotations(log_dir / ANNOTATIONS_FILE)
    velocities: list[NDArray[np.float64]] = []  # computed once, on first access
    log_id = log_dir.name
    channels = tuple(channels)

    def load(timestamp_ns: int) -> Frame:
        i = int(np.searchsorted(stamps, timestamp_ns))
        if i >= len(stamps) or stamps[i] != timestamp_ns:
            raise KeyError(f"log {log_id} has no sweep at timestamp_ns {timestamp_ns}")
        points = read_sweep(
            log_dir / LIDAR_DIR / f"{timestamp_ns}.feather", channels, allow_empty=allow_empty
        )
        ann = annotations.get()
        rows = ann.rows_at(timestamp_ns)
        boxes = ann.boxes[rows]
        if with_velocity:
            if not velocities:
                velocities.append(box_velocities(ann, pose_ts, all_poses, pose_path))
            boxes = boxes.with_velocity(velocities[0][rows])
        return Frame(
            points=points,
            timestamp_ns=int(timestamp_ns),
            city_T_ego=poses[i],
            channels=channels,
            boxes=boxes,
            class_names=ann.categories[rows],
            track_ids=ann.track_ids[rows],
            num_interior_pts=ann.num_interior_pts[rows],
            log_id=log_id,
        )

    return Sequence(log_id=log_id, timestamps_ns=stamps, poses=poses, loader=load)


# ----------------------------------------------------------------------------------------------- predictions
PREDICTION_COLUMNS: tuple[str, ...] = ("log_id", "timestamp_ns", "category", *_BOX_FLOAT_COLUMNS, "score")


@dataclass(frozen=True)
class AV2Predictions:
    """Detections in the AV2 evaluation feather format (one row per box, ego frame at ``timestamp_ns``).

    log_ids / categories (K,) str; timestamps_ns (K,) int64; boxes (K, 7) internal convention; scores (K,).
    """

    log_ids: NDArray[np.str_]
    timestamps_ns: NDArray[np.int64]
    boxes: Boxes3D
    categories: NDArray[np.str_]
    scores: NDArray[np.float64]

    def __len__(self) -> int:
        return int(len(self.scores))

    def select(self, log_id: str | None = None, timestamp_ns: int | None = None) -> AV2Predictions:
        """The rows of one log and/or one sweep."""
        keep = np.ones(len(self), dtype=bool)
        if log_id is not None:
            keep &= self.log_ids == log_id
        if timestamp_ns is not None:
            keep &= self.timestamps_ns == timestamp_ns
        return AV2Predictions(
            self.log_ids[keep], self.timestamps_ns[keep], self.boxes[keep], self.categories[keep],
            self.scores[keep],
        )  # fmt: skip


def read_predictions(path: Path | str) -> AV2Predictions:
    """An AV2 predictions feather (columns :data:`PREDICTION_COLUMNS`); errors name the file and column."""
    path = Path(path)
    table = read_feather(path, PREDICTION_COLUMNS, "AV2 predictions")
    vals = {c: numeric_column(table, c, path).astype(np.float64) for c in (*_BOX_FLOAT_COLUMNS, "score")}
    for c, v in vals.items():
        _require_finite(v, c, path)
    boxes = Boxes3D.from_av2(
        np.stack([vals["tx_m"], vals["ty_m"], vals["tz_m"]], axis=1),
        np.stack([vals["length_m"], vals["width_m"], vals["height_m"]], axis=1),
        np.stack([vals["qw"], vals["qx"], vals["qy"], vals["qz"]], axis=1),
    )
    return AV2Predictions(
        log_ids=string_column(table, "log_id", path),
        timestamps_ns=numeric_column(table, "timestamp_ns", path, np.int64).astype(np.int64),
        boxes=boxes,
        categories=string_column(table, "category", path),
        scores=vals["score"],
    )
