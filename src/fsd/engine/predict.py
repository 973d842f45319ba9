"""Prediction files in the formats of ``fsd metrics``: Waymo parquet and AV2 feather.

Waymo (parquet): ``frame_id, x, y, z, length, width, height, heading, type, score, overlap_with_nlz`` with
frame_id the sample's index in the split order (the ground-truth table written alongside uses the same ids).
AV2 (feather): ``log_id, timestamp_ns, category, tx_m, ty_m, tz_m, length_m, width_m, height_m, qw, qx, qy,
qz, score``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import pyarrow.feather as feather
import pyarrow.parquet as pq

from fsd.engine.evaluate import av2_name, rename_classes, waymo_name
from fsd.structures import Detections, Frame

Format = Literal["waymo", "av2"]


def format_from_path(path: str | Path, fmt: str | None = None) -> Format:
    """``fmt`` when given, else from the extension: .parquet -> waymo, .feather -> av2."""
    if fmt is not None:
        if fmt not in ("waymo", "av2"):
            raise ValueError(f"--format must be waymo or av2, got {fmt!r}")
        return "waymo" if fmt == "waymo" else "av2"
    suffix = Path(path).suffix
    if suffix in (".parquet", ".pq"):
        return "waymo"
    if suffix in (".feather", ".arrow"):
        return "av2"
    raise ValueError(
        f"{path}: cannot tell the format from {suffix!r}; use .parquet (waymo) or .feather (av2)"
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
