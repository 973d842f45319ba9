"""``fsd train CONFIG [--set key=value ...] [--out DIR] [--resume] [--init CKPT] [--data DIR]``

torchrun-ready.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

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
    p.add_argument(
        "--init",
        metavar="CKPT",
        help="start from the weights of a (single-frame) FSD checkpoint; for FSD++ / FSD_Nf the extra input "
        "channels start at zero, so the model begins as that FSD (ignored with --resume)",
    )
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
        init = args.init or cfg.train.init_from
        if init and not args.resume:
            _init_from(model, init, tuple(cfg.model.point_channels))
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


def _init_from(model: torch.nn.Module, ckpt: str, channels: tuple[str, ...]) -> None:
    """Load ``ckpt``'s weights into ``model`` (``fsd.temporal.training.init_from_single_frame``)."""
    from fsd.engine.checkpoint import model_from_checkpoint
    from fsd.temporal.training import init_from_single_frame

    single, single_cfg = model_from_checkpoint(ckpt)
    single_channels = tuple(single_cfg.model.point_channels)
    left = init_from_single_frame(model, single.state_dict(), single_channels, channels)
    log.info("--init %s: weights copied, %d tensors left as initialised", ckpt, len(left))
    if left:
        log.warning("--init %s: left as initialised: %s", ckpt, ", ".join(left))
