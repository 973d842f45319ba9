"""``fsd metrics waymo|av2``: evaluate prediction tables against ground-truth tables (stable CLI contract).

    fsd metrics waymo --gt GT.parquet --pred PRED.parquet --out METRICS.json
    fsd metrics av2 --gt GT.feather --pred PRED.feather --out METRICS.json [--max-range M] [--dataset-dir DIR]

Columns: see :mod:`fsd.eval.io`. The Waymo JSON maps the official breakdown names to {"AP", "APH"}; the AV2
JSON maps each category and ``AVERAGE_METRICS`` to {"AP", "ATE", "ASE", "AOE", "CDS"}. A table is printed.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from fsd.atomic import write_text
from fsd.cli.checks import (
    UsageError,
    add_overwrite_flag,
    distinct_outputs,
    input_file,
    output_file,
    positive,
)
from fsd.eval import av2 as av2_eval
from fsd.eval import waymo as waymo_eval
from fsd.eval.io import read_av2_table, read_waymo_table
from fsd.eval.report import av2_report, waymo_report

log = logging.getLogger(__name__)


def _write_json(path: Path, payload: dict[str, Any]) -> None:
    write_text(path, json.dumps(payload, indent=1) + "\n")


def _check_inputs(args: argparse.Namespace) -> None:
    input_file(args.gt, "--gt")
    input_file(args.pred, "--pred")
    output_file(args.out, "--out", overwrite=args.overwrite, suffixes=(".json",))
    distinct_outputs(("--gt", args.gt), ("--pred", args.pred), ("--out", args.out))


def check_frames_match(gt_keys: list[Any], pred_keys: list[Any], args: argparse.Namespace, unit: str) -> None:
    """Predictions must be on the ground truth's frames: none matching is an error (wrong file or ids), some
    not matching is a warning with the count (they are scored as false positives)."""
    gt_set = set(gt_keys)
    unmatched = [k for k in pred_keys if k not in gt_set]
    if not pred_keys or not unmatched:
        return
    if len(unmatched) == len(pred_keys) and gt_set:
        raise ValueError(
            f"--pred {args.pred}: none of its {len(pred_keys)} rows is on a {unit} of --gt {args.gt} "
            f"(e.g. {unmatched[0]!r} vs {next(iter(gt_set))!r}); are they tables of the same split?"
        )
    log.warning(
        "--pred %s: %d of %d rows are on %ss without ground truth in %s (%d distinct); scored as false "
        "positives",
        args.pred,
        len(unmatched),
        len(pred_keys),
        unit,
        args.gt,
        len(set(unmatched)),
    )


def run_waymo(args: argparse.Namespace) -> int:
    _check_inputs(args)
    gt = read_waymo_table(args.gt, "gt")
    pred = read_waymo_table(args.pred, "pred")
    check_frames_match(gt.frame_id.tolist(), pred.frame_id.tolist(), args, "frame_id")
    metrics = waymo_eval.evaluate_waymo(gt, pred)
    _write_json(args.out, waymo_eval.metrics_to_json(metrics))
    print(waymo_report(metrics, args.format))
    print(f"\nwrote {args.out}")
    return 0


def run_av2(args: argparse.Namespace) -> int:
    _check_inputs(args)
    if args.dataset_dir is not None and not args.dataset_dir.is_dir():
        raise UsageError(f"--dataset-dir {args.dataset_dir}: no such folder")
    positive(args.max_range, "--max-range")
    positive(args.max_detections, "--max-detections")
    gt = read_av2_table(args.gt, "gt")
    pred = read_av2_table(args.pred, "pred")
    check_frames_match(
        list(zip(gt.log_id.tolist(), gt.timestamp_ns.tolist())),
        list(zip(pred.log_id.tolist(), pred.timestamp_ns.tolist())),
        args,
        "(log_id, timestamp_ns) sweep",
    )
    metrics = av2_eval.evaluate_av2(
        gt,
        pred,
        max_range_m=args.max_range,
        dataset_dir=args.dataset_dir,
        max_detections_per_category=args.max_detections,
    )
    _write_json(args.out, av2_eval.metrics_to_json(metrics))
    print(av2_report(metrics, args.format))
    print(f"\nwrote {args.out}")
    return 0


def add_parser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "metrics",
        help="Waymo AP/APH or AV2 AP/CDS of prediction tables",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="benchmark", required=True, metavar="{waymo,av2}")

    def common(p: argparse.ArgumentParser, ext: str) -> None:
        p.add_argument("--gt", type=Path, required=True, help=f"ground-truth table ({ext})")
        p.add_argument("--pred", type=Path, required=True, help=f"prediction table ({ext})")
        p.add_argument("--out", type=Path, required=True, help="metrics JSON to write")
        p.add_argument("--format", choices=("text", "markdown"), default="text", help="printed table format")
        add_overwrite_flag(p, "metrics JSON")

    w = sub.add_parser("waymo", help="Waymo Open Dataset AP/APH (LEVEL_1/LEVEL_2, OBJECT_TYPE and RANGE)")
    common(w, ".parquet")
    w.set_defaults(func=run_waymo)
    a = sub.add_parser("av2", help="Argoverse 2 AP / ATE / ASE / AOE / CDS")
    common(a, ".feather")
    a.add_argument("--max-range", type=float, default=av2_eval.MAX_RANGE_M, help="evaluation range, metres")
    a.add_argument(
        "--dataset-dir",
        type=Path,
        default=None,
        help="split root with <log_id>/map: only objects in the region of interest count",
    )
    a.add_argument(
        "--max-detections",
        type=int,
        default=av2_eval.MAX_DETECTIONS_PER_CATEGORY,
        help="detections kept per category per sweep",
    )
    a.set_defaults(func=run_av2)
