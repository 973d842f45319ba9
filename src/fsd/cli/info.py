"""``fsd info PATH [--json]``: logs, sweeps, points per sweep, class counts and points-per-box statistics."""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fsd.data.loading import detect_layout, open_dataset

logger = logging.getLogger(__name__)

PROGRESS_EVERY_S = 2.0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "info",
        help="summarize a dataset directory or one log",
        description="Scan a dataset (AV2 / KITTI / Waymo layout, synthetic logs included) and print logs, "
        "sweeps, points per sweep, class counts and points-per-box statistics; or, with --model NAME, "
        "build a preset's model (no data needed) and print its parameter counts.",
    )
    p.add_argument("path", type=Path, nargs="?", help="a log directory or a dataset root")
    p.add_argument(
        "--model", metavar="NAME", default=None,
        help="instead of a dataset: build the model of this preset / YAML file and count its parameters",
    )  # fmt: skip
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="with --model: override a config field; repeatable",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.add_argument(
        "--max-sweeps", type=int, default=None, help="scan at most this many sweeps per log (evenly spaced)"
    )
    p.set_defaults(func=run)


@dataclass
class DatasetSummary:
    """What ``fsd info`` reports; :meth:`to_dict` is the ``--json`` output."""

    path: str
    layout: str
    logs: list[dict[str, object]] = field(default_factory=list)
    points_per_sweep: list[int] = field(default_factory=list)
    box_points: dict[str, list[int]] = field(default_factory=lambda: defaultdict(list))
    sweeps_scanned: int = 0
    sweeps_total: int = 0

    def to_dict(self) -> dict[str, object]:
        pts = np.asarray(self.points_per_sweep, dtype=np.int64)
        classes = {}
        for name in sorted(self.box_points, key=lambda n: (-len(self.box_points[n]), n)):
            counts = np.asarray(self.box_points[name], dtype=np.int64)
            known = counts[counts >= 0]  # -1 = the dataset does not store the count
            classes[name] = {
                "boxes": int(len(counts)),
                "points_min": int(known.min()) if len(known) else None,
                "points_median": float(np.median(known)) if len(known) else None,
                "points_mean": round(float(known.mean()), 2) if len(known) else None,
                "points_max": int(known.max()) if len(known) else None,
                "empty_boxes": int((known == 0).sum()),
            }
        return {
            "path": self.path,
            "layout": self.layout,
            "num_logs": len(self.logs),
            "num_sweeps": self.sweeps_total,
            "sweeps_scanned": self.sweeps_scanned,
            "num_boxes": int(sum(len(v) for v in self.box_points.values())),
            "points_per_sweep": {
                "min": int(pts.min()) if len(pts) else None,
                "median": float(np.median(pts)) if len(pts) else None,
                "mean": round(float(pts.mean()), 1) if len(pts) else None,
                "max": int(pts.max()) if len(pts) else None,
            },
            "classes": classes,
            "logs": self.logs,
        }


def summarize(path: Path, max_sweeps: int | None = None) -> DatasetSummary:
    """Scan every (or ``max_sweeps`` evenly spaced) sweep of every log under ``path``; logs progress."""
    layout = detect_layout(path)
    logs = open_dataset(path)
    summary = DatasetSummary(path=str(path), layout=layout)
    summary.sweeps_total = int(sum(len(s) for s in logs))
    to_scan = [_pick(len(s), max_sweeps) for s in logs]
    n_scan = int(sum(len(i) for i in to_scan))
    started = last = time.monotonic()
    done = 0
    for k, (seq, indices) in enumerate(zip(logs, to_scan)):
        log_points: list[int] = []
        log_boxes = 0
        for i in indices:
            frame = seq[int(i)]
            log_points.append(frame.num_points)
            log_boxes += len(frame.boxes)
            for name, count in zip(frame.class_names.tolist(), frame.num_interior_pts.tolist()):
                summary.box_points[name].append(int(count))
            done += 1
            now = time.monotonic()
            if now - last >= PROGRESS_EVERY_S:
                last = now
                rate = done / (now - started)
                left_s = (n_scan - done) / max(rate, 1e-9)
                logger.info("scanned %d/%d sweeps (log %d/%d, %.1f sweeps/s, ~%.0f s left)", done, n_scan,
                            k + 1, len(logs), rate, left_s)  # fmt: skip
        summary.points_per_sweep.extend(log_points)
        span_s = (int(seq.timestamps_ns[-1]) - int(seq.timestamps_ns[0])) / 1e9 if len(seq) > 1 else 0.0
        summary.logs.append(
            {
                "log_id": seq.log_id,
                "sweeps": len(seq),
                "sweeps_scanned": len(indices),
                "boxes_scanned": log_boxes,
                "median_points": float(np.median(log_points)) if log_points else None,
                "duration_s": round(span_s, 3) if layout != "kitti" else None,
            }
        )
    summary.sweeps_scanned = done
    return summary


def _pick(n: int, max_sweeps: int | None) -> np.ndarray:
    if max_sweeps is None or max_sweeps >= n:
        return np.arange(n)
    if max_sweeps <= 0:
        raise ValueError(f"--max-sweeps must be positive, got {max_sweeps}")
    return np.unique(np.linspace(0, n - 1, max_sweeps).round().astype(np.int64))


def _table(headers: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    line = "  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(headers, widths)))
    out = [line, "  ".join("-" * w for w in widths)]
    for r in rows:
        out.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    return "\n".join(out)


def _fmt(v: object) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:,.1f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def format_summary(d: dict[str, object]) -> str:
    """Human-readable tables of a :meth:`DatasetSummary.to_dict`."""
    pps = d["points_per_sweep"]
    assert isinstance(pps, dict)
    lines = [
        f"{d['path']}  ({d['layout']} layout)",
        f"logs: {d['num_logs']}   sweeps: {d['num_sweeps']:,} (scanned {d['sweeps_scanned']:,})   "
        f"boxes: {d['num_boxes']:,}",
        f"points per sweep: min {_fmt(pps['min'])}  median {_fmt(pps['median'])}  max {_fmt(pps['max'])}",
        "",
    ]
    classes = d["classes"]
    assert isinstance(classes, dict)
    if classes:
        rows = [
            [name, _fmt(c["boxes"]), _fmt(c["points_min"]), _fmt(c["points_median"]), _fmt(c["points_mean"]),
             _fmt(c["points_max"]), _fmt(c["empty_boxes"])]
            for name, c in classes.items()
        ]  # fmt: skip
        headers = ["class", "boxes", "pts/box min", "median", "mean", "max", "0-pt boxes"]
        lines += [_table(headers, rows), ""]
    else:
        lines += ["no labelled boxes", ""]
    logs = d["logs"]
    assert isinstance(logs, list)
    shown = logs[:20]
    rows = [[str(x["log_id"]), _fmt(x["sweeps"]), _fmt(x["boxes_scanned"]), _fmt(x["median_points"]),
             _fmt(x["duration_s"])] for x in shown]  # fmt: skip
    lines.append(_table(["log", "sweeps", "boxes", "median pts", "duration s"], rows))
    if len(logs) > len(shown):
        lines.append(f"... and {len(logs) - len(shown)} more logs (--json lists all)")
    return "\n".join(lines)


def model_parameters(name: str, overrides: list[str] | None = None) -> dict[str, object]:
    """``{"total": N, "modules": {child name: N}}``: parameter counts of the model the run config ``name``
    (a preset or a YAML file) builds, per direct child module, on CPU, without data."""
    from fsd.engine.config import load_run_config
    from fsd.models.build import build_model

    model = build_model(load_run_config(name, overrides or []))
    modules = {n: sum(p.numel() for p in m.parameters()) for n, m in model.named_children()}
    return {"total": sum(p.numel() for p in model.parameters()), "modules": modules}


def _format_parameters(name: str, counts: dict[str, object]) -> str:
    modules, total = counts["modules"], counts["total"]
    assert isinstance(modules, dict) and isinstance(total, int)
    rows = [[n, f"{int(c):,}"] for n, c in modules.items()] + [["total", f"{total:,}"]]
    return f"model of {name}\n" + _table(["module", "parameters"], rows)


def run(args: argparse.Namespace) -> int:
    if args.model is not None:
        if args.path is not None:
            raise ValueError(f"give a dataset path or --model, not both (got {args.path} and --model)")
        counts = model_parameters(args.model, args.overrides)
        print(json.dumps(counts, indent=2) if args.json else _format_parameters(args.model, counts))
        return 0
    if args.path is None:
        raise ValueError("a dataset path (or --model NAME) is required")
    summary = summarize(args.path, args.max_sweeps).to_dict()
    print(json.dumps(summary, indent=2) if args.json else format_summary(summary))
    return 0
