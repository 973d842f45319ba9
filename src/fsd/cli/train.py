"""``fsd train CONFIG [--set key=value ...] [--out DIR] [--resume] [--init CKPT] [--data DIR]``

torchrun-ready.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from fsd.cli.checks import UsageError, add_overwrite_flag, input_file, output_folder

if TYPE_CHECKING:
    import torch

    from fsd.engine.config import RunConfig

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
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/last.pt exactly where it stopped, with the stored config (only data, device, "
        "logging, checkpoint and eval entries may change)",
    )
    p.add_argument(
        "--init",
        metavar="CKPT",
        help="start from the weights of a (single-frame) FSD checkpoint; for FSD++ / FSD_Nf the extra input "
        "channels start at zero, so the model begins as that FSD (ignored with --resume)",
    )
    add_overwrite_flag(p, "runs (OUT/last.pt, config.yaml, run.json) when not resuming")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from fsd.engine.config import load_run_config
    from fsd.engine.data import open_split, train_dataset
    from fsd.engine.distributed import init_distributed, shutdown
    from fsd.engine.train import NonFiniteLossError, seed_everything, train
    from fsd.models.build import build_model

    overrides = list(args.overrides)
    if args.data:
        overrides.append(f"data.root={args.data}")
    cfg = load_run_config(args.config, overrides)
    out = Path(args.out) if args.out else Path("runs") / Path(str(args.config)).stem
    cfg = _check_run_folder(args, cfg, out, overrides)
    if args.init and not args.resume:
        input_file(args.init, "--init")
    info = init_distributed(cfg.train.device)
    try:
        seed_everything(cfg.train.seed)
        model = build_model(cfg)
        init = args.init or cfg.train.init_from
        if init and not args.resume:
            _init_from(model, init, tuple(cfg.model.point_channels))
        sequences = open_split(cfg.data.root, cfg.data.train_split, "data.train_split")
        dataset = train_dataset(cfg, sequences)
        log.info("training on %d samples from %d logs; run folder %s", len(dataset), len(sequences), out)
        if args.overwrite and info.is_main:
            # Only now, every check passed: the old run's files go (a stop must not name its last.pt).
            from fsd.engine.train import CHECKPOINT_NAME, CONFIG_NAME, RECORD_NAME

            for name in (CHECKPOINT_NAME, CONFIG_NAME, RECORD_NAME):
                (out / name).unlink(missing_ok=True)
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


def _check_run_folder(args: argparse.Namespace, cfg: RunConfig, out: Path, overrides: list[str]) -> RunConfig:
    """Before any work: OUT writable; an existing run only continued with --resume or replaced with
    --overwrite (its files are removed once every check has passed, just before training). Returns the
    config to use: with --resume the stored one plus this command's --set / --data (only the changes
    ``fsd.engine.train.resumed_config`` allows)."""
    from fsd.config import apply_overrides, from_dict, to_dict
    from fsd.engine.train import CHECKPOINT_NAME, CONFIG_NAME, RECORD_NAME, resumed_config, stored_config

    run_files = (CHECKPOINT_NAME, CONFIG_NAME, RECORD_NAME)
    output_folder(out, "--out", overwrite=args.resume or args.overwrite, holds=run_files)
    if args.resume and args.overwrite:
        raise UsageError("--resume and --overwrite contradict each other: continue the run or replace it")
    if args.resume:
        stored = stored_config(out)
        if stored is None:
            return cfg
        requested = from_dict(type(stored), apply_overrides(to_dict(stored), overrides))
        resumed, _ = resumed_config(stored, requested, out / CHECKPOINT_NAME)
        differ = [k for k, v in to_dict(cfg).items() if to_dict(resumed).get(k) != v]
        if differ:
            log.warning(
                "--resume: %s differs from the stored config of %s in section(s) %s; the stored values are "
                "used (a resumed run is the same run)",
                args.config,
                out,
                ", ".join(differ),
            )
        return requested
    return cfg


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
