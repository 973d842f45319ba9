"""``fsd predict CONFIG --ckpt CKPT --data DIR --out FILE [--format F] [--gt FILE]`` (parquet/feather/bin)."""

from __future__ import annotations

import argparse

from fsd.cli.checks import (
    UsageError,
    add_overwrite_flag,
    distinct_outputs,
    input_file,
    input_path,
    output_file,
)

# The ground-truth table is written in the predictions' format.
_GT_SUFFIXES = {"waymo": (".parquet", ".pq"), "av2": (".feather", ".arrow")}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "predict",
        help="write predictions for `fsd metrics` (Waymo parquet or AV2 feather)",
        description="Format from the extension (.parquet = waymo, .feather = av2) unless --format is given.",
    )
    p.add_argument("config", help="YAML file or packaged config name (small, waymo, av2)")
    p.add_argument("--ckpt", required=True, help="checkpoint written by fsd train")
    p.add_argument("--data", required=True, help="a dataset root, split or log")
    p.add_argument("--out", required=True, help="prediction file (.parquet or .feather)")
    p.add_argument(
        "--format",
        choices=("waymo", "av2", "waymo-submission"),
        help="file format (default from --out: .parquet waymo, .feather av2, .bin Waymo submission)",
    )
    p.add_argument("--split", help="split under --data (default eval.split when that folder exists)")
    p.add_argument("--gt", help="also write the matching ground-truth table here")
    p.add_argument("--device", default="auto")
    add_overwrite_flag(p, "prediction and ground-truth files")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.data import eval_dataset, open_split
    from fsd.engine.distributed import pick_device
    from fsd.engine.evaluate import run_inference
    from fsd.engine.predict import format_from_path, write_predictions

    fmt = format_from_path(args.out, args.format)
    out = output_file(args.out, "--out", overwrite=args.overwrite)
    if args.gt is not None:
        if fmt == "waymo-submission":
            raise UsageError("--gt: a Waymo submission (.bin) has no ground-truth table; drop --gt")
        gt = output_file(args.gt, "--gt", overwrite=args.overwrite, suffixes=_GT_SUFFIXES[fmt])
        distinct_outputs(("--out", out), ("--gt", gt))
    input_file(args.ckpt, "--ckpt")
    input_path(args.data, "--data")
    cfg = load_run_config(args.config, [f"data.root={args.data}"])
    device = pick_device(args.device)
    model, ckpt_cfg = model_from_checkpoint(args.ckpt, device)
    cfg = replace(cfg, model=ckpt_cfg.model)
    split, field = (args.split, "--split") if args.split else (cfg.eval.split, "eval.split")
    dataset = eval_dataset(cfg, open_split(args.data, split, field, explicit=bool(args.split)))
    frames, dets = run_inference(model, dataset, cfg.model.point_channels, device, cfg.eval.batch_size)
    rows = write_predictions(frames, dets, args.out, fmt, args.gt)
    print(f"wrote {rows} {fmt} predictions for {len(frames)} sweeps to {args.out}")
    return 0
