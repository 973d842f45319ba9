"""``fsd stream CONFIG --ckpt CKPT LOG_DIR [--seed-ckpt CKPT] [--out PRED]``: FSD++ online over logs."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from fsd.atomic import atomic_path
from fsd.cli.checks import (
    RECORDING_SUFFIXES,
    add_overwrite_flag,
    distinct_outputs,
    input_file,
    input_path,
    output_file,
    output_folder,
)
from fsd.engine.config import RunConfig
from fsd.structures import Sequence

# What --out may be (formats written frame by frame).
STREAM_SUFFIXES = (".feather", ".arrow", ".parquet", ".pq")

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
    p.add_argument(
        "--rrd",
        help="also write a rerun recording (.rrd) of the run: points, GT and predicted boxes, FSD++ residual "
        "and skeleton points and seeds (needs the viewer extra)",
    )
    p.add_argument(
        "--parts-out",
        help="also save each step's FSD++ residual / skeleton points and seeds to "
        "DIR/<log_id>/<timestamp_ns>.npz (for fsd view --stream-out DIR)",
    )
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--device", default="auto")
    add_overwrite_flag(p, "prediction, statistics and recording files and --parts-out log folders")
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

    from fsd.cli.view import rerun_missing
    from fsd.data.dataset import ClassMap
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.data import eval_frame
    from fsd.engine.distributed import pick_device
    from fsd.engine.predict import PredictionWriter, format_from_path
    from fsd.temporal.stream import Stream
    from fsd.viz.recording import Recording, ScoredBoxes
    from fsd.viz.stream_parts import parts_path

    cfg = load_run_config(args.config, args.overrides)
    seed_path = args.seed_ckpt or cfg.temporal.seed_checkpoint
    if not seed_path:
        raise ValueError("no seed detector: pass --seed-ckpt or set temporal.seed_checkpoint in the config")
    stats_path, logs = _check_stream_args(args, seed_path)
    if args.rrd and rerun_missing("stream"):
        return 2
    device = pick_device(args.device)
    model, model_cfg = model_from_checkpoint(args.ckpt, device)
    seed_model, seed_cfg = model_from_checkpoint(seed_path, device)
    class_map = ClassMap(model_cfg.model.class_names, cfg.data.class_map)
    stream_cfg = replace(cfg.temporal.stream, point_channels=stream_channels(model_cfg, seed_cfg, args))
    keep = bool(args.rrd or args.parts_out)
    stream = Stream(model, seed_model, stream_cfg, keep_inputs=keep)
    rec = Recording(args.rrd, name=Path(args.data).name) if args.rrd else None
    # Results are written as they come (bounded memory over long logs); files appear complete at the end.
    outputs = contextlib.ExitStack()
    preds = (
        outputs.enter_context(PredictionWriter(args.out, format_from_path(args.out))) if args.out else None
    )
    stats = outputs.enter_context(_LineWriter(stats_path)) if stats_path is not None else None
    if args.parts_out and args.overwrite:
        # asked to replace: an earlier run's steps of these logs must not mix with this run's
        for seq in logs:
            for stale in (Path(args.parts_out) / seq.log_id).glob("*.npz"):
                stale.unlink()
    seeds, ratios, latencies = 0, [], []
    t0 = time.monotonic()
    with outputs:
        for seq in logs:
            for i in range(len(seq)):
                frame = eval_frame(cfg, seq[i], class_map)
                out = stream.step(frame)
                if preds is not None or rec is not None:
                    names = np.array([class_map.model_class(str(c)) for c in frame.class_names], dtype=str)
                    named = replace(frame, class_names=names.reshape(-1))
                    if preds is not None:
                        preds.add(named, out.detections)
                parts = out.parts(stream_cfg) if keep else None
                if rec is not None:
                    rec.log_frame(named, ScoredBoxes.from_detections(out.detections), parts)
                if args.parts_out and parts is not None:
                    parts.save(parts_path(args.parts_out, frame.log_id, frame.timestamp_ns))
                row = {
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
                if stats is not None:
                    stats.write(json.dumps(row) + "\n")
                if out.is_seed:
                    seeds += 1
                else:
                    ratios.append(out.num_input_points / max(out.num_raw_points, 1))
                    latencies.append(out.latency_ms["total"])
                print(
                    f"{seq.log_id} {i + 1}/{len(seq)}: {len(out.detections)} boxes, input "
                    f"{out.num_input_points} of {out.num_raw_points} points, "
                    f"residual {out.residual_ratio:.1%}, "
                    f"{out.latency_ms['total']:.0f} ms{' (seed)' if out.is_seed else ''}",
                    flush=True,
                )
                release_freed_memory()
    if ratios:
        print(
            f"{seeds + len(ratios)} sweeps in {time.monotonic() - t0:.1f} s; FSD++ input "
            f"{float(np.mean(ratios)):.1%} of raw points, median latency {float(np.median(latencies)):.0f} ms"
        )
    if stats_path is not None:
        print(f"wrote per-frame statistics to {stats_path}")
    if preds is not None:
        print(f"wrote {preds.rows} predictions to {args.out}")
    if rec is not None:
        print(f"wrote {rec.close()} (open it with: rerun {args.rrd})")
    return 0


def _check_stream_args(args: argparse.Namespace, seed_path: str) -> tuple[Path | None, list[Sequence]]:
    """Before any work: outputs (extension, folder, --overwrite), checkpoints, and logs in time order."""
    from fsd.data.loading import open_dataset
    from fsd.engine.data import require_timed

    out = (
        output_file(args.out, "--out", overwrite=args.overwrite, suffixes=STREAM_SUFFIXES)
        if args.out
        else None
    )
    stats_path = Path(args.stats) if args.stats else (out.with_suffix(".stats.jsonl") if out else None)
    if stats_path is not None:
        output_file(stats_path, "--stats", overwrite=args.overwrite, suffixes=(".jsonl", ".json", ".txt"))
        distinct_outputs(("--out", out), ("--stats", stats_path))
    if args.rrd:
        output_file(args.rrd, "--rrd", overwrite=args.overwrite, suffixes=RECORDING_SUFFIXES)
    input_file(args.ckpt, "--ckpt")
    input_file(seed_path, "--seed-ckpt" if args.seed_ckpt else "temporal.seed_checkpoint")
    logs = open_dataset(input_path(args.data, "DATA"))
    require_timed(logs, f"fsd stream {args.data}")
    if sum(len(s) for s in logs) == 0:
        raise ValueError(f"{args.data}: no sweeps found")
    if args.parts_out:
        # the run writes PARTS_OUT/<log_id>/<timestamp_ns>.npz: those log folders must not exist yet
        output_folder(args.parts_out, "--parts-out", overwrite=args.overwrite, holds=[s.log_id for s in logs])
    return stats_path, logs


class _LineWriter:
    """A text file written line by line under a temporary name, renamed into place when complete."""

    def __init__(self, path: Path) -> None:
        self._atomic = atomic_path(path)
        self._file = self._atomic.__enter__().open("w", encoding="utf-8")

    def write(self, line: str) -> None:
        self._file.write(line)

    def __enter__(self) -> _LineWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self._file.close()
        self._atomic.__exit__(exc_type, exc, tb)


def release_freed_memory() -> None:
    """Hand the heap's free pages back to the OS (glibc ``malloc_trim``): without it the resident size of a
    long stream keeps what each sweep's temporaries once took. A no-op elsewhere."""
    global _TRIM
    if _TRIM is None:
        import ctypes
        import ctypes.util

        try:
            _TRIM = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
        except (OSError, AttributeError):
            _TRIM = False
    if _TRIM:
        _TRIM(0)


_TRIM: Any = None
