"""Validated evaluation tables (the CLI contract) and converters from ``Frame`` / ``Detections``.

Waymo tables (parquet): ``frame_id, x, y, z, length, width, height, heading, type``; ground truth also
``difficulty, num_points``; predictions also ``score, overlap_with_nlz``. ``type`` is Waymo's ``Label.Type``
(1 vehicle, 2 pedestrian, 3 sign, 4 cyclist).

AV2 tables (feather): ``log_id, timestamp_ns, category, tx_m, ty_m, tz_m, length_m, width_m, height_m, qw, qx,
qy, qz``; ground truth also ``num_interior_pts``; predictions also ``score``.

Every check raises ``ValueError`` / ``KeyError`` naming the source, the column, the row and the value.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather
import pyarrow.parquet as pq
from numpy.typing import NDArray

from fsd.structures.batch import AV2_POSE_COLUMNS, WAYMO_BOX_COLUMNS, Detections
from fsd.structures.classes import (
    AV2_COMPETITION_CATEGORIES,
    AV2_OTHER_CATEGORIES,
    WAYMO_TYPE_BY_NAME,
    WAYMO_TYPES,
)
from fsd.structures.frame import Frame
from fsd.structures.se3 import yaw_to_quat

Kind = Literal["gt", "pred"]

WAYMO_GT_COLUMNS = ("frame_id", *WAYMO_BOX_COLUMNS, "type", "difficulty", "num_points")
WAYMO_PRED_COLUMNS = ("frame_id", *WAYMO_BOX_COLUMNS, "type", "score", "overlap_with_nlz")

AV2_GT_COLUMNS = ("log_id", "timestamp_ns", "category", *AV2_POSE_COLUMNS, "num_interior_pts")
AV2_PRED_COLUMNS = ("log_id", "timestamp_ns", "category", *AV2_POSE_COLUMNS, "score")


def _check_finite(values: NDArray[np.float64], columns: Sequence[str], source: str) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(
            f"{source}: column {columns[col]!r} has a non-finite value {values[row, col]} at row {row}"
        )


def _check_sizes(sizes: NDArray[np.float64], columns: Sequence[str], source: str) -> None:
    bad = sizes < 0
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(
            f"{source}: column {columns[col]!r} has a negative size {sizes[row, col]} at row {row}"
        )


def _to_arrow(table: Any, source: str) -> pa.Table:
    if isinstance(table, pa.Table):
        return table
    if hasattr(table, "to_arrow"):  # polars
        return table.to_arrow()
    if hasattr(table, "columns") and hasattr(table, "to_numpy"):  # pandas, without importing it
        return pa.Table.from_pandas(table, preserve_index=False)
    raise TypeError(f"{source}: expected a pyarrow / pandas / polars table, got {type(table).__name__}")


def _require_columns(table: pa.Table, columns: Sequence[str], source: str) -> None:
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise KeyError(f"{source}: missing column(s) {missing}; has {table.column_names}")


def _column(table: pa.Table, name: str, dtype: type, source: str) -> NDArray[Any]:
    col = table.column(name)
    if col.null_count:
        row = int(np.flatnonzero(np.asarray(col.is_null()))[0])
        raise ValueError(f"{source}: column {name!r} has a null value at row {row}")
    try:
        return np.asarray(col.to_numpy(zero_copy_only=False)).astype(dtype)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{source}: column {name!r} cannot be read as {dtype.__name__}: {e}") from None


@dataclass(frozen=True)
class WaymoTable:
    """Boxes of many frames in Waymo's metric-op layout (vehicle frame, metres, radians).

    frame_id:          (N,) int64.
    boxes:             (N, 7) float64 ``x, y, z, length, width, height, heading``.
    type:              (N,) int64 Waymo ``Label.Type`` in 1..4.
    score:             (N,) float64 predictions only.
    overlap_with_nlz:  (N,) bool predictions only (False when absent).
    difficulty:        (N,) int64 ground truth only: 0 unset, 1 LEVEL_1, 2 LEVEL_2.
    num_points:        (N,) int64 ground truth only: LiDAR points in the box.
    """

    frame_id: NDArray[np.int64]
    boxes: NDArray[np.float64]
    type: NDArray[np.int64]
    score: NDArray[np.float64] | None = None
    overlap_with_nlz: NDArray[np.bool_] | None = None
    difficulty: NDArray[np.int64] | None = None
    num_points: NDArray[np.int64] | None = None
    source: str = "waymo table"

    def __post_init__(self) -> None:
        src = self.source
        boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 7)
        n = len(boxes)
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "frame_id", np.asarray(self.frame_id, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "type", np.asarray(self.type, dtype=np.int64).reshape(-1))
        for name in ("frame_id", "type"):
            if len(getattr(self, name)) != n:
                raise ValueError(
                    f"{src}: column {name!r} has {len(getattr(self, name))} rows, boxes have {n}"
                )
        _check_finite(boxes, WAYMO_BOX_COLUMNS, src)
        _check_sizes(boxes[:, 3:6], WAYMO_BOX_COLUMNS[3:6], src)
        bad = ~np.isin(self.type, list(WAYMO_TYPES))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"{src}: column 'type' has unknown Waymo type {self.type[row]} at row {row} "
                f"(expected 1 vehicle, 2 pedestrian, 3 sign, 4 cyclist)"
            )
        if self.score is not None:
            score = np.asarray(self.score, dtype=np.float64).reshape(-1)
            if len(score) != n:
                raise ValueError(f"{src}: column 'score' has {len(score)} rows, boxes have {n}")
            _check_finite(score[:, None], ("score",), src)
            object.__setattr__(self, "score", score)
            nlz = (
                np.zeros(n, bool)
                if self.overlap_with_nlz is None
                else np.asarray(self.overlap_with_nlz, bool)
            )
            if nlz.shape != (n,):
                raise ValueError(f"{src}: column 'overlap_with_nlz' has shape {nlz.shape}, expected ({n},)")
            object.__setattr__(self, "overlap_with_nlz", nlz)
        for name in ("difficulty", "num_points"):
            arr = getattr(self, name)
            if arr is None:
                continue
            arr = np.asarray(arr, dtype=np.int64).reshape(-1)
            if len(arr) != n:
                raise ValueError(f"{src}: column {name!r} has {len(arr)} rows, boxes have {n}")
            object.__setattr__(self, name, arr)
        if self.difficulty is not None:
            bad = ~np.isin(self.difficulty, (0, 1, 2))
            if bad.any():
                row = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"{src}: column 'difficulty' has value {self.difficulty[row]} at row {row} "
                    "(expected 0 unset, 1 LEVEL_1, 2 LEVEL_2)"
                )
        if self.num_points is not None and (self.num_points < 0).any():
            row = int(np.flatnonzero(self.num_points < 0)[0])
            raise ValueError(f"{src}: column 'num_points' is negative ({self.num_points[row]}) at row {row}")

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    @property
    def is_prediction(self) -> bool:
        return self.score is not None

    @staticmethod
    def from_arrow(table: Any, kind: Kind, source: str = "waymo table") -> WaymoTable:
        """Validate a pyarrow / pandas / polars table with the contract's columns (see module docstring)."""
        t = _to_arrow(table, source)
        _require_columns(t, WAYMO_GT_COLUMNS if kind == "gt" else WAYMO_PRED_COLUMNS, source)
        boxes = (
            np.stack([_column(t, c, float, source) for c in WAYMO_BOX_COLUMNS], axis=1)
            if t.num_rows
            else (np.zeros((0, 7)))
        )
        common: dict[str, Any] = dict(
            frame_id=_column(t, "frame_id", np.int64, source),
            boxes=boxes,
            type=_column(t, "type", np.int64, source),
            source=source,
        )
        if kind == "gt":
            return WaymoTable(
                **common,
                difficulty=_column(t, "difficulty", np.int64, source),
                num_points=_column(t, "num_points", np.int64, source),
            )
        return WaymoTable(
            **common,
            score=_column(t, "score", float, source),
            overlap_with_nlz=_column(t, "overlap_with_nlz", bool, source),
        )

    def to_arrow(self) -> pa.Table:
        cols: dict[str, Any] = {"frame_id": self.frame_id}
        cols.update({c: self.boxes[:, i] for i, c in enumerate(WAYMO_BOX_COLUMNS)})
        cols["type"] = self.type
        for name in ("difficulty", "num_points", "score", "overlap_with_nlz"):
            if getattr(self, name) is not None:
                cols[name] = getattr(self, name)
        return pa.table(cols)


@dataclass(frozen=True)
class Av2Table:
    """Cuboids of many sweeps in AV2's evaluation layout (ego frame of each sweep, metres).

    log_id (N,) str; timestamp_ns (N,) int64; category (N,) str; translation (N, 3) ``tx_m, ty_m, tz_m``;
    dims (N, 3) ``length_m, width_m, height_m``; quat_wxyz (N, 4) ``qw, qx, qy, qz``;
    score (N,) float64 predictions only; num_interior_pts (N,) int64 ground truth only.
    """

    log_id: NDArray[np.str_]
    timestamp_ns: NDArray[np.int64]
    category: NDArray[np.str_]
    translation: NDArray[np.float64]
    dims: NDArray[np.float64]
    quat_wxyz: NDArray[np.float64]
    score: NDArray[np.float64] | None = None
    num_interior_pts: NDArray[np.int64] | None = None
    source: str = "av2 table"

    def __post_init__(self) -> None:
        src = self.source
        trans = np.asarray(self.translation, dtype=np.float64).reshape(-1, 3)
        n = len(trans)
        arrays: dict[str, Any] = {
            "log_id": np.asarray(self.log_id, dtype=str).reshape(-1),
            "timestamp_ns": np.asarray(self.timestamp_ns, dtype=np.int64).reshape(-1),
            "category": np.asarray(self.category, dtype=str).reshape(-1),
            "translation": trans,
            "dims": np.asarray(self.dims, dtype=np.float64).reshape(-1, 3),
            "quat_wxyz": np.asarray(self.quat_wxyz, dtype=np.float64).reshape(-1, 4),
        }
        for name, arr in arrays.items():
            if len(arr) != n:
                raise ValueError(f"{src}: column {name!r} has {len(arr)} rows, expected {n}")
            object.__setattr__(self, name, arr)
        pose = np.concatenate([self.translation, self.dims, self.quat_wxyz], axis=1)
        _check_finite(pose, AV2_POSE_COLUMNS, src)
        _check_sizes(self.dims, AV2_POSE_COLUMNS[3:6], src)
        known = np.isin(self.category, AV2_COMPETITION_CATEGORIES + AV2_OTHER_CATEGORIES)
        if not known.all():
            row = int(np.flatnonzero(~known)[0])
            raise ValueError(
                f"{src}: column 'category' has unknown AV2 category {self.category[row]!r} at row {row}"
            )
        if self.score is not None:
            score = np.asarray(self.score, dtype=np.float64).reshape(-1)
            if len(score) != n:
                raise ValueError(f"{src}: column 'score' has {len(score)} rows, expected {n}")
            _check_finite(score[:, None], ("score",), src)
            object.__setattr__(self, "score", score)
        if self.num_interior_pts is not None:
            pts = np.asarray(self.num_interior_pts, dtype=np.int64).reshape(-1)
            if len(pts) != n:
                raise ValueError(f"{src}: column 'num_interior_pts' has {len(pts)} rows, expected {n}")
            object.__setattr__(self, "num_interior_pts", pts)

    def __len__(self) -> int:
        return int(self.translation.shape[0])

    @staticmethod
    def from_arrow(table: Any, kind: Kind, source: str = "av2 table") -> Av2Table:
        t = _to_arrow(table, source)
        _require_columns(t, AV2_GT_COLUMNS if kind == "gt" else AV2_PRED_COLUMNS, source)

        def stack(cols: Sequence[str]) -> NDArray[np.float64]:
            return (
                np.stack([_column(t, c, float, source) for c in cols], axis=1)
                if t.num_rows
                else np.zeros((0, len(cols)))
            )

        common: dict[str, Any] = dict(
            log_id=_column(t, "log_id", str, source),
            timestamp_ns=_column(t, "timestamp_ns", np.int64, source),
            category=_column(t, "category", str, source),
            translation=stack(AV2_POSE_COLUMNS[0:3]),
            dims=stack(AV2_POSE_COLUMNS[3:6]),
            quat_wxyz=stack(AV2_POSE_COLUMNS[6:10]),
            source=source,
        )
        if kind == "gt":
            return Av2Table(**common, num_interior_pts=_column(t, "num_interior_pts", np.int64, source))
        return Av2Table(**common, score=_column(t, "score", float, source))

    def to_arrow(self) -> pa.Table:
        cols: dict[str, Any] = {
            "log_id": self.log_id,
            "timestamp_ns": self.timestamp_ns,
            "category": self.category,
        }
        pose = np.concatenate([self.translation, self.dims, self.quat_wxyz], axis=1)
        cols.update({c: pose[:, i] for i, c in enumerate(AV2_POSE_COLUMNS)})
        if self.score is not None:
            cols["score"] = self.score
        if self.num_interior_pts is not None:
            cols["num_interior_pts"] = self.num_interior_pts
        return pa.table(cols)


def _read(path: str | Path) -> pa.Table:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such table: {p}")
    if p.suffix in (".parquet", ".pq"):
        read, what = pq.read_table, "parquet"
    elif p.suffix in (".feather", ".arrow", ".ipc"):
        read, what = feather.read_table, "feather"
    else:
        raise ValueError(f"{p}: unknown table format {p.suffix!r} (expected .parquet or .feather)")
    try:
        return read(p)
    except (pa.ArrowException, OSError) as e:  # truncated or foreign bytes: name the file
        raise ValueError(f"{p}: cannot be read as {what} ({e})") from None


def read_waymo_table(path: str | Path, kind: Kind) -> WaymoTable:
    """Read and validate a Waymo ground-truth (``kind="gt"``) or prediction table (parquet or feather)."""
    return WaymoTable.from_arrow(_read(path), kind, source=str(path))


def read_av2_table(path: str | Path, kind: Kind) -> Av2Table:
    """Read and validate an AV2 ground-truth (``kind="gt"``) or prediction table (feather or parquet)."""
    return Av2Table.from_arrow(_read(path), kind, source=str(path))


def _waymo_type(name: str, mapping: Mapping[str, int] | None) -> int:
    table = dict(WAYMO_TYPE_BY_NAME, **(mapping or {}))
    t = table.get(name, table.get(name.upper()))
    if t is None:
        raise ValueError(
            f"class name {name!r} has no Waymo type; pass class_to_type (known: {sorted(table)})"
        )
    return int(t)


def waymo_tables_from_frames(
    frames: Sequence[Frame],
    detections: Sequence[Detections],
    class_to_type: Mapping[str, int] | None = None,
) -> tuple[WaymoTable, WaymoTable]:
    """Ground-truth and prediction tables from frames (GT) and detections; frame_id = index in ``frames``.

    GT difficulty comes from ``Frame.difficulty`` (0 when absent), num_points from ``Frame.num_interior_pts``
    (-1 = unknown is stored as 6 so that the points rule makes it LEVEL_1 and it is not dropped).
    """
    if len(frames) != len(detections):
        raise ValueError(f"{len(frames)} frames but {len(detections)} detection sets")
    g_fid, g_box, g_type, g_diff, g_pts = [], [], [], [], []
    p_fid, p_box, p_type, p_score = [], [], [], []
    for i, (f, d) in enumerate(zip(frames, detections)):
        m = len(f.boxes)
        g_fid.append(np.full(m, i, np.int64))
        g_box.append(f.boxes.tensor[:, :7])
        g_type.append(np.array([_waymo_type(n, class_to_type) for n in f.class_names], np.int64))
        g_diff.append(np.zeros(m, np.int64) if f.difficulty is None else f.difficulty)
        pts = f.num_interior_pts.copy()
        pts[pts < 0] = 6
        g_pts.append(pts)
        k = len(d)
        p_fid.append(np.full(k, i, np.int64))
        p_box.append(d.boxes.detach().cpu().double().numpy()[:, :7].reshape(k, 7))
        p_type.append(np.array([_waymo_type(n, class_to_type) for n in d.names()], np.int64))
        p_score.append(d.scores.detach().cpu().double().numpy().reshape(k))

    def cat(parts: list[NDArray[Any]], shape: tuple[int, ...], dtype: Any) -> NDArray[Any]:
        return np.concatenate(parts) if parts else np.zeros(shape, dtype)

    gt = WaymoTable(
        cat(g_fid, (0,), np.int64),
        cat(g_box, (0, 7), float),
        cat(g_type, (0,), np.int64),
        difficulty=cat(g_diff, (0,), np.int64),
        num_points=cat(g_pts, (0,), np.int64),
        source="frames",
    )
    pred = WaymoTable(
        cat(p_fid, (0,), np.int64),
        cat(p_box, (0, 7), float),
        cat(p_type, (0,), np.int64),
        score=cat(p_score, (0,), float),
        source="detections",
    )
    return gt, pred


def av2_tables_from_frames(
    frames: Sequence[Frame], detections: Sequence[Detections]
) -> tuple[Av2Table, Av2Table]:
    """AV2 ground-truth and prediction tables from frames and detections (class names: AV2 categories).

    ``num_interior_pts`` of -1 (unknown) is written as 1 so that the box is evaluated.
    """
    if len(frames) != len(detections):
        raise ValueError(f"{len(frames)} frames but {len(detections)} detection sets")
    rows: dict[str, list[Any]] = {
        k: []
        for k in ("g_log", "g_ts", "g_cat", "g_box", "g_pts", "p_log", "p_ts", "p_cat", "p_box", "p_score")
    }
    for f, d in zip(frames, detections):
        m, k = len(f.boxes), len(d)
        rows["g_log"] += [f.log_id] * m
        rows["g_ts"] += [f.timestamp_ns] * m
        rows["g_cat"] += list(f.class_names)
        rows["g_box"].append(f.boxes.tensor[:, :7])
        pts = f.num_interior_pts.copy()
        pts[pts < 0] = 1
        rows["g_pts"].append(pts)
        rows["p_log"] += [f.log_id] * k
        rows["p_ts"] += [f.timestamp_ns] * k
        rows["p_cat"] += list(d.names())
        rows["p_box"].append(d.boxes.detach().cpu().double().numpy()[:, :7].reshape(k, 7))
        rows["p_score"].append(d.scores.detach().cpu().double().numpy().reshape(k))

    def table(prefix: str, **extra: Any) -> Av2Table:
        boxes = np.concatenate(rows[f"{prefix}_box"]) if rows[f"{prefix}_box"] else np.zeros((0, 7))
        return Av2Table(
            np.array(rows[f"{prefix}_log"], dtype=str),
            np.array(rows[f"{prefix}_ts"], np.int64),
            np.array(rows[f"{prefix}_cat"], dtype=str),
            boxes[:, :3],
            boxes[:, 3:6],
            yaw_to_quat(boxes[:, 6]),
            source="frames" if prefix == "g" else "detections",
            **extra,
        )

    gt = table(
        "g", num_interior_pts=np.concatenate(rows["g_pts"]) if rows["g_pts"] else np.zeros(0, np.int64)
    )
    pred = table("p", score=np.concatenate(rows["p_score"]) if rows["p_score"] else np.zeros(0))
    return gt, pred
