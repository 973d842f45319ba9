"""Reader of Waymo Open Dataset v2 parquet segments into :class:`Frame` / :class:`Sequence`.

A segment is the set of files ``{split_dir}/{component}/{segment}.parquet``. Small components (calibration,
vehicle pose, boxes, stats) are read once when the segment is opened; the lidar and per-pixel pose
components are indexed by their key columns and read one frame at a time.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from fsd.data.waymo import schema as S
from fsd.data.waymo.range_image import range_image_to_points, row_inclinations
from fsd.structures.boxes import Boxes3D
from fsd.structures.frame import Frame, Sequence

log = logging.getLogger(__name__)

#: Point channels after x, y, z that a reader can produce: intensity, elongation (raw range-image values),
#: nlz (1.0
#: inside a no-label zone, else 0.0), laser (LaserName 1..5), return (0 first, 1 second).
ALL_CHANNELS = ("intensity", "elongation", "nlz", "laser", "return")


@dataclass(frozen=True)
class LidarCalibration:
    """One lidar's calibration.

    extrinsic:          (4, 4) float64 vehicle_from_sensor.
    inclination_min/max: radians, the beam inclination range.
    inclination_values: (H,) float64 ascending listed beam inclinations (TOP), or None (uniform between
    min/max).
    """

    laser_name: int
    extrinsic: NDArray[np.float64]
    inclination_min: float
    inclination_max: float
    inclination_values: NDArray[np.float64] | None = None

    def row_inclinations(self, height: int) -> NDArray[np.float64]:
        """(height,) inclination of each range-image row, row 0 first."""
        return row_inclinations(height, self.inclination_values, self.inclination_min, self.inclination_max)


@dataclass(frozen=True)
class LaserImages:
    """One lidar's images in one frame: returns (H, W, 4) float32 (second may be None), pixel pose (H, W,
    6)."""

    laser_name: int
    returns: tuple[NDArray[np.float32], NDArray[np.float32] | None]
    pixel_pose: NDArray[np.float32] | None


def _laser_name(laser: int) -> str:
    return S.LASER_NAMES.get(laser, str(laser))


def component_path(split_dir: Path, component: str, segment: str) -> Path:
    return Path(split_dir) / component / f"{segment}.parquet"


def _flat_values(column: pa.ChunkedArray | pa.Array, row: int, dtype: type) -> NDArray[Any]:
    cell = column[row]
    if not cell.is_valid:
        return np.zeros(0, dtype=dtype)
    return np.asarray(cell.values.to_numpy(zero_copy_only=False), dtype=dtype)


def _cell(column: pa.ChunkedArray | pa.Array, row: int) -> object:
    return column[row].as_py()


class WaymoSegment:
    """One v2 segment, opened lazily.

    split_dir: the ``{root}/{split}`` folder; segment: ``segment_context_name``.
    channels:  point channels after x, y, z, a subset of :data:`ALL_CHANNELS` in any order.
    lasers:    LaserName values to convert (default all five); returns: which returns (1, 2).
    class_names: "short" (Vehicle / Pedestrian / Sign / Cyclist / Unknown) or "proto" (TYPE_VEHICLE, ...).
    require_labels: whether ``lidar_box`` must exist (default: yes unless the split folder is named
    ``test*``).
    """

    def __init__(
        self,
        split_dir: str | Path,
        segment: str,
        channels: tuple[str, ...] = ALL_CHANNELS,
        lasers: tuple[int, ...] = (1, 2, 3, 4, 5),
        returns: tuple[int, ...] = (1, 2),
        class_names: str = "short",
        require_labels: bool | None = None,
    ) -> None:
        self.split_dir = Path(split_dir)
        self.name = segment
        self._seg = f"Waymo segment {segment}: "  # prefix of every error message
        unknown = [c for c in channels if c not in ALL_CHANNELS]
        if unknown:
            raise ValueError(f"unknown Waymo point channels {unknown}; choose from {ALL_CHANNELS}")
        if class_names not in ("short", "proto"):
            raise ValueError(f"class_names must be 'short' or 'proto', got {class_names!r}")
        bad_lasers = [x for x in lasers if int(x) not in S.LASER_NAMES]
        if bad_lasers:
            raise ValueError(f"unknown LaserName values {bad_lasers}; Waymo lidars are {S.LASER_NAMES}")
        bad_returns = [r for r in returns if r not in (1, 2)]
        if bad_returns:
            raise ValueError(f"returns must be 1 and/or 2, got {returns}")
        self.channels = tuple(channels)
        self.lasers = tuple(int(x) for x in lasers)
        self.returns = tuple(returns)
        self._names = S.CLASS_NAMES if class_names == "short" else S.TYPE_NAMES
        if require_labels is None:
            require_labels = not self.split_dir.name.lower().startswith("test")

        self.calibrations = self._read_calibrations()
        self.timestamps_micros, self.poses = self._read_vehicle_poses()
        self._files: dict[str, pq.ParquetFile] = {}
        self._files_pid = os.getpid()
        self._lidar_rows = self._index_frames(S.LIDAR)
        self._pose_rows = self._index_frames(S.LIDAR_POSE)
        self._check_lidar_timestamps()
        self._boxes = self._read_boxes(require_labels)
        self.stats = self._read_stats()

    # --- opening -------------------------------------------------------------------------------------------
    def _path(self, component: str, required: bool = True) -> Path | None:
        path = component_path(self.split_dir, component, self.name)
        if not path.is_file():
            if required:
                raise FileNotFoundError(f"{self._seg}component {component!r} is missing (expected {path})")
            return None
        return path

    def _read_table(self, component: str, columns: list[str], required: bool = True) -> pa.Table | None:
        path = self._path(component, required)
        if path is None:
            return None
        names = pq.read_schema(path).names
        missing = [c for c in columns if c not in names]
        if missing:
            raise KeyError(f"{self._seg}component {component!r} ({path}) lacks columns {missing}")
        table = pq.read_table(path, columns=columns)
        seg = table.column(S.KEY_SEGMENT).to_numpy(zero_copy_only=False)
        wrong = seg[seg != self.name]
        if wrong.size:
            raise ValueError(f"{self._seg}component {component!r} has rows of segment {wrong[0]!r} ({path})")
        return table

    def _read_calibrations(self) -> dict[int, LidarCalibration]:
        cols = [
            S.KEY_SEGMENT,
            S.KEY_LASER,
            S.CALIB_EXTRINSIC,
            S.CALIB_INCL_MIN,
            S.CALIB_INCL_MAX,
            S.CALIB_INCL_VALUES,
        ]
        table = self._read_table(S.LIDAR_CALIBRATION, cols)
        assert table is not None
        out: dict[int, LidarCalibration] = {}
        for i in range(table.num_rows):
            laser = int(_cell(table.column(S.KEY_LASER), i))  # type: ignore[call-overload]
            ext = _flat_values(table.column(S.CALIB_EXTRINSIC), i, np.float64)
            if ext.shape != (16,):
                raise ValueError(
                    f"{self._seg}component 'lidar_calibration', laser {laser}: extrinsic has "
                    f"{ext.size} values, expected 16"
                )
            values = _flat_values(table.column(S.CALIB_INCL_VALUES), i, np.float64)
            out[laser] = LidarCalibration(
                laser_name=laser,
                extrinsic=ext.reshape(4, 4),
                inclination_min=float(_cell(table.column(S.CALIB_INCL_MIN), i)),  # type: ignore[arg-type]
                inclination_max=float(_cell(table.column(S.CALIB_INCL_MAX), i)),  # type: ignore[arg-type]
                inclination_values=values if values.size else None,
            )
        return out

    def _read_vehicle_poses(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        table = self._read_table(S.VEHICLE_POSE, [S.KEY_SEGMENT, S.KEY_TIMESTAMP, S.VEHICLE_POSE_TRANSFORM])
        assert table is not None
        ts = table.column(S.KEY_TIMESTAMP).to_numpy().astype(np.int64)
        flat = table.column(S.VEHICLE_POSE_TRANSFORM).combine_chunks().flatten().to_numpy()
        if flat.size != 16 * len(ts):
            raise ValueError(f"{self._seg}component 'vehicle_pose' has a transform without 16 values")
        poses = flat.reshape(-1, 4, 4).astype(np.float64)
        order = np.argsort(ts, kind="stable")
        ts, poses = ts[order], poses[order]
        dup = ts[1:][np.diff(ts) == 0]
        if dup.size:
            raise ValueError(f"{self._seg}component 'vehicle_pose' repeats timestamp {dup[0]}")
        return ts, poses

    def _file(self, component: str) -> pq.ParquetFile:
        """The open parquet file of a per-frame component, reopened in a forked process (DataLoader workers)
        so that no reader state is shared between processes."""
        if os.getpid() != self._files_pid:
            self._files, self._files_pid = {}, os.getpid()
        if component not in self._files:
            path = self._path(component)
            assert path is not None
            self._files[component] = pq.ParquetFile(path)
        return self._files[component]

    def _index_frames(self, component: str) -> dict[tuple[int, int], int]:
        """Map (timestamp, laser) -> row in a per-frame component's file."""
        f = self._file(component)
        keys = f.read(columns=[S.KEY_SEGMENT, S.KEY_TIMESTAMP, S.KEY_LASER])
        seg = keys.column(S.KEY_SEGMENT).to_numpy(zero_copy_only=False)
        if (seg != self.name).any():
            raise ValueError(
                f"{self._seg}component {component!r} has rows of segment {seg[seg != self.name][0]!r}"
            )
        ts = keys.column(S.KEY_TIMESTAMP).to_numpy().astype(np.int64)
        ln = keys.column(S.KEY_LASER).to_numpy().astype(np.int64)
        largest = max((f.metadata.row_group(g).num_rows for g in range(f.num_row_groups)), default=0)
        if largest > 50:
            log.info(
                "%scomponent %r has row groups of up to %d rows: every frame read decodes a whole group; "
                "fsd.data.waymo.repack.repack_segment rewrites it for fast frame access",
                self._seg,
                component,
                largest,
            )
        rows: dict[tuple[int, int], int] = {}
        for r, (t, laser) in enumerate(zip(ts.tolist(), ln.tolist(), strict=True)):
            if (t, laser) in rows:
                raise ValueError(
                    f"{self._seg}component {component!r}, timestamp {t}: laser {laser} appears twice"
                )
            if laser not in self.calibrations:
                raise ValueError(
                    f"{self._seg}component {component!r}, timestamp {t}: laser {laser} has no "
                    "lidar_calibration row"
                )
            rows[(t, laser)] = r
        return rows

    def _check_lidar_timestamps(self) -> None:
        pose_ts = set(self.timestamps_micros.tolist())
        by_ts: dict[int, set[int]] = {}
        for t, laser in self._lidar_rows:
            by_ts.setdefault(t, set()).add(laser)
        lidar_ts = set(by_ts)
        for t in sorted(lidar_ts ^ pose_ts):
            where, other = ("lidar", "vehicle_pose") if t in lidar_ts else ("vehicle_pose", "lidar")
            raise ValueError(
                f"{self._seg}components disagree on timestamps: {where!r} has timestamp {t}, "
                f"{other!r} does not"
            )
        expected = set(self.calibrations)
        for t in sorted(by_ts):
            if by_ts[t] != expected:
                missing = sorted(expected - by_ts[t])
                raise ValueError(
                    f"{self._seg}component 'lidar', timestamp {t}: lasers {missing} missing "
                    f"(calibrated lasers {sorted(expected)})"
                )
        # Per-pixel poses exist for the TOP lidar only; every lidar row with a pose must match a lidar frame.
        for t, _laser in sorted(self._pose_rows):
            if t not in lidar_ts:
                raise ValueError(
                    f"{self._seg}components disagree on timestamps: 'lidar_pose' has timestamp {t}, "
                    "'lidar' does not"
                )
        if S.TOP in expected:
            for t in sorted(lidar_ts):
                if (t, S.TOP) not in self._pose_rows:
                    raise ValueError(
                        f"{self._seg}components disagree on timestamps: 'lidar' has timestamp {t}, "
                        "'lidar_pose' has no TOP row for it"
                    )

    def _read_boxes(
        self, required: bool
    ) -> dict[int, tuple[Boxes3D, NDArray[np.str_], NDArray[np.str_], NDArray[np.int64], NDArray[np.int64]]]:
        path = self._path(S.LIDAR_BOX, required)
        if path is None:
            return {}
        names = set(pq.read_schema(path).names)
        cols = [
            S.KEY_SEGMENT,
            S.KEY_TIMESTAMP,
            S.KEY_OBJECT,
            *S.BOX_CENTER,
            *S.BOX_SIZE,
            S.BOX_HEADING,
            S.BOX_TYPE,
        ]
        optional = [S.BOX_NUM_POINTS, S.BOX_DIFFICULTY, *S.BOX_SPEED[:2]]
        table = self._read_table(S.LIDAR_BOX, cols + [c for c in optional if c in names])
        assert table is not None

        def num(col: str, fill: float) -> NDArray[np.float64]:
            if col not in table.column_names:
                return np.full(table.num_rows, fill)
            return np.asarray(table.column(col).to_numpy(zero_copy_only=False), dtype=np.float64)

        ts = table.column(S.KEY_TIMESTAMP).to_numpy().astype(np.int64)
        unknown_ts = sorted(set(ts.tolist()) - set(self.timestamps_micros.tolist()))
        if unknown_ts:
            raise ValueError(
                f"{self._seg}components disagree on timestamps: 'lidar_box' has timestamp "
                f"{unknown_ts[0]}, 'lidar' does not"
            )
        cols7 = [num(c, np.nan) for c in (*S.BOX_CENTER, *S.BOX_SIZE, S.BOX_HEADING)]
        has_speed = S.BOX_SPEED[0] in table.column_names
        vel = [np.nan_to_num(num(c, 0.0)) for c in S.BOX_SPEED[:2]] if has_speed else []
        tensor = np.stack(cols7 + vel, axis=1) if table.num_rows else np.zeros((0, 9 if has_speed else 7))
        bad = np.argwhere(~np.isfinite(tensor))
        if bad.size:
            r = int(bad[0, 0])
            raise ValueError(
                f"{self._seg}component 'lidar_box', timestamp {ts[r]}: box "
                f"{table.column(S.KEY_OBJECT)[r].as_py()!r} has a missing or non-finite field"
            )
        types = num(S.BOX_TYPE, 0).astype(np.int64)
        bad_type = types[~np.isin(types, list(S.TYPE_NAMES))]
        if bad_type.size:
            raise ValueError(f"{self._seg}component 'lidar_box' has unknown box type {bad_type[0]}")
        cls = np.array([self._names[int(t)] for t in types], dtype=str)
        ids = np.asarray(table.column(S.KEY_OBJECT).to_numpy(zero_copy_only=False), dtype=str)
        npts = np.nan_to_num(num(S.BOX_NUM_POINTS, -1), nan=-1).astype(np.int64)
        diff = np.nan_to_num(num(S.BOX_DIFFICULTY, 0)).astype(np.int64)
        out = {}
        order = np.argsort(ts, kind="stable")
        uniq, starts = np.unique(ts[order], return_index=True)
        ends = np.append(starts[1:], len(order))
        for t, a, b in zip(uniq.tolist(), starts.tolist(), ends.tolist(), strict=True):
            sel = order[a:b]
            out[t] = (Boxes3D(tensor[sel]), cls[sel], ids[sel], npts[sel], diff[sel])
        return out

    def _read_stats(self) -> dict[int, dict[str, str]]:
        path = self._path(S.STATS, required=False)
        if path is None:
            return {}
        names = set(pq.read_schema(path).names)
        fields = {
            "time_of_day": S.STATS_TIME_OF_DAY,
            "location": S.STATS_LOCATION,
            "weather": S.STATS_WEATHER,
        }
        present = {k: c for k, c in fields.items() if c in names}
        table = self._read_table(S.STATS, [S.KEY_SEGMENT, S.KEY_TIMESTAMP, *present.values()])
        assert table is not None
        ts = table.column(S.KEY_TIMESTAMP).to_numpy().astype(np.int64)
        known = set(self.timestamps_micros.tolist())
        out: dict[int, dict[str, str]] = {}
        for i, t in enumerate(ts.tolist()):
            if t not in known:
                raise ValueError(
                    f"{self._seg}components disagree on timestamps: 'stats' has timestamp {t}, "
                    "'lidar' does not"
                )
            out[t] = {k: str(table.column(c)[i].as_py()) for k, c in present.items()}
        return out

    # --- per frame -----------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(len(self.timestamps_micros))

    def pose(self, timestamp_micros: int) -> NDArray[np.float64]:
        """(4, 4) world_from_vehicle at a frame."""
        i = int(np.searchsorted(self.timestamps_micros, timestamp_micros))
        if i >= len(self) or self.timestamps_micros[i] != timestamp_micros:
            raise KeyError(f"Waymo segment {self.name} has no frame at timestamp {timestamp_micros} (micros)")
        return self.poses[i]

    def _read_rows(
        self, f: pq.ParquetFile, rows: list[int], columns: list[str]
    ) -> tuple[pa.Table, list[int]]:
        """(table, local row indices) for rows (file order) of a parquet file, reading only their row
        groups."""
        sizes = np.array([f.metadata.row_group(g).num_rows for g in range(f.num_row_groups)], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(sizes)])
        r = np.asarray(rows, dtype=np.int64)
        group_of = np.searchsorted(starts, r, side="right") - 1
        groups = np.unique(group_of)
        table = f.read_row_groups(groups.tolist(), columns=columns, use_threads=False)
        local_starts = np.concatenate([[0], np.cumsum(sizes[groups])])
        g_idx = np.searchsorted(groups, group_of)
        return table, (r - starts[groups[g_idx]] + local_starts[g_idx]).tolist()

    def _image(
        self, table: pa.Table, i: int, values: str, shape: str, channels: int, what: str, t: int, laser: int
    ) -> NDArray[np.float32] | None:
        if values not in table.column_names or not table.column(values)[i].is_valid:
            return None
        v = _flat_values(table.column(values), i, np.float32)
        shp = _cell(table.column(shape), i)
        if not isinstance(shp, list) or len(shp) != 3 or shp[2] != channels or int(np.prod(shp)) != v.size:
            raise ValueError(
                f"{self._seg}component {what!r}, timestamp {t}, laser "
                f"{_laser_name(laser)}: {values.rsplit('.', 2)[-2]} has shape {shp} and {v.size} "
                f"values, expected [H, W, {channels}] with H * W * {channels} values"
            )
        return v.reshape(shp)

    def range_images(self, timestamp_micros: int) -> dict[int, LaserImages]:
        """The raw range images (and TOP pixel poses) of a frame, per LaserName, validated."""
        t = int(timestamp_micros)
        self.pose(t)
        lasers = [laser for laser in self.lasers if (t, laser) in self._lidar_rows]
        cols = [S.RI1_VALUES, S.RI1_SHAPE] + ([S.RI2_VALUES, S.RI2_SHAPE] if 2 in self.returns else [])
        present = set(self._file(S.LIDAR).schema_arrow.names)
        lidar, lrows = self._read_rows(
            self._file(S.LIDAR), [self._lidar_rows[(t, x)] for x in lasers], [c for c in cols if c in present]
        )
        pose_lasers = [x for x in lasers if (t, x) in self._pose_rows]
        poses, prows = (
            self._read_rows(
                self._file(S.LIDAR_POSE),
                [self._pose_rows[(t, x)] for x in pose_lasers],
                [S.POSE_VALUES, S.POSE_SHAPE],
            )
            if pose_lasers
            else (None, [])
        )
        out: dict[int, LaserImages] = {}
        for i, laser in zip(lrows, lasers, strict=True):
            r1 = self._image(lidar, i, S.RI1_VALUES, S.RI1_SHAPE, 4, S.LIDAR, t, laser)
            r2 = self._image(lidar, i, S.RI2_VALUES, S.RI2_SHAPE, 4, S.LIDAR, t, laser)
            if r1 is None:
                raise ValueError(
                    f"{self._seg}component 'lidar', timestamp {t}, laser "
                    f"{_laser_name(laser)}: range_image_return1 is empty"
                )
            if r2 is not None and r2.shape != r1.shape:
                raise ValueError(
                    f"{self._seg}component 'lidar', timestamp {t}, laser "
                    f"{_laser_name(laser)}: range_image_return2 has shape {list(r2.shape)}, "
                    f"return 1 has {list(r1.shape)}"
                )
            calib = self.calibrations[laser]
            if calib.inclination_values is not None and len(calib.inclination_values) != r1.shape[0]:
                raise ValueError(
                    f"{self._seg}component 'lidar', timestamp {t}, laser "
                    f"{_laser_name(laser)}: range image has {r1.shape[0]} rows but lidar_calibration "
                    f"lists {len(calib.inclination_values)} beam inclinations"
                )
            pp = None
            if poses is not None and laser in pose_lasers:
                pp = self._image(
                    poses,
                    prows[pose_lasers.index(laser)],
                    S.POSE_VALUES,
                    S.POSE_SHAPE,
                    6,
                    S.LIDAR_POSE,
                    t,
                    laser,
                )
                if pp is not None and pp.shape[:2] != r1.shape[:2]:
                    raise ValueError(
                        f"{self._seg}component 'lidar_pose', timestamp {t}, laser "
                        f"{_laser_name(laser)}: pixel pose image has shape {list(pp.shape)}, range "
                        f"image has {list(r1.shape)}"
                    )
            out[laser] = LaserImages(laser, (r1, r2), pp)
        return out

    def points(self, timestamp_micros: int) -> NDArray[np.float32]:
        """(N, 3 + C) float32 points of a frame in the vehicle frame, channels ``("x", "y", "z") + channels``.

        Order: lasers in ``self.lasers`` order, then returns, then row-major pixels (as the official
        conversion).
        """
        t = int(timestamp_micros)
        frame_pose = self.pose(t)
        parts = []
        for laser, images in self.range_images(t).items():
            calib = self.calibrations[laser]
            incl = calib.row_inclinations(images.returns[0].shape[0])
            for ret in self.returns:
                ri = images.returns[ret - 1]
                if ri is None:
                    continue
                xyz, feats, _, _ = range_image_to_points(
                    ri, calib.extrinsic, incl, images.pixel_pose, frame_pose
                )
                cols = {
                    "intensity": feats[:, 0],
                    "elongation": feats[:, 1],
                    "nlz": (feats[:, 2] > 0).astype(np.float32),
                    "laser": np.full(len(xyz), laser, dtype=np.float32),
                    "return": np.full(len(xyz), ret - 1, dtype=np.float32),
                }
                block = np.empty((len(xyz), 3 + len(self.channels)), dtype=np.float32)
                block[:, :3] = xyz
                for k, name in enumerate(self.channels):
                    block[:, 3 + k] = cols[name]
                parts.append(block)
        if not parts:
            return np.zeros((0, 3 + len(self.channels)), dtype=np.float32)
        return np.concatenate(parts, axis=0)

    def frame(self, timestamp_micros: int) -> Frame:
        """The :class:`Frame` at a timestamp (microseconds): points, world_from_vehicle pose, labels."""
        t = int(timestamp_micros)
        pts = self.points(t)
        labels = self._boxes.get(t)
        common = dict(
            points=pts,
            timestamp_ns=t * 1000,
            city_T_ego=self.pose(t),
            channels=("x", "y", "z", *self.channels),
            log_id=self.name,
        )
        if labels is None:
            return Frame(**common, difficulty=np.zeros(0, dtype=np.int64))  # type: ignore[arg-type]
        boxes, cls, ids, npts, diff = labels
        return Frame(
            **common,  # type: ignore[arg-type]
            boxes=boxes,
            class_names=cls,
            track_ids=ids,
            num_interior_pts=npts,
            difficulty=diff,
        )

    def sequence(self) -> Sequence:
        """A lazy :class:`Sequence` over the segment (timestamps in nanoseconds)."""
        return Sequence(
            log_id=self.name,
            timestamps_ns=self.timestamps_micros * 1000,
            poses=self.poses,
            loader=lambda ts_ns: self.frame(int(ts_ns) // 1000),
        )


# --- discovery ---------------------------------------------------------------------------------------------
def _split_dirs(path: Path) -> list[Path]:
    path = Path(path)
    if (path / S.LIDAR).is_dir() and (path / S.LIDAR_CALIBRATION).is_dir():
        return [path]
    if path.is_dir():
        return sorted(
            p for p in path.iterdir() if (p / S.LIDAR).is_dir() and (p / S.LIDAR_CALIBRATION).is_dir()
        )
    return []


def find_waymo_segments(path: str | Path) -> list[tuple[Path, str]]:
    """(split_dir, segment name) of every segment under a v2 root, a split folder, or one lidar parquet
    file."""
    p = Path(path)
    if p.is_file() and p.suffix == ".parquet" and p.parent.name in S.COMPONENTS:
        return [(p.parent.parent, p.stem)]
    out = []
    for split in _split_dirs(p):
        out += [(split, f.stem) for f in sorted((split / S.LIDAR).glob("*.parquet"))]
    return out


def is_waymo_root(path: str | Path) -> bool:
    """Whether ``path`` is a v2 root (``{root}/{split}/lidar/*.parquet``), a split folder, or a lidar segment
    file."""
    return len(find_waymo_segments(path)) > 0


def open_waymo_segment(split_dir: str | Path, segment: str, **options: object) -> Sequence:
    """A lazy :class:`Sequence` of one segment; ``options`` are those of :class:`WaymoSegment`."""
    return WaymoSegment(split_dir, segment, **options).sequence()  # type: ignore[arg-type]


def open_waymo_sequences(path: str | Path, **options: object) -> list[Sequence]:
    """Every segment under ``path`` (see :func:`find_waymo_segments`) as lazy sequences."""
    found = find_waymo_segments(path)
    if not found:
        raise FileNotFoundError(
            f"no Waymo v2 segments under {path} (expected {{split}}/lidar/{{segment}}.parquet)"
        )
    return [open_waymo_segment(split, seg, **options) for split, seg in found]
