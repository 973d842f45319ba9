"""Two CPU processes on gloo: one step with batch 1 per process == one step of one process with batch 2."""

from __future__ import annotations

import os
import socket
import sys
from dataclasses import replace
from pathlib import Path

import torch
import torch.multiprocessing as mp

from fsd.engine.checkpoint import load_checkpoint
from fsd.engine.config import RunConfig, TrainConfig
from fsd.engine.distributed import DistInfo, init_distributed, shutdown
from fsd.engine.train import train

HERE = Path(__file__).resolve().parent


def _cfg(batch_size: int, steps: int) -> RunConfig:
    base = RunConfig()
    tc = TrainConfig(
        batch_size=batch_size,
        max_steps=steps,
        lr=1e-2,
        log_every=1,
        ckpt_every=100,
        device="cpu",
        grad_clip=1.0,
    )
    return replace(base, model=replace(base.model, point_channels=("x", "y", "z", "intensity")), train=tc)


def _worker(rank: int, world: int, port: int, out: str, steps: int) -> None:
    sys.path.insert(0, str(HERE))
    from _engine_helpers import TinyDetector, make_dataset, make_sequences

    os.environ.update(
        RANK=str(rank),
        WORLD_SIZE=str(world),
        LOCAL_RANK=str(rank),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    torch.set_num_threads(1)
    info = init_distributed("cpu")
    try:
        torch.manual_seed(0)
        model = TinyDetector()
        model.dropout.p = 0.0  # dropout masks would differ between one batch of 2 and two batches of 1
        train(_cfg(1, steps), model, make_dataset(make_sequences()), out, info=info, progress_stream=None)
    finally:
        shutdown(info)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_two_process_step_equals_one_process_step(tmp_path: Path) -> None:
    from _engine_helpers import TinyDetector, make_dataset, make_sequences

    steps = 2
    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path / "ddp"), steps), nprocs=2, join=True)
    ddp = load_checkpoint(tmp_path / "ddp" / "last.pt")

    torch.manual_seed(0)
    model = TinyDetector()
    model.dropout.p = 0.0
    init = {k: v.clone() for k, v in model.state_dict().items()}
    train(
        _cfg(2, steps),
        model,
        make_dataset(make_sequences()),
        tmp_path / "single",
        info=DistInfo(),
        progress_stream=None,
    )
    single = load_checkpoint(tmp_path / "single" / "last.pt")
    assert ddp["step"] == single["step"] == steps
    for k, v in single["model"].items():
        torch.testing.assert_close(ddp["model"][k], v, rtol=1e-5, atol=1e-6, msg=f"parameter {k} differs")
    # The step did move the weights (the comparison is not between two untouched models).
    assert any(not torch.allclose(init[k], v) for k, v in single["model"].items())
