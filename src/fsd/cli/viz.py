"""``fsd viz PATH --out img.png``: a bird's-eye-view image of one sweep (headless), GT and predicted boxes."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fsd.cli.checks import (
    IMAGE_SUFFIXES,
    add_overwrite_flag,
    in_unit_interval,
    input_file,
    input_path,
    output_file,
    positive,
)
from fsd.data.av2 import read_predictions
from fsd.data.loading import open_dataset, open_log
from fsd.structures.frame import Frame, Sequence
from fsd.viz.bev import draw_bev

logger = logging.getLogger(__name__)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "viz",
        help="draw a bird's-eye view of one sweep",
        description="Bird's-eye view of one sweep of a dataset or log: points coloured by height or "
        "per-point label, GT boxes, optional predictions (AV2 feather), range rings.",
    )
    p.add_argument("path", type=Path, help="a log directory or a dataset root (AV2 / KITTI / Waymo layout)")
    p.add_argument("--out", type=Path, required=True, help="output image (.png, .jpg, .pdf)")
    p.add_argument("--log", default=None, help="log id when PATH holds several logs (default: the first)")
    p.add_argument("--timestamp", type=int, default=None, help="sweep timestamp_ns (KITTI: the sample id)")
    p.add_argument("--index", type=int, default=0, help="sweep index in the log without --timestamp")
    p.add_argument("--pred", type=Path, default=None, help="predictions feather in the AV2 evaluation format")
    p.add_argument("--score-threshold", type=float, default=0.3, help="draw predictions scoring >= this")
    p.add_argument(
        "--color",
        choices=("height", "label"),
        default="height",
        help="colour points by height, or by label (the frame's point labels, else the class of the GT box "
        "holding the point)",
    )
    p.add_argument("--range", type=float, default=None, help="half-width of the view in metres")
    p.add_argument("--no-gt", action="store_true", help="do not draw ground-truth boxes")
    p.add_argument("--dpi", type=int, default=150)
    add_overwrite_flag(p, "images")
    p.set_defaults(func=run)


def _select_log(path: Path, log_id: str | None) -> Sequence:
    if log_id is not None:
        return open_log(path, log_id)
    logs = open_dataset(path)
    if len(logs) > 1:
        logger.info("%s holds %d logs; drawing %s (choose with --log)", path, len(logs), logs[0].log_id)
    return logs[0]


def box_labels(frame: Frame) -> tuple[NDArray[np.int64], list[str]]:
    """(N,) int64 per-point label = index into the returned class names of the GT box holding the point, -1
    for points in no box (the first box wins where boxes overlap)."""
    from fsd.data.transforms import points_in_boxes

    names = sorted(set(frame.class_names.tolist()))
    labels = np.full(frame.num_points, -1, dtype=np.int64)
    if len(frame.boxes) == 0 or frame.num_points == 0:
        return labels, names
    inside = points_in_boxes(frame.xyz, frame.boxes.tensor)
    any_box = inside.any(axis=1)
    first = inside.argmax(axis=1)
    class_of_box = np.asarray([names.index(n) for n in frame.class_names], dtype=np.int64)
    labels[any_box] = class_of_box[first[any_box]]
    return labels, names


def run(args: argparse.Namespace) -> int:
    output_file(args.out, "--out", overwrite=args.overwrite, suffixes=IMAGE_SUFFIXES)
    input_path(args.path, "PATH")
    if args.pred is not None:
        input_file(args.pred, "--pred")
    positive(args.dpi, "--dpi")
    if args.range is not None:
        positive(args.range, "--range")
    in_unit_interval(args.score_threshold, "--score-threshold")
    seq = _select_log(args.path, args.log)
    if len(seq) == 0:
        raise ValueError(f"{args.path}: log {seq.log_id} has no sweeps")
    if args.timestamp is not None:
        index = seq.index_of(args.timestamp)
    else:
        if not -len(seq) <= args.index < len(seq):
            raise ValueError(f"--index {args.index} is out of range: log {seq.log_id} has {len(seq)} sweeps")
        index = args.index % len(seq)
    frame = seq[index]
    kwargs: dict[str, object] = {}
    if args.color == "label":
        if frame.point_labels is not None:
            kwargs["point_labels"] = frame.point_labels
        else:
            labels, names = box_labels(frame)
            kwargs.update(point_labels=labels, label_names=names)
    if not args.no_gt:
        kwargs.update(gt_boxes=frame.boxes, gt_names=frame.class_names)
    n_pred = 0
    if args.pred is not None:
        preds = read_predictions(args.pred).select(frame.log_id, frame.timestamp_ns)
        n_pred = len(preds)
        if n_pred == 0:
            logger.warning("%s: no predictions for log %s at %d", args.pred, frame.log_id, frame.timestamp_ns)
        kwargs.update(pred_boxes=preds.boxes, pred_scores=preds.scores, pred_names=preds.categories,
                      score_threshold=args.score_threshold)  # fmt: skip
    title = f"{frame.log_id}  t={frame.timestamp_ns}  ({index + 1}/{len(seq)})"
    out = draw_bev(args.out, frame.points, extent=args.range, title=title, dpi=args.dpi, **kwargs)  # type: ignore[arg-type]
    print(f"wrote {out}: {frame.num_points} points, {len(frame.boxes)} GT boxes, {n_pred} predictions")
    return 0
