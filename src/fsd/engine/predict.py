"""Prediction files in the formats of ``fsd metrics``: Waymo parquet and AV2 feather.

Waymo (parquet): ``frame_id, x, y, z, length, width, height, heading, type, score, overlap_with_nlz`` with
frame_id the sample's index in the split order (the ground-truth table written alongside uses the same ids).
AV2 (feather): ``log_id, timestamp_ns, category, tx_m, ty_m, tz_m, length_m, width_m, height_m, qw, qx, qy,
qz, score``.
Waymo submission (``.bin``): a serialized ``metrics_pb2.Objects`` (context name = log id, timestamp in
microseconds) through :func:`fsd.data.waymo.submission.write_waymo_submission`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow.feather as feather
import pyarrow.parquet as pq

from fsd.atomic import atomic_path
from fsd.engine.evaluate import rename_classes
from fsd.structures import Detections, Frame
from fsd.structures.classes import WAYMO_TYPE_BY_NAME, av2_name, waymo_name

Format = Literal["waymo", "av2", "waymo-submission"]


def format_from_path(path: str | Path, fmt: str | None = None) -> Format:
    """``fmt`` when given, else from the extension: .parquet -> waymo, .feather -> av2, .bin -> submission."""
    if fmt is not None:
        if fmt not in ("waymo", "av2", "waymo-submission"):
            raise ValueError(f"--format must be waymo, av2 or waymo-submission, got {fmt!r}")
        return fmt  # type: ignore[return-value]
    suffix = Path(path).suffix
    if suffix in (".parquet", ".pq"):
        return "waymo"
    if suffix in (".feather", ".arrow"):
        return "av2"
    if suffix == ".bin":
        return "waymo-submission"
    raise ValueError(
        f"{path}: cannot tell the format from {suffix!r}; use .parquet (waymo), .feather (av2) or .bin "
        "(Waymo submission)"
    )


def write_predictions(
    frames: list[Frame],
    detections: list[Detections],
    path: str | Path,
    fmt: Format,
    gt_path: str | Path | None = None,
) -> int:
    """Write the predictions (and the matching ground truth to ``gt_path``); returns rows."""
    from fsd.eval.io import av2_tables_from_frames, waymo_tables_from_frames

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "waymo-submission":
        return write_submission(frames, detections, path)
    if fmt == "waymo":
        f, d = rename_classes(frames, detections, waymo_name)
        gt, pred = waymo_tables_from_frames(f, d)
        with atomic_path(path) as tmp:
            pq.write_table(pred.to_arrow(), tmp)
        if gt_path is not None:
            with atomic_path(gt_path) as tmp:
                pq.write_table(gt.to_arrow(), tmp)
    else:
        f, d = rename_classes(frames, detections, av2_name)
        gt_a, pred_a = av2_tables_from_frames(f, d)
        with atomic_path(path) as tmp:
            feather.write_feather(pred_a.to_arrow(), str(tmp))
        if gt_path is not None:
            with atomic_path(gt_path) as tmp:
                feather.write_feather(gt_a.to_arrow(), str(tmp))
        return len(pred_a)
    return len(pred)


def write_submission(frames: list[Frame], detections: list[Detections], path: str | Path) -> int:
    """A Waymo ``metrics_pb2.Objects`` file of the detections; returns the number of objects."""
    import numpy as np

    from fsd.data.waymo.submission import write_waymo_submission

    f, d = rename_classes(frames, detections, waymo_name)
    cols: dict[str, list[object]] = {k: [] for k in ("context_name", "timestamp_micros", "type", "score")}
    boxes = []
    for frame, det in zip(f, d):
        k = len(det)
        cols["context_name"] += [frame.log_id] * k
        cols["timestamp_micros"] += [frame.timestamp_ns // 1000] * k
        cols["type"] += [WAYMO_TYPE_BY_NAME[str(n)] for n in det.names()]
        cols["score"] += det.scores.tolist()
        boxes.append(det.boxes.double().numpy()[:, :7].reshape(k, 7))
    b = np.concatenate(boxes) if boxes else np.zeros((0, 7))
    records: dict[str, object] = {k: np.asarray(v) for k, v in cols.items()}
    records["type"] = np.asarray(cols["type"], dtype=np.int64)
    records.update(
        {name: b[:, i] for i, name in enumerate(("x", "y", "z", "length", "width", "height", "heading"))}
    )
    write_waymo_submission(path, records)
    return len(b)


class PredictionWriter:
    """Predictions written frame by frame (``fsd stream``): nothing but the open file is held in memory.

    AV2 feather: one record batch per frame (Arrow IPC file); Waymo parquet: one row group per
    ``frames_per_group`` frames, ``frame_id`` counting the frames added. The file grows under a temporary name
    and is renamed onto ``path`` by :meth:`close` (:mod:`fsd.atomic`); :meth:`abort` (or an exception in a
    ``with`` block) removes it. The Waymo submission format (one protobuf) is not written incrementally.
    """

    def __init__(self, path: str | Path, fmt: Format, frames_per_group: int = 50) -> None:
        if fmt not in ("waymo", "av2"):
            raise ValueError(f"{path}: predictions are written as they come only as .feather or .parquet")
        self.path, self.fmt, self.frames_per_group = Path(path), fmt, frames_per_group
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        self._writer: Any = None
        self._schema: Any = None
        self._pending: list[Any] = []
        self.frames = 0
        self.rows = 0

    def add(self, frame: Frame, detections: Detections) -> None:
        """Append one frame's detections (class names are mapped as in :func:`write_predictions`)."""
        import pyarrow as pa

        from fsd.eval.io import av2_tables_from_frames, waymo_tables_from_frames

        boxes_only = frame.select_points(np.zeros(0, dtype=np.int64))
        if self.fmt == "waymo":
            f, d = rename_classes([boxes_only], [detections], waymo_name)
            table = waymo_tables_from_frames(f, d)[1].to_arrow()
            table = table.set_column(
                table.schema.get_field_index("frame_id"),
                "frame_id",
                pa.array(np.full(table.num_rows, self.frames, np.int64)),
            )
        else:
            f, d = rename_classes([boxes_only], [detections], av2_name)
            table = av2_tables_from_frames(f, d)[1].to_arrow()
        if self._schema is None:
            self._schema = table.schema
            if self.fmt == "waymo":
                self._writer = pq.ParquetWriter(self._tmp, self._schema)
            else:
                self._writer = pa.ipc.new_file(str(self._tmp), self._schema)
        table = table.cast(self._schema)
        self.frames += 1
        self.rows += table.num_rows
        if self.fmt == "waymo":
            self._pending.append(table)
            if len(self._pending) >= self.frames_per_group:
                self._flush()
        else:
            self._writer.write_table(table)

    def _flush(self) -> None:
        import pyarrow as pa

        if self._pending:
            self._writer.write_table(pa.concat_tables(self._pending))
            self._pending = []

    def close(self) -> int:
        """Finish the file and rename it onto ``path``; returns the rows written."""
        if self._writer is None:  # no frame: an empty table of the format
            write_predictions([], [], self._tmp, self.fmt)
        else:
            self._flush()
            self._writer.close()
        self._atomic.__exit__(None, None, None)
        return self.rows

    def abort(self) -> None:
        """Drop the partial file (``path`` is left as it was)."""
        if self._writer is not None:
            self._writer.close()
        self._atomic.__exit__(RuntimeError, RuntimeError("aborted"), None)

    def __enter__(self) -> PredictionWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
