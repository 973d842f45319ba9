"""``fsd train CONFIG [--set key=value ...] [--out DIR] [--resume] [--data DIR]`` (torchrun-ready)."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train",
        help="train a detector from a YAML config",
        description="Train FSD. Multi-GPU: torchrun --nproc_per_node=N -m fsd.cli train CONFIG ...",
    )
    p.add_argument("config", help="YAML file or packaged config name (small, waymo, av2)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config entry, e.g. --set train.max_steps=100 (repeatable)",
    )
    p.add_argument("--data", help="dataset root (overrides data.root)")
    p.add_argument("--out", help="run folder for checkpoints and logs (default runs/<config name>)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt exactly where it stopped")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsd.engine.checkpoint import build_model
    from fsd.engine.config import load_run_config
    from fsd.engine.data import open_split, train_dataset
    from fsd.engine.distributed import init_distributed, shutdown
    from fsd.engine.train import NonFiniteLossError, seed_everything, train

    overrides = list(args.overrides)
    if args.data:
        overrides.append(f"data.root={args.data}")
    cfg = load_run_config(args.config, overrides)
    out = Path(args.out) if args.out else Path("runs") / Path(str(args.config)).stem
    info = init_distributed(cfg.train.device)
    try:
        seed_everything(cfg.train.seed)
        model = build_model(cfg)
        sequences = open_split(cfg.data.root, cfg.data.train_split)
        dataset = train_dataset(cfg, sequences)
        log.info("training on %d samples from %d logs; run folder %s", len(dataset), len(sequences), out)
        try:
            result = train(cfg, model, dataset, out, resume=args.resume, info=info)
        except NonFiniteLossError as e:
            print(f"fsd train: {e}", file=sys.stderr)
            return 1
        if info.is_main:
            print(f"trained {result.step} steps; checkpoint {result.checkpoint}")
    finally:
        shutdown(info)
    return 0
