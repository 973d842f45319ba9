"""``fsd stream CONFIG --ckpt CKPT LOG_DIR [--seed-ckpt CKPT] [--out PRED]``: FSD++ online over logs."""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from fsd.engine.config import RunConfig
from fsd.structures import Detections, Frame

log = logging.getLogger(__name__)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "stream",
        help="run FSD++ online over the sweeps of one or more logs",
        description="Feeds each log's sweeps in time order to an FSD++ Stream (seeded by a single-frame FSD) "
        "and reports per-frame detections, residual point ratio, input size and latency.",
    )
    p.add_argument(
        "config", help="FSD++ run config (YAML or packaged name); its temporal.stream section is used"
    )
    p.add_argument(
        "--ckpt", required=True, help="FSD++ checkpoint (a model trained on the super sparse input)"
    )
    p.add_argument("data", help="a log, a split or a dataset root")
    p.add_argument(
        "--seed-ckpt",
        help="single-frame FSD checkpoint for seed predictions "
        "(default: temporal.seed_checkpoint of the config)",
    )
    p.add_argument("--out", help="predictions file (.feather = AV2, .parquet = Waymo)")
    p.add_argument("--stats", help="per-frame statistics as JSON lines (default: next to --out)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--device", default="auto")
    p.set_defaults(func=run)


def stream_channels(model_cfg: RunConfig, seed_cfg: RunConfig, args: argparse.Namespace) -> tuple[str, ...]:
    """The channels the stream takes from each sweep: the FSD++ model's, less ``time`` (the stream adds it);
    the seed detector must read a subset of them."""
    from fsd.temporal.stream import TIME_CHANNEL

    channels = model_cfg.model.point_channels
    if TIME_CHANNEL not in channels:
        raise ValueError(
            f"--ckpt {args.ckpt}: model.point_channels {channels} have no {TIME_CHANNEL!r}; "
            "not an FSD++ model"
        )
    base = tuple(c for c in channels if c != TIME_CHANNEL)
    missing = [c for c in seed_cfg.model.point_channels if c not in base]
    if missing:
        raise ValueError(
            f"seed checkpoint: it reads channel(s) {missing} that the FSD++ model's channels {base} lack"
        )
    return base


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from fsd.data.dataset import ClassMap, keep_mapped_boxes
    from fsd.data.loading import open_dataset
    from fsd.data.transforms import range_crop
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.distributed import pick_device
    from fsd.engine.predict import format_from_path, write_predictions
    from fsd.temporal.stream import Stream

    cfg = load_run_config(args.config, args.overrides)
    seed_path = args.seed_ckpt or cfg.temporal.seed_checkpoint
    if not seed_path:
        raise ValueError("no seed detector: pass --seed-ckpt or set temporal.seed_checkpoint in the config")
    device = pick_device(args.device)
    model, model_cfg = model_from_checkpoint(args.ckpt, device)
    seed_model, seed_cfg = model_from_checkpoint(seed_path, device)
    class_map = ClassMap(model_cfg.model.class_names, cfg.data.class_map)
    stream_cfg = replace(cfg.temporal.stream, point_channels=stream_channels(model_cfg, seed_cfg, args))
    stream = Stream(model, seed_model, stream_cfg)
    stats_path = (
        Path(args.stats) if args.stats else (Path(args.out).with_suffix(".stats.jsonl") if args.out else None)
    )
    frames: list[Frame] = []
    dets: list[Detections] = []
    rows: list[dict[str, Any]] = []
    t0 = time.monotonic()
    for seq in open_dataset(Path(args.data)):
        for i in range(len(seq)):
            frame = keep_mapped_boxes(range_crop(seq[i], cfg.crop_range), class_map)
            out = stream.step(frame)
            names = np.array([class_map.model_class(str(c)) for c in frame.class_names], dtype=str)
            frames.append(replace(frame, class_names=names.reshape(-1)))
            dets.append(out.detections)
            rows.append(
                {
                    "log_id": frame.log_id,
                    "timestamp_ns": frame.timestamp_ns,
                    "seed": out.is_seed,
                    "reset": out.was_reset,
                    "raw_points": out.num_raw_points,
                    "input_points": out.num_input_points,
                    "residual_ratio": round(out.residual_ratio, 5),
                    "detections": len(out.detections),
                    "latency_ms": {k: round(v, 2) for k, v in out.latency_ms.items()},
                }
            )
            print(
                f"{seq.log_id} {i + 1}/{len(seq)}: {len(out.detections)} boxes, input {out.num_input_points}"
                f" of {out.num_raw_points} points, residual {out.residual_ratio:.1%}, "
                f"{out.latency_ms['total']:.0f} ms{' (seed)' if out.is_seed else ''}",
                flush=True,
            )
    if not rows:
        raise ValueError(f"{args.data}: no sweeps found")
    steady = [r for r in rows if not r["seed"]]
    if steady:
        ratio = float(np.mean([r["input_points"] / max(r["raw_points"], 1) for r in steady]))
        latency = float(np.median([r["latency_ms"]["total"] for r in steady]))
        print(
            f"{len(rows)} sweeps in {time.monotonic() - t0:.1f} s; FSD++ input {ratio:.1%} of raw points, "
            f"median latency {latency:.0f} ms"
        )
    if stats_path is not None:
        stats_path.parent.mkdir(parents=True, exist_ok=True)
        stats_path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    if args.out:
        n = write_predictions(frames, dets, args.out, format_from_path(args.out))
        print(f"wrote {n} predictions to {args.out}")
    return 0
