"""Training, evaluation and prediction loops, checkpoints and multi-process (torchrun / DDP) plumbing."""

from fsd.engine.config import DataConfig, EvalConfig, RunConfig, TrainConfig, load_run_config

__all__ = ["DataConfig", "EvalConfig", "RunConfig", "TrainConfig", "load_run_config"]
