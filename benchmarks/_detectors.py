"""Shared pieces of the FSD-vs-dense benchmarks (range_scaling, large_vehicles, sir_granularity).

Synthetic frames are simulated once and cached; models are trained with one fixed CPU budget (AdamW, one-
cycle by step count, batch 1, the engine's augmentation off) and their weights cached, so that range_scaling
can time trained detectors (an untrained FSD selects no foreground and would be artificially fast).
"""

from __future__ import annotations

import dataclasses
import math
import pickle
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fsd.data.dataset import ClassMap, DetectionDataset, collate
from fsd.data.synthetic import WorldConfig, simulate_log
from fsd.models.config import EncoderConfig, FSDConfig, UNetConfig, VFEConfig, small_config
from fsd.models.dense import DenseConfig, small_dense_config
from fsd.structures import Detections, Frame

CACHE = Path("/tmp/fsd_bench_cache")
CLASSES = ("Vehicle", "Pedestrian", "Cyclist")
SMALL_RANGE = (-51.2, -51.2, -3.0, 51.2, 51.2, 3.0)
MODEL_NAMES = ("FSD", "FSD_nogc", "FSD_plain", "CenterPoint")


def model_config(
    name: str,
    point_range: tuple[float, ...] = SMALL_RANGE,
    steps: int | None = None,
    pre_voxel_size: float | None | str = "default",
) -> FSDConfig | DenseConfig:
    """The benchmark's detectors, all with the small preset's widths (VFE 16/32, sparse stages 16/32/64 at
    0.3 m voxels); FSD variants differ only in ``variant``; CenterPoint is :func:`small_dense_config`.

    steps: the training length; FSD's foreground warm-up (top-k selection) and score-buffer decay are
    shortened to a quarter / half of it (the small preset's 100 / 200 steps would outlast a short run).
    pre_voxel_size: FSD's SIR-input voxelization (``grouping.pre_voxel_size``; None = raw points).
    """
    pr = tuple(float(v) for v in point_range)
    if name == "CenterPoint":
        return small_dense_config("centerpoint", point_range=pr)
    variant = {"FSD": "fsd", "FSD_nogc": "nogc", "FSD_plain": "plain"}[name]
    # Pinned to the sparse U-Net at 0.3 m (the dense baseline shares its encoder stages and widths), whatever
    # the small preset's default encoder is.
    enc = EncoderConfig(kind="unet", voxel_size=(0.3, 0.3, 0.3), vfe=VFEConfig(channels=(16, 32)),
                        unet=UNetConfig(stage_channels=(16, 32, 64), stage_blocks=(1, 2, 2), out_channels=32))
    cfg = small_config(point_range=pr, variant=variant, encoder=enc)
    g = cfg.grouping
    if steps is not None:
        g = dataclasses.replace(
            g,
            warmup_iters=min(g.warmup_iters, steps // 4),
            buffer_decay_iters=min(g.buffer_decay_iters, steps // 2),
        )
    if pre_voxel_size != "default":
        g = dataclasses.replace(g, pre_voxel_size=pre_voxel_size)
    return dataclasses.replace(cfg, grouping=g)


def build(cfg: FSDConfig | DenseConfig) -> nn.Module:
    if isinstance(cfg, DenseConfig):
        from fsd.models.dense.model import DenseDetector

        return DenseDetector(cfg)
    from fsd.models.fsd import FSD

    return FSD(cfg)


def synthetic_logs(
    world: WorldConfig, tag: str, logs: Sequence[int], frames: int, stride: int, seed: int = 1234
) -> list[list[Frame]]:
    """Simulated logs (every ``stride``-th sweep of ``frames * stride``), cached under CACHE/tag."""
    out = []
    d = CACHE / tag
    d.mkdir(parents=True, exist_ok=True)
    for i in logs:
        f = d / f"log{i}_{frames}_{stride}.pkl"
        if f.exists():
            out.append(pickle.loads(f.read_bytes()))
            continue
        fr = list(simulate_log(world, seed=seed, num_frames=frames * stride, log_index=i))[::stride]
        f.write_bytes(pickle.dumps(fr))
        out.append(fr)
    return out


def train_model(
    model: nn.Module,
    logs: list[list[Frame]],
    cfg: FSDConfig | DenseConfig,
    steps: int,
    lr: float = 3e-3,
    seed: int = 0,
    log_every: int = 25,
) -> dict[str, float]:
    """``steps`` AdamW steps of batch 1 with a one-cycle schedule (10 % warm-up, cosine down to 1 %)."""
    torch.manual_seed(seed)
    cmap = ClassMap(cfg.class_names)
    ds = DetectionDataset(logs, cmap, cfg.point_range)
    model.train()
    decay = [p for p in model.parameters() if p.ndim > 1]
    no_decay = [p for p in model.parameters() if p.ndim <= 1]
    opt = torch.optim.AdamW(
        [{"params": decay, "weight_decay": 0.01}, {"params": no_decay, "weight_decay": 0.0}],
        lr=lr,
        betas=(0.9, 0.99),
    )
    rng = np.random.default_rng(seed)
    t0 = time.time()
    hist: list[float] = []
    for step in range(steps):
        frac = step / max(steps, 1)
        f = (
            lr * (0.1 + 0.9 * frac / 0.1)
            if frac < 0.1
            else lr * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * (frac - 0.1) / 0.9)))
        )
        for g in opt.param_groups:
            g["lr"] = f
        batch = collate([ds[int(rng.integers(len(ds)))]], cmap, cfg.point_channels)
        losses = model(batch, step)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        hist.append(float(losses["loss"].detach()))
        if log_every and (step % log_every == 0 or step == steps - 1):
            print(
                f"  step {step} t={time.time() - t0:.0f}s loss={np.mean(hist[-log_every:]):.3f}", flush=True
            )
    return {"steps": steps, "train_s": time.time() - t0, "final_loss": float(np.mean(hist[-20:]))}


def predict_frames(model: nn.Module, frames: list[Frame], cfg: FSDConfig | DenseConfig) -> list[Detections]:
    cmap = ClassMap(cfg.class_names)
    ds = DetectionDataset([frames], cmap, cfg.point_range)
    model.eval()
    out = []
    for i in range(len(ds)):
        batch = collate([ds[i]], cmap, cfg.point_channels)
        det = model.predict(batch)
        out.append(det[0] if isinstance(det, list) else det[0][0])  # type: ignore[index]
    return out


def cropped_frames(frames: list[Frame], point_range: tuple[float, ...]) -> list[Frame]:
    """The GT side of an evaluation: frames with the model's range crop applied (points and boxes) and GT
    class names replaced by the model's (REGULAR_VEHICLE, BUS, ... -> Vehicle)."""
    cmap = ClassMap(CLASSES)
    ds = DetectionDataset([frames], cmap, tuple(point_range))  # type: ignore[arg-type]
    out = []
    for i in range(len(ds)):
        f = ds[i]
        names = np.array([CLASSES[j] for j in cmap.indices(f.class_names)], dtype=str)
        out.append(dataclasses.replace(f, class_names=names))
    return out


def weights_path(name: str, tag: str) -> Path:
    return CACHE / "weights" / f"{tag}_{name}.pt"


def trained(
    name: str, tag: str, logs: list[list[Frame]], steps: int, pre_voxel_size: float | None | str = "default"
) -> tuple[nn.Module, dict]:
    """The named detector trained ``steps`` steps on ``logs`` (weights cached per tag / name / steps)."""
    cfg = model_config(name, steps=steps, pre_voxel_size=pre_voxel_size)
    model = build(cfg)
    path = weights_path(f"{name}_{steps}_pv{pre_voxel_size}", tag)
    if path.exists():
        state = torch.load(path, weights_only=True)
        model.load_state_dict(state["model"])
        return model, state["info"]
    info = train_model(model, logs, cfg, steps)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"model": model.state_dict(), "info": info, "config": dataclasses.asdict(cfg)}, path)
    return model, info
