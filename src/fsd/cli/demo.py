"""``fsd demo --out runs/demo``: synthesize logs, train the small FSD on CPU, evaluate on held-out logs.

Writes ``OUT/report.md`` (the metric table with the real Vehicle LEVEL_1 3D AP at IoU 0.7, the timings, the
settings) and BEV images of predictions against ground truth. Held-out logs come from another seed, so they
are worlds the model never saw. Occlusion, clutter and range falloff of the synthetic world stay on.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from fsd.cli.checks import output_folder

if TYPE_CHECKING:
    from fsd.data.dataset import DetectionDataset
    from fsd.data.synthetic import WorldConfig
    from fsd.engine.config import RunConfig
    from fsd.structures import Detections, Frame

log = logging.getLogger(__name__)

TARGET_AP = 0.5
TARGET_APH_RATIO = 0.9  # Vehicle L1 APH / AP: heading learned (real FSD on Waymo: within 1-2 % of AP)
LATE_STEP_FACTOR = 1.5  # cost of a training step after the warm-up / cost of the first steps (measured)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="synthesize a dataset, train the small FSD on CPU, evaluate, write a report",
        description="End to end on CPU in about 10 minutes: synthetic logs -> fsd train small -> fsd eval.",
    )
    p.add_argument("--out", default="runs/demo", help="output folder (data/, train/, eval/, report.md)")
    p.add_argument("--train-logs", type=int, default=16, help="synthetic training logs")
    p.add_argument("--val-logs", type=int, default=4, help="held-out synthetic logs for evaluation")
    p.add_argument("--frames", type=int, default=5, help="sweeps per training log")
    p.add_argument("--val-frames", type=int, default=3, help="sweeps per held-out log")
    p.add_argument("--range", type=float, default=40.0, dest="max_range", help="sensor range, metres")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: fit the budget)")
    p.add_argument("--budget-minutes", type=float, default=10.0, help="whole-demo wall-clock budget")
    p.add_argument("--config", default="small", help="run config (default: the packaged small config)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--keep-data", action="store_true", help="reuse OUT/data when it already exists")
    p.add_argument(
        "--threads",
        type=int,
        default=0,
        help="torch threads (default: all; 1 when the load exceeds the cores or 1 thread calibrates faster)",
    )
    p.add_argument("--workers", type=int, default=2, help="processes simulating the synthetic logs")
    p.set_defaults(func=run)


def demo_world(max_range_m: float) -> WorldConfig:
    """The demo's synthetic world: AV2's rig (two VLP-32C, one inverted) and ego frame at half its azimuth
    resolution (``WorldConfig.av2_light``), so that a model trained on it can be run on real AV2 sweeps
    (benchmarks/sim_to_real.py) at a CPU demo's ~33k points per sweep."""
    from fsd.data.synthetic import WorldConfig

    return WorldConfig.av2_light(max_range_m)


def _synthesize(args: argparse.Namespace, data: Path) -> dict[str, float]:
    from fsd.data.synthetic import write_dataset

    world = demo_world(args.max_range)
    t0 = time.monotonic()
    if not (args.keep_data and (data / "train").is_dir() and (data / "val").is_dir()):
        # The demo's own data folder, regenerated on every run (the logs of the same seeds are replaced).
        kw = {"config": world, "progress": log.info, "workers": args.workers, "overwrite": True}
        write_dataset(data, "train", args.train_logs, args.frames, seed=args.seed, **kw)
        # Another seed: held-out worlds share nothing with the training ones.
        write_dataset(data, "val", args.val_logs, args.val_frames, seed=args.seed + 1000, **kw)
    return {"synthesize_s": time.monotonic() - t0}


def _seconds_per_step(cfg: RunConfig, dataset: DetectionDataset, steps: int = 3, warmup: int = 1) -> float:
    """Median wall time of a training step (data, forward, backward, update) of a throwaway model, after
    ``warmup`` untimed steps (the first pays one-off costs). Timing steps 2-4 instead of 1-3 measured 0.85
    against 0.59 s on the idle machine (the foreground grows over the first steps), and with
    ``LATE_STEP_FACTOR`` on top planned a third fewer steps."""
    import torch

    from fsd.data.dataset import collate
    from fsd.engine.train import build_optimizer
    from fsd.models.build import build_model

    state = torch.get_rng_state()
    model = build_model(cfg.model)
    model.train()
    opt = build_optimizer(model, cfg.train)
    bs = cfg.train.batch_size
    times = []
    for k in range(steps + warmup):
        t0 = time.monotonic()
        idx = [(k * bs + j) % len(dataset) for j in range(bs)]
        batch = collate([dataset[i] for i in idx], dataset.class_map, cfg.model.point_channels)
        loss = model(batch, k)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        if k >= warmup:
            times.append(time.monotonic() - t0)
    torch.set_rng_state(state)  # the real run starts from the same RNG state as without calibration
    return float(sorted(times)[len(times) // 2])


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4f}"


def heading_summary(metrics: dict) -> dict:
    """Vehicle L1 APH, APH / AP and the AV2-style AOE per category from ``evaluate``'s metrics."""
    from fsd.engine.evaluate import HEADLINE

    out: dict = {}
    w = metrics.get("waymo") or {}
    if HEADLINE in w:
        ap, aph = float(w[HEADLINE]["AP"]), float(w[HEADLINE]["APH"])
        out["aph"] = aph
        out["aph_ratio"] = aph / ap if ap > 0 else None
    a = metrics.get("av2") or {}
    out["aoe"] = {k: float(v["AOE"]) for k, v in a.items() if k != "AVERAGE_METRICS" and "AOE" in v}
    return out


def direction_loss_summary(history: list[dict], weights: dict[str, float]) -> list[str]:
    """'stage-1 direction loss A -> B (chance w ln 2 = C)' and the same for group correction's: first and last
    logged values of each direction loss of ``weights`` (loss key -> its weight w) present in ``history``
    (the training log's rows)."""
    import math

    names = {"loss_dir": "stage-1 direction loss", "loss_gc_dir": "group-correction direction loss"}
    out = []
    for key, w in weights.items():
        values = [h[key] for h in history if key in h]
        if values:
            chance = f"chance {w:g} ln 2 = {w * math.log(2):.4f}"
            out.append(f"{names[key]} {values[0]:.4f} -> {values[-1]:.4f} ({chance})")
    return out


def _bev_images(out: Path, frames: list[Frame], dets: list[Detections], count: int, thr: float) -> list[Path]:
    from fsd.viz.bev import draw_bev

    paths = []
    step = max(1, len(frames) // max(count, 1))
    for k, i in enumerate(range(0, len(frames), step)[:count]):
        f, d = frames[i], dets[i]
        path = out / f"bev_{k}.png"
        draw_bev(
            path,
            f.points,
            gt_boxes=f.boxes.tensor,
            gt_names=f.class_names,
            pred_boxes=d.boxes.numpy(),
            pred_scores=d.scores.numpy(),
            pred_names=d.names() if len(d) else None,
            score_threshold=thr,
            title=f"{f.log_id[:8]} {f.timestamp_ns}: GT solid, predicted dashed",
            figsize=(8.0, 8.0),
            dpi=110,
        )
        paths.append(path)
    return paths


def run(args: argparse.Namespace) -> int:
    import torch

    from fsd.config import to_dict
    from fsd.engine.config import load_run_config
    from fsd.engine.data import eval_dataset, open_split, train_dataset
    from fsd.engine.distributed import DistInfo
    from fsd.engine.evaluate import evaluate
    from fsd.engine.train import seed_everything, train
    from fsd.models.build import build_model
    from fsd.models.config import FSDConfig

    t_start = time.monotonic()
    budget_s = args.budget_minutes * 60.0
    if args.threads:
        torch.set_num_threads(args.threads)
    elif os.getloadavg()[0] > (os.cpu_count() or 1):
        # Oversubscribed: intra-op threads spin against each other and small ops get 10-30x slower. Below
        # that the step calibration decides (it also times one thread); the 1-minute load average lags
        # too much (a job that just ended still counts) to choose by it alone.
        torch.set_num_threads(1)
    out = output_folder(args.out, "--out", overwrite=True)  # the demo's own folder: regenerated on each run
    data = out / "data"
    out.mkdir(parents=True, exist_ok=True)
    timings = _synthesize(args, data)

    # Small dataset: keep sweeps in memory; one loader process prepares batches while the other core trains.
    overrides = [
        f"data.root={data}",
        f"train.seed={args.seed}",
        "train.device=cpu",
        "data.cache=true",
        "data.num_workers=1",
        *args.overrides,
    ]
    if args.steps is not None:
        overrides.append(f"train.max_steps={args.steps}")
    cfg = load_run_config(args.config, overrides)
    seed_everything(cfg.train.seed)
    model = build_model(cfg.model)
    t0 = time.monotonic()
    dataset = train_dataset(cfg, open_split(data, "train"))
    timings["database_s"] = time.monotonic() - t0
    # Training gets what is left of the budget after an allowance for evaluation and the report.
    val_sequences = open_split(data, "val")
    n_val = sum(len(s) for s in val_sequences)
    eval_allowance = 15.0 + 1.0 * n_val  # measured: 5-10 s for 12 held-out sweeps
    train_budget = budget_s - (time.monotonic() - t_start) - eval_allowance
    calibrated = None
    if args.steps is None:
        # Fill the budget on whatever machine this is: time a few steps, then fix max_steps (the run itself
        # stays deterministic given its step count; the time budget below is only a safety net).
        t0 = time.monotonic()
        sec_per_step = _seconds_per_step(cfg, dataset)
        threads = torch.get_num_threads()
        if threads > 1 and not args.threads:
            # With another process on the cores, steps with several intra-op threads can be 20x slower in
            # the calibration (17 s against 0.75 s once training ran, on the 2-core machine): time one thread
            # too and train with the faster.
            torch.set_num_threads(1)
            single = _seconds_per_step(cfg, dataset)
            if single < sec_per_step:
                sec_per_step = single
                log.info("calibration: 1 torch thread is faster here than %d (busy machine)", threads)
            else:
                torch.set_num_threads(threads)
        timings["calibrate_s"] = time.monotonic() - t0
        train_budget -= timings["calibrate_s"]
        # Later steps cost more than these first ones (after the warm-up more points are foreground, more
        # groups reach SIR): 1.57x on the idle 2-core machine (0.81 -> 1.27 s). A run cut by the time budget
        # stops with its learning rate still high, so the step count leaves room for that and for load.
        calibrated = max(10, int(0.95 * train_budget / (LATE_STEP_FACTOR * sec_per_step)))
        cfg = replace(cfg, train=replace(cfg.train, max_steps=calibrated))
        log.info("calibration: %.2f s per step -> %d steps", sec_per_step, calibrated)
    log.info("training for at most %.0f s (%d samples)", train_budget, len(dataset))
    result = train(cfg, model, dataset, out / "train", info=DistInfo(), time_budget_s=max(train_budget, 30.0))
    timings["train_s"] = result.seconds

    t0 = time.monotonic()
    ev = evaluate(
        model,
        eval_dataset(cfg, val_sequences),
        cfg.model.point_channels,
        out / "eval",
        device=torch.device("cpu"),
        max_range_m=cfg.eval.max_range,
        title="Held-out synthetic logs",
    )
    timings["eval_s"] = time.monotonic() - t0
    images = _bev_images(out, ev.frames, ev.detections, 3, 0.3)
    timings["total_s"] = time.monotonic() - t_start

    ap = ev.vehicle_l1_ap
    heading = heading_summary(ev.metrics)
    first = result.history[0]["loss"] if result.history else float("nan")
    last = result.history[-1]["loss"] if result.history else float("nan")
    weights = {}
    if isinstance(cfg.model, FSDConfig):
        weights = {"loss_dir": cfg.model.head.direction_weight, "loss_gc_dir": cfg.model.gc.direction_weight}
    direction_losses = direction_loss_summary(result.history, weights)
    verdict = "n/a" if ap is None else ("meets" if ap >= TARGET_AP else "does NOT meet")
    ratio = heading.get("aph_ratio")
    h_verdict = "n/a" if ratio is None else ("meets" if ratio >= TARGET_APH_RATIO else "does NOT meet")
    lines = [
        "# fsd demo: small FSD trained on CPU on synthetic LiDAR logs",
        "",
        f"**Vehicle LEVEL_1 3D AP at IoU 0.7 on held-out logs: {'n/a' if ap is None else f'{ap:.4f}'}** "
        f"({verdict} the target of {TARGET_AP}).",
        "",
        f"**Heading: Vehicle L1 APH {_fmt(heading.get('aph'))}, APH / AP {_fmt(ratio)}** ({h_verdict} the "
        f"target of {TARGET_APH_RATIO}); AV2-style AOE (rad): "
        + ", ".join(f"{k} {v:.3f}" for k, v in heading.get("aoe", {}).items())
        + "".join(f"; {d}" for d in direction_losses)
        + ".",
        "",
        f"- data: {args.train_logs} training logs x {args.frames} sweeps, {args.val_logs} held-out logs x "
        f"{args.val_frames} sweeps (seed {args.seed} / {args.seed + 1000}), AV2's rig (two VLP-32C, one "
        f"inverted) at 0.4 deg azimuth, AV2's ego frame, {args.max_range:.0f} m range, urban layouts drawn "
        "per log, occlusion / clutter / range falloff on",
        f"- training: {result.step} steps of batch {cfg.train.batch_size}"
        + (f" (step count calibrated to the budget: {calibrated})" if calibrated else "")
        + (" (stopped early: time budget spent)" if result.stopped_early else "")
        + f", loss {first:.3f} -> {last:.3f}, copy-paste "
        + ("on" if dataset.database is not None else "off"),
        "- timings (s): " + ", ".join(f"{k[:-2]} {v:.0f}" for k, v in timings.items()),
        f"- machine: {torch.get_num_threads()} torch threads; config `{args.config}` with overrides "
        f"`{' '.join(args.overrides) or '-'}`",
        "",
        ev.report_path.read_text().split("\n", 1)[1],  # the evaluation tables, without their title
        "## BEV images (held-out sweeps; GT solid, predictions dashed)",
        "",
        *[f"![{p.stem}]({p.name})" for p in images],
        "",
    ]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    (out / "demo.json").write_text(
        json.dumps(
            {
                "vehicle_l1_ap": ap,
                "heading": heading,
                "timings": timings,
                "steps": result.step,
                "config": to_dict(cfg),
            },
            indent=2,
        )
    )
    print(
        f"Vehicle LEVEL_1 3D AP (IoU 0.7) on held-out logs: {'n/a' if ap is None else f'{ap:.4f}'} "
        f"(target {TARGET_AP}: {verdict}); APH / AP {_fmt(ratio)} (target {TARGET_APH_RATIO}: {h_verdict}); "
        f"total {timings['total_s']:.0f} s"
    )
    print(f"wrote {report}")
    return 0
