"""Shared pieces of the FSD-vs-dense benchmarks (range_scaling, large_vehicles, sir_granularity).

Synthetic frames are simulated once and cached; every detector is trained with the recipe of ``fsd demo``:
the packaged ``small`` run config's data and train sections (copy-paste, flips / small rotation / scaling,
AdamW, one-cycle with peak lr 1e-2, batch 2, gradient clip 10, copy-paste off in the last epoch) through the
engine's own training loop (``fsd.engine.train.train``), with ``train.max_steps`` steps. FSD variants are the
small preset (SST encoder over 0.4 m pillars, flip-aware yaw, GELU heads, 256 group-correction RoIs per
sample) with only ``model.variant`` changed; the dense baseline is ``dense_small`` (CenterPoint-Voxel: the
sparse U-Net's encoder half at 0.3 m voxels, 1.2 m BEV cells) with the same data / train sections. Weights are
cached with their run config, so range_scaling can time trained detectors (an untrained FSD selects no
foreground and would be artificially fast) and a changed recipe retrains instead of loading stale weights.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import pickle
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fsd import atomic
from fsd.config import to_dict
from fsd.data.dataset import ClassMap, DetectionDataset, collate
from fsd.data.synthetic import WorldConfig, simulate_log
from fsd.engine.config import RunConfig, load_run_config, with_added_fields
from fsd.models.build import model_device
from fsd.models.config import FSDConfig
from fsd.models.dense import DenseConfig
from fsd.models.dense.model import DenseDetector
from fsd.structures import Detections, Frame
from fsd.structures.batch import PointBatch

CACHE = Path("/tmp/fsd_bench_cache")
CLASSES = ("Vehicle", "Pedestrian", "Cyclist")
SMALL_RANGE = (-51.2, -51.2, -3.0, 51.2, 51.2, 3.0)
MODEL_NAMES = ("FSD", "FSD_nogc", "FSD_plain", "CenterPoint")
DENSE_NAMES = {"CenterPoint": "centerpoint", "SST_center": "sst_center"}
FSD_VARIANTS = {"FSD": "fsd", "FSD_nogc": "nogc", "FSD_plain": "plain"}
DEFAULT_STEPS = 400  # the demo's budget: ~400 steps of batch 2 reach Vehicle L1 AP@0.7 ~0.34 there
# FSD_plain's stage-1 boxes per sample that enter NMS (``head.pre_nms_top_k``, a test-time setting): every
# foreground voxel proposes a box and the rotated NMS is quadratic in them (30 held-out frames took > 14 min
# uncapped); the score-sorted top 1000 are far more than the ~15-40 objects of a frame.
PLAIN_PRE_NMS_TOP_K = 1000


def shown_command() -> str:
    """This script's command line for a section header, with a ``--note`` paragraph shown as ``...`` (the
    note is printed in the section itself)."""
    argv = list(sys.argv[1:])
    if "--note" in argv and argv.index("--note") + 1 < len(argv):
        argv[argv.index("--note") + 1] = "..."
    return " ".join(["python", f"benchmarks/{Path(sys.argv[0]).name}", *argv])


def large_vehicle_world() -> WorldConfig:
    """The demo's world (32 beams, 40 m sensor range) with about half of the vehicles 8-18 m long."""
    return WorldConfig.large_vehicles_rich(WorldConfig.cpu_demo(40.0))


def run_config(
    name: str,
    point_range: tuple[float, ...] = SMALL_RANGE,
    steps: int = DEFAULT_STEPS,
    pre_voxel_size: float | None | str = "default",
    seed: int | None = None,
    extra: Sequence[str] = (),
) -> RunConfig:
    """The run config a benchmark detector is trained with (see the module docstring).

    name: FSD / FSD_nogc / FSD_plain (``small`` with ``model.variant``) or CenterPoint / SST_center (the
    ``dense_small`` model with ``small``'s data and train sections). steps: ``train.max_steps``.
    pre_voxel_size: FSD's SIR-input voxelization (``grouping.pre_voxel_size``; None = raw points).
    seed: ``train.seed`` (None: the config's, 0), for repeat runs of the same recipe. extra: further
    ``key=value`` overrides of the FSD run config (e.g. ``model.gc.reg_weight=2.0``), for ablations.
    """
    pr = [float(v) for v in point_range]
    common = [
        f"data.point_range={pr}",
        f"train.max_steps={int(steps)}",
        "train.device=cpu",
        "train.log_every=25",
        "train.ckpt_every=100",
        "data.cache=true",
        "data.num_workers=0",  # one process per run (the CPU is shared)
    ]
    if seed is not None:
        common.append(f"train.seed={int(seed)}")
    small = load_run_config("small", common + [f"model.point_range={pr}"])
    if name in FSD_VARIANTS:
        over = [f"model.point_range={pr}", f"model.variant={FSD_VARIANTS[name]}"]
        if name == "FSD_plain":
            over.append(f"model.head.pre_nms_top_k={PLAIN_PRE_NMS_TOP_K}")
        cfg = load_run_config("small", common + over + list(extra))
        if pre_voxel_size != "default":
            g = dataclasses.replace(cfg.model.grouping, pre_voxel_size=pre_voxel_size)  # type: ignore[arg-type]
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, grouping=g))
        return cfg
    if extra:
        raise ValueError(f"extra overrides {list(extra)} apply to the FSD variants only, not {name!r}")
    if name not in DENSE_NAMES:
        raise ValueError(f"model name {name!r} is not one of {', '.join([*FSD_VARIANTS, *DENSE_NAMES])}")
    variant = DENSE_NAMES[name]
    over = [f"architecture={variant}", f"dense.variant={variant}", f"dense.point_range={pr}"]
    if variant == "sst_center":
        # FSD's encoder exactly: the small preset's SST over 0.4 m pillars, densified at stride 1.
        over += ["dense.voxel_size=[0.4, 0.4, 6.0]", "dense.bev_stride=1"]
    dense = load_run_config("dense_small", over)
    # The demo's data and train sections (augmentation, copy-paste, lr 1e-2 one-cycle, batch 2), as for FSD.
    return dataclasses.replace(dense, data=small.data, train=small.train)


def model_config(
    name: str,
    point_range: tuple[float, ...] = SMALL_RANGE,
    steps: int | None = None,
    pre_voxel_size: float | None | str = "default",
    extra: Sequence[str] = (),
) -> FSDConfig | DenseConfig:
    """The model section of :func:`run_config` (``steps`` does not change the model; kept for callers)."""
    cfg = run_config(name, point_range, steps or DEFAULT_STEPS, pre_voxel_size, extra=extra)
    return cfg.model if cfg.architecture == "fsd" else cfg.dense


class AxisYawDense(DenseDetector):
    """The dense baseline with an axis-only yaw, the dense counterpart of FSD's flip-aware yaw
    (``head.yaw_loss=flip_min``): the synthetic vehicles look the same from the front and the back, so an L1
    on (sin yaw, cos yaw) learns their average, ~0, and a random box axis. Here the regression channels 6:8
    learn (sin 2 yaw, cos 2 yaw), which is the same for yaw and yaw + pi, and decoding halves the angle. The
    3D IoU (and so AP) of a box does not change under yaw + pi. Same parameters as :class:`DenseDetector`, so
    its weights load into either class."""

    def targets(self, batch: PointBatch, bev_shape: tuple[int, int]):  # type: ignore[no-untyped-def]
        doubled = []
        for b in batch.gt_boxes:
            b = b.clone()
            b[:, 6] = 2.0 * b[:, 6]
            doubled.append(b)
        return super().targets(dataclasses.replace(batch, gt_boxes=doubled), bev_shape)

    def forward_maps(self, batch: PointBatch) -> tuple[torch.Tensor, torch.Tensor]:
        hm, reg = super().forward_maps(batch)
        if self.training:
            return hm, reg
        half = 0.5 * torch.atan2(reg[:, 6], reg[:, 7])
        return hm, torch.cat([reg[:, :6], torch.sin(half)[:, None], torch.cos(half)[:, None], reg[:, 8:]], 1)


def build(cfg: FSDConfig | DenseConfig) -> nn.Module:
    if isinstance(cfg, DenseConfig):
        return AxisYawDense(cfg)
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
        atomic.write_bytes(f, pickle.dumps(fr))
        out.append(fr)
    return out


def train_model(model: nn.Module, logs: list[list[Frame]], cfg: RunConfig, out_dir: Path) -> dict[str, float]:
    """``cfg.train.max_steps`` steps of the engine's training loop on ``logs`` (augmented, copy-paste)."""
    from fsd.engine.data import train_dataset
    from fsd.engine.distributed import DistInfo
    from fsd.engine.train import seed_everything, train

    seed_everything(cfg.train.seed)
    ds = train_dataset(cfg, logs)  # type: ignore[arg-type]
    stream = io.StringIO()

    class Tee(io.TextIOBase):
        def write(self, s: str) -> int:
            print(s, end="", flush=True)
            return stream.write(s)

    # A killed run continues from its last checkpoint (every 100 steps), if it was this same recipe.
    last = out_dir / "last.pt"
    resume = last.exists() and torch.load(last, weights_only=True).get("config") == to_dict(cfg)
    t0 = time.time()
    res = train(cfg, model, ds, out_dir, info=DistInfo(), resume=resume, progress_stream=Tee())
    hist = res.history
    return {
        "steps": float(res.step),
        "batch_size": float(cfg.train.batch_size),
        "lr": float(cfg.train.lr),
        "train_s": time.time() - t0,
        "first_loss": float(hist[0]["loss"]) if hist else float("nan"),
        "final_loss": float(hist[-1]["loss"]) if hist else float("nan"),
        "train_samples": float(len(ds)),
    }


def predict_frames(model: nn.Module, frames: list[Frame], cfg: FSDConfig | DenseConfig) -> list[Detections]:
    cmap = ClassMap(cfg.class_names)
    ds = DetectionDataset([frames], cmap, cfg.point_range)
    model.eval()
    out = []
    for i in range(len(ds)):
        batch = collate([ds[i]], cmap, cfg.point_channels).to(model_device(model))
        out.append(model.predict(batch)[0])  # type: ignore[operator]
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


# Settings that only change inference (same weights): weights trained before they existed stay valid.
TEST_TIME_KEYS = (
    ("model", "gc", "refine_rounds"),
    ("model", "gc", "stage1_score_weight"),
    ("model", "gc", "refine_classes"),
    ("model", "head", "pre_nms_top_k"),  # select_boxes at prediction only; training has no NMS
)
# Model sections a variant does not build (fsd.models.fsd.FSD: no GroupCorrection without variant "fsd", no
# SIR for "plain" / "agg"): their settings cannot change that variant's weights, so they are no recipe change.
UNBUILT_SECTIONS = {"nogc": ("gc",), "plain": ("gc", "sir"), "agg": ("gc", "sir")}


def recipe_diff(cached: object, current: object, where: str = "") -> list[str]:
    """``key: cached -> current`` for every training-relevant entry where two run config dicts differ."""
    if isinstance(cached, dict) and isinstance(current, dict):
        out = []
        for k in sorted(set(cached) | set(current)):
            out += recipe_diff(cached.get(k), current.get(k), f"{where}.{k}" if where else k)
        return out
    return [] if cached == current else [f"{where}: {cached} -> {current}"]


def _training_part(run_cfg: object, drop_unbuilt: bool = True) -> object:
    """A run config dict without :data:`TEST_TIME_KEYS`, without the FSD++ settings of a single-sweep run
    (``temporal.*`` but ``input``) and without the model sections its FSD variant does not build
    (:data:`UNBUILT_SECTIONS`): the part that decides the trained weights."""
    if not isinstance(run_cfg, dict):
        return run_cfg
    # a config cached before a field existed holds the value that reproduces it (fsd.engine.config)
    out = with_added_fields(run_cfg)
    temporal = out.get("temporal")
    if isinstance(temporal, dict) and temporal.get("input", "single") == "single":
        # Single-sweep training (fsd.engine.data.train_dataset) reads no other temporal (FSD++) setting.
        out["temporal"] = {"input": "single"}
    model = out.get("model")
    fsd = out.get("architecture", "fsd") == "fsd"
    # an FSD run builds no dense model and a dense run no FSD
    out.pop("dense" if fsd else "model", None)
    if fsd and isinstance(model, dict):
        grouping = model.get("grouping")
        if model.get("variant") != "plain" and isinstance(grouping, dict):
            grouping.pop("plain_units", None)  # FSD_plain's settings only
            grouping.pop("plain_centre", None)
        if drop_unbuilt:
            for section in UNBUILT_SECTIONS.get(str(model.get("variant")), ()):
                model.pop(section, None)
    for path in TEST_TIME_KEYS:
        d = out
        for k in path[:-1]:
            d = d.get(k, {}) if isinstance(d, dict) else {}
        if isinstance(d, dict):
            d.pop(path[-1], None)
    return out


def weights_path(name: str, tag: str) -> Path:
    return CACHE / "weights" / f"{tag}_{name}.pt"


def trained(
    name: str,
    tag: str,
    logs: list[list[Frame]],
    steps: int = DEFAULT_STEPS,
    pre_voxel_size: float | None | str = "default",
    any_recipe: bool = False,
    seed: int | None = None,
    extra: Sequence[str] = (),
) -> tuple[nn.Module, dict]:
    """The named detector trained ``steps`` steps on ``logs``; weights cached per tag / name / steps /
    SIR input, and retrained when the cached run config differs from the current recipe, unless
    ``any_recipe``: then the cached weights are used and ``info["recipe_diff"]`` lists the differences.
    ``info["unbuilt_diff"]`` lists the differences in sections the variant does not build (not a recipe
    change, see :data:`UNBUILT_SECTIONS`). ``seed`` (``train.seed``) not None: a repeat run of the recipe,
    cached apart; ``extra`` (see :func:`run_config`): an ablation, cached apart (by a hash of the overrides).
    """
    cfg = run_config(name, steps=steps, pre_voxel_size=pre_voxel_size, seed=seed, extra=extra)
    model = build(cfg.model if cfg.architecture == "fsd" else cfg.dense)
    run = f"{name}_{steps}_pv{pre_voxel_size}" + (f"_seed{seed}" if seed is not None else "")
    if extra:
        run += "_x" + hashlib.sha1(" ".join(extra).encode()).hexdigest()[:8]
    path = weights_path(run, tag)
    want = to_dict(cfg)
    if path.exists():
        state = torch.load(path, weights_only=True)
        diff = recipe_diff(_training_part(state.get("run_config")), _training_part(want))
        unbuilt = recipe_diff(
            _training_part(state.get("run_config"), drop_unbuilt=False),
            _training_part(want, drop_unbuilt=False),
        )
        if not diff or any_recipe:
            model.load_state_dict(state["model"])
            return model, {
                **state["info"],
                "recipe_diff": diff,
                "unbuilt_diff": [d for d in unbuilt if d not in diff],
            }
        print(f"  {path.name}: cached weights come from another recipe; retraining", flush=True)
    info = train_model(model, logs, cfg, CACHE / "runs" / f"{tag}_{run}")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic.atomic_path(path) as tmp:
        torch.save({"model": model.state_dict(), "info": info, "run_config": want}, tmp)
    return model, info
