"""``fsd view PATH [--pred PRED] [--stream-out DIR] [--out REC.rrd | --serve]``: a log in 3D over time.

Points coloured by height or intensity, GT and predicted boxes with class / score labels, the ego pose and
trajectory, one timeline over the sweep timestamps (:mod:`fsd.viz.recording`). ``--out`` writes an ``.rrd``
(open it with ``rerun REC.rrd`` on any machine); ``--serve`` serves rerun's web viewer on a local port (for a
headless machine: forward the port). FSD++ residual / skeleton points and seeds come from the ``--parts-out``
folder of an ``fsd stream`` run (``--stream-out``), or directly from ``fsd stream --rrd``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from fsd.cli.checks import RECORDING_SUFFIXES, add_overwrite_flag, output_file


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "view",
        help="write a log (any layout) with its boxes and predictions as a rerun recording, or serve it",
        description="Needs the optional viewer extra: pip install 'fsd[viewer]'.",
    )
    p.add_argument("path", help="a log, a split or a dataset root (AV2, KITTI, custom, Waymo v2)")
    p.add_argument(
        "--log", dest="log_id", help="the log to show when PATH holds several (default: the first)"
    )
    p.add_argument("--pred", help="predictions of this log (AV2 .feather, as fsd predict/stream --out write)")
    p.add_argument(
        "--stream-out",
        help="the --parts-out folder of an fsd stream run: its FSD++ residual / skeleton points and seeds",
    )
    target = p.add_mutually_exclusive_group(required=True)
    target.add_argument("--out", help="recording file to write (.rrd; an existing one needs --overwrite)")
    target.add_argument("--serve", action="store_true", help="serve rerun's web viewer on --web-port")
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port with --serve")
    p.add_argument("--grpc-port", type=int, default=9876, help="data port the web viewer reads with --serve")
    p.add_argument("--color-by", choices=("height", "intensity"), default="height")
    p.add_argument("--max-sweeps", type=int, help="only the first N sweeps")
    p.add_argument("--score-threshold", type=float, default=0.1, help="predictions below this are not shown")
    add_overwrite_flag(p, "recording")
    p.set_defaults(func=run)


def check_args(args: argparse.Namespace) -> None:
    """Argument checks before any work (paths exist, the output does not, numbers in range)."""
    if not Path(args.path).exists():
        raise FileNotFoundError(f"dataset path not found: {args.path}")
    if args.pred is not None:
        if not Path(args.pred).is_file():
            raise FileNotFoundError(f"--pred {args.pred}: no such file")
        if Path(args.pred).suffix != ".feather":
            raise ValueError(f"--pred {args.pred}: expected AV2 predictions (.feather)")
    if args.stream_out is not None and not Path(args.stream_out).is_dir():
        raise FileNotFoundError(f"--stream-out {args.stream_out}: no such folder")
    if args.out is not None:
        output_file(args.out, "--out", overwrite=args.overwrite, suffixes=RECORDING_SUFFIXES)
    if args.max_sweeps is not None and args.max_sweeps < 1:
        raise ValueError(f"--max-sweeps must be >= 1, got {args.max_sweeps}")


def rerun_missing(command: str) -> bool:
    """True (after printing the one line that says what to install) when rerun-sdk is absent."""
    from fsd.viz.recording import ViewerUnavailable, require_rerun

    try:
        require_rerun()
    except ViewerUnavailable as e:
        print(f"fsd {command}: error: {e}", file=sys.stderr)
        return True
    return False


def run(args: argparse.Namespace) -> int:
    from fsd.data.av2 import read_predictions
    from fsd.data.loading import open_dataset, open_log
    from fsd.viz.recording import Recording, ScoredBoxes
    from fsd.viz.stream_parts import StreamParts, parts_path

    check_args(args)
    if rerun_missing("view"):
        return 2
    if args.log_id is not None:
        log = open_log(args.path, args.log_id)
    else:
        logs = open_dataset(args.path)
        log = logs[0]
        if len(logs) > 1:
            print(f"{args.path} holds {len(logs)} logs; showing {log.log_id} (choose with --log)")
    if args.stream_out is not None and not any((Path(args.stream_out) / log.log_id).glob("*.npz")):
        raise ValueError(f"--stream-out {args.stream_out}: no FSD++ steps of log {log.log_id}")
    preds = read_predictions(args.pred).select(log_id=log.log_id) if args.pred else None
    if preds is not None and len(preds) == 0:
        raise ValueError(f"--pred {args.pred}: no predictions of log {log.log_id}")
    rec = Recording(
        args.out, serve=args.serve, web_port=args.web_port, grpc_port=args.grpc_port,
        color_by=args.color_by, name=log.log_id,
    )  # fmt: skip
    n = len(log) if args.max_sweeps is None else min(len(log), args.max_sweeps)
    shown = stepped = 0
    try:
        for i in range(n):
            frame = log[i]
            scored = None
            if preds is not None:
                p = preds.select(timestamp_ns=frame.timestamp_ns)
                keep = p.scores >= args.score_threshold
                scored = ScoredBoxes(p.boxes[keep], p.categories[keep], p.scores[keep])
                shown += len(scored.boxes)
            parts = None
            if args.stream_out is not None:
                path = parts_path(args.stream_out, log.log_id, frame.timestamp_ns)
                parts = StreamParts.load(path) if path.is_file() else None
                stepped += parts is not None
            rec.log_frame(frame, predictions=scored, stream_parts=parts)
    except BaseException:
        rec.abort()
        raise
    out = rec.close()
    total_boxes = "" if preds is None else f", {shown} predictions"
    if args.stream_out is not None:
        total_boxes += f", FSD++ parts of {stepped} steps"
    if out is not None:
        print(f"wrote {out}: log {log.log_id}, {n} sweeps{total_boxes} (open it with: rerun {out})")
    if args.serve:
        print(f"serving {log.log_id} ({n} sweeps) at {rec.viewer_url}; Ctrl-C stops", flush=True)
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            pass
    return 0
