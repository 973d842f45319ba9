"""``fsd eval CONFIG --ckpt CKPT [--data DIR] [--split S] [--out DIR]``: metrics.json and report.md."""

from __future__ import annotations

import argparse
from pathlib import Path

from fsd.cli.checks import add_overwrite_flag, input_file, output_folder


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a checkpoint (Waymo-style and AV2-style metrics, vehicle-length breakdown)",
        description="Runs the checkpoint's model over a split and writes OUT/metrics.json and OUT/report.md. "
        "The model comes from the checkpoint's stored config; data and eval settings from CONFIG.",
    )
    p.add_argument("config", help="YAML file or packaged config name (small, waymo, av2)")
    p.add_argument("--ckpt", required=True, help="checkpoint written by fsd train")
    p.add_argument("--data", help="dataset root (overrides data.root)")
    p.add_argument("--split", help="split to evaluate (default eval.split)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", help="output folder (default: next to the checkpoint, eval/)")
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1, ...")
    add_overwrite_flag(p, "metrics.json and report.md")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.engine.config import load_run_config
    from fsd.engine.data import eval_dataset, open_split
    from fsd.engine.distributed import pick_device
    from fsd.engine.evaluate import evaluate

    overrides = list(args.overrides)
    if args.data:
        overrides.append(f"data.root={args.data}")
    cfg = load_run_config(args.config, overrides)
    input_file(args.ckpt, "--ckpt")
    out = Path(args.out) if args.out else Path(args.ckpt).resolve().parent / "eval"
    output_folder(out, "--out", overwrite=args.overwrite, holds=("metrics.json", "report.md"))
    device = pick_device(args.device)
    model, ckpt_cfg = model_from_checkpoint(args.ckpt, device)
    cfg = replace(cfg, model=ckpt_cfg.model)
    split, field = (args.split, "--split") if args.split else (cfg.eval.split, "eval.split")
    dataset = eval_dataset(cfg, open_split(cfg.data.root, split, field, explicit=bool(args.split)))
    res = evaluate(
        model,
        dataset,
        cfg.model.point_channels,
        out,
        device=device,
        batch_size=cfg.eval.batch_size,
        max_range_m=cfg.eval.max_range,
        title=f"Evaluation of {args.ckpt} on {split}",
    )
    ap = res.vehicle_l1_ap
    print(res.report_path.read_text())
    print(f"Vehicle LEVEL_1 3D AP (IoU 0.7): {'n/a' if ap is None else f'{ap:.4f}'}")
    print(f"wrote {res.metrics_path} and {res.report_path}")
    return 0
