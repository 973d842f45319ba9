"""The training loop: AdamW + one-cycle, gradient clipping, AMP on CUDA, checkpoints, exact resume, DDP.

Models follow one interface: ``model(batch: PointBatch, step: int) -> dict[str, Tensor]`` with a scalar
``"loss"`` (other entries are logged), and ``model.predict(batch) -> list[Detections]``.

Repeatability: sample order comes from ``DistributedSampler(seed=train.seed)`` and epoch, augmentation from
``(seed, epoch, sample index)`` (see :class:`fsd.data.dataset.DetectionDataset`), model randomness from the
torch generator whose state is checkpointed, and kernels are deterministic at any thread count with
``train.deterministic`` (on by default on CPU). So a run resumed from step k computes exactly what the
uninterrupted run computes after step k.

Resume continues the same run: the stored config (``OUT/config.yaml``, the checkpoint's copy) is used, with
only the changes of :data:`RESUME_MAY_CHANGE` applied (and logged); any other change is refused naming the key
(:func:`resumed_config`). Divergence is caught where it starts: forward hooks on the model's top-level
submodules (its stages) stop the step at the first non-finite output, naming step and stage. Each start or
resume appends to ``OUT/run.json`` what wrote the folder (command line, versions, host, steps).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import logging
import math
import os
import platform
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

import numpy as np
import torch
import yaml
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler

from fsd import atomic
from fsd.config import ConfigError, from_dict, to_dict
from fsd.data.dataset import DetectionDataset, collate
from fsd.determinism import deterministic_algorithms
from fsd.engine.checkpoint import load_checkpoint, rng_state, save_checkpoint, set_rng_state
from fsd.engine.config import RunConfig, TrainConfig, stored_run_config
from fsd.engine.distributed import DistInfo, any_true, barrier, init_distributed, unwrap_model, wrap_model

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "last.pt"
CONFIG_NAME = "config.yaml"
RECORD_NAME = "run.json"

# Config entries a resumed run may change (logged): where the data is and how it is read, device, logging and
# checkpoint intervals, evaluation settings. Anything else would make the resumed run another run.
RESUME_MAY_CHANGE = (
    "data.root",
    "data.num_workers",
    "data.cache",
    "train.device",
    "train.log_every",
    "train.ckpt_every",
    "eval",
)


class NonFiniteLossError(RuntimeError):
    """Training stopped at ``step`` because the loss, the gradient norm or a stage's output was NaN / inf."""

    def __init__(self, step: int, what: str, values: dict[str, float], checkpoint: Path | None) -> None:
        self.step = step
        self.checkpoint = checkpoint
        kept = (
            f"last good checkpoint of this run kept: {checkpoint}"
            if checkpoint
            else "this run had written no checkpoint yet"
        )
        terms = f" ({', '.join(f'{k}={v:.4g}' for k, v in values.items())})" if values else ""
        super().__init__(f"non-finite {what} at step {step}{terms}; training stopped; {kept}")


# Vote offsets (metres) beyond this are divergence, not geometry (sensor ranges are a few hundred metres).
VOTE_LIMIT_M = 1e5


class NonFiniteActivation(FloatingPointError):
    """A stage (top-level submodule) of the model produced a NaN / inf output (raised by its forward hook)."""

    def __init__(self, stage: str, where: str, count: int, total: int) -> None:
        self.stage, self.where = stage, where
        super().__init__(f"{where} of stage '{stage}': {count} of {total} values non-finite or out of range")


def _tensors(value: Any, where: str, depth: int = 0) -> Iterator[tuple[str, torch.Tensor]]:
    """The tensors of a stage's output (tensors, tuples, lists, dicts, dataclasses), with their place."""
    if torch.is_tensor(value):
        yield where, value
    elif depth >= 4:
        return
    elif isinstance(value, tuple | list):
        for i, v in enumerate(value):
            yield from _tensors(v, f"{where}[{i}]", depth + 1)
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _tensors(v, f"{where}[{k!r}]", depth + 1)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            yield from _tensors(getattr(value, f.name), f"{where}.{f.name}", depth + 1)


def _check_finite(stage: str, value: Any, label: str) -> None:
    for where, t in _tensors(value, label):
        if t.is_floating_point() or t.is_complex():
            bad = ~torch.isfinite(t.detach())
            if bool(bad.any()):
                raise NonFiniteActivation(stage, where, int(bad.sum()), t.numel())


def _stage_hook(stage: str, module: nn.Module, inputs: Any, output: Any) -> None:
    _check_finite(stage, output, "output")
    # A vote head's offsets are decoded outside its forward (e.g. squared codes): check them too.
    decode = getattr(module, "decoded_votes", None)
    if callable(decode) and isinstance(output, tuple) and len(output) == 2 and torch.is_tensor(output[1]):
        with torch.no_grad():
            votes = decode(output[1].detach())
            _check_finite(stage, votes, "votes")
            # Finite but absurd offsets (a diverged head) overflow the integer grid of the vote voxelization.
            far = votes.abs() > VOTE_LIMIT_M
            if bool(far.any()):
                raise NonFiniteActivation(
                    stage, f"votes (beyond {VOTE_LIMIT_M:.0e} m, max {float(votes.abs().max()):.3g} m)",
                    int(far.sum()), votes.numel(),
                )  # fmt: skip


def watch_stages(model: nn.Module) -> list[Any]:
    """Forward hooks on the top-level submodules of ``model`` that raise :class:`NonFiniteActivation` at the
    first NaN / inf output (one ``isfinite`` per output tensor). Returns the handles (``.remove()``)."""
    return [
        child.register_forward_hook(functools.partial(_stage_hook, name))
        for name, child in model.named_children()
    ]


def resumed_config(stored: RunConfig, requested: RunConfig, where: str | Path) -> tuple[RunConfig, list[str]]:
    """The config of a resumed run: ``stored`` with the changes of ``requested`` that
    :data:`RESUME_MAY_CHANGE` allows; returns it and one line per change. Another change is a
    :class:`ConfigError` naming the key and both values (``where``: the stored config's file)."""
    old, new = _flat(stored), _flat(requested)
    changes, refused = [], []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if a == b:
            continue
        line = f"{key}: {a!r} -> {b!r}"
        if any(key == k or key.startswith(k + ".") for k in RESUME_MAY_CHANGE):
            changes.append(line)
        else:
            refused.append(key)
    if refused:
        key = refused[0]
        why = (
            "the one-cycle lr schedule of the run spans the stored length and cannot be stretched; start a "
            "new run from its weights with --init"
            if key in ("train.max_steps", "train.epochs")
            else "resume continues the same run; start a new run (another --out, or --init from its weights)"
        )
        more = f" (and {len(refused) - 1} more: {', '.join(refused[1:4])})" if len(refused) > 1 else ""
        raise ConfigError(
            f"--resume {where}: {key} {old.get(key)!r} -> {new.get(key)!r} cannot change{more}: {why}"
        )
    merged = to_dict(stored)
    for line in changes:
        key = line.split(":", 1)[0]
        node = merged
        *parents, leaf = key.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = _get(to_dict(requested), key)
    return from_dict(type(stored), merged), changes


def _flat(config: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted key -> plain value of every leaf of a dataclass config (dict-valued entries are leaves)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        v = getattr(config, f.name)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            out.update(_flat(v, f"{prefix}{f.name}."))
        else:
            out[f"{prefix}{f.name}"] = to_dict(v) if dataclasses.is_dataclass(v) else _plain(v)
    return out


def _plain(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def _get(d: dict[str, Any], key: str) -> Any:
    for p in key.split("."):
        d = d[p]
    return d


def stored_config(out_dir: str | Path) -> RunConfig | None:
    """The config a run folder was started with (its checkpoint's copy, else ``config.yaml``), or None."""
    out = Path(out_dir)
    if (out / CHECKPOINT_NAME).exists():
        state = load_checkpoint(out / CHECKPOINT_NAME)
        if "config" in state:
            return stored_run_config(state["config"])
    if (out / CONFIG_NAME).exists():
        data = yaml.safe_load((out / CONFIG_NAME).read_text()) or {}
        return stored_run_config(data, str(out / CONFIG_NAME))
    return None


def _git_commit() -> str | None:
    try:
        res = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() or None if res.returncode == 0 else None


def _record_run(out: Path, start_step: int, total: int, deterministic: bool, changes: list[str]) -> None:
    """Append this invocation to ``OUT/run.json``: what wrote the folder and from which step."""
    from importlib.metadata import PackageNotFoundError, version

    path = out / RECORD_NAME
    try:
        record = json.loads(path.read_text()) if path.exists() else {"invocations": []}
    except (OSError, ValueError):
        record = {"invocations": []}  # unreadable: start the record again rather than stop training
    try:
        fsd_version = version("fsd")
    except PackageNotFoundError:
        fsd_version = None
    record["invocations"].append(
        {
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "argv": list(sys.argv),
            "cwd": os.getcwd(),
            "fsd_version": fsd_version,
            "fsd_source": str(Path(__file__).resolve().parents[1]),
            "git_commit": _git_commit(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "threads": torch.get_num_threads(),
            "deterministic": deterministic,
            "start_step": start_step,
            "total_steps": total,
            "config_changes": changes,
        }
    )
    atomic.write_text(path, json.dumps(record, indent=1) + "\n")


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


def _load_model_state(model: nn.Module, weights: dict[str, torch.Tensor], path: Path) -> None:
    """``model.load_state_dict`` with a one-line error naming the checkpoint and the first mismatches."""
    own = model.state_dict()
    missing = [k for k in own if k not in weights]
    unexpected = [k for k in weights if k not in own]
    shapes = [k for k in own if k in weights and own[k].shape != weights[k].shape]
    if missing or unexpected or shapes:
        parts = [
            f"{len(v)} {what} (first {v[0]})"
            for what, v in (("missing", missing), ("unexpected", unexpected), ("of another shape", shapes))
            if v
        ]
        raise ValueError(f"checkpoint {path}: weights do not fit this model: {'; '.join(parts)} tensors")
    model.load_state_dict(weights)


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
    progress_stream: IO[str] | None | Literal["stderr"] = "stderr",
) -> TrainResult:
    """Train ``model`` on ``dataset``; checkpoints go to ``out_dir/last.pt`` every ``train.ckpt_every`` steps
    and at the end.

    resume:          continue from ``out_dir/last.pt`` (fresh start, with a warning, when there is none) with
                     its stored config; ``cfg`` may differ only in :data:`RESUME_MAY_CHANGE` (see
                     :func:`resumed_config`).
    info:            the process's place in a torchrun job (default: read from the environment).
    stop_after_step: return after this step as if killed (tests of resume; the run is not finished).
    time_budget_s:   stop (with a checkpoint, ``stopped_early``) once this many seconds have passed.
    Raises :class:`NonFiniteLossError` on a NaN / inf loss, gradient norm or stage output; the last good
    checkpoint of this run (or the one resumed from) is left untouched.
    """
    t_start = time.monotonic()
    out = Path(out_dir)
    info = info or init_distributed(cfg.train.device)
    device = info.device
    ckpt_path = out / CHECKPOINT_NAME
    state: dict[str, Any] | None = None
    changes: list[str] = []
    if resume:
        if ckpt_path.exists():
            state = load_checkpoint(ckpt_path, map_location=device)
            if "config" in state:
                stored = stored_run_config(state["config"], f"checkpoint {ckpt_path}")
                cfg, changes = resumed_config(stored, cfg, ckpt_path)
                for line in changes:
                    log.warning("--resume: %s changed (allowed): %s", ckpt_path, line)
        else:
            log.warning("--resume: %s does not exist; starting from step 0", ckpt_path)
    tc = cfg.train
    deterministic = tc.deterministic if tc.deterministic is not None else device.type == "cpu"
    if info.is_main:
        out.mkdir(parents=True, exist_ok=True)
        atomic.clean_stale_temps(out)
        atomic.write_text(out / CONFIG_NAME, yaml.safe_dump(to_dict(cfg), sort_keys=False))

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
    # The last good checkpoint is this run's: the one resumed from, then each one this run writes.
    last_good: Path | None = None
    if state is not None:
        _load_model_state(model, state["model"], ckpt_path)
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        scaler.load_state_dict(state["scaler"])
        step = int(state["step"])
        set_rng_state(state["rng"])
        last_good = ckpt_path
        log.info("resumed from %s at step %d", ckpt_path, step)
    if info.is_main:
        _record_run(out, step, total, deterministic, changes)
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
    # "stderr": the stream of the moment (not the one at import, which a test harness may have replaced).
    stream = sys.stderr if progress_stream == "stderr" else progress_stream
    progress = Progress(total, step, stream if info.is_main else None)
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

    hooks = watch_stages(unwrap_model(ddp_model))
    restore_determinism = deterministic_algorithms(deterministic)
    try:
        while step < total:
            epoch = step // steps_per_epoch
            dataset.set_epoch(
                epoch,
                paste=epoch < num_epochs - tc.copy_paste_off_epochs,
                transform=epoch < num_epochs - tc.augment_off_epochs,
            )
            sampler.set_epoch(epoch, skip=(step % steps_per_epoch) * tc.batch_size)
            for batch in loader:
                batch = batch.to(device)
                try:
                    with _autocast(device, tc):
                        losses = ddp_model(batch, step)
                except NonFiniteActivation as e:
                    raise NonFiniteLossError(step, f"activations ({e})", {}, last_good) from None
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
        restore_determinism()
        for h in hooks:
            h.remove()
        if tb is not None:
            tb.close()
    return TrainResult(step, last_good, history, False, time.monotonic() - t_start)
