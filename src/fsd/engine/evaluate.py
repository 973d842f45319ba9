"""Evaluation: ``model.predict`` over a split, then Waymo-style and AV2-style metrics and a markdown report.

The model's classes are named for each evaluator: Waymo types by the three-class problem (an AV2 model's
REGULAR_VEHICLE / BUS / ... count as VEHICLE, PEDESTRIAN as PEDESTRIAN, BICYCLIST / MOTORCYCLIST as
CYCLIST; classes with no Waymo type are left out of the Waymo tables), AV2 categories as themselves, or for a
three-class model Vehicle -> REGULAR_VEHICLE, Pedestrian -> PEDESTRIAN, Cyclist -> BICYCLIST. Ground truth
is the evaluation sample: range-cropped, boxes of unmapped classes dropped, names mapped to model classes.
"""

from __future__ import annotations

import json
import logging
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fsd import atomic
from fsd.data.dataset import DetectionDataset, collate
from fsd.eval.breakdowns import vehicle_length_breakdown
from fsd.models.dense.model import DenseDetector
from fsd.models.fsd import FSD
from fsd.structures import Detections, Frame
from fsd.structures.classes import av2_name, waymo_name

log = logging.getLogger(__name__)

# What evaluation runs: a detector (``predict``) that is also a module (``.to`` / ``.eval``).
Model = FSD | DenseDetector

HEADLINE = "OBJECT_TYPE_TYPE_VEHICLE_LEVEL_1"


@torch.no_grad()
def run_inference(
    model: Model,
    dataset: DetectionDataset,
    channels: tuple[str, ...],
    device: torch.device | str = "cpu",
    batch_size: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[list[Frame], list[Detections]]:
    """Predict every sample of ``dataset``; -> samples (model-class names), CPU detections."""
    model.eval()
    model.to(device)
    frames: list[Frame] = []
    dets: list[Detections] = []
    n = len(dataset)
    for start in range(0, n, batch_size):
        chunk = [dataset[i] for i in range(start, min(n, start + batch_size))]
        batch = collate(chunk, dataset.class_map, channels).to(device)
        out = model.predict(batch)
        for frame, d in zip(chunk, out):
            names = np.array([dataset.class_map.model_class(str(c)) for c in frame.class_names], dtype=str)
            frames.append(replace(frame, class_names=names.reshape(-1)))
            dets.append(
                Detections(
                    d.boxes.detach().cpu().float(),
                    d.scores.detach().cpu().float(),
                    d.labels.detach().cpu(),
                    tuple(d.class_names),
                )
            )
        if progress is not None:
            progress(len(frames), n)
    return frames, dets


def rename_classes(
    frames: list[Frame], dets: list[Detections], rename: Callable[[str], str | None]
) -> tuple[list[Frame], list[Detections]]:
    """Frames and detections with class names mapped by ``rename``; entries mapping to None are dropped."""
    out_f, out_d = [], []
    for f, d in zip(frames, dets):
        g = np.array([rename(str(c)) or "" for c in f.class_names], dtype=str).reshape(-1)
        f2 = f.select_boxes(g != "")
        out_f.append(replace(f2, class_names=g[g != ""]))
        names = [rename(c) for c in d.class_names]
        labels = d.labels.numpy()
        keep = np.array([names[int(k)] is not None for k in labels], dtype=bool).reshape(-1)
        uniq = tuple(sorted({n for n in names if n is not None})) or ("",)
        idx = torch.tensor([uniq.index(names[int(k)]) for k in labels[keep]], dtype=torch.long)
        kt = torch.from_numpy(keep)
        out_d.append(Detections(d.boxes[kt].reshape(-1, d.boxes.shape[1]), d.scores[kt], idx, uniq))
    return out_f, out_d


def waymo_metrics(frames: list[Frame], dets: list[Detections]) -> dict[str, dict[str, float]] | None:
    """Waymo AP / APH breakdowns (``fsd.eval.waymo``), or None when no ground truth has a Waymo type."""
    from fsd.eval.io import waymo_tables_from_frames
    from fsd.eval.waymo import evaluate_waymo, metrics_to_json

    f, d = rename_classes(frames, dets, waymo_name)
    gt, pred = waymo_tables_from_frames(f, d)
    if len(gt) == 0:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "no predictions": every AP is 0, reported as such
        return metrics_to_json(evaluate_waymo(gt, pred))


def av2_metrics(
    frames: list[Frame], dets: list[Detections], max_range_m: float
) -> dict[str, dict[str, float]] | None:
    """AV2 AP / ATE / ASE / AOE / CDS over the categories the model predicts (``fsd.eval.av2``)."""
    from fsd.eval.av2 import evaluate_av2, metrics_to_json
    from fsd.eval.io import av2_tables_from_frames

    f, d = rename_classes(frames, dets, av2_name)
    gt, pred = av2_tables_from_frames(f, d)
    if len(gt) == 0:
        return None
    cats = sorted({str(c) for c in gt.category})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return metrics_to_json(evaluate_av2(gt, pred, categories=cats, max_range_m=max_range_m))


def length_breakdown(frames: list[Frame], dets: list[Detections]) -> dict[str, Any]:
    """Vehicle-length breakdown (``fsd.eval.breakdowns.vehicle_length_breakdown``) under Waymo names."""
    f, d = rename_classes(frames, dets, waymo_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "no predictions": APs are 0, reported as such
        return vehicle_length_breakdown(f, d)


@dataclass
class EvalResult:
    """Metrics (JSON-able), the files written, and the predictions behind them."""

    metrics: dict[str, Any]
    metrics_path: Path
    report_path: Path
    frames: list[Frame] = field(default_factory=list)
    detections: list[Detections] = field(default_factory=list)

    @property
    def vehicle_l1_ap(self) -> float | None:
        w = self.metrics.get("waymo")
        return None if not w or HEADLINE not in w else float(w[HEADLINE]["AP"])


def evaluate(
    model: Model,
    dataset: DetectionDataset,
    channels: tuple[str, ...],
    out_dir: str | Path,
    *,
    device: torch.device | str = "cpu",
    batch_size: int = 1,
    max_range_m: float = 200.0,
    title: str = "Evaluation",
    notes: list[str] | None = None,
) -> EvalResult:
    """Predict ``dataset``, compute the metrics, write ``out_dir/metrics.json`` and ``out_dir/report.md``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    frames, dets = run_inference(model, dataset, channels, device, batch_size)
    seconds = time.monotonic() - t0
    metrics: dict[str, Any] = {
        "frames": len(frames),
        "gt_boxes": int(sum(len(f.boxes) for f in frames)),
        "detections": int(sum(len(d) for d in dets)),
        "inference_seconds": seconds,
        "waymo": waymo_metrics(frames, dets),
        "av2": av2_metrics(frames, dets, max_range_m),
        "vehicle_length": length_breakdown(frames, dets),
    }
    metrics_path = out / "metrics.json"
    atomic.write_text(metrics_path, json.dumps(metrics, indent=2))
    report_path = out / "report.md"
    atomic.write_text(report_path, render_report(metrics, title, notes or []))
    return EvalResult(metrics, metrics_path, report_path, frames, dets)


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def render_report(metrics: dict[str, Any], title: str, notes: list[str]) -> str:
    """Markdown: Waymo-style table (L1/L2 AP/APH, by range), AV2-style table, length breakdown."""
    lines = [f"# {title}", ""]
    lines += [f"- {n}" for n in notes]
    lines += [
        f"- frames: {metrics['frames']}, GT boxes: {metrics['gt_boxes']}, "
        f"detections: {metrics['detections']}, "
        f"inference {metrics['inference_seconds']:.1f} s",
        "",
    ]
    w = metrics.get("waymo")
    lines += ["## Waymo-style 3D detection (IoU 0.7 vehicle, 0.5 pedestrian / cyclist)", ""]
    if w:
        lines += ["| class | L1 AP | L1 APH | L2 AP | L2 APH |", "|---|---|---|---|---|"]
        for t in ("VEHICLE", "PEDESTRIAN", "CYCLIST"):
            k1, k2 = f"OBJECT_TYPE_TYPE_{t}_LEVEL_1", f"OBJECT_TYPE_TYPE_{t}_LEVEL_2"
            if k1 in w:
                lines.append(
                    f"| {t} | {_fmt(w[k1]['AP'])} | {_fmt(w[k1]['APH'])} | {_fmt(w[k2]['AP'])} | "
                    f"{_fmt(w[k2]['APH'])} |"
                )
        lines += [
            "",
            "LEVEL_1 AP by distance to the sensor:",
            "",
            "| class | [0, 30) | [30, 50) | [50, +inf) |",
            "|---|---|---|---|",
        ]
        for t in ("VEHICLE", "PEDESTRIAN", "CYCLIST"):
            keys = [f"RANGE_TYPE_{t}_{r}_LEVEL_1" for r in ("[0, 30)", "[30, 50)", "[50, +inf)")]
            if all(k in w for k in keys):
                lines.append(f"| {t} | " + " | ".join(_fmt(w[k]["AP"]) for k in keys) + " |")
    else:
        lines.append("no ground truth with a Waymo type")
    lines += ["", "## AV2-style (centre-distance AP over 0.5 / 1 / 2 / 4 m, TP errors, CDS)", ""]
    a = metrics.get("av2")
    if a:
        lines += ["| category | AP | ATE (m) | ASE | AOE (rad) | CDS |", "|---|---|---|---|---|---|"]
        for cat, m in a.items():
            lines.append(
                f"| {cat} | {_fmt(m['AP'])} | {_fmt(m['ATE'])} | {_fmt(m['ASE'])} | {_fmt(m['AOE'])} | "
                f"{_fmt(m['CDS'])} |"
            )
    else:
        lines.append("no ground truth with an AV2 category")
    lines += ["", "## Vehicle-length breakdown", ""]
    vl = metrics.get("vehicle_length")
    if vl:
        lines += [
            "Waymo-style vehicle AP by GT box length (IoU 0.7):",
            "",
            "| length (m) | L1 AP | L1 APH | L2 AP | L2 APH |",
            "|---|---|---|---|---|",
        ]
        prefix = "VEHICLE_LENGTH_"
        bins = [
            k[len(prefix) : -len("_LEVEL_1")] for k in vl if k.startswith(prefix) and k.endswith("_LEVEL_1")
        ]
        for b in bins:
            m1, m2 = vl.get(f"{prefix}{b}_LEVEL_1", {}), vl.get(f"{prefix}{b}_LEVEL_2", {})
            lines.append(
                f"| {b} | {_fmt(m1.get('AP'))} | {_fmt(m1.get('APH'))} | {_fmt(m2.get('AP'))} | "
                f"{_fmt(m2.get('APH'))} |"
            )
    else:
        lines.append("no vehicle ground truth")
    return "\n".join(lines) + "\n"
