"""``fsd detect --ckpt CKPT SWEEP [--out img.png] [--rrd REC.rrd]``: one sweep -> printed boxes, a BEV image.

SWEEP is any single-sweep file :func:`fsd.data.point_files.read_points` reads (.bin, .npy, .pcd, .ply,
.feather, .parquet).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fsd.cli.checks import (
    IMAGE_SUFFIXES,
    RECORDING_SUFFIXES,
    add_overwrite_flag,
    input_file,
    input_path,
    output_file,
)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "detect",
        help="run a checkpoint on one LiDAR sweep: print the boxes and write a BEV image",
        description="SWEEP: one sweep with the model's channels: an AV2 sweep (.feather), a KITTI .bin "
        "(float32 x y z intensity), .npy (N, 4), .pcd (ascii/binary), .ply or a .parquet point table.",
    )
    p.add_argument("sweep", help="sweep file (.feather, .bin, .npy, .pcd, .ply, .parquet)")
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
    p.add_argument("--rrd", help="also write a rerun recording (.rrd) of the sweep and its boxes")
    p.add_argument("--device", default="auto")
    add_overwrite_flag(p, "image and recording")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from fsd.api import load
    from fsd.cli.view import rerun_missing
    from fsd.data.point_files import read_points
    from fsd.structures import Frame
    from fsd.viz.bev import draw_bev

    sweep = input_file(args.sweep, "SWEEP")
    ckpt = input_path(args.ckpt, "--ckpt")
    if args.backend == "onnxruntime" and not ckpt.is_dir():
        raise ValueError(f"--ckpt {ckpt}: --backend onnxruntime needs the folder written by fsd export")
    if args.backend == "torch" and ckpt.is_dir():
        raise ValueError(f"--ckpt {ckpt}: a folder; an exported model runs with --backend onnxruntime")
    out = Path(args.out) if args.out else Path(sweep.stem + ".png")
    output_file(out, "--out", overwrite=args.overwrite, suffixes=IMAGE_SUFFIXES)
    if args.rrd:
        output_file(args.rrd, "--rrd", overwrite=args.overwrite, suffixes=RECORDING_SUFFIXES)
        if rerun_missing("detect"):
            return 2
    det = load(ckpt, device=args.device)
    channels = det.task.point_channels
    points, _ = read_points(sweep, channels)
    frame = Frame(points=points, timestamp_ns=0, channels=channels, log_id=sweep.stem)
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
    draw_bev(
        out,
        points,
        pred_boxes=boxes.reshape(-1, boxes.shape[1] if boxes.ndim == 2 else 7),
        pred_scores=scores,
        pred_names=names,
        title=f"fsd detect: {sweep.name}",
    )
    print(f"wrote {out}")
    if args.rrd:
        from fsd.structures import Boxes3D
        from fsd.viz.recording import Recording, ScoredBoxes

        rec = Recording(args.rrd, name=sweep.stem)
        rec.log_frame(frame, ScoredBoxes(Boxes3D(boxes.reshape(-1, boxes.shape[-1])[:, :7]), names, scores))
        print(f"wrote {rec.close()}")
    return 0
