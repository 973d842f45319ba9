"""The training loop: AdamW + one-cycle, gradient clipping, AMP on CUDA, checkpoints, exact resume, DDP.

Models follow one interface: ``model(batch: PointBatch, step: int) -> dict[str, Tensor]`` with a scalar
``"loss"`` (other entries are logged), and ``model.predict(batch) -> list[Detections]``.

Repeatability: sample order comes from ``DistributedSampler(seed=train.seed)`` and epoch, augmentation from
``(seed, epoch, sample index)`` (see :class:`fsd.data.dataset.DetectionDataset`), model randomness from the
torch generator whose state is checkpointed. So a run resumed from step k computes exactly what the
uninterrupted run computes after step k.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import torch
import yaml
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from fsd.config import to_dict
from fsd.data.dataset import DetectionDataset, collate
from fsd.engine.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from fsd.engine.config import RunConfig, TrainConfig
from fsd.engine.distributed import DistInfo, any_true, barrier, init_distributed, unwrap_model, wrap_model

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "last.pt"


class NonFiniteLossError(RuntimeError):
    """Training stopped at ``step`` because the loss (or gradient norm) was NaN / inf."""

    def __init__(self, step: int, what: str, values: dict[str, float], checkpoint: Path | None) -> None:
        self.step = step
        self.checkpoint = checkpoint
        kept = (
            f"last good checkpoint kept: {checkpoint}" if checkpoint else "no checkpoint had been written yet"
        )
        terms = ", ".join(f"{k}={v:.4g}" for k, v in values.items())
        super().__init__(f"non-finite {what} at step {step} ({terms}); training stopped; {kept}")


@dataclass
class TrainResult:
    """What a run did: the final step, its checkpoint and the mean loss terms of every logging interval."""

    step: int
    checkpoint: Path | None
    history: list[dict[str, float]] = field(default_factory=list)
    stopped_early: bool = False
    seconds: float = 0.0


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (all devices)."""
    import random

    random.seed(seed)
    np.random.seed(seed % (2**32))  # noqa: NPY002 - libraries may use the global generator
    torch.manual_seed(seed)


def param_groups(
    model: nn.Module, weight_decay: float, no_decay: str = "norm_and_bias"
) -> list[dict[str, Any]]:
    """Two AdamW groups: weight decay on the rest, none on ``no_decay``: "norm_and_bias" (norm parameters
    and every bias / 1-d parameter) or "norm" (the release's paramwise_cfg ``{'norm': decay_mult 0}``:
    only the parameters of BatchNorm / LayerNorm layers; biases are decayed)."""
    if no_decay not in ("norm", "norm_and_bias"):
        raise ValueError(f"train.no_decay: {no_decay!r} is not one of norm / norm_and_bias")
    norm_types = (nn.modules.batchnorm._NormBase, nn.LayerNorm, nn.GroupNorm)
    norm_params = {id(p) for m in model.modules() if isinstance(m, norm_types) for p in m.parameters(False)}
    decay: list[nn.Parameter] = []
    skip: list[nn.Parameter] = []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        if no_decay == "norm":
            exempt = id(p) in norm_params
        else:
            exempt = id(p) in norm_params or p.ndim <= 1 or name.endswith(".bias")
        (skip if exempt else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": skip, "weight_decay": 0.0}]


def build_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over :func:`param_groups` (``cfg.no_decay``) with ``cfg.betas``."""
    groups = param_groups(model, cfg.weight_decay, cfg.no_decay)
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=cfg.betas)


def build_scheduler(
    opt: torch.optim.Optimizer, cfg: TrainConfig, total_steps: int
) -> torch.optim.lr_scheduler.OneCycleLR:
    """One cycle: lr rises from ``lr / div_factor`` to ``lr`` over ``pct_start`` of the run, then
    cosine-anneals to ``lr / div_factor / final_div_factor``."""
    return torch.optim.lr_scheduler.OneCycleLR(
        opt,
        max_lr=cfg.lr,
        total_steps=max(total_steps, 2),
        pct_start=cfg.pct_start,
        div_factor=cfg.div_factor,
        final_div_factor=cfg.final_div_factor,
        cycle_momentum=False,
    )


class ResumableSampler(torch.utils.data.Sampler[int]):
    """A :class:`DistributedSampler` whose epoch can start after the first ``skip`` samples (for resume)."""

    def __init__(self, dataset: DetectionDataset, info: DistInfo, seed: int) -> None:
        self.inner: DistributedSampler[int] = DistributedSampler(
            dataset, num_replicas=info.world_size, rank=info.rank, shuffle=True, seed=seed, drop_last=False
        )
        self.skip = 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.inner.set_epoch(epoch)
        self.skip = skip

    def __iter__(self) -> Iterator[int]:
        return iter(list(self.inner)[self.skip :])

    def __len__(self) -> int:
        return len(self.inner) - self.skip


class Progress:
    """One plain stderr line per logging interval: step, epoch, loss terms, lr, rate and ETA."""

    def __init__(self, total: int, start: int, stream: IO[str] | None) -> None:
        self.total, self.start, self.stream = total, start, stream
        self.t0 = time.monotonic()

    def line(self, step: int, epoch: int, losses: dict[str, float], lr: float) -> str:
        elapsed = time.monotonic() - self.t0
        rate = (step - self.start) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - step) / rate if rate > 0 else float("nan")
        terms = " ".join(f"{k} {v:.4f}" for k, v in losses.items() if k != "loss")
        text = (
            f"step {step}/{self.total} epoch {epoch} loss {losses.get('loss', float('nan')):.4f} [{terms}] "
            f"lr {lr:.2e} {rate:.2f} it/s ETA {_duration(eta)}"
        )
        if self.stream is not None:
            print(text, file=self.stream, flush=True)
        return text


def _duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _tensorboard(out_dir: Path, info: DistInfo) -> Any:
    if not info.is_main:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard not installed: scalars go to the progress line only
        return None
    return SummaryWriter(str(out_dir / "tensorboard"))


def _autocast(device: torch.device, cfg: TrainConfig) -> contextlib.AbstractContextManager[Any]:
    if device.type == "cuda" and cfg.amp:
        return torch.autocast("cuda", dtype=torch.bfloat16 if cfg.amp_dtype == "bf16" else torch.float16)
    return contextlib.nullcontext()


def train(
    cfg: RunConfig,
    model: nn.Module,
    dataset: DetectionDataset,
    out_dir: str | Path,
    *,
    resume: bool = False,
    info: DistInfo | None = None,
    stop_after_step: int | None = None,
    time_budget_s: float | None = None,
    progress_stream: IO[str] | None = sys.stderr,
) -> TrainResult:
    """Train ``model`` on ``dataset``; checkpoints go to ``out_dir/last.pt`` every ``train.ckpt_every`` steps
    and at the end.

    resume:          continue from ``out_dir/last.pt`` (fresh start, with a warning, when there is none).
    info:            the process's place in a torchrun job (default: read from the environment).
    stop_after_step: return after this step as if killed (tests of resume; the run is not finished).
    time_budget_s:   stop (with a checkpoint, ``stopped_early``) once this many seconds have passed.
    Raises :class:`NonFiniteLossError` on a NaN / inf loss; the last good checkpoint is left untouched.
    """
    t_start = time.monotonic()
    tc = cfg.train
    out = Path(out_dir)
    info = info or init_distributed(tc.device)
    device = info.device
    if info.is_main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    ckpt_path = out / CHECKPOINT_NAME

    sampler = ResumableSampler(dataset, info, tc.seed)
    steps_per_epoch = len(sampler.inner) // tc.batch_size
    if steps_per_epoch == 0:
        raise ValueError(
            f"training set has {len(dataset)} samples, fewer than one batch of {tc.batch_size} per process "
            f"x {info.world_size} processes"
        )
    total = tc.max_steps if tc.max_steps is not None else tc.epochs * steps_per_epoch
    num_epochs = math.ceil(total / steps_per_epoch)

    model.to(device)
    opt = build_optimizer(model, tc)
    sched = build_scheduler(opt, tc, total)
    use_scaler = device.type == "cuda" and tc.amp and tc.amp_dtype == "fp16"
    scaler = torch.amp.GradScaler("cuda", enabled=use_scaler)
    step = 0
    if resume:
        if ckpt_path.exists():
            state = load_checkpoint(ckpt_path, map_location=device)
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            sched.load_state_dict(state["scheduler"])
            scaler.load_state_dict(state["scaler"])
            step = int(state["step"])
            set_rng_state(state["rng"])
            log.info("resumed from %s at step %d", ckpt_path, step)
        else:
            log.warning("--resume: %s does not exist; starting from step 0", ckpt_path)
    last_good: Path | None = ckpt_path if ckpt_path.exists() else None
    ddp_model = wrap_model(model, info)
    ddp_model.train()

    loader = DataLoader(
        dataset,
        batch_size=tc.batch_size,
        sampler=sampler,
        drop_last=True,
        num_workers=cfg.data.num_workers,
        collate_fn=functools.partial(
            collate, class_names=dataset.class_map, channels=cfg.model.point_channels
        ),
        pin_memory=device.type == "cuda",
        # Own generator: creating an epoch iterator must not draw from the global RNG (resume exactness).
        generator=torch.Generator().manual_seed(tc.seed),
    )
    tb = _tensorboard(out, info)
    progress = Progress(total, step, progress_stream if info.is_main else None)
    history: list[dict[str, float]] = []
    sums: dict[str, float] = {}
    count = 0

    def save(at_step: int) -> Path:
        payload = {
            "model": unwrap_model(ddp_model).state_dict(),
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "scaler": scaler.state_dict(),
            "step": at_step,
            "rng": rng_state(),
            "config": to_dict(cfg),
            "class_names": list(cfg.model.class_names),
        }
        if info.is_main:
            save_checkpoint(ckpt_path, payload)
        barrier(info)
        return ckpt_path

    try:
        while step < total:
            epoch = step // steps_per_epoch
            dataset.set_epoch(epoch, last_epoch=epoch >= num_epochs - tc.copy_paste_off_epochs)
            sampler.set_epoch(epoch, skip=(step % steps_per_epoch) * tc.batch_size)
            for batch in loader:
                batch = batch.to(device)
                with _autocast(device, tc):
                    losses = ddp_model(batch, step)
                if "loss" not in losses:
                    raise KeyError(f"the model's forward returned no 'loss' entry (got {sorted(losses)})")
                loss = losses["loss"]
                values = {
                    k: float(v.detach().float())
                    for k, v in losses.items()
                    if torch.is_tensor(v) and v.ndim == 0
                }
                if any_true(not math.isfinite(values["loss"]), info):
                    raise NonFiniteLossError(step, "loss", values, last_good)
                opt.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.unscale_(opt)
                params = [p for p in model.parameters() if p.grad is not None]
                if tc.grad_clip is not None and params:
                    norm = float(torch.nn.utils.clip_grad_norm_(params, tc.grad_clip))
                    if not use_scaler and any_true(not math.isfinite(norm), info):
                        raise NonFiniteLossError(
                            step, "gradient norm", {**values, "grad_norm": norm}, last_good
                        )
                lr_used = float(opt.param_groups[0]["lr"])
                scaler.step(opt)
                scaler.update()
                sched.step()
                step += 1
                for k, v in values.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
                if step % tc.log_every == 0 or step == total:
                    means = {k: v / count for k, v in sums.items()}
                    lr = lr_used
                    progress.line(step, epoch, means, lr)
                    history.append({"step": float(step), **means, "lr": lr})
                    if tb is not None:
                        for k, v in means.items():
                            tb.add_scalar(f"train/{k}", v, step)
                        tb.add_scalar("train/lr", lr, step)
                    sums, count = {}, 0
                if step % tc.ckpt_every == 0 or step == total:
                    last_good = save(step)
                if stop_after_step is not None and step >= stop_after_step:
                    return TrainResult(step, last_good, history, False, time.monotonic() - t_start)
                over = time_budget_s is not None and time.monotonic() - t_start > time_budget_s
                if step < total and any_true(over, info):
                    log.warning(
                        "time budget of %.0f s spent: stopping at step %d of %d", time_budget_s, step, total
                    )
                    last_good = save(step)
                    return TrainResult(step, last_good, history, True, time.monotonic() - t_start)
                if step >= total or step % steps_per_epoch == 0:
                    break
    finally:
        if tb is not None:
            tb.close()
    return TrainResult(step, last_good, history, False, time.monotonic() - t_start)
