"""``fsd detect --ckpt CKPT SWEEP.feather [--out img.png]``: one sweep -> printed boxes and a BEV image."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "detect",
        help="run a checkpoint on one LiDAR sweep: print the boxes and write a BEV image",
        description="SWEEP: an AV2 sweep (sensors/lidar/<timestamp_ns>.feather) with the model's channels.",
    )
    p.add_argument("sweep", help="AV2 sweep .feather file")
    p.add_argument(
        "--ckpt",
        required=True,
        help="checkpoint written by fsd train (with --backend onnxruntime: a folder written by fsd export)",
    )
    p.add_argument(
        "--backend",
        choices=("torch", "onnxruntime"),
        default="torch",
        help="torch: the checkpoint's PyTorch model; onnxruntime: the ONNX graphs of fsd export (CPU)",
    )
    p.add_argument("--out", help="BEV image path (default: SWEEP name with .png in the current folder)")
    p.add_argument("--score-threshold", type=float, default=0.1, help="boxes below this score are not shown")
    p.add_argument("--device", default="auto")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from fsd.api import load
    from fsd.data.av2 import read_sweep
    from fsd.viz.bev import draw_bev

    sweep = Path(args.sweep)
    ckpt = Path(args.ckpt)
    if args.backend == "onnxruntime" and not ckpt.is_dir():
        raise ValueError(f"--ckpt {ckpt}: --backend onnxruntime needs the folder written by fsd export")
    if args.backend == "torch" and ckpt.is_dir():
        raise ValueError(f"--ckpt {ckpt}: a folder; an exported model runs with --backend onnxruntime")
    det = load(ckpt, device=args.device)
    channels = det.task.point_channels
    points = read_sweep(sweep, channels, allow_empty=True)
    dets = det(points)
    keep = (dets.scores >= args.score_threshold).cpu().numpy()
    boxes = dets.boxes.detach().cpu().numpy()[keep]
    scores = dets.scores.detach().cpu().numpy()[keep]
    names = dets.names()[keep] if len(dets) else np.zeros(0, dtype=str)
    print(f"{sweep}: {len(points)} points, {len(boxes)} boxes with score >= {args.score_threshold}")
    header = ("class", "score", "x", "y", "z", "length", "width", "height", "yaw")
    print(f"{header[0]:<12}" + "".join(f"{h:>8}" for h in header[1:]))
    for n, sc, b in zip(names, scores, boxes):
        print(f"{n:<12}{sc:8.3f}" + "".join(f"{v:8.2f}" for v in b[:6]) + f"{b[6]:8.3f}")
    out = Path(args.out) if args.out else Path(sweep.stem + ".png")
    draw_bev(
        out,
        points,
        pred_boxes=boxes.reshape(-1, boxes.shape[1] if boxes.ndim == 2 else 7),
        pred_scores=scores,
        pred_names=names,
        title=f"fsd detect: {sweep.name}",
    )
    print(f"wrote {out}")
    return 0
