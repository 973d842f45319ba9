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
from typing import Literal

import pyarrow.feather as feather
import pyarrow.parquet as pq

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
        pq.write_table(pred.to_arrow(), path)
        if gt_path is not None:
            pq.write_table(gt.to_arrow(), gt_path)
    else:
        f, d = rename_classes(frames, detections, av2_name)
        gt_a, pred_a = av2_tables_from_frames(f, d)
        feather.write_feather(pred_a.to_arrow(), str(path))
        if gt_path is not None:
            feather.write_feather(gt_a.to_arrow(), str(gt_path))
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
